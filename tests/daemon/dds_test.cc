// The DDS bus on real Cyclone DDS over loopback: QoS behaviour that the daemon relies on
// (late joiners get the latched map snapshot, large samples arrive whole, commands are filtered
// by cell) and the configuration checks.
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <thread>

#include "daemon/dds_bus.h"
#include "daemon/publisher.h"

namespace cfrp::daemon {
namespace {

// A child process of this test (see PublisherProcess) uses its parent's domain and tag.
int owner_pid() {
  const char* parent = std::getenv("CFRP_DDS_TEST_PARENT");
  return parent ? std::atoi(parent) : static_cast<int>(getpid());
}

DdsConfig loopback_config() {
  DdsConfig c;
  c.domain_id = 1 + static_cast<std::uint32_t>(owner_pid() % 200);
  c.partition = "test-cell";
  c.interface_address = "127.0.0.1";
  c.multicast = false;
  c.peers = {"127.0.0.1"};
  c.discovery_tag = "dds-test-" + std::to_string(owner_pid());
  return c;
}

// One domain per process (Cyclone allows one domain per id per process).
DdsDomain& domain() {
  static DdsDomain d(loopback_config());
  return d;
}

template <typename Pred>
bool poll_until(DdsMapSubscriber& sub, Pred done, double seconds = 10) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < end) {
    sub.wait_and_poll(50'000'000);
    if (done()) return true;
  }
  return false;
}

LiveVoxel voxel(std::int64_t key) {
  LiveVoxel v;
  v.key = key;
  v.p_part = {0.001f * static_cast<float>(key), 0.5f, -0.25f};
  v.direction = {1, 0, 0};
  v.azimuth_deg = static_cast<float>(key % 180);
  v.inclination_deg = 3.5f;
  v.confidence = 0.75f;
  v.count = static_cast<std::uint32_t>(key % 7 + 1);
  return v;
}

