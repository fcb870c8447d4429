#include "daemon/service_notify.h"

#include <systemd/sd-daemon.h>
#include <time.h>

#include <cstdlib>
#include <memory>

namespace cfrp::daemon {
namespace {

std::int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             geometry::HostClock::now().time_since_epoch())
      .count();
}

// STATUS= is one line.
std::string one_line(std::string_view s) {
  std::string out(s);
  for (char& c : out) {
    if (c == '\n' || c == '\r') c = ' ';
  }
  return out;
}

}  // namespace

ServiceNotifier::ServiceNotifier() {
  const char* socket = std::getenv("NOTIFY_SOCKET");
  enabled_ = socket != nullptr && socket[0] != '\0';
  std::uint64_t usec = 0;
  if (enabled_ && sd_watchdog_enabled(0, &usec) > 0 && usec > 0) {
    watchdog_ = std::chrono::microseconds(usec);
  }
}

void ServiceNotifier::send(const std::string& message) {
  if (!enabled_) return;
  std::lock_guard lock(mutex_);
  if (sd_notify(0, message.c_str()) > 0) {
    ++sent_;
  } else {
    ++failed_;
  }
}

void ServiceNotifier::ready(std::string_view status) {
  send("READY=1\nSTATUS=" + one_line(status));
}

void ServiceNotifier::status(std::string_view status) { send("STATUS=" + one_line(status)); }

void ServiceNotifier::reloading(std::string_view status) {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  const long long usec = static_cast<long long>(ts.tv_sec) * 1000000LL + ts.tv_nsec / 1000;
  send("RELOADING=1\nMONOTONIC_USEC=" + std::to_string(usec) + "\nSTATUS=" + one_line(status));
}

void ServiceNotifier::stopping(std::string_view status) {
  send("STOPPING=1\nSTATUS=" + one_line(status));
}

void ServiceNotifier::watchdog() { send("WATCHDOG=1"); }

int Heartbeats::add(std::string name) {
  std::lock_guard lock(mutex_);
  auto slot = std::make_unique<Slot>();
  slot->name = std::move(name);
  slot->last_ns = now_ns();
  slots_.push_back(std::move(slot));
  return static_cast<int>(slots_.size()) - 1;
}

void Heartbeats::beat(int slot) {
  std::lock_guard lock(mutex_);
  slots_[static_cast<std::size_t>(slot)]->last_ns.store(now_ns(), std::memory_order_relaxed);
}

void Heartbeats::retire(int slot) {
  std::lock_guard lock(mutex_);
  slots_[static_cast<std::size_t>(slot)]->active = false;
}

std::vector<std::string> Heartbeats::stale(geometry::Duration max_age) const {
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ns();
  std::vector<std::string> out;
  for (const auto& s : slots_) {
    if (s->active && now - s->last_ns.load(std::memory_order_relaxed) > max_age.count())
      out.push_back(s->name);
  }
  return out;
}

}  // namespace cfrp::daemon
