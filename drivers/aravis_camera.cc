#include "drivers/aravis_camera.h"
#include "drivers/host_clock.h"
#include "drivers/thread_priority.h"

#include <arv.h>

#include <algorithm>
#include <atomic>
#include <cstring>
#include <stdexcept>
#include <thread>

namespace cfrp::drivers {
namespace {

using Clock = std::chrono::steady_clock;

std::string take_error(GError*& error) {
  std::string m = error ? error->message : "unknown error";
  g_clear_error(&error);
  return m;
}

ArvPixelFormat arv_format(PixelFormat f) {
  switch (f) {
    case PixelFormat::kMono8:
      return ARV_PIXEL_FORMAT_MONO_8;
    case PixelFormat::kMono12:
      return ARV_PIXEL_FORMAT_MONO_12;
    case PixelFormat::kMono16:
      return ARV_PIXEL_FORMAT_MONO_16;
  }
  return ARV_PIXEL_FORMAT_MONO_16;
}

// One opened camera + stream. Owned by the acquisition thread.
struct Session {
  ArvCamera* camera = nullptr;
  ArvStream* stream = nullptr;
  gulong lost_handler = 0;
  std::size_t payload = 0;
  // Stream counters already seen (the stream's infos are cumulative per stream).
  std::uint64_t missing_packets = 0, resent_packets = 0, underruns = 0;
};

void destroy_session(Session& s) {
  if (s.camera && s.lost_handler) {
    g_signal_handler_disconnect(arv_camera_get_device(s.camera), s.lost_handler);
  }
  if (s.stream) {
    arv_stream_set_emit_signals(s.stream, FALSE);
    g_object_unref(s.stream);
  }
  if (s.camera) g_object_unref(s.camera);
  s = Session{};
}

}  // namespace

struct AravisCamera::Impl {
  CameraConfig config;
  EventCallback on_event;
  PixelPool pool;

  std::thread thread;
  std::atomic<bool> running{false};
  std::atomic<bool> link_lost{false};  // set by the control-lost signal (heartbeat thread)
  std::atomic<int> pending_triggers{0};

  mutable std::mutex mutex;  // guards queue and stats
  std::condition_variable cv;
  std::deque<Frame> queue;
  CameraStats stats;

  std::mutex reaper_mutex;
  std::vector<std::thread> reapers;  // tear down dead sessions off the acquisition thread

  Impl(const CameraConfig& c, EventCallback e)
      : config(c),
        on_event(std::move(e)),
        pool(static_cast<std::size_t>(c.pool_buffers),
             static_cast<std::size_t>(c.width) * c.height * bytes_per_pixel(c.format)) {}

  void event(const std::string& what) {
    if (on_event) on_event(what);
  }

  static void on_control_lost(ArvDevice* /*device*/, gpointer data) {
    static_cast<Impl*>(data)->link_lost.store(true);
  }