// The publisher half of the cross-process test: when this binary is started with
// CFRP_DDS_TEST_PARENT set, it publishes a snapshot and status until killed, and never runs
// the tests.
struct PublisherProcess {
  PublisherProcess() {
    if (!std::getenv("CFRP_DDS_TEST_PARENT")) return;
    DdsDomain d(loopback_config());
    DdsPublisher pub(d);
    std::vector<LiveVoxel> all;
    for (int k = 0; k < 50'000; ++k) all.push_back(voxel(k));
    pub.publish_map_snapshot("scan-remote", 9, 0.0005f, all);
    StatusReport s;
    s.scan_id = "scan-remote";
    s.state = ScanState::kScanning;
    for (int i = 0; i < 3000; ++i) {  // at most 30 s; the parent kills it sooner
      s.frames_in = static_cast<std::uint64_t>(i);
      pub.publish_status(s);
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    std::_Exit(0);
  }
};
const PublisherProcess publisher_process;

TEST(DdsBus, AnotherProcessOverLoopback) {
  const std::string parent = "CFRP_DDS_TEST_PARENT=" + std::to_string(getpid());
  char* const argv[] = {const_cast<char*>("/proc/self/exe"), nullptr};
  char* const envp[] = {const_cast<char*>(parent.c_str()), nullptr};
  pid_t child = 0;
  ASSERT_EQ(posix_spawn(&child, "/proc/self/exe", nullptr, nullptr, argv, envp), 0);
  DdsMapSubscriber sub(domain());
  const bool got = poll_until(sub, [&] {
    return sub.snapshots_received() > 0 && sub.last_status().has_value();
  }, 30);
  kill(child, SIGKILL);
  int status = 0;
  waitpid(child, &status, 0);
  ASSERT_TRUE(got) << "nothing arrived from the publisher process";
  EXPECT_EQ(sub.scan_id(), "scan-remote");
  EXPECT_EQ(sub.map().size(), 50'000u);
  EXPECT_EQ(sub.last_status()->scan_id, "scan-remote");
}

TEST(DdsConfig, RejectsWhatCycloneWouldMisread) {
  DdsConfig c = loopback_config();
  EXPECT_TRUE(c.validate().empty());
  c.interface_address = "eth0";
  c.partition = "a<b";
  c.multicast = false;
  c.peers.clear();
  c.max_message_size_bytes = 100;
  const auto problems = c.validate();
  ASSERT_EQ(problems.size(), 4u);
  EXPECT_NE(problems[0].find("partition"), std::string::npos);
  EXPECT_NE(problems[1].find("interface_address"), std::string::npos);
  EXPECT_NE(problems[2].find("peers"), std::string::npos);
  EXPECT_NE(problems[3].find("max_message_size"), std::string::npos);
  EXPECT_THROW(DdsDomain{c}, DdsError);
}

TEST(DdsConfig, XmlCarriesTheLoopbackSettings) {
  const std::string xml = cyclone_xml(loopback_config());
  EXPECT_NE(xml.find("<NetworkInterface address=\"127.0.0.1\""), std::string::npos);
  EXPECT_NE(xml.find("<AllowMulticast>false</AllowMulticast>"), std::string::npos);
  EXPECT_NE(xml.find("<Peer Address=\"127.0.0.1\"/>"), std::string::npos);
  EXPECT_NE(xml.find("<Tag>dds-test-"), std::string::npos);
}

TEST(DdsBus, StatusArrivesWithEveryField) {
  DdsPublisher pub(domain());
  DdsMapSubscriber sub(domain());
  StatusReport s;
  s.cell = "cell-7";
  s.scan_id = "scan-42";
  s.state = ScanState::kScanning;
  s.message = "scanning three_hills";
  s.frames_in = 1234;
  s.pairs = 1200;
  s.sets = 1190;
  s.fps_in = 125.5;
  s.sets_per_s = 119.0;
  s.dropped = {{"no_pose", 34}, {"queue_full_sets", 10}};
  s.coverage = 0.625;
  s.latency_p50_ms = 12.5;
  s.latency_p99_ms = 48.25;
  s.stamp_ns = 1700000000123456789;
  // Volatile topic: publish until the reader has matched and received it.
  ASSERT_TRUE(poll_until(sub, [&] {
    pub.publish_status(s);
    return sub.last_status().has_value();
  }));
  const StatusReport r = *sub.last_status();
  EXPECT_EQ(r.cell, s.cell);
  EXPECT_EQ(r.scan_id, s.scan_id);
  EXPECT_EQ(r.state, ScanState::kScanning);
  EXPECT_EQ(r.message, s.message);
  EXPECT_EQ(r.frames_in, 1234u);
  EXPECT_EQ(r.pairs, 1200u);
  EXPECT_EQ(r.sets, 1190u);
  EXPECT_DOUBLE_EQ(r.fps_in, 125.5);
  ASSERT_EQ(r.dropped.size(), 2u);
  EXPECT_EQ(r.dropped[1].reason, "queue_full_sets");
  EXPECT_EQ(r.dropped[1].count, 10u);
  EXPECT_DOUBLE_EQ(r.coverage, 0.625);
  EXPECT_DOUBLE_EQ(r.latency_p99_ms, 48.25);
  EXPECT_EQ(r.stamp_ns, s.stamp_ns);
}

TEST(DdsBus, LateSubscriberGetsTheLatchedSnapshotThenUpdates) {
  DdsPublisher pub(domain());
  std::vector<LiveVoxel> all;
  for (int k = 0; k < 1000; ++k) all.push_back(voxel(k));
  ASSERT_TRUE(pub.publish_map_snapshot("scan-1", 5, 0.0005f, all));
  // The subscriber is created after the snapshot was written (transient-local).
  DdsMapSubscriber sub(domain());
  ASSERT_TRUE(poll_until(sub, [&] { return sub.snapshots_received() > 0; }));
  EXPECT_EQ(sub.scan_id(), "scan-1");
  EXPECT_EQ(sub.last_seq(), 5u);
  EXPECT_FLOAT_EQ(sub.voxel_size_m(), 0.0005f);
  ASSERT_EQ(sub.map().size(), 1000u);

  // An update (seq 6) changes one voxel and adds one.
  LiveVoxel changed = voxel(3);
  changed.azimuth_deg = 77.0f;
  const std::vector<LiveVoxel> delta = {changed, voxel(5000)};
  ASSERT_TRUE(poll_until(sub, [&] {
    if (sub.updates_received() == 0) pub.publish_map_update("scan-1", 6, delta);
    return sub.last_seq() == 6;
  }));
  const auto map = sub.map();
  ASSERT_EQ(map.size(), 1001u);
  EXPECT_FLOAT_EQ(map[3].azimuth_deg, 77.0f);
  EXPECT_EQ(map.back().key, 5000);
}

// Update k carries the bricks changed since k-1 and the snapshot tagged k is the map as of update
// k: a subscriber that misses an update knows its map is incomplete until the next snapshot, and
// updates newer than a snapshot that arrived before it are applied again on top of it.
TEST(DdsBus, MissedUpdateLeavesTheMapIncompleteUntilTheNextSnapshot) {
  DdsPublisher pub(domain());
  std::vector<LiveVoxel> all;
  for (int k = 0; k < 100; ++k) all.push_back(voxel(k));
  ASSERT_TRUE(pub.publish_map_snapshot("scan-2", 5, 0.0005f, all));
  DdsMapSubscriber sub(domain());
  ASSERT_TRUE(poll_until(sub, [&] { return sub.snapshots_received() > 0; }));
  EXPECT_TRUE(sub.map_complete());

  // Update 6 never reaches the subscriber; 7 does.
  all.push_back(voxel(106));
  all.push_back(voxel(107));
  const std::vector<LiveVoxel> u7 = {voxel(107)};
  ASSERT_TRUE(poll_until(sub, [&] {
    if (sub.updates_received() == 0) pub.publish_map_update("scan-2", 7, u7);
    return sub.last_seq() == 7;
  }));
  EXPECT_FALSE(sub.map_complete()) << "update 6 is missing";
  EXPECT_EQ(sub.map().size(), 101u);

  // Update 8 arrives before the snapshot tagged 7 (the map as of update 7, without 8's voxel).
  const std::vector<LiveVoxel> u8 = {voxel(108)};
  ASSERT_TRUE(poll_until(sub, [&] {
    if (sub.updates_received() == 1) pub.publish_map_update("scan-2", 8, u8);
    return sub.last_seq() == 8;
  }));
  ASSERT_TRUE(pub.publish_map_snapshot("scan-2", 7, 0.0005f, all));
  ASSERT_TRUE(poll_until(sub, [&] { return sub.snapshots_received() == 2; }));
  EXPECT_TRUE(sub.map_complete());
  EXPECT_EQ(sub.last_seq(), 8u);
  const auto map = sub.map();
  ASSERT_EQ(map.size(), 103u);  // the snapshot's 102 and update 8's voxel
  EXPECT_EQ(map.back().key, 108);
  EXPECT_EQ(map[100].key, 106);
}

TEST(DdsBus, LargeSnapshotArrivesWhole) {
  DdsPublisher pub(domain());
  std::vector<LiveVoxel> all;
  for (int k = 0; k < 200'000; ++k) all.push_back(voxel(k));  // ≈ 9 MB serialised
  ASSERT_TRUE(pub.publish_map_snapshot("scan-big", 1, 0.0005f, all));
  DdsMapSubscriber sub(domain());
  ASSERT_TRUE(poll_until(sub, [&] { return sub.snapshots_received() > 0; }, 30));
  const auto map = sub.map();
  ASSERT_EQ(map.size(), all.size());
  for (std::size_t i = 0; i < map.size(); i += 9973) {
    EXPECT_EQ(map[i].key, all[i].key);
    EXPECT_EQ(map[i].p_part, all[i].p_part);
    EXPECT_EQ(map[i].count, all[i].count);
  }
}

TEST(DdsBus, CommandsForOtherCellsAreIgnored) {
  DdsCommandSource source(domain(), "cell-a");
  DdsCommandSender sender(domain());
  Command other;
  other.cell = "cell-b";
  other.kind = CommandKind::kStopScan;
  other.command_id = 1;
  Command mine;
  mine.cell = "cell-a";
  mine.kind = CommandKind::kStartScan;
  mine.part = "three_hills";
  mine.command_id = 2;
  Command any;
  any.kind = CommandKind::kResumeScan;
  any.scan_id = "scan-9";
  any.command_id = 3;
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (sender.matched_readers() == 0 && std::chrono::steady_clock::now() < end)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  ASSERT_GT(sender.matched_readers(), 0u);
  ASSERT_TRUE(sender.send(other));
  ASSERT_TRUE(sender.send(mine));
  ASSERT_TRUE(sender.send(any));
  std::vector<Command> got;
  while (got.size() < 2 && std::chrono::steady_clock::now() < end) {
    if (auto c = source.poll()) got.push_back(*c);
    else std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].command_id, 2u);
  EXPECT_EQ(got[0].part, "three_hills");
  EXPECT_EQ(got[0].kind, CommandKind::kStartScan);
  EXPECT_EQ(got[1].command_id, 3u);
  EXPECT_EQ(got[1].scan_id, "scan-9");
  EXPECT_FALSE(source.poll().has_value());
}

}  // namespace
}  // namespace cfrp::daemon
