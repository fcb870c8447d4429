#include "sim/pattern_cell_camera.h"

#include <arv.h>

#include <cstring>
#include <stdexcept>

namespace cfrp::sim {

struct PatternGvCamera::Fake {
  ArvGvFakeCamera* gv = nullptr;
  ~Fake() {
    if (gv) g_object_unref(gv);  // stops the fake's thread and closes its sockets
  }
};

struct PatternGvFill {
  static void fill(ArvBuffer* buffer, void* self, guint32 /*exposure_us*/, guint32 /*gain*/,
                   ArvPixelFormat pixel_format) {
    static_cast<PatternGvCamera*>(self)->fill_buffer(buffer, pixel_format);
  }
};

PatternGvCamera::PatternGvCamera(const PatternGvCameraConfig& config, PatternCell& cell,
                                 std::function<geometry::Pose3()> true_pose)
    : config_(config), cell_(cell), true_pose_(std::move(true_pose)) {
  if (!true_pose_) throw std::invalid_argument("PatternGvCamera: no true-pose source");
}

PatternGvCamera::~PatternGvCamera() { stop(); }

void PatternGvCamera::start() {
  if (fake_) return;
  auto fake = std::make_unique<Fake>();
  fake->gv = arv_gv_fake_camera_new_full(config_.address.c_str(), config_.serial.c_str(), nullptr);
  if (!fake->gv || !arv_gv_fake_camera_is_running(fake->gv)) {
    throw std::runtime_error("pattern GV camera: cannot serve on " + config_.address +
                             " (GVCP port 3956 in use by another fake camera?)");
  }
  ArvFakeCamera* cam = arv_gv_fake_camera_get_fake_camera(fake->gv);
  arv_fake_camera_set_fill_pattern(cam, &PatternGvFill::fill, this);
  fake_ = std::move(fake);
}

void PatternGvCamera::stop() { fake_.reset(); }

void PatternGvCamera::fill_buffer(void* arv_buffer, std::uint32_t pixel_format) {
  auto* buffer = static_cast<ArvBuffer*>(arv_buffer);
  // The buffer reports size 0 here: write width × height × bytes per pixel ourselves.
  size_t unused = 0;
  auto* data = static_cast<std::uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &unused)));
  const int w = static_cast<int>(arv_buffer_get_image_width(buffer));
  const int h = static_cast<int>(arv_buffer_get_image_height(buffer));
  const std::size_t n = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
  const std::size_t bpp = ARV_PIXEL_FORMAT_BIT_PER_PIXEL(pixel_format) / 8;
  const auto& K = cell_.config().camera;
  const bool mono8 = pixel_format == ARV_PIXEL_FORMAT_MONO_8;
  const bool mono16 = pixel_format == ARV_PIXEL_FORMAT_MONO_16;
  if (w != K.width || h != K.height || !(mono8 || mono16)) {
    std::memset(data, 0, n * bpp);
    format_errors_.fetch_add(1);
    served_.fetch_add(1);
    return;
  }
  cv::Mat img;
  {
    std::lock_guard lock(fill_mutex_);
    img = cell_.image(true_pose_());
  }
  if (mono8) {
    for (int r = 0; r < h; ++r) std::memcpy(data + static_cast<std::size_t>(r) * w, img.ptr(r), w);
  } else {
    auto* out = reinterpret_cast<std::uint16_t*>(data);  // little-endian host, as GigE Mono16
    for (int r = 0; r < h; ++r) {
      const std::uint8_t* in = img.ptr<std::uint8_t>(r);
      for (int c = 0; c < w; ++c)
        out[static_cast<std::size_t>(r) * w + c] = static_cast<std::uint16_t>(in[c] * 257);
    }
  }
  served_.fetch_add(1);
}

}  // namespace cfrp::sim
