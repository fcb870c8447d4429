// Child process of store_crash_test: opens the store as the writer (recovering and resuming the
// interrupted scan, or creating one), then checkpoints the deterministic workload of
// crash_pattern.h forever. After each checkpoint() returns, it writes "<seq>\n" to stdout (a
// pipe), so every number the parent reads names a committed checkpoint.
//   store_crash_child DB SEED
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string>
#include <vector>

#include "store/scan_store.h"
#include "tests/store/crash_pattern.h"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: store_crash_child DB SEED\n");
    return 2;
  }
  using namespace cfrp::store;
  try {
    const std::uint64_t seed = std::strtoull(argv[2], nullptr, 10);
    ScanStore store(argv[1]);
    std::int64_t scan_id = 0;
    const auto scans = store.list_scans();
    if (scans.empty()) {
      scan_id = store.create_scan({"crash_part", "fnv1a64:0000000000000000", "none", ""});
      store.set_state(scan_id, ScanState::kScanning);
    } else {
      scan_id = scans.front().id;
      if (scans.front().state == ScanState::kIdle) {  // killed between create and start
        store.set_state(scan_id, ScanState::kScanning);
      } else {
        store.resume_scan(scan_id);
      }
    }
    std::int64_t seq = store.scan(scan_id)->checkpoint_seq;
    for (;;) {
      ++seq;
      const auto keys = testing::dirty_keys(seed, seq);
      std::vector<std::vector<std::uint8_t>> bytes;
      std::vector<BrickView> views;
      for (const auto k : keys) bytes.push_back(testing::brick_bytes(k, seq));
      for (std::size_t i = 0; i < keys.size(); ++i) views.push_back({keys[i], bytes[i]});
      const CheckpointResult r = store.checkpoint(scan_id, views);
      if (r.seq != seq) {
        std::fprintf(stderr, "checkpoint seq %lld, expected %lld\n", static_cast<long long>(r.seq),
                     static_cast<long long>(seq));
        return 1;
      }
      const std::string line = std::to_string(seq) + "\n";
      if (::write(1, line.data(), line.size()) != static_cast<ssize_t>(line.size())) return 1;
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "store_crash_child: %s\n", e.what());
    return 1;
  }
}
