"""ArduPlane GUIDED's speed/height loop for the slew targets (43000 / 43001): a small TECS; pure (``now`` in s).

What ArduPlane does with MAV_CMD_GUIDED_CHANGE_SPEED / _ALTITUDE: the command only stores a target and a rate
(:class:`sitl.attitude_inputs.ArduPlaneSlew`). Each loop the demand moves toward the target at that rate
(``Plane::calc_airspeed_errors``: the airspeed demand by at most ``target_airspeed_accel · dt``;
``ModeGuided::update_target_altitude``: the altitude demand by at most ``target_alt_rate · dt``), and TECS
(``libraries/AP_TECS/AP_TECS.cpp``) flies the two demands: **throttle** controls the total specific energy
``STE = g h + ½ V²``, **pitch** the balance ``SEB = (2 − w) g h − w ½ V²`` (w = ``TECS_SPDWEIGHT``).

This class is that loop for one vehicle, on the state of the realistic airframe
(:class:`mavform.plant.airframe.PointMassAirframe`), giving the airframe pitch and throttle targets:

* demands: the airspeed demand slews toward the target (the command's slew, m/s²), and TECS limits its rate to
  ``0.5 · STEdot_max / V`` … ``0.5 · STEdot_min / V`` (``_update_speed_demand``), with
  ``STEdot_max = TECS_CLMB_MAX · g``, ``STEdot_min = −TECS_SINK_MIN · g``; the height demand slews toward the
  target at the command's climb rate, limited to ``TECS_CLMB_MAX`` up and ``TECS_SINK_MAX`` down. Their rates
  are the feed-forward ``SPEdot_dem = g ḣ_dem``, ``SKEdot_dem = V V̇_dem``;
* throttle: the energy rate ``Ė = clip(STEdot_dem, STEdot_min, STEdot_max) + (STE_err + THR_DAMP ·
  STEdot_err)/TIME_CONST`` (ArduPilot's ``K_STE2Thr`` structure), turned into throttle through this airframe's
  polar, ``thr = (Ė/(V g) + D/(m g)) / (T/W)`` with the drag at the current bank's load factor, plus the
  integrator (``INTEG_GAIN`` on the STE error); clipped to ``THR_MIN … THR_MAX`` and slewed by
  ``THR_SLEWRATE`` (%/s). ArduPilot feeds forward ``TRIM_THROTTLE`` plus ``RLL2THR`` for the turn and leaves
  the rest to its integrator: the polar here is a well-trimmed TECS (the approximation of this model);
* pitch: the flight-path demand ``γ = (SEBdot_dem + w Ė_dem)/(2 g V) + (SEB_err + PTCH_DAMP · SEBdot_err +
  ∫)/(g V TIME_CONST)`` (the feed-forward is the exact energy balance of a point mass, ``SEBdot = 2 g V γ −
  w Ė``; ArduPilot's ``gainInv = V · TIME_CONST · g`` is kept on the error terms); its change is limited to
  ``TECS_VERT_ACC / V`` rad/s and it is clipped to ``PTCH_LIM_MIN_DEG`` (``TECS_PITCH_MIN`` 0 → that) …
  ``TECS_PITCH_MAX``. The body pitch sent to the airframe adds the angle of attack of the lift the current
  bank needs (``α cos φ``, the airframe's lift curve): the pitch controller's turn compensation
  (``PTCH2SRV_RLL``) and the trim that ArduPilot's integrator finds.

Left out: the TECS complementary filters (``HGT_OMEGA``, ``SPD_OMEGA``: the SITL state is exact), the height
demand's low-pass (``TECS_HDEM_TCONST``), underspeed / bad-descent protection, ``PTCH_FF_K`` (0 by default).
Defaults: ``libraries/AP_TECS/AP_TECS.cpp`` ``var_info`` (TIME_CONST 5, THR_DAMP 0.5, INTEG_GAIN 0.3 — 0.1
on older builds —, PTCH_DAMP 0.3, CLMB_MAX 5, SINK_MIN 2, SINK_MAX 5, VERT_ACC 7, SPDWEIGHT 1, PITCH_MAX 15),
ArduPlane ``Parameters.cpp`` (THR_MIN 0, THR_MAX 100, THR_SLEWRATE 100 %/s, PTCH_LIM_MIN_DEG −25).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavform.frames import G_MPS2


@dataclass(frozen=True)
class TecsParams:
    """AP_TECS / ArduPlane defaults (module docstring)."""

    time_const_s: float = 5.0          # TECS_TIME_CONST
    thr_damp: float = 0.5              # TECS_THR_DAMP
    integ_gain: float = 0.3            # TECS_INTEG_GAIN
    ptch_damp: float = 0.3             # TECS_PTCH_DAMP
    climb_max_mps: float = 5.0         # TECS_CLMB_MAX
    sink_min_mps: float = 6.0          # TECS_SINK_MIN, tuned: this airframe's idle sink at 16 m/s (default 2)
    sink_max_mps: float = 5.0          # TECS_SINK_MAX
    vert_acc_mps2: float = 7.0         # TECS_VERT_ACC
    spd_weight: float = 1.0            # TECS_SPDWEIGHT
    pitch_max_deg: float = 15.0        # TECS_PITCH_MAX
    pitch_min_deg: float = -25.0       # TECS_PITCH_MIN 0 → PTCH_LIM_MIN_DEG
    throttle_min: float = 0.0          # THR_MIN / 100
    throttle_max: float = 1.0          # THR_MAX / 100
    throttle_slew_per_s: float = 1.0   # THR_SLEWRATE 100 %/s


class SlewTecs:
    """One vehicle's guided speed/height loop (module docstring). ``airframe`` carries the polar
    (:class:`mavform.plant.airframe.AirframeParams`)."""

    def __init__(self, airframe, params: TecsParams = TecsParams()):
        self.af, self.p = airframe, params
        # the per-call constants of the parameters: the energy-rate limits, throttle's gain, the pitch limits
        self._ste_min, self._ste_max = -params.sink_min_mps * G_MPS2, params.climb_max_mps * G_MPS2
        self._k_thr = 1.0 / (params.time_const_s * (self._ste_max - self._ste_min))
        self._pitch_lo, self._pitch_hi = math.radians(params.pitch_min_deg), math.radians(params.pitch_max_deg)
        self.reset()

    def reset(self) -> None:
        """Forget the demands (they restart from the state at the next :meth:`update`)."""
        self.last_s = None
        self.v_dem = self.h_dem = math.nan
        self.v_hold = self.h_hold = math.nan     # the target of an axis without a command: held at engagement
        self.v_last = math.nan
        self.gamma_dem = 0.0
        self.integ_thr = self.integ_seb = 0.0
        self.throttle = math.nan

    def update(self, now: float, target_v: float, slew_v: float, target_h: float, rate_h: float,
               airspeed: float, height: float, climb: float, roll: float) -> tuple[float, float]:
        """(body pitch rad, throttle 0..1) at ``now`` toward the targets (NaN: none sent yet, the value at
        engagement is held), from the state: airspeed m/s, height m (up), climb m/s (up), roll rad."""
        p, af, g = self.p, self.af, G_MPS2
        v = max(airspeed, 3.0)
        if self.last_s is None:
            self.v_dem, self.h_dem, self.v_hold, self.h_hold = airspeed, height, airspeed, height
            dt = 0.0
            self.v_last = airspeed
            self.gamma_dem = math.asin(min(max(climb / v, -1.0), 1.0))
        else:
            dt = max(now - self.last_s, 0.0)
        self.last_s = now
        tv = self.v_hold if math.isnan(target_v) else target_v
        th = self.h_hold if math.isnan(target_h) else target_h
        # the demands: guided slews, then TECS's rate limits
        rate_max = min(slew_v, 0.5 * p.climb_max_mps * g / v)
        rate_min = -min(slew_v, 0.5 * p.sink_min_mps * g / v)
        vdot_dem = 0.0 if dt == 0.0 else min(max((tv - self.v_dem) / dt, rate_min), rate_max)
        hdot_dem = 0.0 if dt == 0.0 else min(max((th - self.h_dem) / dt, -min(rate_h, p.sink_max_mps)),
                                             min(rate_h, p.climb_max_mps))
        self.v_dem += vdot_dem * dt
        self.h_dem += hdot_dem * dt
        vdot = 0.0 if dt == 0.0 else (airspeed - self.v_last) / dt
        self.v_last = airspeed
        # energies (per unit mass)
        spe_err, ske_err = g * (self.h_dem - height), 0.5 * (self.v_dem ** 2 - airspeed ** 2)
        spedot_dem, skedot_dem = g * hdot_dem, self.v_dem * vdot_dem
        spedot_err, skedot_err = spedot_dem - g * climb, skedot_dem - airspeed * vdot
        w = p.spd_weight
        ste_min, ste_max = self._ste_min, self._ste_max
        stedot_dem = min(max(spedot_dem + skedot_dem, ste_min), ste_max)
        ste_err = spe_err + ske_err
        edot = stedot_dem + (ste_err + p.thr_damp * (spedot_err + skedot_err)) / p.time_const_s
        # throttle through the airframe's polar at the current bank's load factor
        cos_r = max(math.cos(roll), 0.2)
        qs = 0.5 * af.air_density_kgpm3 * v * v * af.wing_area_m2
        cl = min(max(af.mass_kg * g / (cos_r * qs), af.cl_min), af.cl_max)
        drag_w = qs * (af.cd0 + af.k_induced * cl * cl) / (af.mass_kg * g)
        self.integ_thr = min(max(self.integ_thr + ste_err * p.integ_gain * dt * self._k_thr, -0.3), 0.3)
        thr = (edot / (v * g) + drag_w) / af.thrust_to_weight + self.integ_thr
        thr = min(max(thr, p.throttle_min), p.throttle_max)
        if not math.isnan(self.throttle):
            step = p.throttle_slew_per_s * dt
            thr = min(max(thr, self.throttle - step), self.throttle + step)
        self.throttle = thr
        # pitch: the flight path for the energy balance, then the angle of attack of the bank's lift
        seb_err = (2.0 - w) * spe_err - w * ske_err
        sebdot_dem = (2.0 - w) * spedot_dem - w * skedot_dem
        sebdot_err = (2.0 - w) * spedot_err - w * skedot_err
        gain_inv = v * p.time_const_s * g
        self.integ_seb = min(max(self.integ_seb + seb_err * p.integ_gain * dt, -0.1 * gain_inv), 0.1 * gain_inv)
        gamma = ((sebdot_dem + w * stedot_dem) / (2.0 * g * v)
                 + (seb_err + p.ptch_damp * sebdot_err + self.integ_seb) / gain_inv)
        lo, hi = self._pitch_lo, self._pitch_hi
        gamma = min(max(gamma, lo), hi)
        if dt > 0.0:
            step = p.vert_acc_mps2 / v * dt
            gamma = min(max(gamma, self.gamma_dem - step), self.gamma_dem + step)
        self.gamma_dem = gamma
        alpha = (cl - af.cl0) / af.cl_alpha_per_rad
        return min(max(gamma + alpha * cos_r, lo), hi), thr