  // Opens and configures; throws std::runtime_error on failure (session left empty).
  Session open() {
    Session s;
    GError* error = nullptr;
    const std::string name = config.id.empty() ? std::string("(first camera)") : config.id;
    s.camera = arv_camera_new(config.id.empty() ? nullptr : config.id.c_str(), &error);
    if (!s.camera) throw std::runtime_error("camera " + name + ": " + take_error(error));
    auto check = [&](const char* what) {
      if (error) {
        const std::string m = take_error(error);
        destroy_session(s);
        throw std::runtime_error("camera " + name + ": " + what + ": " + m);
      }
    };
    if (arv_camera_is_gv_device(s.camera)) {
      ArvGvDevice* gv = ARV_GV_DEVICE(arv_camera_get_device(s.camera));
      arv_gv_device_set_packet_size_adjustment(gv, ARV_GV_PACKET_SIZE_ADJUSTMENT_NEVER);
      arv_camera_gv_set_stream_options(s.camera, ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
      if (config.packet_size > 0) {
        arv_camera_gv_set_packet_size(s.camera, config.packet_size, &error);
        check("set packet size");
      }
    }
    arv_camera_set_region(s.camera, config.roi_x, config.roi_y, config.width, config.height,
                          &error);
    check("set region");
    arv_camera_set_pixel_format(s.camera, arv_format(config.format), &error);
    check((std::string("set pixel format ") + to_string(config.format)).c_str());
    arv_camera_set_acquisition_mode(s.camera, ARV_ACQUISITION_MODE_CONTINUOUS, &error);
    check("set acquisition mode");
    arv_camera_set_exposure_time(s.camera, config.exposure_s * 1e6, &error);
    check("set exposure time");
    switch (config.trigger) {
      case TriggerMode::kFreeRun:
        arv_camera_clear_triggers(s.camera, &error);
        g_clear_error(&error);  // cameras without trigger support are free-running anyway
        arv_camera_set_frame_rate(s.camera, config.frame_rate_hz, &error);
        check("set frame rate");
        break;
      case TriggerMode::kSoftware:
        arv_camera_set_trigger(s.camera, "Software", &error);
        check("set software trigger");
        break;
      case TriggerMode::kHardware:
        arv_camera_set_trigger(s.camera, config.hardware_trigger_line.c_str(), &error);
        check("set hardware trigger");
        break;
    }
    gint x = 0, y = 0, w = 0, h = 0;
    arv_camera_get_region(s.camera, &x, &y, &w, &h, &error);
    check("read back region");
    if (w != config.width || h != config.height) {
      destroy_session(s);
      throw std::runtime_error("camera " + name + ": region " + std::to_string(w) + "x" +
                               std::to_string(h) + " instead of the requested " +
                               std::to_string(config.width) + "x" + std::to_string(config.height));
    }
    s.payload = arv_camera_get_payload(s.camera, &error);
    check("read payload size");
    const std::size_t want =
        static_cast<std::size_t>(config.width) * config.height * bytes_per_pixel(config.format);
    if (s.payload < want) {
      destroy_session(s);
      throw std::runtime_error("camera " + name + ": payload " + std::to_string(s.payload) +
                               " bytes is smaller than one frame (" + std::to_string(want) + ")");
    }
    {
      ScopedThreadPriority rt(config.stream_thread_priority);  // inherited by the stream thread
      if (config.stream_thread_priority > 0 && !rt.ok())
        event("stream thread: SCHED_FIFO refused, normal scheduling");
      s.stream = arv_camera_create_stream(s.camera, nullptr, nullptr, &error);
    }
    check("create stream");
    if (ARV_IS_GV_STREAM(s.stream)) {
      // A frame arrives as one burst of packets; the kernel charges each datagram more than its
      // payload, so a buffer of one payload (AUTO) overflows. The kernel caps it at rmem_max.
      const std::size_t bytes =
          config.socket_buffer_bytes > 0
              ? static_cast<std::size_t>(config.socket_buffer_bytes)
              : std::clamp<std::size_t>(8 * s.payload, std::size_t{2} << 20, std::size_t{64} << 20);
      g_object_set(s.stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_FIXED,
                   "socket-buffer-size", static_cast<gint>(bytes), "packet-resend",
                   config.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                        : ARV_GV_STREAM_PACKET_RESEND_NEVER,
                   nullptr);
    }
    for (int i = 0; i < config.stream_buffers; ++i) {
      arv_stream_push_buffer(s.stream, arv_buffer_new(s.payload, nullptr));
    }
    if (ARV_IS_GV_STREAM(s.stream) && config.trigger == TriggerMode::kFreeRun) {
      prime_socket_buffer(s);
      arv_camera_set_region(s.camera, config.roi_x, config.roi_y, config.width, config.height,
                            &error);
      check("restore region after priming");
    }
    link_lost.store(false);
    s.lost_handler = g_signal_connect(arv_camera_get_device(s.camera), "control-lost",
                                      G_CALLBACK(&Impl::on_control_lost), this);
    arv_camera_start_acquisition(s.camera, &error);
    check("start acquisition");
    return s;
  }

  // Aravis sizes the stream socket's receive buffer when the first frame starts, so the first
  // full-size burst lands in the system default buffer (rmem_default) and may overflow. One tiny
  // frame first makes the socket buffer right before the configured frames flow. Best effort.
  void prime_socket_buffer(Session& s) {
    GError* error = nullptr;
    arv_camera_set_region(s.camera, config.roi_x, config.roi_y, std::min(config.width, 64),
                          std::min(config.height, 4), &error);
    if (!error) arv_camera_start_acquisition(s.camera, &error);
    if (error) {
      g_clear_error(&error);
      return;
    }
    const auto wait_us = static_cast<guint64>(2e6 / config.frame_rate_hz + 5e5);
    if (ArvBuffer* b = arv_stream_timeout_pop_buffer(s.stream, wait_us)) {
      arv_stream_push_buffer(s.stream, b);
    }
    arv_camera_stop_acquisition(s.camera, &error);
    g_clear_error(&error);
    while (ArvBuffer* b = arv_stream_try_pop_buffer(s.stream)) arv_stream_push_buffer(s.stream, b);
  }

  // Hands a session to a background thread: unref'ing a device that no longer answers blocks in
  // GVCP retries (seconds), which must not delay the reconnection.
  void reap(Session& s, bool stop_acquisition) {
    Session dead = s;
    s = Session{};
    std::lock_guard lock(reaper_mutex);
    reapers.emplace_back([dead, stop_acquisition]() mutable {
      if (stop_acquisition && dead.camera) arv_camera_stop_acquisition(dead.camera, nullptr);
      destroy_session(dead);
    });
  }

  void update_stream_counters(Session& s) {
    const std::uint64_t missing = arv_stream_get_info_uint64_by_name(s.stream, "n_missing_packets");
    const std::uint64_t resent = arv_stream_get_info_uint64_by_name(s.stream, "n_resent_packets");
    const std::uint64_t under = arv_stream_get_info_uint64_by_name(s.stream, "n_underruns");
    std::lock_guard lock(mutex);
    stats.missing_packets += missing - std::min(missing, s.missing_packets);
    stats.resent_packets += resent - std::min(resent, s.resent_packets);
    stats.underruns += under - std::min(under, s.underruns);
    s.missing_packets = missing;
    s.resent_packets = resent;
    s.underruns = under;
  }

  void deliver(ArvBuffer* buffer, FrameIdUnwrapper& ids, Clock::time_point now) {
    size_t size = 0;
    const void* data = arv_buffer_get_data(buffer, &size);
    const std::size_t bytes = pool.buffer_bytes();
    const auto unwrapped = ids.unwrap(static_cast<std::uint16_t>(arv_buffer_get_frame_id(buffer)));
    Frame f;
    f.pixels = pool.acquire();
    std::unique_lock lock(mutex);
    stats.missing_frames += unwrapped.gap;
    if (size < bytes || data == nullptr) {  // should not happen for a SUCCESS buffer
      ++stats.incomplete;
      return;
    }
    if (f.pixels.empty()) {
      ++stats.pool_exhausted;
      return;
    }
    if (queue.size() >= static_cast<std::size_t>(config.queue_capacity)) {
      ++stats.queue_overflow;
      return;
    }
    lock.unlock();
    std::memcpy(f.pixels.data(), data, bytes);
    f.width = config.width;
    f.height = config.height;
    f.format = config.format;
    f.frame_id = unwrapped.id;
    f.device_frame_id = static_cast<std::uint16_t>(arv_buffer_get_frame_id(buffer));
    // Aravis has already scaled the leader's ticks to ns with the device's tick frequency.
    f.device_ts = geometry::CameraTime(
        geometry::Duration(static_cast<std::int64_t>(arv_buffer_get_timestamp(buffer))));
    // System timestamp: CLOCK_REALTIME ns at the first packet → host monotonic, with an offset
    // read now and bracketed (host_clock.h): never `now` minus a realtime difference, which
    // the copy above and any preemption since `now` would make early.
    const std::int64_t sys_ns = static_cast<std::int64_t>(arv_buffer_get_system_timestamp(buffer));
    f.host_ts = sys_ns > 0 ? Clock::time_point(std::chrono::nanoseconds(
                                 realtime_to_monotonic_ns(sys_ns)))
                           : now;
    lock.lock();
    queue.push_back(std::move(f));
    ++stats.completed;
    lock.unlock();
    cv.notify_one();
  }

  void set_connected(bool c) {
    std::lock_guard lock(mutex);
    stats.connected = c;
  }

  void run(Session first) {
    ScopedThreadPriority rt(config.stream_thread_priority);  // for the life of this thread
    Session s = std::move(first);
    FrameIdUnwrapper ids;
    double backoff = config.reconnect_backoff_min_s;
    auto last_frame = Clock::now();
    auto next_attempt = Clock::now();
    bool lost = false;
    while (running.load()) {
      if (!s.camera) {
        const auto now = Clock::now();
        if (now < next_attempt) {
          std::this_thread::sleep_for(std::min<Clock::duration>(next_attempt - now,
                                                                std::chrono::milliseconds(50)));
          continue;
        }
        try {
          s = open();
          ids.reset_device();
          backoff = config.reconnect_backoff_min_s;
          last_frame = Clock::now();
          set_connected(true);
          if (lost) {
            {
              std::lock_guard lock(mutex);
              ++stats.reconnects;
            }
            event("camera " + config.id + ": reconnected");
          }
          lost = false;
        } catch (const std::exception& e) {
          event(std::string("reconnect failed: ") + e.what());
          next_attempt = Clock::now() + geometry::from_seconds(backoff);
          backoff = std::min(2 * backoff, config.reconnect_backoff_max_s);
        }
        continue;
      }
      for (int n = pending_triggers.exchange(0); n > 0; --n) {
        arv_camera_software_trigger(s.camera, nullptr);
      }
      ArvBuffer* buffer = arv_stream_timeout_pop_buffer(s.stream, 20000);  // µs
      const auto now = Clock::now();
      if (buffer) {
        const ArvBufferStatus status = arv_buffer_get_status(buffer);
        if (status == ARV_BUFFER_STATUS_SUCCESS) {
          last_frame = now;
          deliver(buffer, ids, now);
        } else {
          std::lock_guard lock(mutex);
          ++stats.incomplete;
          if (status == ARV_BUFFER_STATUS_TIMEOUT) ++stats.timeouts;
        }
        arv_stream_push_buffer(s.stream, buffer);
        update_stream_counters(s);
      }
      const bool stalled = config.trigger == TriggerMode::kFreeRun &&
                           now - last_frame > geometry::from_seconds(config.stall_timeout_s);
      if (link_lost.load() || stalled) {
        {
          std::lock_guard lock(mutex);
          ++stats.control_lost;
          stats.connected = false;
        }
        event(std::string("camera ") + config.id + ": link lost (" +
              (link_lost.load() ? "control-lost" : "no frames") + "), reconnecting");
        reap(s, false);
        lost = true;
        next_attempt = Clock::now();
      }
    }
    if (s.camera) reap(s, true);
    set_connected(false);
  }
};

AravisCamera::AravisCamera(const CameraConfig& config, EventCallback on_event) {
  const auto problems = config.validate();
  if (!problems.empty()) {
    std::string m = "invalid camera config:";
    for (const auto& p : problems) m += "\n  " + p;
    throw std::invalid_argument(m);
  }
  impl_ = std::make_unique<Impl>(config, std::move(on_event));
}

AravisCamera::~AravisCamera() {
  stop();
  std::vector<std::thread> reapers;
  {
    std::lock_guard lock(impl_->reaper_mutex);
    reapers.swap(impl_->reapers);
  }
  for (auto& t : reapers) t.join();
}

void AravisCamera::start() {
  if (impl_->running.load()) return;
  Session s = impl_->open();  // throws: the first open is the caller's problem
  impl_->set_connected(true);
  impl_->running.store(true);
  impl_->thread = std::thread([this, s]() mutable { impl_->run(std::move(s)); });
}

void AravisCamera::stop() {
  if (!impl_->running.exchange(false)) return;
  if (impl_->thread.joinable()) impl_->thread.join();
  impl_->cv.notify_all();
}

std::optional<Frame> AravisCamera::next_frame(geometry::Duration timeout) {
  std::unique_lock lock(impl_->mutex);
  if (!impl_->cv.wait_for(lock, timeout,
                          [&] { return !impl_->queue.empty() || !impl_->running.load(); }))
    return {};
  if (impl_->queue.empty()) return {};
  Frame f = std::move(impl_->queue.front());
  impl_->queue.pop_front();
  return f;
}

void AravisCamera::software_trigger() { impl_->pending_triggers.fetch_add(1); }

CameraStats AravisCamera::stats() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->stats;
}

}  // namespace cfrp::drivers
