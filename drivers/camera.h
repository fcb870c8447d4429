// Camera boundary: what every camera driver delivers, and an in-memory fake.
//
// A Frame carries its pixels in a buffer borrowed from a fixed pool (PixelPool): dropping the
// Frame returns the buffer, so steady-state acquisition allocates nothing. Timestamps name their
// clock: device_ts is the camera's own clock (exposure start as the camera stamps it, 1 ns ticks),
// host_ts is the host's monotonic clock when the driver received the frame's first packet (or
// the frame, where the transport gives no finer stamp). frame_id is the driver's monotonic count,
// unwrapped from the device's 16-bit block id (which skips 0 and wraps) — gaps in it are frames
// the camera sent that never arrived complete.
//
// Threading: PixelPool and PixelBuffer are thread-safe (a buffer may be released from any
// thread). Camera implementations are thread-compatible except where stated: next_frame() is
// called by one consumer thread; stats() may be called from any thread.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "geometry/time.h"

namespace cfrp::drivers {

enum class PixelFormat { kMono8, kMono12, kMono16 };  // Mono12: 12 bits in 16-bit containers
int bytes_per_pixel(PixelFormat format);
const char* to_string(PixelFormat format);
PixelFormat parse_pixel_format(const std::string& name);  // "Mono8" | "Mono12" | "Mono16"

namespace internal {
struct PoolState;
}

// A pooled pixel buffer: move-only, returns itself to its pool on destruction.
class PixelBuffer {
 public:
  PixelBuffer() = default;
  PixelBuffer(PixelBuffer&& other) noexcept;
  PixelBuffer& operator=(PixelBuffer&& other) noexcept;
  PixelBuffer(const PixelBuffer&) = delete;
  PixelBuffer& operator=(const PixelBuffer&) = delete;
  ~PixelBuffer();

  std::uint8_t* data() { return data_; }
  const std::uint8_t* data() const { return data_; }
  std::size_t size() const { return size_; }
  bool empty() const { return data_ == nullptr; }

 private:
  friend class PixelPool;
  void release();
  std::shared_ptr<internal::PoolState> pool_;
  std::uint8_t* data_ = nullptr;
  std::size_t size_ = 0;
  std::size_t index_ = 0;
};

// A fixed number of equally sized buffers. acquire() returns an empty PixelBuffer when all are
// in use (the caller drops and counts). Buffers may outlive the pool object.
class PixelPool {
 public:
  PixelPool(std::size_t count, std::size_t bytes);
  PixelBuffer acquire();
  std::size_t buffer_bytes() const;
  std::size_t available() const;

 private:
  std::shared_ptr<internal::PoolState> state_;
};

struct Frame {
  PixelBuffer pixels;  // width × height × bytes_per_pixel(format), row-major, little-endian
  int width = 0, height = 0;
  PixelFormat format = PixelFormat::kMono16;
  std::uint64_t frame_id = 0;         // driver's monotonic count (unwrapped device id)
  std::uint16_t device_frame_id = 0;  // raw 16-bit GigE Vision block id
  geometry::CameraTime device_ts{};   // exposure start, camera clock
  geometry::HostTime host_ts{};       // host monotonic receive time
};

enum class TriggerMode { kFreeRun, kSoftware, kHardware };

struct CameraConfig {
  std::string id;  // device id, serial ("Vendor-Serial"), or IP address; "" = first camera
  int roi_x = 0, roi_y = 0, width = 800, height = 400;
  PixelFormat format = PixelFormat::kMono16;
  double exposure_s = 0.001;
  double frame_rate_hz = 125;
  TriggerMode trigger = TriggerMode::kFreeRun;
  std::string hardware_trigger_line = "Line0";
  int stream_buffers = 32;    // Aravis buffers in flight
  int pool_buffers = 32;      // pooled Frame buffers (what the consumer may hold at once)
  int queue_capacity = 16;    // delivered, not yet consumed frames; overflow: discard_new
  int packet_size = 8192;     // GVSP packet size (bytes); 0 = leave the camera's setting
  int socket_buffer_bytes = 0;  // stream socket receive buffer; 0 = 8 payloads (2 … 64 MiB)
  bool packet_resend = true;
  // SCHED_FIFO priority of Aravis's stream (packet receive) thread and of the driver's
  // acquisition thread; 0 = normal scheduling. Needs CAP_SYS_NICE; without it both run normally
  // (reported as an event).
  int stream_thread_priority = 0;  // ask for lost packets (a real camera answers; the sim's does not)
  double stall_timeout_s = 0.5;       // free run: no frame this long while streaming = link lost
  double reconnect_backoff_min_s = 0.05;
  double reconnect_backoff_max_s = 1.0;

