#include "drivers/illumination.h"

#include <cmath>
#include <set>

namespace cfrp::drivers {

std::vector<int> LedSequence::resolved_order() const {
  if (!order.empty()) return order;
  std::vector<int> o(static_cast<std::size_t>(std::max(led_count, 0)));
  for (int i = 0; i < led_count; ++i) o[static_cast<std::size_t>(i)] = i;
  return o;
}

int LedSequence::led_for_frame(std::uint64_t k) const {
  const auto o = resolved_order();
  return o.empty() ? -1 : o[k % o.size()];
}

std::vector<std::string> LedSequence::validate() const {
  std::vector<std::string> e;
  if (led_count < 1 || led_count > 16) e.push_back("led_count must be in [1, 16]");
  if (!order.empty()) {
    if (static_cast<int>(order.size()) != led_count)
      e.push_back("order must list led_count entries (or be empty)");
    for (int led : order) {
      if (led < 0 || led >= led_count) {
        e.push_back("order entries must be in [0, led_count)");
        break;
      }
    }
  }
  if (!(strobe_s >= 1e-6 && strobe_s <= 0.065535)) e.push_back("strobe_s must be in [1 us, 65.535 ms]");
  if (!(strobe_delay_s >= 0 && strobe_delay_s <= 0.065535))
    e.push_back("strobe_delay_s must be in [0, 65.535 ms]");
  return e;
}

bool FakeIllumination::ok() {
  ++stats_.requests;
  if (failing_) {
    ++stats_.errors;
    stats_.connected = false;
    return false;
  }
  stats_.connected = true;
  return true;
}

bool FakeIllumination::set_sequence(const LedSequence& sequence) {
  if (!sequence.validate().empty() || !ok()) return false;
  sequence_ = sequence;
  status_.armed = true;
  status_.frames = 0;
  status_.next_led = sequence_.led_for_frame(0);
  return true;
}

bool FakeIllumination::set_armed(bool armed) {
  if (!ok()) return false;
  status_.armed = armed;
  return true;
}

bool FakeIllumination::flash(double duration_s) {
  if (!(duration_s > 0) || !ok()) return false;
  ++status_.flashes;
  return true;
}

std::optional<IlluminationStatus> FakeIllumination::status() {
  if (!ok()) return {};
  return status_;
}

int FakeIllumination::frame() {
  if (!status_.armed) return -1;
  const int led = sequence_.led_for_frame(status_.frames);
  ++status_.frames;
  status_.next_led = sequence_.led_for_frame(status_.frames);
  return led;
}

}  // namespace cfrp::drivers
