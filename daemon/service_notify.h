// The daemon and systemd: readiness, status, reload and stop notifications (sd_notify) and a
// watchdog that pings only while every pipeline thread is alive.
//
// Without systemd (NOTIFY_SOCKET unset) every call is a no-op, so the daemon runs the same in a
// terminal. Heartbeats: each pipeline thread owns one slot and calls beat() at least every few
// hundred ms while it works or waits; Watchdog::run pings WATCHDOG=1 at half the interval systemd
// asked for (WATCHDOG_USEC) and stops pinging as soon as one slot is older than the limit, so a
// hung stage makes systemd restart the service (DESIGN §4; NOTES-deps "systemd 252").
//
// Thread safety: ServiceNotifier and Heartbeats are thread-safe.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "geometry/time.h"

namespace cfrp::daemon {

class ServiceNotifier {
 public:
  ServiceNotifier();
  bool enabled() const { return enabled_; }
  // The watchdog interval systemd asked for, if any.
  std::optional<geometry::Duration> watchdog_interval() const { return watchdog_; }

  void ready(std::string_view status);      // READY=1 + STATUS=
  void status(std::string_view status);     // STATUS=
  void reloading(std::string_view status);  // RELOADING=1 + MONOTONIC_USEC= + STATUS=
  void stopping(std::string_view status);   // STOPPING=1 + STATUS=
  void watchdog();                          // WATCHDOG=1
  std::uint64_t sent() const { return sent_.load(); }
  std::uint64_t failed() const { return failed_.load(); }

 private:
  void send(const std::string& message);
  bool enabled_ = false;
  std::optional<geometry::Duration> watchdog_;
  std::atomic<std::uint64_t> sent_{0}, failed_{0};
  std::mutex mutex_;
};

// Liveness of the pipeline threads.
class Heartbeats {
 public:
  // A slot per thread; `name` appears in the reason when it goes stale.
  int add(std::string name);
  void beat(int slot);
  // Stops watching a slot (its thread has finished on purpose).
  void retire(int slot);
  // Names of the slots not beaten within `max_age` (empty = all alive).
  std::vector<std::string> stale(geometry::Duration max_age) const;

 private:
  struct Slot {
    std::string name;
    std::atomic<std::int64_t> last_ns{0};
    std::atomic<bool> active{true};
  };
  mutable std::mutex mutex_;
  std::vector<std::unique_ptr<Slot>> slots_;
};

}  // namespace cfrp::daemon
