// Helpers shared by the tests of the Aravis driver against the simulated GV camera.
#pragma once

#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "drivers/camera.h"
#include "sim/gv_camera_server.h"

namespace cfrp {

inline std::vector<std::vector<std::uint16_t>> make_frames(int w, int h, int n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> dn(0, 4095);
  std::vector<std::vector<std::uint16_t>> frames(n);
  for (auto& f : frames) {
    f.resize(static_cast<std::size_t>(w) * h);
    for (auto& v : f) v = static_cast<std::uint16_t>(dn(rng));
  }
  return frames;
}

inline drivers::CameraConfig client_config(int w, int h, double fps) {
  drivers::CameraConfig c;
  c.id = "127.0.0.1";
  c.width = w;
  c.height = h;
  c.frame_rate_hz = fps;
  c.format = drivers::PixelFormat::kMono16;
  return c;
}

inline sim::GvCameraServerConfig server_config(int w, int h, double fps) {
  sim::GvCameraServerConfig c;
  c.width = w;
  c.height = h;
  c.frame_rate_hz = fps;
  c.camera_offset = std::chrono::seconds(1000);
  return c;
}

inline bool pixel_exact(const drivers::Frame& f, const sim::GvCameraServer& server,
                 const sim::ServedFrame& s) {
  const auto& img = server.image(s.image);
  return f.pixels.size() == img.size() * 2 &&
         std::memcmp(f.pixels.data(), img.data(), f.pixels.size()) == 0;
}

}  // namespace cfrp
