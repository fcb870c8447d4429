// Acceptance 4 of issue 5: a child process checkpoints bricks continuously and is killed with
// SIGKILL at random moments (fixed seed); after every kill the store reopens, passes
// PRAGMA integrity_check, marks the scan interrupted, and holds every brick of every checkpoint
// the child reported (a report is written only after checkpoint() returned).
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <map>
#include <random>
#include <string>

#include "store/scan_store.h"
#include "tests/store/crash_pattern.h"

namespace cfrp::store {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

struct Round {
  std::int64_t last_reported = 0;  // highest seq the child reported before the kill
  bool exited_by_kill = false;
};

// Spawns the child, reads its reports until `deadline_ms` after the first report (or after the
// start when kill_early), kills it with SIGKILL, drains the pipe.
Round run_and_kill(const fs::path& db, std::uint64_t seed, int delay_us, bool kill_early) {
  int fds[2];
  if (::pipe2(fds, O_CLOEXEC) != 0) throw std::runtime_error("pipe2 failed");
  const std::string seed_text = std::to_string(seed);
  const pid_t pid = ::fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    ::dup2(fds[1], 1);
    ::execl(CFRP_CRASH_CHILD, CFRP_CRASH_CHILD, db.c_str(), seed_text.c_str(),
            static_cast<char*>(nullptr));
    ::_exit(127);
  }
  ::close(fds[1]);
  Round round;
  std::string pending;
  auto consume = [&](bool block, int timeout_ms) -> bool {  // false on EOF
    pollfd p{fds[0], POLLIN, 0};
    const int n = ::poll(&p, 1, block ? timeout_ms : 0);
    if (n <= 0) return true;
    char buf[4096];
    const ssize_t got = ::read(fds[0], buf, sizeof buf);
    if (got <= 0) return false;
    pending.append(buf, static_cast<std::size_t>(got));
    std::size_t nl;
    while ((nl = pending.find('\n')) != std::string::npos) {
      round.last_reported = std::max<std::int64_t>(round.last_reported,
                                                   std::stoll(pending.substr(0, nl)));
      pending.erase(0, nl + 1);
    }
    return true;
  };
  const std::int64_t before = round.last_reported;
  if (!kill_early) {
    // Wait (bounded) for the first report of this run: the child has opened and recovered.
    const auto give_up = Clock::now() + std::chrono::seconds(10);
    while (round.last_reported == before && Clock::now() < give_up) {
      if (!consume(true, 100)) break;
    }
  }
  const auto kill_at = Clock::now() + std::chrono::microseconds(delay_us);
  while (Clock::now() < kill_at) {
    const int left_ms = static_cast<int>(
        std::chrono::duration_cast<std::chrono::milliseconds>(kill_at - Clock::now()).count());
    if (!consume(true, std::max(0, left_ms))) break;
  }
  ::kill(pid, SIGKILL);
  while (consume(true, 1000)) {
  }
  ::close(fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  round.exited_by_kill = WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL;
  return round;
}

TEST(StoreCrashTest, SigkillAtRandomMomentsKeepsEveryReportedCheckpoint) {
  const fs::path dir = fs::temp_directory_path() / ("cfrp_store_crash_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const fs::path db = dir / "scans.db";
  constexpr std::uint64_t kSeed = 20261213;
  constexpr int kRounds = 30;
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> delay_us(0, 100000);
  std::int64_t reported = 0;  // highest checkpoint reported over all runs
  int kills = 0, early_kills = 0, bricks_verified = 0;
  std::int64_t checkpoints_verified = 0;
  const auto t0 = Clock::now();
  for (int round = 0; round < kRounds; ++round) {
    const bool early = round % 6 == 5;  // sometimes kill during open / recovery / resume
    const Round r = run_and_kill(db, kSeed, early ? delay_us(rng) / 6 : delay_us(rng), early);
    ASSERT_TRUE(r.exited_by_kill) << "round " << round << ": the child did not die by SIGKILL "
                                  << "(it failed on its own; see its stderr)";
    ++kills;
    early_kills += early ? 1 : 0;
    reported = std::max(reported, r.last_reported);

    ScanStore store(db, {.check_on_open = OpenCheck::kFull});
    ASSERT_EQ(store.integrity_check(), "ok") << "round " << round;
    const auto scans = store.list_scans();
    if (reported == 0 && scans.empty()) continue;  // killed before creating the scan
    ASSERT_EQ(scans.size(), 1u);
    const ScanRecord& scan = scans.front();
    if (scan.state != ScanState::kIdle) {
      EXPECT_EQ(scan.state, ScanState::kInterrupted) << "round " << round;
    }
    ASSERT_GE(scan.checkpoint_seq, reported) << "round " << round << ": lost checkpoints";
    // Expected newest writer of every key among the reported checkpoints.
    std::map<std::int64_t, std::int64_t> newest;
    for (std::int64_t s = 1; s <= reported; ++s) {
      for (const auto k : testing::dirty_keys(kSeed, s)) newest[k] = s;
    }
    std::map<std::int64_t, std::int64_t> stored;
    bool intact = true;
    store.for_each_brick(scan.id, [&](std::int64_t key, std::span<const std::uint8_t> bytes) {
      const auto seq = testing::brick_seq(key, {bytes.begin(), bytes.end()});
      if (!seq) intact = false;
      stored[key] = seq.value_or(-1);
    });
    ASSERT_TRUE(intact) << "round " << round << ": a brick is torn or foreign";
    for (const auto& [key, seq] : newest) {
      ASSERT_TRUE(stored.count(key)) << "round " << round << ": brick " << key << " of checkpoint "
                                     << seq << " lost";
      // Either the reported writer or a later committed checkpoint that touched the key.
      ASSERT_GE(stored[key], seq) << "round " << round << ": brick " << key << " rolled back";
      ASSERT_LE(stored[key], scan.checkpoint_seq);
      ++bricks_verified;
    }
    for (const auto& [key, seq] : stored) {
      const auto keys = testing::dirty_keys(kSeed, seq);
      ASSERT_TRUE(std::binary_search(keys.begin(), keys.end(), key));
    }
    checkpoints_verified += reported;
  }
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf("crash test: %d SIGKILLs (%d during open/recovery), %lld checkpoints reported "
              "and found committed, %lld checkpoint checks, %d brick checks, %.1f s\n",
              kills, early_kills, static_cast<long long>(reported),
              static_cast<long long>(checkpoints_verified), bricks_verified, seconds);
  EXPECT_GE(kills, 20);
  EXPECT_GT(reported, 30) << "the child made too little progress for a meaningful test";
  fs::remove_all(dir);
}

}  // namespace
}  // namespace cfrp::store
