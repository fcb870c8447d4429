// A Modbus TCP server over libmodbus: listens on address:port, accepts any number of clients and
// hands every complete request to a handler on the server's own thread, which answers it
// (modbus_reply or modbus_reply_exception on the context it is given). A client that sends
// garbage or hangs up is closed; the others are not disturbed. Used by the daemon's PLC
// handshake (daemon/plc_handshake.h) and the simulated cell's illumination controller.
//
// Threading: start() and stop() from one control thread; the handler runs on the server thread
// only.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <thread>

typedef struct _modbus modbus_t;  // <modbus/modbus.h>

namespace cfrp::drivers {

// Opens a listening TCP socket (SO_REUSEADDR, close-on-exec) on address:port; port 0 lets the
// kernel pick one, and `port` is set to the port bound. Throws std::runtime_error
// "<what>: cannot listen on <address>:<port>: <reason>".
int listen_tcp(const std::string& address, int& port, int backlog, const std::string& what);

// A register write as the query carries it, when it is one libmodbus would execute on a map of
// `registers` holding registers: FC6 (one register) or FC16 (1…123 registers, byte count 2 ·
// count, every value present), inside [0, registers). Handlers that must act on a write before
// its reply leaves (so a client that has the reply sees the new state) decode it with this.
struct RegisterWrite {
  int address = 0, count = 0;
  const std::uint8_t* values = nullptr;  // count big-endian 16-bit values, inside the query
  std::uint16_t value(int i) const {
    return static_cast<std::uint16_t>((values[2 * i] << 8) | values[2 * i + 1]);
  }
};
bool decode_register_write(modbus_t* ctx, const std::uint8_t* query, int length, int registers,
                           RegisterWrite& out);

class ModbusTcpServer {
 public:
  // query: the whole request (MBAP header included, modbus_get_header_length() bytes of it),
  // length: its size in bytes.
  using Handler = std::function<void(modbus_t* ctx, const std::uint8_t* query, int length)>;

  // port 0: the kernel picks one at the first start() (read it with port()); later restarts
  // listen on the same port again.
  ModbusTcpServer(std::string address, int port, Handler handler);
  ~ModbusTcpServer();
  ModbusTcpServer(const ModbusTcpServer&) = delete;
  ModbusTcpServer& operator=(const ModbusTcpServer&) = delete;

  void start();  // throws std::runtime_error if it cannot listen
  void stop();   // closes the listening socket and every client connection
  bool running() const { return running_.load(); }
  int port() const { return port_; }
  const std::string& address() const { return address_; }
  std::uint64_t requests() const { return requests_.load(); }
  std::uint64_t connections() const { return connections_.load(); }

 private:
  void run(int listen_fd);
  std::string address_;
  int port_;
  Handler handler_;
  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<std::uint64_t> requests_{0}, connections_{0};
};

}  // namespace cfrp::drivers
