// The simulated cell's illumination controller (LED ring sequencer + flash), served over Modbus
// TCP (libmodbus server, register map of drivers/illumination_modbus.h) and over CAN on a file
// descriptor (id map of drivers/illumination_can.h). Both front ends drive one IlluminationModel.
//
// Threading: IlluminationModel is thread-safe. Each server runs one thread of its own; start()
// and stop() from one control thread.
#pragma once

#include <atomic>
#include <cstdint>
#include <mutex>
#include <thread>
#include <vector>

#include "drivers/illumination.h"
#include "drivers/modbus_server.h"

namespace cfrp::sim {

class IlluminationModel {
 public:
  // Exposure-active pulse from the camera: returns the LED lit for this frame (−1: disarmed).
  int frame();
  void arm(const drivers::LedSequence& sequence);  // apply and arm, frame counter reset
  void set_armed(bool armed);
  void set_fault(bool fault);  // rejected parameters
  void flash(std::uint32_t duration_us);
  drivers::IlluminationStatus status() const;
  drivers::LedSequence sequence() const;
  std::uint32_t last_flash_us() const;

 private:
  mutable std::mutex mutex_;
  drivers::LedSequence sequence_;
  drivers::IlluminationStatus status_;
  std::uint32_t last_flash_us_ = 0;
};

class ModbusIlluminationServer {
 public:
  // port 0: the kernel picks one at the first start() (read it with port()); later restarts
  // listen on the same port again.
  explicit ModbusIlluminationServer(IlluminationModel& model, int port = 0,
                                    const char* address = "127.0.0.1");
  ~ModbusIlluminationServer();
  ModbusIlluminationServer(const ModbusIlluminationServer&) = delete;
  ModbusIlluminationServer& operator=(const ModbusIlluminationServer&) = delete;

  void start();  // throws std::runtime_error if it cannot listen
  void stop();   // closes the listening socket and every client connection
  int port() const { return server_.port(); }
  std::uint64_t requests() const { return server_.requests(); }

 private:
  void handle(modbus_t* ctx, const std::uint8_t* query, int length);
  void publish_status();
  void execute();
  IlluminationModel& model_;
  std::vector<std::uint16_t> registers_;  // the map (server thread only while it runs)
  drivers::ModbusTcpServer server_;
};

class CanIlluminationDevice {
 public:
  // Serves the CAN protocol on `fd` (borrowed) with the given base id until stopped.
  CanIlluminationDevice(IlluminationModel& model, int fd, std::uint32_t base_id = 0x300);
  ~CanIlluminationDevice();
  CanIlluminationDevice(const CanIlluminationDevice&) = delete;
  CanIlluminationDevice& operator=(const CanIlluminationDevice&) = delete;
  void stop();

 private:
  void run();
  IlluminationModel& model_;
  int fd_;
  std::uint32_t base_;
  std::vector<int> pending_order_;
  std::atomic<bool> running_{true};
  std::thread thread_;
};

}  // namespace cfrp::sim
