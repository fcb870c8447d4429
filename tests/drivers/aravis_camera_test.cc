// The real Aravis driver against the simulated cell's GigE Vision camera on 127.0.0.1.
// One fake GV camera per address: these tests hold the ctest resource lock "aravis".
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <thread>

#include "drivers/aravis_camera.h"
#include "sim/gv_camera_server.h"
#include "tests/drivers/gv_test_util.h"

namespace cfrp {
namespace {

using namespace std::chrono_literals;

TEST(AravisCamera, FramesArrivePixelExactWithDeviceTimestamps) {
  const int w = 320, h = 240;
  const double fps = 50;
  sim::GvCameraServer server(server_config(w, h, fps), make_frames(w, h, 7, 11));
  server.start();
  drivers::AravisCamera camera(client_config(w, h, fps));
  camera.start();
  int checked = 0;
  std::uint64_t last_id = 0;
  for (int i = 0; i < 200 && checked < 40; ++i) {
    auto f = camera.next_frame(1s);
    if (!f) continue;
    const auto s = server.served(f->device_frame_id);
    ASSERT_TRUE(s.has_value()) << "frame id " << f->device_frame_id << " never served";
    EXPECT_TRUE(s->format_ok);
    EXPECT_TRUE(pixel_exact(*f, server, *s)) << "frame " << f->frame_id;
    EXPECT_EQ(f->device_ts, s->device_ts);
    EXPECT_EQ(f->width, w);
    EXPECT_EQ(f->height, h);
    EXPECT_GT(f->frame_id, last_id);
    last_id = f->frame_id;
    ++checked;
  }
  EXPECT_EQ(checked, 40);
  const auto st = camera.stats();
  EXPECT_EQ(st.incomplete, 0u);
  EXPECT_TRUE(st.connected);
  camera.stop();
}

TEST(AravisCamera, LostPacketsAreCountedAndIncompleteFramesNeverPassedOn) {
  const int w = 400, h = 200;
  const double fps = 50;
  auto sc = server_config(w, h, fps);
  sc.packet_loss = 0.01;
  sim::GvCameraServer server(sc, make_frames(w, h, 5, 12));
  server.start();
  auto cc = client_config(w, h, fps);
  cc.packet_resend = false;  // the fake never answers resend requests
  drivers::AravisCamera camera(cc);
  camera.start();
  int delivered = 0;
  const auto end = std::chrono::steady_clock::now() + 3s;
  while (std::chrono::steady_clock::now() < end) {
    auto f = camera.next_frame(200ms);
    if (!f) continue;
    const auto s = server.served(f->device_frame_id);
    ASSERT_TRUE(s.has_value());
    EXPECT_TRUE(pixel_exact(*f, server, *s)) << "an incomplete frame was passed on";
    ++delivered;
  }
  camera.stop();
  while (auto f = camera.next_frame(0s)) ++delivered;  // what was queued at stop
  const auto st = camera.stats();
  // 400×200×2 B in ~8 kB packets ≈ 22 packets/frame: ~20 % of frames lose one at 1 %.
  std::printf("1%% loss: served %llu, delivered %d, completed %llu, incomplete %llu, missing "
              "packets %llu, missing frames %llu\n",
              static_cast<unsigned long long>(server.frames_served()), delivered,
              static_cast<unsigned long long>(st.completed),
              static_cast<unsigned long long>(st.incomplete),
              static_cast<unsigned long long>(st.missing_packets),
              static_cast<unsigned long long>(st.missing_frames));
  EXPECT_GT(st.incomplete, 0u);
  EXPECT_GT(st.missing_packets, 0u);
  EXPECT_GT(delivered, 0);
  EXPECT_EQ(st.completed, static_cast<std::uint64_t>(delivered));
}

TEST(AravisCamera, ReconnectsByItselfWhenTheCameraComesBack) {
  const int w = 160, h = 120;
  const double fps = 50;
  sim::GvCameraServer server(server_config(w, h, fps), make_frames(w, h, 3, 13));
  server.start();
  std::vector<std::string> events;
  std::mutex events_mutex;
  drivers::AravisCamera camera(client_config(w, h, fps), [&](const std::string& e) {
    std::lock_guard lock(events_mutex);
    events.push_back(e);
  });
  camera.start();
  ASSERT_TRUE(camera.next_frame(2s).has_value());
  server.stop();
  // Drain what was queued before the camera vanished; then nothing arrives.
  while (camera.next_frame(300ms)) {
  }
  std::this_thread::sleep_for(1s);  // the camera stays away for a while (fault duration)
  server.start();
  const auto back = std::chrono::steady_clock::now();
  std::optional<drivers::Frame> f;
  while (!f && std::chrono::steady_clock::now() - back < 5s) f = camera.next_frame(100ms);
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - back).count();
  std::printf("reconnected: first frame %.3f s after the camera came back\n", took);
  ASSERT_TRUE(f.has_value()) << "no frame within 5 s of the camera's restart";
  EXPECT_LT(took, 2.0);
  const auto s = server.served(f->device_frame_id);
  ASSERT_TRUE(s.has_value());
  EXPECT_TRUE(pixel_exact(*f, server, *s));
  const auto st = camera.stats();
  EXPECT_GE(st.control_lost, 1u);
  EXPECT_GE(st.reconnects, 1u);
  EXPECT_TRUE(st.connected);
  camera.stop();
  std::lock_guard lock(events_mutex);
  bool reported = false;
  for (const auto& e : events) reported |= e.find("reconnected") != std::string::npos;
  EXPECT_TRUE(reported);
}

}  // namespace
}  // namespace cfrp
