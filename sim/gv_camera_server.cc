#include "sim/gv_camera_server.h"

#include "drivers/thread_priority.h"

#include <arv.h>

#include <cmath>
#include <cstring>
#include <stdexcept>

namespace cfrp::sim {

struct GvCameraServer::Fake {
  ArvGvFakeCamera* gv = nullptr;
  ~Fake() {
    if (gv) g_object_unref(gv);  // stops the fake's thread and closes its sockets
  }
};

struct GvCameraFill {
  static void fill(ArvBuffer* buffer, void* self, guint32 /*exposure_us*/, guint32 /*gain*/,
                   ArvPixelFormat pixel_format) {
    static_cast<GvCameraServer*>(self)->fill_buffer(buffer, pixel_format);
  }
};

GvCameraServer::GvCameraServer(const GvCameraServerConfig& config,
                               std::vector<std::vector<std::uint16_t>> frames,
                               ServedCallback on_served)
    : config_(config), on_served_(std::move(on_served)), frames_(std::move(frames)), log_(65536), logged_(65536, false) {
  if (frames_.empty()) throw std::invalid_argument("GvCameraServer: no frames to serve");
  const std::size_t n = static_cast<std::size_t>(config_.width) * config_.height;
  for (const auto& f : frames_) {
    if (f.size() != n) throw std::invalid_argument("GvCameraServer: frame size != width*height");
  }
  if (!(config_.frame_rate_hz > 0)) throw std::invalid_argument("GvCameraServer: frame rate <= 0");
  if (!(config_.packet_loss >= 0 && config_.packet_loss < 1))
    throw std::invalid_argument("GvCameraServer: packet_loss must be in [0, 1)");
}

GvCameraServer::~GvCameraServer() { stop(); }

void GvCameraServer::start() {
  if (fake_) return;
  if (config_.sim_epoch == geometry::HostTime{}) config_.sim_epoch = geometry::HostClock::now();
  sequential_k_ = 0;
  {
    std::lock_guard lock(log_mutex_);
    std::fill(logged_.begin(), logged_.end(), false);
  }
  auto fake = std::make_unique<Fake>();
  {
    drivers::ScopedThreadPriority rt(config_.thread_priority);  // inherited by the fake's thread
    fake->gv =
        arv_gv_fake_camera_new_full(config_.address.c_str(), config_.serial.c_str(), nullptr);
  }
  if (!fake->gv || !arv_gv_fake_camera_is_running(fake->gv)) {
    throw std::runtime_error("GV camera server: cannot serve on " + config_.address +
                             " (GVCP port 3956 in use by another fake camera?)");
  }
  ArvFakeCamera* cam = arv_gv_fake_camera_get_fake_camera(fake->gv);
  arv_fake_camera_set_fill_pattern(cam, &GvCameraFill::fill, this);
  g_object_set(fake->gv, "gvsp-lost-ratio", config_.packet_loss, nullptr);
  fake_ = std::move(fake);
}

void GvCameraServer::stop() { fake_.reset(); }

bool GvCameraServer::running() const { return fake_ != nullptr; }

void GvCameraServer::set_packet_loss(double ratio) {
  config_.packet_loss = ratio;
  if (fake_) g_object_set(fake_->gv, "gvsp-lost-ratio", ratio, nullptr);
}

void GvCameraServer::reset_sim_epoch(geometry::HostTime epoch) {
  if (!fake_) config_.sim_epoch = epoch;
}

void GvCameraServer::fill_buffer(void* arv_buffer, std::uint32_t pixel_format) {
  auto* buffer = static_cast<ArvBuffer*>(arv_buffer);
  const double period_ns = 1e9 / config_.frame_rate_hz;
  const double since_ns = static_cast<double>(
      std::chrono::duration_cast<geometry::Duration>(geometry::HostClock::now() - config_.sim_epoch)
          .count());
  const auto k = config_.sequential ? sequential_k_++
                                    : static_cast<std::int64_t>(std::floor(
                                          (since_ns - config_.exposure_s * 1e9) / period_ns));
  const std::size_t n = frames_.size();
  const std::size_t image = static_cast<std::size_t>(((k % static_cast<std::int64_t>(n)) +
                                                      static_cast<std::int64_t>(n)) %
                                                     static_cast<std::int64_t>(n));
  const auto exposure_ns = static_cast<std::int64_t>(std::llround(static_cast<double>(k) * period_ns));

  ServedFrame s;
  s.device_frame_id = static_cast<std::uint16_t>(arv_buffer_get_frame_id(buffer));
  s.index = k;
  s.image = image;
  s.exposure = geometry::SimTime(geometry::Duration(exposure_ns));
  s.device_ts = geometry::CameraTime(geometry::Duration(exposure_ns) + config_.camera_offset);

  // The buffer reports size 0 here: write width × height × bytes per pixel ourselves.
  size_t unused = 0;
  auto* data = static_cast<std::uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &unused)));
  const int w = static_cast<int>(arv_buffer_get_image_width(buffer));
  const int h = static_cast<int>(arv_buffer_get_image_height(buffer));
  const std::size_t bpp = ARV_PIXEL_FORMAT_BIT_PER_PIXEL(pixel_format) / 8;
  if (pixel_format == ARV_PIXEL_FORMAT_MONO_16 && w == config_.width && h == config_.height) {
    std::memcpy(data, frames_[image].data(), frames_[image].size() * sizeof(std::uint16_t));
  } else {
    s.format_ok = false;
    std::memset(data, 0, static_cast<std::size_t>(w) * h * bpp);
  }
  const std::int64_t ts = s.device_ts.time_since_epoch().count();
  arv_buffer_set_timestamp(buffer, static_cast<guint64>(ts > 0 ? ts : 0));
  {
    std::lock_guard lock(log_mutex_);
    log_[s.device_frame_id] = s;
    logged_[s.device_frame_id] = true;
  }
  served_count_.fetch_add(1);
  if (on_served_) on_served_(s);
}

std::optional<ServedFrame> GvCameraServer::served(std::uint16_t device_frame_id) const {
  std::lock_guard lock(log_mutex_);
  if (!logged_[device_frame_id]) return {};
  return log_[device_frame_id];
}

}  // namespace cfrp::sim
