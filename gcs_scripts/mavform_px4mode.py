"""MAVProxy module: make ``mode NAME`` work on PX4 vehicles (``module load mavform_px4mode``; ``mavproxy_fleet``
loads it).

MAVProxy's ``mode`` command looks the name up in ``master.mode_mapping()``, which for a PX4 HEARTBEAT is
pymavlink's ``mavutil.px4_map`` of (base_mode, main_mode, sub_mode) tuples, and passes the tuple to
``mavfile.set_mode``; ``set_mode_px4`` only unpacks a *name*, so the tuple reaches COMMAND_LONG's param1 and
MAVProxy prints ``ERROR in command ['LOITER']: required argument is not a float`` (MAVProxy 1.8.75 with pymavlink
2.4.50; ArduPilot vehicles are unaffected: their map holds plain mode numbers). This module unpacks the tuple,
so ``mode LOITER`` sends MAV_CMD_DO_SET_MODE (base_mode, main, sub) as PX4 expects. Nothing else changes.
"""

from MAVProxy.modules.lib import mp_module
from pymavlink import mavutil

_ORIGINAL = getattr(mavutil.mavfile.set_mode_px4, "_mavform_original", mavutil.mavfile.set_mode_px4)


def set_mode_px4(self, mode, custom_mode=0, custom_sub_mode=0):
    """``mavfile.set_mode_px4`` that also takes a ``px4_map`` tuple (base_mode, main_mode, sub_mode)."""
    if isinstance(mode, tuple) and len(mode) == 3:
        mode, custom_mode, custom_sub_mode = mode
    return _ORIGINAL(self, mode, custom_mode, custom_sub_mode)


set_mode_px4._mavform_original = _ORIGINAL


class Px4ModeFix(mp_module.MPModule):
    def __init__(self, mpstate):
        super().__init__(mpstate, "mavform_px4mode", "mode NAME for PX4 vehicles (px4_map tuples)")
        mavutil.mavfile.set_mode_px4 = set_mode_px4


def init(mpstate):
    return Px4ModeFix(mpstate)