  std::vector<std::string> validate() const;  // every violation, one per line
};

// Counters since construction (summed over reconnects).
struct CameraStats {
  std::uint64_t completed = 0;        // frames delivered complete
  std::uint64_t incomplete = 0;       // frames with missing packets / timeouts: dropped
  std::uint64_t missing_packets = 0;  // GVSP packets that never arrived
  std::uint64_t resent_packets = 0;
  std::uint64_t timeouts = 0;         // buffers that timed out waiting for packets
  std::uint64_t underruns = 0;        // frames lost because no stream buffer was free
  std::uint64_t missing_frames = 0;   // gaps in the device frame id
  std::uint64_t pool_exhausted = 0;   // complete frames dropped: no pooled buffer free
  std::uint64_t queue_overflow = 0;   // complete frames dropped: consumer queue full
  std::uint64_t reconnects = 0;       // successful reconnections after a lost link
  std::uint64_t control_lost = 0;     // lost-link events (control-lost signal or stall)
  bool connected = false;
};

// A camera: start() begins acquisition, next_frame() hands complete frames to one consumer.
// next_frame never throws; it returns nullopt on timeout or when stopped.
class Camera {
 public:
  virtual ~Camera() = default;
  virtual void start() = 0;  // throws std::runtime_error if the camera cannot be opened
  virtual void stop() = 0;
  virtual std::optional<Frame> next_frame(geometry::Duration timeout) = 0;
  virtual void software_trigger() = 0;  // TriggerMode::kSoftware only
  virtual CameraStats stats() const = 0;
};

// In-memory camera for unit tests: frames pushed by the test come out of next_frame in order.
// Thread-safe.
class FakeCamera final : public Camera {
 public:
  explicit FakeCamera(int width = 8, int height = 4, PixelFormat format = PixelFormat::kMono16,
                      std::size_t pool_buffers = 8);
  void start() override;
  void stop() override;
  std::optional<Frame> next_frame(geometry::Duration timeout) override;
  void software_trigger() override;
  CameraStats stats() const override;

  // Queues a frame with these pixels (size must match) and timestamps; counts pool exhaustion.
  bool push(const std::vector<std::uint8_t>& pixels, geometry::CameraTime device_ts,
            geometry::HostTime host_ts);
  int software_triggers() const;

 private:
  int width_, height_;
  PixelFormat format_;
  PixelPool pool_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<Frame> queue_;
  CameraStats stats_;
  bool running_ = false;
  int triggers_ = 0;
  std::uint64_t next_id_ = 1;
};

// Unwraps the GigE Vision 16-bit block id (1 … 65535, 0 never used) into a monotonic count.
class FrameIdUnwrapper {
 public:
  struct Result {
    std::uint64_t id = 0;   // unwrapped, starts at 1
    std::uint64_t gap = 0;  // device ids skipped since the previous one
  };
  Result unwrap(std::uint16_t device_id);
  void reset_device();  // the device restarted its count (reconnect): keep counting onward

 private:
  bool have_last_ = false;
  std::uint16_t last_ = 0;
  std::uint64_t count_ = 0;
};

}  // namespace cfrp::drivers
