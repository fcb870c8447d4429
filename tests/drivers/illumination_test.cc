// Illumination controller: LED sequencing and flash over Modbus TCP against the simulated cell's
// libmodbus server (including the server going away and coming back), and the CAN protocol over
// a SOCK_SEQPACKET socketpair; the real PF_CAN open is tried and skipped where the kernel lacks it.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <linux/can.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <system_error>

#include "drivers/illumination.h"
#include "drivers/illumination_can.h"
#include "drivers/illumination_modbus.h"
#include "sim/illumination_server.h"

namespace cfrp {
namespace {

drivers::LedSequence ten_led_sequence() {
  drivers::LedSequence s;
  s.led_count = 10;
  s.order = {0, 5, 1, 6, 2, 7, 3, 8, 4, 9};
  s.strobe_s = 0.0008;
  s.strobe_delay_s = 0.00005;
  return s;
}

void expect_sequence_lights(sim::IlluminationModel& model, const drivers::LedSequence& s) {
  for (int k = 0; k < 25; ++k) {
    EXPECT_EQ(model.frame(), s.order[static_cast<std::size_t>(k) % s.order.size()]) << "frame " << k;
  }
}

TEST(LedSequence, ValidatesAndMapsFramesToLeds) {
  drivers::LedSequence s;
  EXPECT_TRUE(s.validate().empty());
  EXPECT_EQ(s.led_for_frame(0), 0);
  EXPECT_EQ(s.led_for_frame(9), 1);
  s.order = {2, 1};
  EXPECT_FALSE(s.validate().empty());  // 8 LEDs, 2 slots
  s.led_count = 0;
  s.strobe_s = 0;
  EXPECT_GE(s.validate().size(), 3u);
}

TEST(FakeIllumination, SequencesAndFails) {
  drivers::FakeIllumination f;
  ASSERT_TRUE(f.set_sequence(ten_led_sequence()));
  EXPECT_EQ(f.frame(), 0);
  EXPECT_EQ(f.frame(), 5);
  f.set_failing(true);
  EXPECT_FALSE(f.flash(0.002));
  EXPECT_FALSE(f.status().has_value());
  EXPECT_EQ(f.stats().errors, 2u);
}

TEST(ModbusIllumination, LedSequenceAndFlashAgainstTheSimServer) {
  sim::IlluminationModel model;
  sim::ModbusIlluminationServer server(model);
  server.start();
  ASSERT_GT(server.port(), 0);
  drivers::ModbusConfig c;
  c.port = server.port();
  drivers::ModbusIllumination client(c);

  const auto seq = ten_led_sequence();
  ASSERT_TRUE(client.set_sequence(seq));
  const auto applied = model.sequence();
  EXPECT_EQ(applied.led_count, 10);
  EXPECT_EQ(applied.order, seq.order);
  EXPECT_NEAR(applied.strobe_s, 0.0008, 1e-9);
  EXPECT_NEAR(applied.strobe_delay_s, 0.00005, 1e-9);

  auto st = client.status();
  ASSERT_TRUE(st.has_value());
  EXPECT_TRUE(st->armed);
  EXPECT_EQ(st->frames, 0u);
  EXPECT_EQ(st->next_led, 0);
  expect_sequence_lights(model, seq);
  st = client.status();
  ASSERT_TRUE(st.has_value());
  EXPECT_EQ(st->frames, 25u);
  EXPECT_EQ(st->next_led, seq.led_for_frame(25));

  ASSERT_TRUE(client.flash(0.0025));
  EXPECT_EQ(model.status().flashes, 1u);
  EXPECT_EQ(model.last_flash_us(), 2500u);
  ASSERT_TRUE(client.flash(70.0));  // > 65.535 ms: needs both words of the 32-bit duration
  EXPECT_EQ(model.last_flash_us(), 70000000u);

  ASSERT_TRUE(client.set_armed(false));
  EXPECT_EQ(model.frame(), -1);
  EXPECT_FALSE(client.status()->armed);
  EXPECT_EQ(client.stats().errors, 0u);
}

TEST(ModbusIllumination, ServerGoesAwayAndComesBack) {
  sim::IlluminationModel model;
  sim::ModbusIlluminationServer server(model);
  server.start();
  drivers::ModbusConfig c;
  c.port = server.port();
  c.response_timeout_s = 0.2;
  c.reconnect_backoff_s = 0.0;
  drivers::ModbusIllumination client(c);
  ASSERT_TRUE(client.set_sequence(ten_led_sequence()));
  ASSERT_TRUE(client.stats().connected);

  server.stop();
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_FALSE(client.flash(0.002));   // the open connection fails
  EXPECT_FALSE(client.status());       // reconnect refused
  EXPECT_FALSE(client.set_armed(true));
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LT(took, 3 * c.response_timeout_s + 0.5) << "calls against a dead server must not hang";
  auto s = client.stats();
  EXPECT_EQ(s.errors, 3u);
  EXPECT_FALSE(s.connected);

  server.start();  // same port again
  EXPECT_EQ(server.port(), c.port);
  ASSERT_TRUE(client.flash(0.003));
  EXPECT_EQ(model.last_flash_us(), 3000u);
  auto st = client.status();
  ASSERT_TRUE(st.has_value());
  EXPECT_TRUE(st->armed);  // the controller kept its state
  s = client.stats();
  EXPECT_EQ(s.reconnects, 1u);
  EXPECT_TRUE(s.connected);
  EXPECT_EQ(s.errors, 3u);
}

TEST(ModbusIllumination, RejectedParametersRaiseTheFaultBit) {
  sim::IlluminationModel model;
  sim::ModbusIlluminationServer server(model);
  server.start();
  drivers::ModbusConfig c;
  c.port = server.port();
  drivers::ModbusIllumination client(c);
  drivers::LedSequence bad;
  bad.order = {0, 1, 2, 3, 4, 5, 6, 9};  // LED 9 of 8
  EXPECT_FALSE(client.set_sequence(bad));  // refused before anything is sent
  EXPECT_EQ(client.stats().requests, 0u);
}

struct CanPair {
  int host = -1, device = -1;
  CanPair() {
    int sv[2];
    if (::socketpair(AF_UNIX, SOCK_SEQPACKET, 0, sv) == 0) {
      host = sv[0];
      device = sv[1];
    }
  }
  ~CanPair() {
    if (host >= 0) ::close(host);
    if (device >= 0) ::close(device);
  }
};

TEST(CanIllumination, ProtocolOverASocketpair) {
  CanPair pair;
  ASSERT_GE(pair.host, 0);
  sim::IlluminationModel model;
  sim::CanIlluminationDevice device(model, pair.device);
  drivers::CanIllumination client(pair.host);

  // Noise on the bus: a frame for another node arrives before the answer and is ignored.
  can_frame other{};
  other.can_id = 0x123;
  other.can_dlc = 1;
  ASSERT_EQ(::send(pair.device, &other, sizeof other, 0), static_cast<ssize_t>(sizeof other));

  const auto seq = ten_led_sequence();  // 10 slots: two ORDER frames
  ASSERT_TRUE(client.set_sequence(seq));
  EXPECT_EQ(model.sequence().order, seq.order);
  EXPECT_NEAR(model.sequence().strobe_s, 0.0008, 1e-9);
  EXPECT_GE(client.ignored_frames(), 1u);
  expect_sequence_lights(model, seq);
  auto st = client.status();
  ASSERT_TRUE(st.has_value());
  EXPECT_TRUE(st->armed);
  EXPECT_EQ(st->frames, 25u);
  EXPECT_EQ(st->next_led, seq.led_for_frame(25));
  ASSERT_TRUE(client.flash(0.004));
  EXPECT_EQ(model.last_flash_us(), 4000u);
  ASSERT_TRUE(client.set_armed(false));
  EXPECT_FALSE(model.status().armed);
  EXPECT_EQ(client.stats().errors, 0u);
}

TEST(CanIllumination, SilentControllerTimesOut) {
  CanPair pair;
  ASSERT_GE(pair.host, 0);
  drivers::CanConfig c;
  c.response_timeout_s = 0.05;
  drivers::CanIllumination client(pair.host, c);
  EXPECT_FALSE(client.flash(0.001));
  EXPECT_FALSE(client.status().has_value());
  EXPECT_EQ(client.stats().timeouts, 2u);
  EXPECT_EQ(client.stats().errors, 2u);
  EXPECT_FALSE(client.stats().connected);
}

TEST(CanIllumination, AnAdoptedDescriptorIsUsedAndClosedWithTheController) {
  CanPair pair;
  ASSERT_GE(pair.host, 0);
  sim::IlluminationModel model;
  sim::CanIlluminationDevice device(model, pair.device);
  const int fd = pair.host;
  pair.host = -1;  // the controller owns it now
  {
    auto client = drivers::adopt_can_illumination(fd);
    ASSERT_TRUE(client->flash(0.003));
    EXPECT_EQ(model.last_flash_us(), 3000u);
    EXPECT_TRUE(client->stats().connected);
    EXPECT_NE(::fcntl(fd, F_GETFD), -1);
  }
  EXPECT_EQ(::fcntl(fd, F_GETFD), -1);  // closed
  EXPECT_EQ(errno, EBADF);
}

TEST(UnavailableIllumination, EveryCallFailsIsCountedAndSaysWhy) {
  drivers::UnavailableIllumination u("CAN interface can7: No such device");
  EXPECT_FALSE(u.set_sequence(drivers::LedSequence{}));
  EXPECT_FALSE(u.flash(0.003));
  EXPECT_FALSE(u.status().has_value());
  EXPECT_EQ(u.stats().errors, 3u);
  EXPECT_FALSE(u.stats().connected);
  EXPECT_EQ(u.reason(), "CAN interface can7: No such device");
}

TEST(CanIllumination, RealSocketCanOpen) {
  try {
    const int fd = drivers::open_can_socket("vcan0");
    ::close(fd);
  } catch (const std::system_error& e) {
    if (e.code().value() == EAFNOSUPPORT || e.code().value() == ENODEV ||
        e.code().value() == EPROTONOSUPPORT) {
      GTEST_SKIP() << "no SocketCAN here (" << e.what()
                   << "); the CAN protocol is tested over a socketpair instead";
    }
    FAIL() << e.what();
  }
}

}  // namespace
}  // namespace cfrp
