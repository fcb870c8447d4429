// Test doubles for the thermography runner and station (tests/daemon only): a camera whose
// scripted frames are released by the flash, as in a cell where the IR sequence follows the
// flash command (each frame with its own size and frame id), an illumination controller that
// calls back on the flash, and a synthetic sequence (ambient frames, the flash frame, cooling).
#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <vector>

#include "drivers/camera.h"
#include "drivers/illumination.h"

namespace cfrp::daemon_test {

class ScriptedCamera final : public drivers::Camera {
 public:
  struct Shot {
    int width, height;
    std::uint16_t value;
    std::uint64_t id;
  };
  void script(std::vector<Shot> shots) { script_ = std::move(shots); }
  // Makes the scripted frames available (called from the flash).
  void release() {
    for (const Shot& s : script_) queue_.push_back(s);
    script_.clear();
  }
  void start() override {}
  void stop() override {}
  std::optional<drivers::Frame> next_frame(geometry::Duration) override {
    if (queue_.empty()) return std::nullopt;
    const Shot s = queue_.front();
    queue_.pop_front();
    drivers::Frame f;
    const std::size_t bytes = static_cast<std::size_t>(s.width) * s.height * 2;
    pools_.emplace_back(1, bytes);
    f.pixels = pools_.back().acquire();
    auto* p = reinterpret_cast<std::uint16_t*>(f.pixels.data());
    for (std::size_t i = 0; i < bytes / 2; ++i) p[i] = static_cast<std::uint16_t>(s.value + i % 7);
    f.width = s.width;
    f.height = s.height;
    f.frame_id = s.id;
    return f;
  }
  void software_trigger() override {}
  drivers::CameraStats stats() const override { return {}; }

 private:
  std::vector<Shot> script_;
  std::deque<Shot> queue_;
  std::deque<drivers::PixelPool> pools_;
};

// Illumination that calls back on the flash; `failing` makes every flash fail.
class FlashHook final : public drivers::IlluminationController {
 public:
  std::function<void()> on_flash;
  bool failing = false;
  int flashes = 0;
  bool set_sequence(const drivers::LedSequence&) override { return true; }
  bool set_armed(bool) override { return true; }
  bool flash(double) override {
    if (failing) return false;
    ++flashes;
    if (on_flash) on_flash();
    return true;
  }
  std::optional<drivers::IlluminationStatus> status() override {
    return drivers::IlluminationStatus{};
  }
  drivers::IlluminationStats stats() const override { return {}; }
};

// `pre` ambient frames, a flash frame, then `after` cooling frames, ids from `id0`.
inline std::vector<ScriptedCamera::Shot> sequence(int w, int h, int pre, int after,
                                                  std::uint64_t id0) {
  std::vector<ScriptedCamera::Shot> s;
  std::uint64_t id = id0;
  for (int i = 0; i < pre; ++i) s.push_back({w, h, 8000, id++});
  s.push_back({w, h, 60000, id++});
  for (int i = 0; i < after; ++i) {
    s.push_back({w, h, static_cast<std::uint16_t>(8000 + 4000 / (1 + i)), id++});
  }
  return s;
}

}  // namespace cfrp::daemon_test
