// Synchronizer and ClockModel with synthetic streams on a simulated true clock: robot poses at
// 250 Hz on the controller's clock (offset, 50 ppm drift), received with 2 ms latency + up to
// 1 ms jitter and 5 % loss; camera frames at 125 fps on the camera's clock (own offset and
// drift). Errors are measured against the true exposure midpoints. Fixed seeds.
#include "daemon/synchronizer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

namespace cfrp::daemon {
namespace {

using namespace std::chrono_literals;
using geometry::Duration;
using geometry::Pose3;

struct StreamParams {
  double latency_s = 2e-3, jitter_s = 1e-3, loss = 0.05;
  double controller_offset_s = 1234.5, controller_drift_ppm = 50;
  double camera_offset_s = -77.25, camera_drift_ppm = -20;
  double camera_latency_s = 1e-3, camera_jitter_s = 0.2e-3;
  double exposure_s = 1e-3, frame_period_s = 8e-3, pose_period_s = 4e-3;
  double seconds = 20;
  double gap_start_s = -1, gap_end_s = -1;  // poses inside are never sent
  std::uint64_t seed = 7;
};

// The flange moves on a circle of radius 0.2 m at 0.1 m/s and turns 10°/s about a tilted axis.
Pose3 true_pose(double t) {
  const double w = 0.1 / 0.2;
  Pose3 T = Pose3::Identity();
  T.translation() = Eigen::Vector3d(0.8 + 0.2 * std::cos(w * t), 0.2 * std::sin(w * t), 0.6);
  T.linear() =
      Eigen::AngleAxisd(geometry::deg_to_rad(10) * t, Eigen::Vector3d(0.2, 0.3, 1).normalized())
          .toRotationMatrix();
  return T;
}

std::int64_t to_ns(double s) { return std::llround(s * 1e9); }

struct Event {
  double host_s;
  bool is_frame;
  drivers::PoseSample pose;
  FrameStamp frame;
};

struct Truth {
  double t_mid_s;  // true exposure midpoint
};

struct Result {
  std::vector<double> time_error_us, pose_error_mm;
  std::vector<SyncedFrame> frames;
  std::vector<double> t_mid_s;
  SynchronizerStats stats;
};

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(p * static_cast<double>(v.size() - 1))];
}

Result run(const StreamParams& sp, SynchronizerConfig cfg) {
  std::mt19937_64 rng(sp.seed);
  std::uniform_real_distribution<double> u(0, 1);
  const double host0 = 5000;  // host clock = true time + host0
  const double cd = 1 + sp.controller_drift_ppm * 1e-6, md = 1 + sp.camera_drift_ppm * 1e-6;
  std::vector<Event> events;
  // Poses at the controller's own 4 ms ticks.
  const double c_first = std::ceil(sp.controller_offset_s / sp.pose_period_s) * sp.pose_period_s;
  for (std::int64_t k = 0;; ++k) {
    const double c = c_first + static_cast<double>(k) * sp.pose_period_s;
    const double t = (c - sp.controller_offset_s) / cd;
    if (t > sp.seconds) break;
    if (t >= sp.gap_start_s && t < sp.gap_end_s) continue;
    if (u(rng) < sp.loss) continue;
    Event e{};
    e.host_s = t + host0 + sp.latency_s + sp.jitter_s * u(rng);
    e.pose.T_base_flange = true_pose(t);
    e.pose.controller_time = geometry::ControllerTime(Duration(to_ns(c)));
    e.pose.host_receive_time = geometry::HostTime(Duration(to_ns(e.host_s)));
    e.pose.seq = static_cast<std::uint64_t>(k);
    events.push_back(e);
  }
  std::vector<double> t_mids;
  const double m_first = std::ceil(sp.camera_offset_s / sp.frame_period_s) * sp.frame_period_s;
  for (std::int64_t k = 0;; ++k) {
    const double m = m_first + static_cast<double>(k) * sp.frame_period_s;  // exposure start
    const double t = (m - sp.camera_offset_s) / md;
    if (t + sp.exposure_s > sp.seconds) break;
    Event e{};
    e.is_frame = true;
    e.host_s = t + sp.exposure_s + host0 + sp.camera_latency_s + sp.camera_jitter_s * u(rng);
    e.frame.frame_id = static_cast<std::uint64_t>(k);
    e.frame.exposure_start = geometry::CameraTime(Duration(to_ns(m)));
    e.frame.exposure = Duration(to_ns(sp.exposure_s * md));
    e.frame.host_receive_time = geometry::HostTime(Duration(to_ns(e.host_s)));
    events.push_back(e);
    t_mids.push_back(t + sp.exposure_s / 2);
  }
  std::stable_sort(events.begin(), events.end(),
                   [](const Event& a, const Event& b) { return a.host_s < b.host_s; });
  cfg.pose_clock.fixed_latency = Duration(to_ns(sp.latency_s));
  cfg.camera_clock.fixed_latency = Duration(to_ns(sp.camera_latency_s));
  Synchronizer sync(cfg);
  Result r;
  std::vector<SyncedFrame> out;
  for (const Event& e : events) {
    if (e.is_frame) {
      sync.add_frame(e.frame);
    } else {
      sync.add_pose(e.pose);
    }
    sync.collect(geometry::HostTime(Duration(to_ns(e.host_s))), out);
  }
  sync.collect(geometry::HostTime(Duration(to_ns(sp.seconds + host0 + 10))), out);
  for (const SyncedFrame& f : out) {
    const double t_mid = t_mids[f.frame.frame_id];
    r.t_mid_s.push_back(t_mid);
    if (f.outcome != FrameOutcome::kPaired) continue;
    const double c_true = sp.controller_offset_s + t_mid * cd;
    const double c_est =
        1e-9 * static_cast<double>(f.exposure_mid_controller.time_since_epoch().count());
    r.time_error_us.push_back(std::abs(c_est - c_true) / cd * 1e6);
    r.pose_error_mm.push_back(geometry::translation_distance(f.T_base_flange, true_pose(t_mid)) *
                              1e3);
  }
  r.frames = out;
  r.stats = sync.stats();
  return r;
}

