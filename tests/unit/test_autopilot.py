"""sitl.autopilot: the mode machine as a table."""

from __future__ import annotations

import pytest

from mavform.link.codec import mavlink
from mavform.link.modes import PX4_MODES, px4_custom_mode
from sitl.autopilot import (
    CUSTOM_MODE, FORCE_DISARM_MAGIC, TABLE, Autopilot, Event, Guards, Mode, Result, mode_from_custom_mode, mode_from_px4,
)

READY = Guards(offboard_ready=True)


def test_defaults_leader_mission_follower_posctl_disarmed():
    leader, follower = Autopilot(has_mission=True), Autopilot(has_mission=False)
    assert (leader.armed, leader.mode) == (False, Mode.MISSION)
    assert (follower.armed, follower.mode) == (False, Mode.POSCTL)
    assert follower.system_status == mavlink.MAV_STATE_STANDBY
    assert follower.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not follower.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_every_event_has_a_rule():
    assert set(TABLE) == set(Event)


def test_custom_mode_table_is_px4():
    assert CUSTOM_MODE == {Mode.POSCTL: px4_custom_mode(3), Mode.MISSION: px4_custom_mode(4, 4),
                           Mode.LOITER: px4_custom_mode(4, 3), Mode.OFFBOARD: px4_custom_mode(6),
                           Mode.RTL: px4_custom_mode(4, 5)}
    for mode, cm in CUSTOM_MODE.items():
        assert mode_from_custom_mode(cm) is mode
    assert mode_from_px4(4, 0) is Mode.MISSION
    assert mode_from_px4(1, 0) is None and mode_from_px4(4, 6) is None      # MANUAL, AUTO.LAND
    assert mode_from_px4(4, 5) is Mode.RTL


def test_modes_are_the_link_mode_table():
    assert [m.value for m in Mode] == list(PX4_MODES)


def test_offboard_needs_the_stream():
    ap = Autopilot(has_mission=False)
    assert ap.request_mode(Mode.OFFBOARD).result is Result.TEMPORARILY_REJECTED
    assert ap.mode is Mode.POSCTL
    out = ap.request_mode(Mode.OFFBOARD, READY)
    assert out.result is Result.ACCEPTED and out.changed and ap.mode is Mode.OFFBOARD


def test_arming_in_offboard_needs_the_stream():
    ap = Autopilot(has_mission=False)
    ap.request_mode(Mode.OFFBOARD, READY)
    assert ap.handle(Event.ARM).result is Result.TEMPORARILY_REJECTED and not ap.armed
    assert ap.handle(Event.ARM, READY).result is Result.ACCEPTED and ap.armed
    assert ap.system_status == mavlink.MAV_STATE_ACTIVE
    assert ap.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_mission_only_for_the_leader():
    assert Autopilot(has_mission=False).request_mode(Mode.MISSION).result is Result.DENIED
    assert Autopilot(has_mission=True).request_mode(Mode.MISSION).result is Result.ACCEPTED


def test_setpoint_loss_failsafe_and_recovery():
    ap = Autopilot(has_mission=False)
    assert ap.handle(Event.SETPOINT_LOSS).result is Result.IGNORED        # not in OFFBOARD
    ap.request_mode(Mode.OFFBOARD, READY)
    ap.handle(Event.ARM, READY)
    out = ap.handle(Event.SETPOINT_LOSS)
    assert out.changed and ap.mode is Mode.LOITER and ap.failsafe
    assert ap.system_status == mavlink.MAV_STATE_CRITICAL
    ap.request_mode(Mode.OFFBOARD, READY)
    assert not ap.failsafe and ap.system_status == mavlink.MAV_STATE_ACTIVE


@pytest.mark.parametrize("event", [Event.ARM, Event.DISARM])
def test_idempotent_arming(event):
    ap = Autopilot(has_mission=True)
    if event is Event.DISARM:
        assert ap.handle(event).changed is False
    else:
        ap.handle(event)
        assert ap.handle(event).changed is False and ap.armed


def test_disarm_in_flight_only_with_the_force_code():
    ap = Autopilot(has_mission=False)
    ap.handle(Event.ARM)
    out = ap.handle(Event.DISARM, Guards(in_flight=True))
    assert out.result is Result.DENIED and ap.armed and str(FORCE_DISARM_MAGIC) in out.reason
    assert ap.handle(Event.DISARM, Guards(in_flight=True, forced=True)).changed and not ap.armed
    ap.handle(Event.ARM)
    assert ap.handle(Event.DISARM, Guards(in_flight=False)).changed and not ap.armed    # on the rail
