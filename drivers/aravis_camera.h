// GigE Vision (and USB3 Vision) camera through Aravis 0.8.
//
// start() opens the camera named by CameraConfig::id (an Aravis device id, "Vendor-Serial", or an
// IP address), configures ROI, pixel format, exposure, frame rate and trigger, creates the stream
// with the packet-socket path disabled (as root Aravis would otherwise listen on a packet socket
// that never sees 127.0.0.1) and a socket buffer sized to the payload, and starts one acquisition
// thread. That thread owns every Aravis object (they are not thread-safe): it pops buffers, counts
// incomplete ones (missing packets, timeouts — never passed on), copies complete frames into
// pooled buffers and queues them for next_frame() (overflow policy: discard_new, counted).
//
// Lost link: the device's `control-lost` signal, or no frame for stall_timeout_s in free run,
// tears camera and stream down (in a background thread: a dead device's GVCP timeouts take
// seconds) and reopens with exponential back-off between reconnect_backoff_min_s and _max_s. Each
// loss and each reconnection is counted in CameraStats and reported through the event callback.
//
// Timestamps: device_ts is the GVSP leader's timestamp, scaled to ns by Aravis with the device's
// tick frequency; host_ts is Aravis's system timestamp of the
// first packet, mapped from CLOCK_REALTIME to the host monotonic clock.
//
// Threading: start/stop/software_trigger from one control thread; next_frame from one consumer
// thread; stats() from any thread. The event callback runs in the acquisition thread.
#pragma once

#include <functional>
#include <memory>
#include <string>

#include "drivers/camera.h"

namespace cfrp::drivers {

class AravisCamera final : public Camera {
 public:
  using EventCallback = std::function<void(const std::string& event)>;

  // Throws std::invalid_argument listing every violation of config.validate().
  explicit AravisCamera(const CameraConfig& config, EventCallback on_event = {});
  ~AravisCamera() override;
  AravisCamera(const AravisCamera&) = delete;
  AravisCamera& operator=(const AravisCamera&) = delete;

  // Opens and starts streaming; throws std::runtime_error naming the camera if it cannot be
  // opened or configured. Later losses are handled by reconnecting, not by throwing.
  void start() override;
  void stop() override;
  std::optional<Frame> next_frame(geometry::Duration timeout) override;
  void software_trigger() override;  // queued; issued by the acquisition thread
  CameraStats stats() const override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::drivers
