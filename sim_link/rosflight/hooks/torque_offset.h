// dnacd's torque-offset hook for ROSflight (the "offset contract", see
// sim_link/rosflight/README.md). Project code, not upstream's: build.sh copies
// this file into the build copy's include/ and the patch wires it in.
//
// The companion (dnacd) sends TORQUE_OFFSET {time_usec, roll, pitch}. The
// controller adds the offset to the attitude PID's roll/pitch output, before
// the mixer, clamped to +-OFFSET_TAU_LIM, and drops it to zero when no offset
// was accepted within OFFSET_TIMEOUT ms (FCU clock), or while disarmed or in
// failsafe.
#ifndef ROSFLIGHT_FIRMWARE_TORQUE_OFFSET_H
#define ROSFLIGHT_FIRMWARE_TORQUE_OFFSET_H

#include <cstdint>

namespace rosflight_firmware
{
class ROSflight;

class TorqueOffset
{
public:
  struct Counters
  {
    uint32_t accepted = 0;
    uint32_t clamped = 0;
    uint32_t timed_out = 0;
    uint32_t rejected = 0;
  };

  explicit TorqueOffset(ROSflight & rf);

  void init();

  // A TORQUE_OFFSET arrived for this system (target checked by the caller).
  // Returns false (and counts it rejected) if a value is not finite.
  bool receive(uint64_t time_usec, float roll, float pitch, uint64_t now_us);
  // A TORQUE_OFFSET for another system/component, or malformed.
  void reject() { counters_.rejected++; }

  // Called once per control step, before the offset is read: applies the
  // timeout and the armed/failsafe gate. now_us is the FCU clock.
  void update(uint64_t now_us);

  // The offset applied at this control step (clamped; zero when stale).
  float roll() const { return applied_roll_; }
  float pitch() const { return applied_pitch_; }
  bool active() const { return active_; }

  const Counters & counters() const { return counters_; }
  uint64_t last_time_usec() const { return last_time_usec_; }

  static float clamp(float value, float limit);

private:
  ROSflight & RF_;
  Counters counters_;

  bool have_offset_ = false; // an accepted offset that has not timed out
  bool active_ = false;
  uint64_t last_rx_us_ = 0;     // FCU clock when the last offset was accepted
  uint64_t last_time_usec_ = 0; // its echoed time_usec
  float roll_ = 0.0f;           // last accepted, clamped
  float pitch_ = 0.0f;
  float applied_roll_ = 0.0f;
  float applied_pitch_ = 0.0f;
};

} // namespace rosflight_firmware

#endif // ROSFLIGHT_FIRMWARE_TORQUE_OFFSET_H
