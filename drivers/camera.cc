#include "drivers/camera.h"

#include <cstring>
#include <stdexcept>

namespace cfrp::drivers {

int bytes_per_pixel(PixelFormat format) { return format == PixelFormat::kMono8 ? 1 : 2; }

const char* to_string(PixelFormat format) {
  switch (format) {
    case PixelFormat::kMono8:
      return "Mono8";
    case PixelFormat::kMono12:
      return "Mono12";
    case PixelFormat::kMono16:
      return "Mono16";
  }
  return "?";
}

PixelFormat parse_pixel_format(const std::string& name) {
  if (name == "Mono8") return PixelFormat::kMono8;
  if (name == "Mono12") return PixelFormat::kMono12;
  if (name == "Mono16") return PixelFormat::kMono16;
  throw std::invalid_argument("unknown pixel format '" + name + "' (Mono8, Mono12, Mono16)");
}

std::vector<std::string> CameraConfig::validate() const {
  std::vector<std::string> e;
  if (roi_x < 0 || roi_y < 0) e.push_back("roi offsets must be >= 0");
  if (width < 1 || height < 1) e.push_back("width and height must be >= 1");
  if (!(exposure_s > 0)) e.push_back("exposure_s must be > 0");
  if (!(frame_rate_hz > 0)) e.push_back("frame_rate_hz must be > 0");
  if (stream_buffers < 2) e.push_back("stream_buffers must be >= 2");
  if (pool_buffers < 2) e.push_back("pool_buffers must be >= 2");
  if (queue_capacity < 1) e.push_back("queue_capacity must be >= 1");
  if (packet_size != 0 && (packet_size < 576 || packet_size > 65000))
    e.push_back("packet_size must be 0 or in [576, 65000]");
  if (stream_thread_priority < 0 || stream_thread_priority > 99)
    e.push_back("stream_thread_priority must be in [0, 99]");
  if (socket_buffer_bytes < 0) e.push_back("socket_buffer_bytes must be >= 0");
  if (!(stall_timeout_s > 0)) e.push_back("stall_timeout_s must be > 0");
  if (!(reconnect_backoff_min_s > 0) || reconnect_backoff_max_s < reconnect_backoff_min_s)
    e.push_back("need 0 < reconnect_backoff_min_s <= reconnect_backoff_max_s");
  return e;
}

namespace internal {
struct PoolState {
  std::mutex mutex;
  std::size_t bytes = 0;
  std::vector<std::unique_ptr<std::uint8_t[]>> storage;
  std::vector<std::size_t> free;  // indices into storage
};
}  // namespace internal

PixelBuffer::PixelBuffer(PixelBuffer&& other) noexcept
    : pool_(std::move(other.pool_)), data_(other.data_), size_(other.size_), index_(other.index_) {
  other.data_ = nullptr;
  other.size_ = 0;
}

PixelBuffer& PixelBuffer::operator=(PixelBuffer&& other) noexcept {
  if (this != &other) {
    release();
    pool_ = std::move(other.pool_);
    data_ = other.data_;
    size_ = other.size_;
    index_ = other.index_;
    other.data_ = nullptr;
    other.size_ = 0;
  }
  return *this;
}

PixelBuffer::~PixelBuffer() { release(); }

void PixelBuffer::release() {
  if (pool_ && data_) {
    std::lock_guard lock(pool_->mutex);
    pool_->free.push_back(index_);  // capacity reserved: no allocation
  }
  pool_.reset();
  data_ = nullptr;
  size_ = 0;
}

PixelPool::PixelPool(std::size_t count, std::size_t bytes)
    : state_(std::make_shared<internal::PoolState>()) {
  state_->bytes = bytes;
  state_->free.reserve(count);
  for (std::size_t i = 0; i < count; ++i) {
    state_->storage.emplace_back(new std::uint8_t[bytes]);
    state_->free.push_back(i);
  }
}

PixelBuffer PixelPool::acquire() {
  PixelBuffer b;
  std::lock_guard lock(state_->mutex);
  if (state_->free.empty()) return b;
  b.index_ = state_->free.back();
  state_->free.pop_back();
  b.data_ = state_->storage[b.index_].get();
  b.size_ = state_->bytes;
  b.pool_ = state_;
  return b;
}

std::size_t PixelPool::buffer_bytes() const { return state_->bytes; }

std::size_t PixelPool::available() const {
  std::lock_guard lock(state_->mutex);
  return state_->free.size();
}

FrameIdUnwrapper::Result FrameIdUnwrapper::unwrap(std::uint16_t device_id) {
  Result r;
  if (!have_last_) {
    have_last_ = true;
    r.gap = 0;
    count_ += 1;
  } else {
    // Ids run 1 … 65535 then 1 again: positions 0 … 65534 on a ring of 65535.
    const int prev = (last_ == 0 ? 65535 : last_) - 1;
    const int cur = (device_id == 0 ? 65535 : device_id) - 1;
    const std::uint64_t step = static_cast<std::uint64_t>((cur - prev + 65535) % 65535);
    if (step == 0) {  // a repeat of the same id: treat as the next frame
      count_ += 1;
    } else {
      count_ += step;
      r.gap = step - 1;
    }
  }
  last_ = device_id;
  r.id = count_;
  return r;
}

void FrameIdUnwrapper::reset_device() { have_last_ = false; }

FakeCamera::FakeCamera(int width, int height, PixelFormat format, std::size_t pool_buffers)
    : width_(width),
      height_(height),
      format_(format),
      pool_(pool_buffers, static_cast<std::size_t>(width) * height * bytes_per_pixel(format)) {}

void FakeCamera::start() {
  std::lock_guard lock(mutex_);
  running_ = true;
  stats_.connected = true;
}

void FakeCamera::stop() {
  {
    std::lock_guard lock(mutex_);
    running_ = false;
    stats_.connected = false;
  }
  cv_.notify_all();
}

std::optional<Frame> FakeCamera::next_frame(geometry::Duration timeout) {
  std::unique_lock lock(mutex_);
  if (!cv_.wait_for(lock, timeout, [&] { return !queue_.empty() || !running_; })) return {};
  if (queue_.empty()) return {};
  Frame f = std::move(queue_.front());
  queue_.pop_front();
  return f;
}

void FakeCamera::software_trigger() {
  std::lock_guard lock(mutex_);
  ++triggers_;
}

CameraStats FakeCamera::stats() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

int FakeCamera::software_triggers() const {
  std::lock_guard lock(mutex_);
  return triggers_;
}

bool FakeCamera::push(const std::vector<std::uint8_t>& pixels, geometry::CameraTime device_ts,
                      geometry::HostTime host_ts) {
  if (pixels.size() != pool_.buffer_bytes())
    throw std::invalid_argument("FakeCamera::push: pixel buffer size does not match the format");
  Frame f;
  f.pixels = pool_.acquire();
  std::lock_guard lock(mutex_);
  if (f.pixels.empty()) {
    ++stats_.pool_exhausted;
    return false;
  }
  std::memcpy(f.pixels.data(), pixels.data(), pixels.size());
  f.width = width_;
  f.height = height_;
  f.format = format_;
  f.frame_id = next_id_++;
  f.device_frame_id = static_cast<std::uint16_t>((f.frame_id - 1) % 65535 + 1);
  f.device_ts = device_ts;
  f.host_ts = host_ts;
  queue_.push_back(std::move(f));
  ++stats_.completed;
  cv_.notify_one();
  return true;
}

}  // namespace cfrp::drivers
