// Acceptance 3 of the daemon (issue 7): faults, each on the live simulated cell and the real
// cfrp-inspectd over loopback, checked against the simulator's ground truth (its --truth-out
// file of every served exposure), the daemon's store and its DDS topics:
//   * CameraKilledAndRestarted: reconnect ≤ 2 s, the scan continues, nothing fused before lost;
//   * PoseLossAndJitter: 20 % pose loss + 5 ms jitter: no frame paired with another frame's pose
//     (the daemon's pairing log against the truth), every frame accounted for by a counted
//     outcome; a broken config on SIGHUP mid-scan is rejected and the scan goes on;
//   * KillDashNineAndResume: the store is intact, ≤ 1 s of measurements lost (checkpoint times),
//     the scan resumes with every stored voxel;
//   * SubscriberKilledAndRestarted: a restarted subscriber gets the full current map at once.
// (SIGHUP with a broken file and the STATUS= message: inspectd_test.cc.)
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "tests/daemon/cell_harness.h"

namespace cfrp::daemon::testing {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

constexpr double kPeriodS = 1.0 / 125;

// Polls `sub` until `done()` or `limit`.
template <typename Pred>
bool poll_until(DdsMapSubscriber& sub, Pred done, std::chrono::milliseconds limit) {
  const auto end = Clock::now() + limit;
  while (Clock::now() < end) {
    sub.wait_and_poll(20'000'000);
    if (done()) return true;
  }
  return false;
}

// The subscriber half of SubscriberKilledAndRestarted: when this binary runs with
// CFRP_FAULT_SUBSCRIBER=FILE it subscribes in the parent's domain, writes "<seq> <voxels>
// <key>..." of its map as soon as it holds a snapshot of at least seq CFRP_FAULT_MIN_SEQ (the
// live map's seq when it was started) to FILE, and waits to be killed.
struct SubscriberProcess {
  SubscriberProcess() {
    const char* out = std::getenv("CFRP_FAULT_SUBSCRIBER");
    if (!out) return;
    DdsConfig c;
    c.domain_id = static_cast<std::uint32_t>(std::atoi(std::getenv("CFRP_FAULT_DOMAIN")));
    c.interface_address = "127.0.0.1";
    c.multicast = false;
    c.peers = {"127.0.0.1"};
    c.discovery_tag = std::getenv("CFRP_FAULT_TAG");
    DdsDomain d(c);
    DdsMapSubscriber sub(d);
    const std::uint64_t min_seq = std::strtoull(std::getenv("CFRP_FAULT_MIN_SEQ"), nullptr, 10);
    const auto end = Clock::now() + 30s;
    while (Clock::now() < end) {
      sub.wait_and_poll(20'000'000);
      // The latched snapshot may be older than the live map when this reader started (plus
      // the updates since it joined: not the whole map); the daemon answers a new reader with a
      // fresh one, after which the map is complete.
      if (sub.map_complete() && sub.last_seq() >= min_seq) {
        std::ofstream f(std::string(out) + ".tmp");
        const auto map = sub.map();
        f << sub.last_seq() << " " << map.size();
        for (const auto& v : map) f << " " << v.key;
        f << "\n";
        f.close();
        std::filesystem::rename(std::string(out) + ".tmp", out);
        break;
      }
    }
    std::this_thread::sleep_for(30s);
    std::_Exit(0);
  }
};
const SubscriberProcess subscriber_process;

TEST(Faults, CameraKilledAndRestarted) {
  CellRig rig("fault-camera");
  CellOptions o;
  o.prerender_s = 8;
  o.seconds = 9;
  o.faults = {"--camera-stop-after-s", "3", "--camera-down-s", "1"};
  ASSERT_TRUE(rig.start_cell(o));
  DdsDomain domain(rig.dds());
  DdsMapSubscriber sub(domain);
  // The idle limit outlasts the outage (1 s down + reconnection).
  Process daemon = rig.start_daemon({"--scan", "three_hills", "--auto-stop-idle-s", "4",
                                     "--exit-after-scan", "--pair-log",
                                     rig.pair_log_path().string()});
  ASSERT_TRUE(rig.cell().wait_for_log("camera stopped", 30s)) << rig.cell().log();
  // What the live map holds when the camera goes away.
  sub.wait_and_poll(300'000'000);
  ASSERT_TRUE(sub.last_status().has_value());
  const std::uint64_t sets_before = sub.last_status()->sets;
  const std::set<std::int64_t> before = keys_of(sub.map());
  ASSERT_TRUE(rig.cell().wait_for_log("camera restarted", 10s));
  EXPECT_GT(before.size(), 0u) << "nothing fused before the camera stopped";
  // The scan ends by itself (idle after the cell stops); wait for its final snapshot.
  EXPECT_EQ(daemon.wait(60s), 0) << daemon.log();
  poll_until(sub, [&] { return sub.last_status() && sub.last_status()->scan_id.empty(); }, 3000ms);
  sub.wait_and_poll(200'000'000);
  rig.cell().wait(20s);

  // Reconnect time: from the restart (sim time, printed by the cell) to the exposure of the first
  // frame the daemon received after it.
  const std::string cell_log = rig.cell().log();
  const auto at = cell_log.find("restarted (sim time ");
  ASSERT_NE(at, std::string::npos) << cell_log;
  const double restart_s = std::stod(cell_log.substr(at + 20));
  const auto pairs = read_pairs(rig.pair_log_path());
  ASSERT_FALSE(pairs.empty());
  double first_after_s = -1;
  for (const auto& p : pairs) {
    const double t = static_cast<double>(p.device_ts_ns) * 1e-9;
    if (t > restart_s && (first_after_s < 0 || t < first_after_s)) first_after_s = t;
  }
  ASSERT_GE(first_after_s, 0) << "no frame received after the camera came back";
  const double reconnect_s = first_after_s - restart_s;
  std::printf("camera restarted at sim time %.3f s; first frame received exposed %.3f s later\n",
              restart_s, reconnect_s);
  EXPECT_LE(reconnect_s, 2.0);

  // The scan went on, and nothing fused before the outage was lost.
  ASSERT_TRUE(sub.last_status().has_value());
  EXPECT_GT(sub.last_status()->sets, sets_before + 20) << "no sets fused after the restart";
  ASSERT_TRUE(sub.last_health().has_value());
  EXPECT_GE(sub.last_health()->camera_reconnects, 1u);
  const std::set<std::int64_t> after = keys_of(sub.map());
  std::size_t lost = 0;
  for (std::int64_t k : before) lost += after.count(k) == 0;
  EXPECT_EQ(lost, 0u) << "of " << before.size() << " voxels fused before the outage";
  const std::set<std::int64_t> stored = stored_keys(rig.store_path(), 1);
  std::size_t not_stored = 0;
  for (std::int64_t k : before) not_stored += stored.count(k) == 0;
  EXPECT_EQ(not_stored, 0u) << "voxels fused before the outage missing from the store";
  EXPECT_GT(after.size(), before.size());
}

// Measured worst time error: 0.9–1.1 ms at load 2–9. A frame stamped early by a preempted
// receive thread once made it 6.5 ms for every later frame (fixed: drivers/host_clock.h); the
// 2 ms bound and the mispaired count both catch that.
TEST(Faults, PoseLossAndJitter) {
  CellRig rig("fault-pose");
  CellOptions o;
  o.prerender_s = 6;
  o.seconds = 7;
  o.faults = {"--pose-loss", "0.2", "--pose-jitter-ms", "5", "--seed", "3"};
  ASSERT_TRUE(rig.start_cell(o));
  DdsDomain domain(rig.dds());
  DdsMapSubscriber sub(domain);
  Process daemon = rig.start_daemon({"--scan", "three_hills", "--auto-stop-idle-s", "1.5",
                                     "--exit-after-scan", "--pair-log",
                                     rig.pair_log_path().string()});
  // Mid-scan, a broken config on SIGHUP: rejected, the old one kept, the scan goes on.
  ASSERT_TRUE(poll_until(sub, [&] { return sub.last_status() && sub.last_status()->pairs > 100; },
                         30000ms));
  std::ofstream(rig.config_path()) << rig.config_text() << "[fusion]\nvoxel_mm = \"half\"\n";
  daemon.signal(SIGHUP);
  ASSERT_TRUE(poll_until(sub, [&] {
    return sub.last_health() &&
           sub.last_health()->config_status.find("reload rejected") != std::string::npos;
  }, 5000ms)) << daemon.log();
  EXPECT_NE(sub.last_health()->config_status.find("voxel_mm"), std::string::npos);
  const std::uint64_t pairs_at_reload = sub.last_status()->pairs;
  EXPECT_TRUE(poll_until(sub, [&] { return sub.last_status()->pairs > pairs_at_reload + 100; },
                         5000ms))
      << "pairing stopped after the rejected reload";
  EXPECT_EQ(daemon.wait(60s), 0) << daemon.log();
  rig.cell().wait(20s);
  ASSERT_NE(rig.cell().log().find("lost"), std::string::npos);

  // Every paired frame against the truth: its pose must be the pose at its own exposure, i.e.
  // nearer to it than to the neighbouring exposures', and within 2 ms of it along the path.
  const auto truth = read_truth(rig.truth_path());
  // The cell's camera stopped after its pre-rendered frames (7 s of cell, 6 s of frames): no
  // frame past them was served, so no image of the scan's start met a later pose.
  const std::string cell_log = rig.cell().log();
  const auto end_at = cell_log.find("end of the pre-rendered scan (");
  ASSERT_NE(end_at, std::string::npos) << cell_log;
  const long long rendered = std::stoll(cell_log.substr(end_at + 30));
  EXPECT_EQ(cell_log.find("served past the pre-rendered scan"), std::string::npos) << cell_log;
  for (const auto& t : truth) ASSERT_LT(t.index, rendered) << "a frame past the pre-render";
  std::map<std::int64_t, const TruthRow*> by_ts, by_index;
  for (const auto& t : truth) {
    by_ts[t.device_ts_ns] = &t;
    by_index[t.index] = &t;
  }
  const auto pairs = read_pairs(rig.pair_log_path());
  std::map<std::string, std::uint64_t> outcomes;
  int checked = 0, mispaired = 0, unknown = 0;
  double worst_dt_ms = 0, worst_mm = 0;
  for (const auto& p : pairs) {
    ++outcomes[p.outcome];
    if (p.outcome != "paired") continue;
    const auto it = by_ts.find(p.device_ts_ns);
    if (it == by_ts.end()) {
      ++unknown;
      continue;
    }
    const TruthRow& t = *it->second;
    const double own = (p.p - t.p).norm();
    worst_mm = std::max(worst_mm, own * 1e3);
    for (std::int64_t j : {t.index - 1, t.index + 1}) {
      const auto n = by_index.find(j);
      if (n != by_index.end() && (p.p - n->second->p).norm() <= own) {
        ++mispaired;
        break;
      }
    }
    const auto next = by_index.find(t.index + 1);
    if (next != by_index.end()) {
      const Eigen::Vector3d v = next->second->p - t.p;
      if (v.norm() > 0.2e-3) {  // moving: the offset along the path is a time error
        const double dt_ms = (p.p - t.p).dot(v) / v.squaredNorm() * kPeriodS * 1e3;
        worst_dt_ms = std::max(worst_dt_ms, std::abs(dt_ms));
      }
    }
    ++checked;
  }
  std::printf("paired frames checked %d, mispaired %d, worst position error %.3f mm, worst time "
              "error %.2f ms\n",
              checked, mispaired, worst_mm, worst_dt_ms);
  EXPECT_GT(checked, 300);
  EXPECT_EQ(unknown, 0) << "paired frames with a device time the camera never served";
  EXPECT_EQ(mispaired, 0);
  EXPECT_LT(worst_dt_ms, 2.0);

  // Every frame the synchronizer saw has a counted outcome, and the daemon's counters (its scan
  // report, written when the scan ended after the cell had stopped) say the same.
  std::ifstream report_file(rig.dir() / "reports" / "scan-1" / "report.json");
  ASSERT_TRUE(report_file.good());
  const nlohmann::json report = nlohmann::json::parse(report_file);
  auto count = [&](const char* reason) -> std::uint64_t {
    return report["dropped"].value(reason, std::uint64_t{0});
  };
  EXPECT_EQ(outcomes["paired"], report["frames_paired"].get<std::uint64_t>());
  EXPECT_EQ(outcomes["pose_gap"], count("no_pose_gap"));
  EXPECT_EQ(outcomes["timeout"], count("no_pose_timeout"));
  EXPECT_EQ(outcomes["too_old"], count("no_pose_too_old"));
  EXPECT_EQ(outcomes["clock_not_ready"], count("clock_not_ready"));
  std::uint64_t total = 0;
  for (const auto& [k, n] : outcomes) total += n;
  EXPECT_EQ(total + count("sync_queue_full") + count("frame_queue_full") +
                count("frame_ring_full") + count("frame_bad_size"),
            report["frames_in"].get<std::uint64_t>());
  std::printf("daemon report: %s\n", report.dump().c_str());
  for (const auto& [k, n] : outcomes) std::printf("  outcome %s: %llu\n", k.c_str(),
                                                  static_cast<unsigned long long>(n));
}

TEST(Faults, KillDashNineAndResume) {
  CellRig rig("fault-kill");
  CellOptions o;
  o.prerender_s = 8;
  o.seconds = 0;
  o.loop_path = true;  // runs longer than the pre-rendered segment
  ASSERT_TRUE(rig.start_cell(o));
  DdsDomain domain(rig.dds());
  DdsMapSubscriber sub(domain);
  Process daemon = rig.start_daemon({"--scan", "three_hills"});
  ASSERT_TRUE(poll_until(sub, [&] { return sub.last_status() && sub.last_status()->sets > 100; },
                         40000ms))
      << daemon.log();
  // Kill it late in a checkpoint interval (the worst case): 0.8 s after its third checkpoint.
  const auto deadline = Clock::now() + 30s;
  std::size_t seen = 0;
  while (Clock::now() < deadline) {
    const std::size_t n = checkpoint_times(rig.store_path(), 1).size();
    if (n >= 3 && n > seen && seen > 0) break;
    seen = std::max(seen, n);
    std::this_thread::sleep_for(50ms);
  }
  std::this_thread::sleep_for(800ms);
  daemon.signal(SIGKILL);
  const std::int64_t killed_ns = realtime_ns();
  EXPECT_EQ(daemon.wait(10s), 128 + SIGKILL);

  EXPECT_EQ(store_integrity(rig.store_path()), "ok");
  EXPECT_EQ(scan_state(rig.store_path(), 1), "scanning");  // nobody has recovered it yet
  const auto times = checkpoint_times(rig.store_path(), 1);
  ASSERT_GE(times.size(), 2u);
  const double lost_s = static_cast<double>(killed_ns - times.back()) * 1e-9;
  double widest_s = 0;
  for (std::size_t i = 1; i < times.size(); ++i)
    widest_s = std::max(widest_s, static_cast<double>(times[i] - times[i - 1]) * 1e-9);
  std::printf("%zu checkpoints, widest interval %.3f s; killed %.3f s after the last one\n",
              times.size(), widest_s, lost_s);
  EXPECT_LE(lost_s, 1.0) << "more than 1 s of measurements lost";
  EXPECT_LE(widest_s, 1.0);
  const std::set<std::int64_t> stored = stored_keys(rig.store_path(), 1);
  ASSERT_FALSE(stored.empty());

  // Restart: the scan is found interrupted; RESUME_SCAN brings its map back and it continues.
  Process again = rig.start_daemon({});
  ASSERT_TRUE(again.wait_for_log("ready", 30s)) << again.log();
  EXPECT_EQ(scan_state(rig.store_path(), 1), "interrupted");
  DdsCommandSender commands(domain);
  const auto end = Clock::now() + 10s;
  while (commands.matched_readers() == 0 && Clock::now() < end) std::this_thread::sleep_for(20ms);
  Command resume;
  resume.kind = CommandKind::kResumeScan;
  resume.scan_id = "scan-1";
  resume.command_id = new_command_id();
  // The writer seeing the daemon's reader does not mean the daemon's reader has discovered the
  // writer yet (discovery is per side), and a volatile sample written before that is not
  // delivered: send_acknowledged resends until the daemon's status acknowledges the id.
  // A fresh subscriber sees only the new daemon.
  DdsMapSubscriber sub2(domain);
  const auto ack = send_acknowledged(commands, sub2, resume, 20);
  ASSERT_TRUE(ack) << again.log();
  EXPECT_EQ(ack->last_command_id, resume.command_id);
  const std::string resumed = "resumed scan-1 (" + std::to_string(stored.size()) + " voxels";
  ASSERT_TRUE(again.wait_for_log(resumed, 5s)) << again.log();
  // A repeat of the acknowledged id (a sender that missed the acknowledgement) is acknowledged
  // again, counted, and not carried out a second time.
  ASSERT_TRUE(commands.send(resume));
  ASSERT_TRUE(again.wait_for_log("repeated (resent before the acknowledgement arrived)", 10s))
      << again.log();
  EXPECT_TRUE(poll_until(sub2, [&] {
    const std::optional<StatusReport> s = sub2.last_status();
    if (!s.has_value()) return false;
    const std::vector<DropCounter> dropped = s.value().dropped;
    return std::any_of(dropped.begin(), dropped.end(), [](const DropCounter& d) {
      return d.reason == "command_repeat" && d.count == 1;
    });
  }, 10000ms)) << "the repeat is not counted";
  // The camera is available again once the dead daemon's GVCP control privilege has expired
  // (heartbeat timeout, as with a real camera).
  EXPECT_TRUE(poll_until(sub2, [&] {
    return sub2.last_status() && sub2.last_status()->scan_id == "scan-1" &&
           sub2.last_status()->sets > 30;
  }, 40000ms)) << "the resumed scan fuses nothing\n" << again.log();
  Command stop;
  stop.kind = CommandKind::kStopScan;
  ASSERT_TRUE(send_acknowledged(commands, sub2, stop, 20)) << again.log();
  ASSERT_TRUE(again.wait_for_log("scan-1 done", 30s)) << again.log();
  again.signal(SIGTERM);
  EXPECT_EQ(again.wait(30s), 0);
  EXPECT_EQ(scan_state(rig.store_path(), 1), "done");
  EXPECT_EQ(store_integrity(rig.store_path()), "ok");
  const std::set<std::int64_t> final_keys = stored_keys(rig.store_path(), 1);
  std::size_t missing = 0;
  for (std::int64_t k : stored) missing += final_keys.count(k) == 0;
  EXPECT_EQ(missing, 0u) << "voxels stored before the kill are gone after the resume";
  EXPECT_GT(final_keys.size(), stored.size());
}

// The restarted subscriber must hold the whole live map: the snapshot the daemon publishes for a
// new reader is the map as of its seq (a latched older snapshot plus the updates since joining
// is not the whole map; DdsMapSubscriber::map_complete() says so).
TEST(Faults, SubscriberKilledAndRestarted) {
  CellRig rig("fault-subscriber");
  CellOptions o;
  o.prerender_s = 8;
  o.seconds = 0;
  o.loop_path = true;  // runs longer than the pre-rendered segment
  ASSERT_TRUE(rig.start_cell(o));
  const DdsConfig dc = rig.dds();
  DdsDomain domain(dc);
  DdsMapSubscriber sub(domain);
  Process daemon = rig.start_daemon({"--scan", "three_hills"});
  // The parent follows the live map; it remembers the voxel count after every update seq.
  std::map<std::uint64_t, std::size_t> count_at_seq;
  auto follow = [&](std::chrono::milliseconds d) {
    const auto end = Clock::now() + d;
    while (Clock::now() < end) {
      if (sub.wait_and_poll(10'000'000) > 0 && sub.map_complete())
        count_at_seq[sub.last_seq()] = sub.map().size();
    }
  };
  ASSERT_TRUE(poll_until(sub, [&] { return sub.last_status() && sub.last_status()->sets > 60; },
                         40000ms))
      << daemon.log();
  const std::vector<std::string> env = {
      "CFRP_FAULT_DOMAIN=" + std::to_string(dc.domain_id), "CFRP_FAULT_TAG=" + dc.discovery_tag};
  auto run_child = [&](const std::string& name) {
    const fs::path out = rig.dir() / name;
    return std::pair(Process({"/proc/self/exe"}, rig.dir() / (name + ".log"),
                             {env[0], env[1], "CFRP_FAULT_SUBSCRIBER=" + out.string(),
                              "CFRP_FAULT_MIN_SEQ=" + std::to_string(sub.last_seq())}),
                     out);
  };
  auto read_child = [](const fs::path& f) {
    std::ifstream in(f);
    std::uint64_t seq = 0;
    std::size_t n = 0;
    in >> seq >> n;
    std::set<std::int64_t> keys;
    for (std::int64_t k; in >> k;) keys.insert(k);
    return std::tuple(seq, n, keys);
  };
  auto [first, first_out] = run_child("sub-1");
  auto t0 = Clock::now();
  while (!fs::exists(first_out) && Clock::now() - t0 < 20s) follow(50ms);
  ASSERT_TRUE(fs::exists(first_out)) << first.log();
  first.signal(SIGKILL);
  first.wait(5s);
  const auto [seq1, n1, keys1] = read_child(first_out);
  follow(1500ms);  // the map grows while no subscriber runs

  const std::uint64_t seq_at_start = sub.last_seq();
  auto [second, second_out] = run_child("sub-2");
  t0 = Clock::now();
  while (!fs::exists(second_out) && Clock::now() - t0 < 20s) follow(20ms);
  const double got_s = std::chrono::duration<double>(Clock::now() - t0).count();
  ASSERT_TRUE(fs::exists(second_out)) << second.log();
  const auto [seq2, n2, keys2] = read_child(second_out);
  std::printf("subscriber 1: seq %llu, %zu voxels; restarted: seq %llu, %zu voxels after %.2f s "
              "(the live map was at seq %llu when it started)\n",
              static_cast<unsigned long long>(seq1), n1, static_cast<unsigned long long>(seq2), n2,
              got_s, static_cast<unsigned long long>(seq_at_start));
  EXPECT_EQ(keys2.size(), n2);
  EXPECT_GE(seq2, seq_at_start) << "the restarted subscriber got a stale map";
  EXPECT_GT(n2, n1);
  for (std::int64_t k : keys1) {
    if (!keys2.count(k)) {
      ADD_FAILURE() << "voxel " << k << " of the first subscriber is missing after the restart";
      break;
    }
  }
  follow(500ms);
  const auto at = count_at_seq.find(seq2);
  ASSERT_NE(at, count_at_seq.end()) << "the parent never saw seq " << seq2;
  EXPECT_EQ(n2, at->second) << "the snapshot is not the whole map at its seq";
  // Process start, DDS discovery and a fresh snapshot of ~130 k voxels: 1.0–3.1 s measured on
  // the loaded 2-core machine.
  EXPECT_LT(got_s, 5.0);
  daemon.signal(SIGTERM);
  EXPECT_EQ(daemon.wait(30s), 0);
}

}  // namespace
}  // namespace cfrp::daemon::testing