TEST(ClockModel, RecoversOffsetAndDriftUnderOneSidedJitter) {
  ClockModelConfig c;
  c.fixed_latency = 2ms;
  ClockModel m(c);
  std::mt19937_64 rng(3);
  std::exponential_distribution<double> jitter(1.0 / 0.5e-3);  // heavy tail, mean 0.5 ms
  const double offset = -3.5, drift = 50e-6;
  double worst = 0;
  for (int k = 0; k < 5000; ++k) {
    const double t = 0.004 * k;                         // true (= host) time
    const double d = 100 + (t - offset) * (1 + drift);  // device clock
    const double h = t + 2e-3 + jitter(rng);
    m.add(to_ns(d), geometry::HostTime(Duration(to_ns(h))));
    if (k > 250) {
      const double est = 1e-9 * static_cast<double>(m.to_host(to_ns(d)).time_since_epoch().count());
      worst = std::max(worst, std::abs(est - t));
      const std::int64_t back = m.to_device(m.to_host(to_ns(d)));  // inverse
      EXPECT_LE(std::abs(back - to_ns(d)), 2);
    }
  }
  EXPECT_TRUE(m.ready());
  EXPECT_LT(worst, 100e-6) << "worst mapping error " << worst * 1e6 << " us";
  EXPECT_NEAR(m.stats().drift_ppm, -50, 5);  // host runs slow relative to the device
}

TEST(Synchronizer, MeetsAccuracyWithLatencyJitterLossDrift) {
  StreamParams sp;
  SynchronizerConfig cfg;
  const Result r = run(sp, cfg);
  const double tp95 = percentile(r.time_error_us, 0.95);
  const double pp95 = percentile(r.pose_error_mm, 0.95);
  std::printf(
      "frames %zu paired %zu not-ready %llu gap %llu: time error p95 %.1f us max %.1f us,"
      " pose error p95 %.4f mm\n",
      r.frames.size(), r.time_error_us.size(),
      static_cast<unsigned long long>(r.stats.dropped_clock_not_ready),
      static_cast<unsigned long long>(r.stats.dropped_pose_gap), tp95,
      percentile(r.time_error_us, 1.0), pp95);
  EXPECT_EQ(r.frames.size(), r.stats.frames);
  EXPECT_GT(r.time_error_us.size(), r.frames.size() * 95 / 100);
  EXPECT_LE(tp95, 100.0);
  EXPECT_LE(pp95, 0.02);
  EXPECT_EQ(r.stats.dropped_timeout, 0u);
  EXPECT_NEAR(r.stats.pose_clock.drift_ppm, -50, 10);
}

TEST(Synchronizer, FramesInsideAPoseGapAreAllDroppedAndCounted) {
  StreamParams sp;
  sp.seconds = 6;
  sp.loss = 0;
  sp.gap_start_s = 3.0;
  sp.gap_end_s = 3.1;  // 100 ms without poses
  SynchronizerConfig cfg;
  cfg.max_pose_gap = 20ms;
  cfg.max_wait = 200ms;  // longer than the gap: frames wait for the first pose after it
  const Result r = run(sp, cfg);
  int inside = 0;
  for (std::size_t i = 0; i < r.frames.size(); ++i) {
    const double t = r.t_mid_s[i];
    const bool in_gap = t > sp.gap_start_s && t < sp.gap_end_s - 0.004;
    if (in_gap) {
      ++inside;
      EXPECT_EQ(r.frames[i].outcome, FrameOutcome::kPoseGap) << "frame at " << t;
    }
    if (r.frames[i].outcome == FrameOutcome::kPaired) {
      EXPECT_LE(r.frames[i].bracket, cfg.max_pose_gap);
    }
  }
  EXPECT_GE(inside, 11);
  EXPECT_GE(r.stats.dropped_pose_gap, static_cast<std::uint64_t>(inside));
  EXPECT_LE(r.stats.dropped_pose_gap, static_cast<std::uint64_t>(inside) + 1);
}

