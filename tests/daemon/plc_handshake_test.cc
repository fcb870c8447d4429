// The PLC handshake's Modbus TCP server (daemon/plc_handshake.h) against a real libmodbus
// client on loopback: the request / ack / result cycle, the status registers, refused writes to
// the read-only registers, and a client that sends garbage.
#include "daemon/plc_handshake.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <algorithm>
#include <cstdint>
#include <random>
#include <stdexcept>
#include <string>

#include "config/config_error.h"
#include "daemon/daemon_config.h"

namespace cfrp::daemon {
namespace {

namespace reg = plc_reg;

PlcConfig loopback() {
  PlcConfig c;
  c.enabled = true;
  c.address = "127.0.0.1";
  c.port = 0;  // the kernel picks one
  return c;
}

// A libmodbus client connected to the handshake.
struct Client {
  modbus_t* ctx;
  explicit Client(int port) : ctx(modbus_new_tcp("127.0.0.1", port)) {
    modbus_set_response_timeout(ctx, 1, 0);
    EXPECT_EQ(modbus_connect(ctx), 0) << modbus_strerror(errno);
  }
  ~Client() {
    modbus_close(ctx);
    modbus_free(ctx);
  }
  std::uint16_t read(int address) {
    std::uint16_t v = 0xFFFF;
    EXPECT_EQ(modbus_read_registers(ctx, address, 1, &v), 1) << modbus_strerror(errno);
    return v;
  }
  // Command, argument and request in one FC16 write (registers 10–12).
  bool issue(PlcCommand command, std::uint16_t argument, std::uint16_t request) {
    const std::uint16_t v[3] = {static_cast<std::uint16_t>(command), argument, request};
    return modbus_write_registers(ctx, reg::kCommand, 3, v) == 3;
  }
};

TEST(PlcHandshake, ARequestIsTakenOnceAndItsResultIsWhatThePlcReads) {
  PlcHandshake plc(loopback());
  Client client(plc.port());
  EXPECT_EQ(client.read(reg::kIdentity), reg::kIdentityValue);
  EXPECT_EQ(client.read(reg::kVersion), 1);
  EXPECT_FALSE(plc.take_request());  // nothing issued yet (request 0)

  ASSERT_TRUE(client.issue(PlcCommand::kThermoInPosition, 7, 1));
  const auto r = plc.take_request();
  ASSERT_TRUE(r);
  EXPECT_EQ(r->request, 1);
  EXPECT_EQ(r->command, static_cast<std::uint16_t>(PlcCommand::kThermoInPosition));
  EXPECT_EQ(r->argument, 7);
  EXPECT_FALSE(plc.take_request());  // taken once
  EXPECT_EQ(client.read(reg::kAck), 1);
  EXPECT_EQ(client.read(reg::kResult), static_cast<std::uint16_t>(PlcResult::kBusy));

  plc.finish(PlcResult::kRejected, PlcReason::kViewRejected);
  EXPECT_EQ(client.read(reg::kResult), static_cast<std::uint16_t>(PlcResult::kRejected));
  EXPECT_EQ(client.read(reg::kReason), static_cast<std::uint16_t>(PlcReason::kViewRejected));

  // The next request, written register by register (request last).
  ASSERT_EQ(modbus_write_register(client.ctx, reg::kCommand, 1), 1);
  ASSERT_EQ(modbus_write_register(client.ctx, reg::kArgument, 2), 1);
  EXPECT_FALSE(plc.take_request());  // the request number has not changed yet
  ASSERT_EQ(modbus_write_register(client.ctx, reg::kRequest, 2), 1);
  const auto r2 = plc.take_request();
  ASSERT_TRUE(r2);
  EXPECT_EQ(r2->command, 1);
  EXPECT_EQ(r2->argument, 2);
  EXPECT_EQ(client.read(reg::kReason), static_cast<std::uint16_t>(PlcReason::kNone));
  plc.finish(PlcResult::kDone);
  EXPECT_EQ(client.read(reg::kResult), static_cast<std::uint16_t>(PlcResult::kDone));
}

TEST(PlcHandshake, StatusRegistersAndHeartbeat) {
  PlcHandshake plc(loopback());
  Client client(plc.port());
  PlcStatus s;
  s.state = PlcState::kThermoBusy;
  s.faults = 2;
  s.defects = 3;
  s.area_mm2 = 12345.67;  // 123457 tenths: above 16 bits
  s.scan_id = 70000;
  s.views_accepted = 5;
  plc.set_status(s);
  std::uint16_t v[reg::kCount] = {};
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, reg::kCount, v), reg::kCount);
  EXPECT_EQ(v[reg::kState], static_cast<std::uint16_t>(PlcState::kThermoBusy));
  EXPECT_EQ(v[reg::kFaults], 2);
  EXPECT_EQ(v[reg::kDefects], 3);
  EXPECT_EQ(reg::join(v[reg::kAreaHigh], v[reg::kAreaLow]), 123457u);
  EXPECT_EQ(v[reg::kAreaHigh], 1);  // high word first: 123457 = 0x0001'E241
  EXPECT_EQ(v[reg::kAreaLow], 0xE241);
  EXPECT_EQ(reg::join(v[reg::kScanHigh], v[reg::kScanLow]), 70000u);
  EXPECT_EQ(v[reg::kViewsAccepted], 5);
  const std::uint16_t beat = v[reg::kHeartbeat];
  plc.beat();
  plc.beat();
  EXPECT_EQ(client.read(reg::kHeartbeat), static_cast<std::uint16_t>(beat + 2));
  // Registers beyond the map are the illegal data address Modbus defines.
  std::uint16_t x = 0;
  EXPECT_EQ(modbus_read_registers(client.ctx, reg::kCount, 1, &x), -1);
  EXPECT_EQ(errno, EMBXILADD);
}

