// Illumination boundary: the LED ring sequencer and the flash of the sensor head.
//
// The controller lights one LED of a ring of N per camera frame: frame k (counted by the
// controller from the camera's exposure-active line) is lit by LED order[k mod N] for strobe_s,
// starting strobe_delay_s after the exposure starts. The flash (thermography) is a single pulse
// of duration_s. Transports: Modbus TCP (illumination_modbus.h) and CAN (illumination_can.h);
// their maps are in docs/protocols.md.
//
// Every call returns false (or nullopt) on a transport failure instead of throwing or hanging:
// each waits at most the transport's response timeout, and the failure is counted.
// Implementations are thread-compatible (one control thread).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace cfrp::drivers {

struct LedSequence {
  int led_count = 8;       // N, 1 … 16
  std::vector<int> order;  // LED lit at frame slot i (size N); empty: 0, 1, …, N − 1
  double strobe_s = 0.001;
  double strobe_delay_s = 0;

  int led_for_frame(std::uint64_t k) const;  // order[k mod N]
  std::vector<int> resolved_order() const;
  std::vector<std::string> validate() const;  // every violation, one per line
};

struct IlluminationStatus {
  bool armed = false;        // sequencing frames
  bool flash_busy = false;
  bool fault = false;
  int next_led = 0;          // LED that lights the next frame
  std::uint32_t frames = 0;  // frames strobed since arming (wraps at 2^32)
  std::uint32_t flashes = 0;
};

struct IlluminationStats {
  std::uint64_t requests = 0;    // transactions attempted
  std::uint64_t errors = 0;      // failed transactions (any cause)
  std::uint64_t timeouts = 0;    // of which: no answer within the response timeout
  std::uint64_t reconnects = 0;  // successful reconnections after a failure
  bool connected = false;
};

class IlluminationController {
 public:
  virtual ~IlluminationController() = default;
  // Programs N, order, strobe and delay, and arms the sequencer (frame counter reset).
  virtual bool set_sequence(const LedSequence& sequence) = 0;
  virtual bool set_armed(bool armed) = 0;
  virtual bool flash(double duration_s) = 0;
  virtual std::optional<IlluminationStatus> status() = 0;
  virtual IlluminationStats stats() const = 0;
};

// A configured controller that could not be opened (e.g. no such CAN interface): every call
// fails and is counted, stats().connected stays false, and reason() says why, so the daemon runs
// on and reports it.
class UnavailableIllumination final : public IlluminationController {
 public:
  explicit UnavailableIllumination(std::string reason) : reason_(std::move(reason)) {}
  bool set_sequence(const LedSequence&) override { return fail(); }
  bool set_armed(bool) override { return fail(); }
  bool flash(double) override { return fail(); }
  std::optional<IlluminationStatus> status() override {
    fail();
    return std::nullopt;
  }
  IlluminationStats stats() const override { return stats_; }
  const std::string& reason() const { return reason_; }

 private:
  bool fail() {
    ++stats_.requests;
    ++stats_.errors;
    return false;
  }
  std::string reason_;
  IlluminationStats stats_;
};

// In-memory controller for unit tests; frame() simulates one exposure-active pulse.
class FakeIllumination final : public IlluminationController {
 public:
  bool set_sequence(const LedSequence& sequence) override;
  bool set_armed(bool armed) override;
  bool flash(double duration_s) override;
  std::optional<IlluminationStatus> status() override;
  IlluminationStats stats() const override { return stats_; }

  int frame();  // returns the LED lit (−1 when disarmed)
  const LedSequence& sequence() const { return sequence_; }
  void set_failing(bool failing) { failing_ = failing; }  // every call fails while set

 private:
  bool ok();
  LedSequence sequence_;
  IlluminationStatus status_;
  IlluminationStats stats_;
  bool failing_ = false;
};

}  // namespace cfrp::drivers
