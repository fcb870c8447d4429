// `cfrp-inspect view` against a DDS publisher in this process (loopback): its PLY holds every
// published voxel (the latched snapshot plus a later update), in mm, and it exits cleanly.
#include <gtest/gtest.h>

#include <chrono>
#include <cstring>
#include <fstream>
#include <map>
#include <string>
#include <thread>

#include "daemon/dds_bus.h"
#include "daemon/publisher.h"
#include "tests/daemon/cell_harness.h"

namespace cfrp::daemon::testing {
namespace {

LiveVoxel voxel(std::int64_t key) {
  LiveVoxel v;
  v.key = key;
  v.p_part = {0.001f * static_cast<float>(key % 100), 0.002f * static_cast<float>(key / 100), 0.01f};
  v.direction = {1, 0, 0};
  v.azimuth_deg = static_cast<float>(key % 180);
  v.confidence = 0.5f;
  v.count = 1;
  return v;
}

TEST(View, WritesThePublishedMapToPly) {
  CellRig rig("view");
  DdsDomain domain(rig.dds());
  DdsPublisher pub(domain);
  std::vector<LiveVoxel> snapshot, update;
  for (int k = 0; k < 3000; ++k) snapshot.push_back(voxel(k));
  for (int k = 3000; k < 3500; ++k) update.push_back(voxel(k));
  ASSERT_TRUE(pub.publish_map_snapshot("scan-7", 4, 0.0005f, snapshot));  // latched
  const DdsConfig d = rig.dds();
  const auto ply = rig.dir() / "live.ply";
  Process view({CFRP_INSPECT_BIN, "view", "--domain-id", std::to_string(d.domain_id), "--tag",
                d.discovery_tag, "--interface", "127.0.0.1", "--peer", "127.0.0.1",
                "--no-multicast", "--partition", d.partition, "--ply", ply.string(), "--seconds",
                "6", "--period-s", "0.2"},
               rig.dir() / "view.log");
  // Once it has matched the map topics, an update on top of the snapshot.
  ASSERT_TRUE(view.wait_for_log("waiting for cfrp-inspectd ... map 3000 voxels",
                                std::chrono::seconds(20)))
      << view.log();
  ASSERT_TRUE(pub.publish_map_update("scan-7", 5, update));
  StatusReport s;
  s.scan_id = "scan-7";
  s.state = ScanState::kScanning;
  s.coverage = 0.25;
  for (int i = 0; i < 20; ++i) {
    pub.publish_status(s);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_EQ(view.wait(std::chrono::seconds(30)), 0) << view.log();
  EXPECT_NE(view.log().find("[#####---------------]  25.0 %"), std::string::npos) << view.log();

  std::ifstream in(ply, std::ios::binary);
  ASSERT_TRUE(in.good()) << view.log();
  std::string line;
  std::size_t n = 0;
  while (std::getline(in, line) && line != "end_header")
    if (line.rfind("element vertex ", 0) == 0) n = std::stoul(line.substr(15));
  ASSERT_EQ(n, 3500u);
  std::map<std::pair<int, int>, int> seen;  // (x mm, y mm) of every record
  for (std::size_t i = 0; i < n; ++i) {
    float rec[13];
    in.read(reinterpret_cast<char*>(rec), sizeof rec);
    ASSERT_TRUE(in.good());
    ++seen[{static_cast<int>(std::lround(rec[0])), static_cast<int>(std::lround(rec[1]))}];
    EXPECT_NEAR(rec[2], 10.0f, 1e-3f);  // z = 0.01 m in mm
  }
  for (int k = 0; k < 3500; ++k) {
    const LiveVoxel v = voxel(k);
    const std::pair<int, int> xy{static_cast<int>(std::lround(v.p_part.x() * 1000)),
                                 static_cast<int>(std::lround(v.p_part.y() * 1000))};
    ASSERT_EQ(seen[xy], 1) << "voxel " << k;
  }
}

}  // namespace
}  // namespace cfrp::daemon::testing
