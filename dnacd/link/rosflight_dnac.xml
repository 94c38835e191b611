<?xml version="1.0"?>
<!--
  dnacd's extension of ROSflight's MAVLink 1 dialect (the offset contract,
  docs in sim_link/rosflight/README.md). Only the new messages live here:
  upstream's rosflight.xml is included unchanged; build.sh copies it from the
  upstream checkout next to this file in the build copy before running mavgen.
  Ids 200-203 are free in rosflight.xml (it uses 0, 20-23, 31, 65, 111,
  180-199, 251-253). Torques are normalized like ROSflight's controller
  output (Controller::Output u[3..5], the mixer's input).
-->
<mavlink>
    <include>rosflight.xml</include>
    <enums>
        <enum name="DNAC_TARGET_MODE">
            <description>How the attitude controller interprets the target (same values as ROSFLIGHT_STATUS.control_mode).</description>
            <entry value="0" name="DNAC_TARGET_MODE_PASS_THROUGH"><description>Torques passed through (no attitude loop)</description></entry>
            <entry value="1" name="DNAC_TARGET_MODE_RATES"><description>roll, pitch are rates (rad/s)</description></entry>
            <entry value="2" name="DNAC_TARGET_MODE_ANGLES"><description>roll, pitch are angles (rad)</description></entry>
        </enum>
    </enums>
    <messages>
        <message id="200" name="TORQUE_OFFSET">
            <description>Companion to FCU: roll/pitch torque added to the attitude PID output before the mixer. Clamped to OFFSET_TAU_LIM; dropped to zero OFFSET_TIMEOUT ms after the last accepted one.</description>
            <field type="uint64_t" name="time_usec">FCU time (us) of the attitude sample this offset answers (echo TORQUE_REPORT.time_usec)</field>
            <field type="uint8_t" name="target_system">System ID</field>
            <field type="uint8_t" name="target_component">Component ID (0 or MAV_COMP_ID_ROSFLIGHT_FIRMWARE)</field>
            <field type="float" name="roll">Roll torque offset (normalized)</field>
            <field type="float" name="pitch">Pitch torque offset (normalized)</field>
        </message>
        <message id="201" name="ATTITUDE_TARGET_REPORT">
            <description>FCU to companion: the target the attitude controller tracked at this control step.</description>
            <field type="uint32_t" name="time_boot_ms">FCU time of the control step (ms)</field>
            <field type="float" name="roll">Roll target (rad if mode is ANGLES, rad/s if RATES, torque if PASS_THROUGH)</field>
            <field type="float" name="pitch">Pitch target (rad if mode is ANGLES, rad/s if RATES, torque if PASS_THROUGH)</field>
            <field type="float" name="yaw_rate">Yaw-rate target (rad/s; torque if PASS_THROUGH)</field>
            <field type="float" name="thrust">Throttle command (0..1) on the F axis</field>
            <field type="uint8_t" name="mode" enum="DNAC_TARGET_MODE">Target mode</field>
        </message>
        <message id="202" name="TORQUE_REPORT">
            <description>FCU to companion: torque applied at this control step (sent right after ATTITUDE_QUATERNION of the same IMU sample).</description>
            <field type="uint64_t" name="time_usec">FCU time (us) of the IMU sample the control step used</field>
            <field type="float" name="roll">Total roll torque to the mixer (PID + feed-forward + offset), normalized</field>
            <field type="float" name="pitch">Total pitch torque to the mixer, normalized</field>
            <field type="float" name="yaw">Total yaw torque to the mixer, normalized</field>
            <field type="float" name="offset_roll">Roll offset part of the total (after clamp and timeout)</field>
            <field type="float" name="offset_pitch">Pitch offset part of the total (after clamp and timeout)</field>
            <field type="float" name="thrust">Thrust to the mixer, positive up (-u[2] of the controller output, normalized unless USE_MOTOR_PARAM)</field>
        </message>
        <message id="203" name="OFFSET_STATUS">
            <description>FCU to companion: torque-offset counters since boot (10 Hz, with ROSFLIGHT_STATUS).</description>
            <field type="uint64_t" name="last_time_usec">time_usec of the last accepted TORQUE_OFFSET</field>
            <field type="uint32_t" name="accepted">TORQUE_OFFSET messages accepted</field>
            <field type="uint32_t" name="clamped">Accepted messages with roll or pitch beyond OFFSET_TAU_LIM</field>
            <field type="uint32_t" name="timed_out">Times the offset dropped to zero after OFFSET_TIMEOUT</field>
            <field type="uint32_t" name="rejected">Messages rejected (other target, or not finite)</field>
            <field type="uint8_t" name="active">1 while a fresh offset is being applied</field>
        </message>
    </messages>
</mavlink>