TEST(PlcHandshake, WritesToReadOnlyRegistersAreRefusedAndCounted) {
  PlcHandshake plc(loopback());
  Client client(plc.port());
  ASSERT_TRUE(client.issue(PlcCommand::kStartScan, 1, 9));
  ASSERT_TRUE(plc.take_request());
  plc.finish(PlcResult::kDone);
  // A PLC program that writes the ack or the result (or a block reaching into them) must not
  // fake the daemon's answer.
  EXPECT_EQ(modbus_write_register(client.ctx, reg::kResult, 0), -1);
  EXPECT_EQ(errno, EMBXILADD);
  const std::uint16_t block[4] = {1, 1, 10, 10};
  EXPECT_EQ(modbus_write_registers(client.ctx, reg::kCommand, 4, block), -1);  // 10–13
  EXPECT_EQ(modbus_write_register(client.ctx, reg::kIdentity, 0), -1);
  EXPECT_EQ(plc.refused_writes(), 3u);
  EXPECT_EQ(client.read(reg::kRefusedWrites), 3);
  EXPECT_EQ(client.read(reg::kAck), 9);
  EXPECT_EQ(client.read(reg::kResult), static_cast<std::uint16_t>(PlcResult::kDone));
  EXPECT_EQ(client.read(reg::kIdentity), reg::kIdentityValue);
  EXPECT_EQ(client.read(reg::kRequest), 9);  // the refused block wrote nothing
  EXPECT_FALSE(plc.take_request());
}

TEST(PlcHandshake, AClientSendingGarbageIsDroppedAndTheOthersAreServed) {
  PlcHandshake plc(loopback());
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(plc.port()));
  ::inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  // An MBAP header with a wrong protocol id and an absurd length, then noise.
  const std::uint8_t junk[] = {0x00, 0x01, 0x12, 0x34, 0xFF, 0xFF, 0x01, 0x03, 0xDE, 0xAD};
  ASSERT_EQ(::send(fd, junk, sizeof junk, MSG_NOSIGNAL), static_cast<ssize_t>(sizeof junk));
  Client client(plc.port());
  EXPECT_EQ(client.read(reg::kIdentity), reg::kIdentityValue);
  ASSERT_TRUE(client.issue(PlcCommand::kStopScan, 0, 4));
  EXPECT_TRUE(plc.take_request());
  ::close(fd);
}