TEST(Synchronizer, FrameWaitsForNextPoseThenTimesOut) {
  SynchronizerConfig cfg;
  cfg.pose_clock.min_samples = 2;
  cfg.camera_clock.min_samples = 2;
  cfg.max_wait = 30ms;
  Synchronizer s(cfg);
  // Identity clocks: device time == host time, no latency.
  auto pose = [](double t) {
    drivers::PoseSample p;
    p.controller_time = geometry::ControllerTime(Duration(to_ns(t)));
    p.host_receive_time = geometry::HostTime(Duration(to_ns(t)));
    p.T_base_flange.translation() = Eigen::Vector3d(t, 0, 0);
    return p;
  };
  auto frame = [](std::uint64_t id, double t) {
    FrameStamp f;
    f.frame_id = id;
    f.exposure_start = geometry::CameraTime(Duration(to_ns(t)));
    f.host_receive_time = geometry::HostTime(Duration(to_ns(t)));
    return f;
  };
  for (double t : {1.000, 1.004, 1.008}) s.add_pose(pose(t));
  s.add_frame(frame(0, 1.000));
  s.add_frame(frame(1, 1.002));
  std::vector<SyncedFrame> out;
  s.collect(geometry::HostTime(Duration(to_ns(1.002))), out);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[1].outcome, FrameOutcome::kPaired);
  EXPECT_NEAR(out[1].T_base_flange.translation().x(), 1.002, 1e-9);
  s.add_frame(frame(2, 1.010));  // newer than every pose: waits
  s.add_frame(frame(3, 1.011));
  EXPECT_EQ(s.collect(geometry::HostTime(Duration(to_ns(1.012))), out), 0u);
  EXPECT_EQ(s.stats().pending, 2u);
  s.add_pose(pose(1.012));  // arrives: both resolve
  EXPECT_EQ(s.collect(geometry::HostTime(Duration(to_ns(1.013))), out), 2u);
  EXPECT_NEAR(out[3].T_base_flange.translation().x(), 1.011, 1e-9);
  s.add_frame(frame(4, 1.020));  // the stream stalls: dropped after max_wait, never stale
  EXPECT_EQ(s.collect(geometry::HostTime(Duration(to_ns(1.040))), out), 0u);
  EXPECT_EQ(s.collect(geometry::HostTime(Duration(to_ns(1.051))), out), 1u);
  EXPECT_EQ(out.back().outcome, FrameOutcome::kTimeout);
  EXPECT_EQ(s.stats().dropped_timeout, 1u);
}

TEST(Synchronizer, LatePosesAreSortedDuplicatesDroppedQueueBounded) {
  SynchronizerConfig cfg;
  cfg.pose_capacity = 4;
  cfg.max_pending = 2;
  Synchronizer s(cfg);
  auto pose = [](double t) {
    drivers::PoseSample p;
    p.controller_time = geometry::ControllerTime(Duration(to_ns(t)));
    p.host_receive_time = geometry::HostTime(Duration(to_ns(t)));
    return p;
  };
  s.add_pose(pose(1.0));
  s.add_pose(pose(1.008));
  s.add_pose(pose(1.004));  // late
  s.add_pose(pose(1.004));  // duplicate
  s.add_pose(pose(1.012));
  s.add_pose(pose(1.016));  // ring full: 1.0 overwritten
  const SynchronizerStats st = s.stats();
  EXPECT_EQ(st.poses_late, 2u);
  EXPECT_EQ(st.poses_duplicate, 1u);
  EXPECT_EQ(st.poses_overwritten, 1u);
  FrameStamp f;
  EXPECT_TRUE(s.add_frame(f));
  EXPECT_TRUE(s.add_frame(f));
  EXPECT_FALSE(s.add_frame(f));
  EXPECT_EQ(s.stats().dropped_queue_full, 1u);
  std::vector<SyncedFrame> out;
  s.collect(geometry::HostTime(Duration(to_ns(2.0))), out);  // clocks not ready (few samples)
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0].outcome, FrameOutcome::kClockNotReady);
}

TEST(Synchronizer, ConfigViolationsReportedTogether) {
  SynchronizerConfig c;
  c.pose_capacity = 0;
  c.max_pose_gap = 0ms;
  c.camera_clock.min_samples = 1;
  EXPECT_EQ(c.validate().size(), 3u);
  EXPECT_THROW(Synchronizer{c}, std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::daemon
