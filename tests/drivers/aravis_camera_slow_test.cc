// Acceptance 1 of issue 6 (label slow): the real Aravis driver receives the simulated cell's
// camera at 125 fps, 800×400 Mono16, pixel-exact with device timestamps, no incomplete frame.
// CFRP_CAMERA_SECONDS overrides the 60 s duration.
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>

#include "drivers/aravis_camera.h"
#include "sim/gv_camera_server.h"
#include "tests/drivers/gv_test_util.h"

namespace cfrp {
namespace {

using namespace std::chrono_literals;

TEST(AravisCameraSlow, Sustained125FpsMono16) {
  const int w = 800, h = 400;
  const double fps = 125;
  const char* env = std::getenv("CFRP_CAMERA_SECONDS");
  const double seconds = env ? std::atof(env) : 60.0;
  // As the cell would run them: the camera's sender and the driver's packet receiver at real-time
  // priority (root), so that compiler jobs on the same two cores cannot starve them.
  auto sc = server_config(w, h, fps);
  sc.thread_priority = 20;
  sim::GvCameraServer server(sc, make_frames(w, h, 64, 14));
  server.start();
  auto cc = client_config(w, h, fps);
  cc.stream_thread_priority = 20;
  drivers::AravisCamera camera(cc);
  camera.start();
  std::uint64_t delivered = 0, exact = 0, ts_ok = 0;
  const auto end = std::chrono::steady_clock::now() + geometry::from_seconds(seconds);
  while (std::chrono::steady_clock::now() < end) {
    auto f = camera.next_frame(200ms);
    if (!f) continue;
    ++delivered;
    const auto s = server.served(f->device_frame_id);
    if (s && pixel_exact(*f, server, *s)) ++exact;
    if (s && s->device_ts == f->device_ts) ++ts_ok;
  }
  // Sent by the camera while we were receiving (the priming frame and up to two in flight at
  // the end excepted): every one of them must arrive.
  const std::uint64_t served = server.frames_served();
  camera.stop();
  while (auto f = camera.next_frame(geometry::Duration(0))) ++delivered;
  const auto st = camera.stats();
  std::printf("%.0f s at %.0f fps %dx%d Mono16: served %llu, delivered %llu, pixel-exact %llu, "
              "timestamps %llu, completed %llu, incomplete %llu, missing packets %llu, "
              "missing frames %llu, underruns %llu, timeouts %llu\n",
              seconds, fps, w, h, static_cast<unsigned long long>(served),
              static_cast<unsigned long long>(delivered), static_cast<unsigned long long>(exact),
              static_cast<unsigned long long>(ts_ok),
              static_cast<unsigned long long>(st.completed),
              static_cast<unsigned long long>(st.incomplete),
              static_cast<unsigned long long>(st.missing_packets),
              static_cast<unsigned long long>(st.missing_frames),
              static_cast<unsigned long long>(st.underruns),
              static_cast<unsigned long long>(st.timeouts));
  EXPECT_EQ(st.incomplete, 0u);
  EXPECT_EQ(exact, ts_ok);
  EXPECT_GE(exact + 3, delivered);  // the frames drained after stop() are not compared
  // Every frame the sender got out arrives (the sender itself may skip a period under load).
  EXPECT_EQ(st.completed, delivered);
  EXPECT_GE(delivered + 3, served);
  EXPECT_GE(served, static_cast<std::uint64_t>(0.9 * seconds * fps));
}

}  // namespace
}  // namespace cfrp