// Random reads and writes over the whole address range (fixed seed): the server answers each
// one, refuses exactly the writes that touch a read-only register, and the daemon's registers
// keep their values.
TEST(PlcHandshake, RandomRequestsNeverChangeTheReadOnlyRegisters) {
  PlcHandshake plc(loopback());
  Client client(plc.port());
  PlcStatus s;
  s.state = PlcState::kScanning;
  s.scan_id = 123456;
  plc.set_status(s);
  std::mt19937 rng(11);
  std::uniform_int_distribution<int> address(0, reg::kCount + 5), count(1, 8), value(0, 65535);
  std::uint64_t expected_refused = 0;
  for (int i = 0; i < 300; ++i) {
    const int a = address(rng), n = count(rng);
    std::uint16_t buf[8];
    for (auto& b : buf) b = static_cast<std::uint16_t>(value(rng));
    switch (i % 3) {
      case 0: {
        const int rc = modbus_read_registers(client.ctx, a, n, buf);
        EXPECT_EQ(rc, a + n <= reg::kCount ? n : -1) << a << "+" << n;
        break;
      }
      case 1: {
        const bool in_map = a < reg::kCount;
        const bool ok = a >= reg::kCommand && a <= reg::kRequest;
        expected_refused += in_map && !ok;
        EXPECT_EQ(modbus_write_register(client.ctx, a, buf[0]), ok ? 1 : -1) << a;
        break;
      }
      default: {
        const bool in_map = a < reg::kCount;
        const int last = std::min(a + n, reg::kCount) - 1;
        const bool ok = a >= reg::kCommand && last <= reg::kRequest && a + n <= reg::kCount;
        expected_refused += in_map && !(a >= reg::kCommand && last <= reg::kRequest);
        EXPECT_EQ(modbus_write_registers(client.ctx, a, n, buf), ok ? n : -1) << a << "+" << n;
      }
    }
  }
  EXPECT_EQ(plc.refused_writes(), expected_refused);
  EXPECT_GT(expected_refused, 50u);
  EXPECT_EQ(client.read(reg::kIdentity), reg::kIdentityValue);
  EXPECT_EQ(client.read(reg::kVersion), 1);
  EXPECT_EQ(client.read(reg::kState), static_cast<std::uint16_t>(PlcState::kScanning));
  EXPECT_EQ(reg::join(client.read(reg::kScanHigh), client.read(reg::kScanLow)),
            123456u);
  EXPECT_EQ(client.read(reg::kAck), 0);  // nothing was taken
}

TEST(PlcHandshake, APortInUseIsAClearError) {
  PlcHandshake first(loopback());
  PlcConfig c = loopback();
  c.port = first.port();
  try {
    PlcHandshake second(c);
    FAIL() << "a second server listened on the same port";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("cannot listen on 127.0.0.1:" + std::to_string(c.port)),
              std::string::npos)
        << e.what();
  }
}

TEST(PlcConfig, ReadsTheSectionAndReportsBadValuesWithTheirKeys) {
  const DaemonConfig c =
      parse_daemon_config("[plc]\nenabled = true\naddress = \"10.1.2.3\"\nport = 1502\n");
  EXPECT_TRUE(c.plc.enabled);
  EXPECT_EQ(c.plc.address, "10.1.2.3");
  EXPECT_EQ(c.plc.port, 1502);
  EXPECT_FALSE(parse_daemon_config("").plc.enabled);
  try {
    parse_daemon_config("[plc]\nenabled = true\naddress = \"plc.local\"\nport = 70000\n",
                        "bad.toml");
    FAIL() << "accepted";
  } catch (const config::ConfigError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("address"), std::string::npos) << m;
    EXPECT_NE(m.find("IPv4"), std::string::npos) << m;
    EXPECT_NE(m.find("port"), std::string::npos) << m;
  }
}

}  // namespace
}  // namespace cfrp::daemon
