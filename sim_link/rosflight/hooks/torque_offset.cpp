// dnacd's torque-offset hook for ROSflight; see torque_offset.h.
#include "torque_offset.h"

#include "rosflight.h"

#include <cmath>

namespace rosflight_firmware
{
TorqueOffset::TorqueOffset(ROSflight & rf)
    : RF_(rf)
{}

void TorqueOffset::init()
{
  counters_ = Counters();
  have_offset_ = false;
  active_ = false;
  last_rx_us_ = 0;
  last_time_usec_ = 0;
  roll_ = pitch_ = 0.0f;
  applied_roll_ = applied_pitch_ = 0.0f;
}

float TorqueOffset::clamp(float value, float limit)
{
  if (!(limit > 0.0f)) { return 0.0f; } // a non-positive limit disables the offset
  if (value > limit) { return limit; }
  if (value < -limit) { return -limit; }
  return value;
}

bool TorqueOffset::receive(uint64_t time_usec, float roll, float pitch, uint64_t now_us)
{
  if (!std::isfinite(roll) || !std::isfinite(pitch)) {
    counters_.rejected++;
    return false;
  }
  const float limit = RF_.params_.get_param_float(PARAM_OFFSET_TAU_LIM);
  roll_ = clamp(roll, limit);
  pitch_ = clamp(pitch, limit);
  if (roll_ != roll || pitch_ != pitch) { counters_.clamped++; }
  counters_.accepted++;
  have_offset_ = true;
  last_rx_us_ = now_us;
  last_time_usec_ = time_usec;
  return true;
}

void TorqueOffset::update(uint64_t now_us)
{
  const int32_t timeout_ms = RF_.params_.get_param_int(PARAM_OFFSET_TIMEOUT);
  if (have_offset_ && now_us - last_rx_us_ > static_cast<uint64_t>(timeout_ms) * 1000u) {
    have_offset_ = false;
    counters_.timed_out++;
  }
  // A limit lowered after the offset arrived applies at once.
  const float limit = RF_.params_.get_param_float(PARAM_OFFSET_TAU_LIM);
  active_ = have_offset_ && RF_.state_manager_.state().armed && !RF_.state_manager_.state().failsafe;
  applied_roll_ = active_ ? clamp(roll_, limit) : 0.0f;
  applied_pitch_ = active_ ? clamp(pitch_, limit) : 0.0f;
}

} // namespace rosflight_firmware
