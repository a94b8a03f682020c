"""The ``px4-attitude`` output: SET_ATTITUDE_TARGET to PX4 fixed-wing in OFFBOARD. Pure.

Wire contract (PX4 ``src/modules/mavlink/mavlink_receiver.cpp``, ``handle_message_set_attitude_target``):

* ``type_mask`` 7 = body roll, pitch and yaw rates ignored (ATTITUDE_TARGET_TYPEMASK_BODY_*_RATE_IGNORE); the
  attitude bit (128) clear, so PX4 takes q: ``matrix::Eulerf euler{q}`` gives ``roll_body``, ``pitch_body``,
  ``yaw_body``; the throttle bit (64) clear and THRUST_BODY_SET (32) clear, so for MAV_TYPE_FIXED_WING
  ``fill_thrust`` puts ``thrust`` into ``thrust_body[0]`` (forward thrust, 0..1). It publishes
  ``offboard_control_mode`` with ``attitude = true`` and, in OFFBOARD, the attitude setpoint.
* q = (w, x, y, z), NED → body FRD, from roll, pitch and yaw = the current air-relative heading: the FW
  attitude
  controller (``FixedwingAttitudeControl``) drops the yaw error (turn coordination), so the yaw in q is inert,
  but a heading that is the vehicle's own keeps any consumer of q honest.
* thrust = throttle ∈ [FW_THR_MIN, FW_THR_MAX] = [0, 1] by default.
* rate: PX4 needs the offboard stream at ≥ 2 Hz and fails safe after ``COM_OF_LOSS_T`` (1.0 s): this output
  sends every follower at every call (50 Hz); ``interval_ms`` may lower it to no less than 2 Hz (≤ 500 ms).
* TECS and NPFG are bypassed in offboard attitude control, so the sender runs its own speed/height loop
  (:mod:`mavform.adapters.energy`) on top of the mapping's energy-rate feed-forward.

Limits (the profile): ``FW_R_LIM`` 50°, ``FW_P_LIM_MAX`` 30°, ``FW_P_LIM_MIN`` −30°, ``FW_THR_MAX`` 1 (PX4
defaults, ``fw_pos_control`` / ``fw_att_control`` params).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from mavform.adapters.attitude_output import AttitudeOutput

#: body roll, pitch and yaw rates ignored; attitude and throttle used
PX4_TYPE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
assert PX4_TYPE_MASK == 7
#: COM_OF_LOSS_T default (s) and the stream rate offboard needs (Hz)
COM_OF_LOSS_T_S = 1.0
OFFBOARD_MIN_RATE_HZ = 2.0


class Px4AttitudeAdapter(AttitudeOutput):
    name = "px4-attitude"
    type_mask = PX4_TYPE_MASK
    max_interval_ms = int(1000 / OFFBOARD_MIN_RATE_HZ)
