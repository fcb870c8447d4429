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
  sim::GvCameraServer server(server_config(w, h, fps), make_frames(w, h, 64, 14));
  server.start();
  drivers::AravisCamera camera(client_config(w, h, fps));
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
  camera.stop();
  const auto st = camera.stats();
  std::printf("%.0f s at %.0f fps %dx%d Mono16: served %llu, delivered %llu, pixel-exact %llu, "
              "timestamps %llu, completed %llu, incomplete %llu, missing packets %llu, "
              "missing frames %llu, underruns %llu, timeouts %llu\n",
              seconds, fps, w, h, static_cast<unsigned long long>(server.frames_served()),
              static_cast<unsigned long long>(delivered), static_cast<unsigned long long>(exact),
              static_cast<unsigned long long>(ts_ok),
              static_cast<unsigned long long>(st.completed),
              static_cast<unsigned long long>(st.incomplete),
              static_cast<unsigned long long>(st.missing_packets),
              static_cast<unsigned long long>(st.missing_frames),
              static_cast<unsigned long long>(st.underruns),
              static_cast<unsigned long long>(st.timeouts));
  EXPECT_EQ(st.incomplete, 0u);
  EXPECT_EQ(exact, delivered);
  EXPECT_EQ(ts_ok, delivered);
  EXPECT_GE(delivered, static_cast<std::uint64_t>(0.98 * seconds * fps));
}

}  // namespace
}  // namespace cfrp
