"""A realistic fixed-wing airframe beside the ideal point mass of :mod:`mavform.plant.physics` (issue 11).

Pure (no clock, no I/O), vectorised over ``n`` vehicles. Everything here is NED (x north, y east, z down), SI
units, angles in radians; the wind is the air mass's velocity (m/s, NED), not the paper's acceleration d.

The interface every airframe model implements (this point mass with attitude loops, and a JSBSim airframe) is
the :class:`Airframe` protocol below: attitude and throttle in, NED position/velocity, attitude, airspeed and
event counters out, plus one fault hook. The SITL vehicle and the offline loop call only these members.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

import numpy as np

from mavform.adapters.attitude import AttitudeProfile, _rows, accel_to_attitude, flight_path_axes
from mavform.frames import G_MPS2


@runtime_checkable
class Airframe(Protocol):
    """What the SITL and the offline loop need from an airframe model; vectorised over ``n`` vehicles.

    Inputs (per step, arrays of shape (n,) unless said):

    * ``roll_cmd`` — commanded bank angle φ_c, rad, right wing down positive (the autopilot's attitude
      target);
    * ``pitch_cmd`` — commanded pitch angle θ_c, rad, nose up positive;
    * ``throttle`` — 0..1, the fraction of the maximum thrust;
    * ``dt`` — the step, s (the caller's fixed step; the model may sub-step internally);
    * ``wind_ned`` — (n, 3), the air mass's velocity, m/s, NED.

    The model applies its own limits (bank, pitch, rate, throttle) to the commands; it never raises on a
    command outside them, it clamps it (and counts what must never happen: stalls and over-banks).

    Outputs: ``position_ned``, ``velocity_ned`` (n, 3) — inertial (ground) position from the origin and
    velocity, m, m/s, NED; ``roll``, ``pitch``, ``yaw`` (n,) — Euler angles of the body (ZYX, rad; yaw from
    north toward east in (−π, π]); ``airspeed`` (n,) — true airspeed, m/s; ``throttle`` (n,) — the throttle in
    force after limits, 0..1.

    Counters (n,) ints, monotone, never reset by the model: ``stall_events`` — entries into a stall (airspeed
    below the stall speed at the current load factor, or angle of attack above the stall angle);
    ``overbank_events`` — entries into a bank beyond the airframe's structural / autopilot bank limit plus a
    margin (the commands are clamped, so this only happens through faults or gusts).

    Faults (:meth:`set_faults`, arrays (n,), taking effect at the next step; the names say the convention):
    ``thrust_loss`` ∈ [0, 1], 0 healthy — the fraction of the thrust lost (thrust = (1 − thrust_loss) ·
    throttle · T_max); ``roll_effectiveness`` / ``pitch_effectiveness`` ∈ [0, 1], **1 healthy** — loss of
    effectiveness of the attitude loops: the achieved attitude rate is the effectiveness times the healthy
    loop's (a slower loop, not a biased one; 0 freezes the axis). The paper's additive acceleration fault u_a
    (4) stays with the caller: it is an acceleration, add it with ``extra_accel_ned``
    where the model offers it (:class:`PointMassAirframe.step`), or as a force in JSBSim.
    """

    @property
    def n(self) -> int: ...

    def step(self, roll_cmd: np.ndarray, pitch_cmd: np.ndarray, throttle: np.ndarray, dt: float,
             wind_ned: np.ndarray) -> None: ...

    @property
    def position_ned(self) -> np.ndarray: ...

    @property
    def velocity_ned(self) -> np.ndarray: ...

    @property
    def roll(self) -> np.ndarray: ...

    @property
    def pitch(self) -> np.ndarray: ...

    @property
    def yaw(self) -> np.ndarray: ...

    @property
    def airspeed(self) -> np.ndarray: ...

    @property
    def throttle(self) -> np.ndarray: ...

    @property
    def stall_events(self) -> np.ndarray: ...

    @property
    def overbank_events(self) -> np.ndarray: ...

    def set_faults(self, thrust_loss: np.ndarray, roll_effectiveness: np.ndarray,
                   pitch_effectiveness: np.ndarray) -> None: ...


# ----------------------------------------------------------------------------------------------------------
# the realistic point mass with attitude loops

_G_NED = np.array([0.0, 0.0, G_MPS2])


@dataclass(frozen=True)
class AirframeParams:
    """A small fixed-wing UAV: the ArduPilot SITL default plane (``libraries/SITL/SIM_Plane.h/.cpp``:
    Skywalker 2013 coefficients from last_letter, 2 kg) with PX4's fixed-wing attitude-loop defaults
    (``src/modules/fw_att_control/fw_att_control_params.c``, ``fw_pos_control`` params). Each value's source
    is in ``docs/autopilots.md``; "assumed" marks a value chosen here because the source has none usable.

    It flies 10–30 m/s: stall 7.7 m/s at 1 g (9.2 m/s at the 45° bank's 1.41 g), level top speed ≈ 32 m/s at
    full throttle, trim throttle 0.40 at 20 m/s, 0.23 at 15 m/s.
    """

    mass_kg: float = 2.0                            # SIM_Plane: mass = 2.0
    wing_area_m2: float = 0.45                      # SIM_Plane coefficient.s
    span_m: float = 1.88                            # coefficient.b
    cl0: float = 0.56                               # coefficient.c_lift_0
    cl_alpha_per_rad: float = 6.9                   # coefficient.c_lift_a
    oswald: float = 0.9                             # coefficient.oswald
    cd0: float = 0.1                                # coefficient.c_drag_p (current upstream value)
    cl_max: float = 1.2                             # assumed (foam wing); SIM_Plane's sigmoid stall is at 27°
    cl_min: float = -0.6                            # assumed
    thrust_to_weight: float = 1.0 / 0.7             # SIM_Plane: thrust_scale = m g / hover_throttle, 0.7
    air_density_kgpm3: float = 1.225                # SIM_Plane air_density (ISA sea level)
    roll_tc_s: float = 0.4                          # PX4 FW_R_TC default
    pitch_tc_s: float = 0.4                         # PX4 FW_P_TC default
    roll_rate_max_radps: float = np.deg2rad(70.0)   # PX4 FW_R_RMAX default
    pitch_rate_max_radps: float = np.deg2rad(60.0)  # PX4 FW_P_RMAX_POS / _NEG defaults
    bank_limit_rad: float = np.deg2rad(50.0)        # PX4 FW_R_LIM default (ArduPlane ROLL_LIMIT_DEG 45)
    pitch_min_rad: float = np.deg2rad(-30.0)        # PX4 FW_P_LIM_MIN default
    pitch_max_rad: float = np.deg2rad(30.0)         # PX4 FW_P_LIM_MAX default
    overbank_rad: float = np.deg2rad(60.0)          # assumed: bank limit + 10° counts as an over-bank
    airspeed_max_mps: float = 30.0                  # assumed V_NE (≈ level top speed)
    throttle_min: float = 0.0                       # FW_THR_MIN
    throttle_max: float = 1.0                       # FW_THR_MAX
    load_factor_max: float = 2.5                    # assumed structural/handling limit of the accel mode
    substep_s: float = 0.01                         # integration step (RK2 in v; the loops are exact)

    @property
    def wing_loading_npm2(self) -> float:
        return self.mass_kg * G_MPS2 / self.wing_area_m2

    @property
    def k_induced(self) -> float:
        return 1.0 / (np.pi * self.oswald * self.span_m ** 2 / self.wing_area_m2)

    @property
    def alpha_stall_rad(self) -> float:
        return (self.cl_max - self.cl0) / self.cl_alpha_per_rad

    def stall_speed_mps(self, n=1.0):
        return np.sqrt(2.0 * np.asarray(n, dtype=float) * self.wing_loading_npm2
                       / (self.air_density_kgpm3 * self.cl_max))

    def attitude_profile(self, **overrides) -> AttitudeProfile:
        """The mapping's profile with this airframe's limits and exact aerodynamics (``overrides`` replace
        fields, e.g. ArduPlane's ``bank_limit_rad=np.deg2rad(45)``)."""
        prof = AttitudeProfile(
            bank_limit_rad=self.bank_limit_rad, pitch_min_rad=self.pitch_min_rad,
            pitch_max_rad=self.pitch_max_rad, load_factor_max=self.load_factor_max,
            throttle_min=self.throttle_min, throttle_max=self.throttle_max,
            thrust_to_weight=self.thrust_to_weight, wing_loading_npm2=self.wing_loading_npm2,
            air_density_kgpm3=self.air_density_kgpm3, cl0=self.cl0, cl_alpha_per_rad=self.cl_alpha_per_rad,
            cl_max=self.cl_max, cd0=self.cd0, k_induced=self.k_induced, pitch_lead_s=self.pitch_tc_s)
        return replace(prof, **overrides) if overrides else prof


def _vec(x, n: int, name: str, default: float | None = None) -> np.ndarray:
    if x is None:
        return np.full(n, default, dtype=float)
    x = np.broadcast_to(np.asarray(x, dtype=float), (n,))
    return x


def _mat(x, n: int, name: str) -> np.ndarray:
    """(n, 3) rows of ``x`` (one row broadcast; None: zeros), as the mapping's :func:`_rows`."""
    return np.zeros((n, 3)) if x is None else _rows(x, n, name)


class PointMassAirframe:
    """A 3-DOF point mass with first-order, rate-limited roll and pitch loops, thrust and a drag polar.

    Implements :class:`Airframe`. Per substep ``h`` (``params.substep_s``), with commands held:

    * attitude loops: ``φ += clip((φ_c − φ)(1 − e^{−ε_r h/τ_r}), ±ε_r p_max h)`` (same for θ), commands
      first clamped to the bank / pitch limits; ε the loop effectiveness (1 healthy, :meth:`set_faults`);
    * coordinated flight (no sideslip, yaw = air-relative course): α = (θ − γ)/cos φ (inverse of the mapping's
      θ = γ + α cos φ), C_L = C_L0 + C_Lα α clipped to [C_Lmin, C_Lmax] (the stall: lift stops growing);
    * forces: lift ``q S C_L`` along ``l̂ = −cos φ ẑ_n + sin φ ŷ``, drag ``q S (C_D0 + k C_L²)`` and thrust
      ``(1 − thrust_loss) · throttle · T_max`` along the air velocity x̂;
      ``v̇ = (T − D)/m x̂ + L/m l̂ + g + extra_accel``; midpoint (RK2) in v, trapezoid in position.

    Events (rising edges per substep, counted (n,)): a stall is α > α_stall or V_a < V_s(1 g); an over-bank is
    |φ| > ``overbank_rad``; an over-speed is V_a > ``airspeed_max_mps``. Deterministic (no randomness).
    """

    def __init__(self, position_ned, velocity_ned, params: AirframeParams = AirframeParams(), wind_ned=None,
                 roll=None, pitch=None, throttle=None, accel_ned=None):
        self.params = params
        self._p = np.array(position_ned, dtype=float, ndmin=2)
        n = self._p.shape[0]
        self._v = _mat(velocity_ned, n, "velocity_ned").copy()
        self._wind = _mat(wind_ned, n, "wind_ned").copy()
        prof = params.attitude_profile()
        trim = accel_to_attitude(_mat(accel_ned, n, "accel_ned"), self._v, prof, self._wind)
        self._roll = (trim.roll if roll is None else _vec(roll, n, "roll")).copy()
        self._pitch = (trim.pitch if pitch is None else _vec(pitch, n, "pitch")).copy()
        self._thr = (trim.throttle if throttle is None else _vec(throttle, n, "throttle")).copy()
        self._thrust_loss = np.zeros(n)
        self._eff_roll = np.ones(n)
        self._eff_pitch = np.ones(n)
        self._stall = np.zeros(n, dtype=np.int64)
        self._overbank = np.zeros(n, dtype=np.int64)
        self._overspeed = np.zeros(n, dtype=np.int64)
        self._alpha = np.zeros(n)
        self._was_stalled, self._was_overbank, self._was_overspeed = self._flags()
        self._profile = prof
        self.t_s = 0.0

    # -- the protocol's read side --------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self._p.shape[0]

    @property
    def position_ned(self) -> np.ndarray:
        return self._p

    @property
    def velocity_ned(self) -> np.ndarray:
        return self._v

    @property
    def roll(self) -> np.ndarray:
        return self._roll

    @property
    def pitch(self) -> np.ndarray:
        return self._pitch

    @property
    def yaw(self) -> np.ndarray:
        va = self._v - self._wind
        return np.arctan2(va[:, 1], va[:, 0])

    @property
    def airspeed(self) -> np.ndarray:
        return np.linalg.norm(self._v - self._wind, axis=1)

    @property
    def throttle(self) -> np.ndarray:
        return self._thr

    @property
    def alpha(self) -> np.ndarray:
        """Angle of attack of the last substep, rad (n,)."""
        return self._alpha

    @property
    def stall_events(self) -> np.ndarray:
        return self._stall

    @property
    def overbank_events(self) -> np.ndarray:
        return self._overbank

    @property
    def overspeed_events(self) -> np.ndarray:
        return self._overspeed

    def set_faults(self, thrust_loss, roll_effectiveness, pitch_effectiveness) -> None:
        """Loss of thrust (0 healthy) and attitude-loop effectiveness (1 healthy), each (n,) in [0, 1]."""
        n = self.n
        values = [_vec(x, n, name) for x, name in ((thrust_loss, "thrust_loss"),
                                                   (roll_effectiveness, "roll_effectiveness"),
                                                   (pitch_effectiveness, "pitch_effectiveness"))]
        for x, name in zip(values, ("thrust_loss", "roll_effectiveness", "pitch_effectiveness")):
            if not (np.isfinite(x).all() and (x >= 0).all() and (x <= 1).all()):
                raise ValueError(f"{name}: expected values in [0, 1], got {x}")
        self._thrust_loss, self._eff_roll, self._eff_pitch = (x.copy() for x in values)

    # -- stepping --------------------------------------------------------------------------------------------
    def step(self, roll_cmd, pitch_cmd, throttle, dt: float, wind_ned=None, extra_accel_ned=None) -> None:
        """Advance ``dt`` s with the attitude/throttle commands held; ``extra_accel_ned`` (n, 3) an additive
        acceleration (the paper's u_a of (4) and its disturbance d), m/s², NED."""
        self._run(dt, wind_ned, extra_accel_ned, lambda: (roll_cmd, pitch_cmd, throttle))

    def step_accel(self, accel_ned, dt: float, wind_ned=None, extra_accel_ned=None,
                   profile: AttitudeProfile | None = None) -> None:
        """The "accel" mode: the vehicle's own inner loop maps the commanded inertial acceleration (n, 3),
        NED, gravity excluded, to roll/pitch/throttle with
        :func:`~mavform.adapters.attitude.accel_to_attitude` at every substep (its own state, its own
        aerodynamics unless ``profile`` is given), then flies them."""
        accel = _mat(accel_ned, self.n, "accel_ned")
        prof = self._profile if profile is None else profile

        def commands():
            c = accel_to_attitude(accel, self._v, prof, self._wind)
            return c.roll, c.pitch, c.throttle
        self._run(dt, wind_ned, extra_accel_ned, commands)

    def step_mixed(self, roll_cmd, pitch_cmd, throttle, accel_ned, dt: float, wind_ned=None,
                   extra_accel_ned=None, profile: AttitudeProfile | None = None) -> None:
        """Attitude targets where they are finite, the accel mode's mapping of ``accel_ned`` (n, 3) elsewhere,
        per axis and vehicle (the SITL: an autopilot flies the axes an external controller did not force with
        its own guidance, e.g. ArduPlane's L1/TECS beside a roll-only SET_ATTITUDE_TARGET)."""
        accel = _mat(accel_ned, self.n, "accel_ned")
        prof = self._profile if profile is None else profile
        forced = [np.broadcast_to(np.asarray(x, dtype=float), (self.n,)) for x in (roll_cmd, pitch_cmd, throttle)]
        given = [np.isfinite(x) for x in forced]
        if all(g.all() for g in given):
            self.step(*forced, dt, wind_ned, extra_accel_ned)
            return

        def commands():
            c = accel_to_attitude(accel, self._v, prof, self._wind)
            return tuple(np.where(g, x, own) for g, x, own in zip(given, forced, (c.roll, c.pitch, c.throttle)))
        self._run(dt, wind_ned, extra_accel_ned, commands)

    _STATE = ("_p", "_v", "_roll", "_pitch", "_thr", "_alpha", "_was_stalled", "_was_overbank", "_was_overspeed",
              "_stall", "_overbank", "_overspeed")

    def snapshot(self) -> tuple:
        """The dynamic state (copies), for :meth:`restore`."""
        return tuple(np.copy(getattr(self, k)) for k in self._STATE)

    def restore(self, snapshot: tuple, mask: np.ndarray) -> None:
        """Put the vehicles of ``mask`` (n,) bool back to ``snapshot`` (a vehicle held on the launch rail)."""
        for k, old in zip(self._STATE, snapshot):
            cur = np.array(getattr(self, k))
            cur[mask] = old[mask]
            setattr(self, k, cur)

    def _run(self, dt, wind_ned, extra_accel_ned, commands) -> None:
        n, prm = self.n, self.params
        if wind_ned is not None:
            self._wind = _mat(wind_ned, n, "wind_ned").copy()
        extra = _mat(extra_accel_ned, n, "extra_accel_ned")
        steps = max(1, int(np.ceil(dt / prm.substep_s - 1e-9)))
        h = dt / steps
        for _ in range(steps):
            roll_c, pitch_c, thr_c = (np.asarray(x, dtype=float) for x in commands())
            if not (np.isfinite(roll_c).all() and np.isfinite(pitch_c).all() and np.isfinite(thr_c).all()):
                raise ValueError("airframe commands: non-finite value")
            roll_c = np.clip(roll_c, -prm.bank_limit_rad, prm.bank_limit_rad)
            pitch_c = np.clip(pitch_c, prm.pitch_min_rad, prm.pitch_max_rad)
            self._thr = np.broadcast_to(np.clip(thr_c, prm.throttle_min, prm.throttle_max), (n,)).copy()
            self._roll = self._roll + _loop(roll_c - self._roll, h, prm.roll_tc_s, prm.roll_rate_max_radps,
                                            self._eff_roll)
            self._pitch = self._pitch + _loop(pitch_c - self._pitch, h, prm.pitch_tc_s,
                                              prm.pitch_rate_max_radps, self._eff_pitch)
            a1 = self._accel(self._v, extra)
            v_mid = self._v + 0.5 * h * a1
            a2 = self._accel(v_mid, extra)
            v_new = self._v + h * a2
            self._p = self._p + 0.5 * h * (self._v + v_new)
            self._v = v_new
            self.t_s += h
            self._count()

    def _accel(self, v: np.ndarray, extra: np.ndarray) -> np.ndarray:
        prm = self.params
        x_hat, y_hat, z_hat, speed = flight_path_axes(v, self._wind)
        gamma = np.arcsin(np.clip(-x_hat[:, 2], -1.0, 1.0))
        cos_r = np.maximum(np.cos(self._roll), 0.2)
        alpha = (self._pitch - gamma) / cos_r
        self._alpha = alpha
        cl = np.clip(prm.cl0 + prm.cl_alpha_per_rad * alpha, prm.cl_min, prm.cl_max)
        qs = 0.5 * prm.air_density_kgpm3 * speed * speed * prm.wing_area_m2
        lift = qs * cl
        drag = qs * (prm.cd0 + prm.k_induced * cl * cl)
        thrust = (1.0 - self._thrust_loss) * self._thr * prm.thrust_to_weight * prm.mass_kg * G_MPS2
        l_hat = -np.cos(self._roll)[:, None] * z_hat + np.sin(self._roll)[:, None] * y_hat
        return (((thrust - drag) / prm.mass_kg)[:, None] * x_hat + (lift / prm.mass_kg)[:, None] * l_hat
                + _G_NED + extra)

    def _flags(self):
        prm = self.params
        speed = self.airspeed
        stalled = (self._alpha > prm.alpha_stall_rad) | (speed < prm.stall_speed_mps(1.0))
        return stalled, np.abs(self._roll) > prm.overbank_rad, speed > prm.airspeed_max_mps

    def _count(self) -> None:
        stalled, overbank, overspeed = self._flags()
        self._stall += stalled & ~self._was_stalled
        self._overbank += overbank & ~self._was_overbank
        self._overspeed += overspeed & ~self._was_overspeed
        self._was_stalled, self._was_overbank, self._was_overspeed = stalled, overbank, overspeed


def _loop(error: np.ndarray, h: float, tc_s: float, rate_max: float, effectiveness: np.ndarray) -> np.ndarray:
    """One substep of a first-order loop with time constant ``tc_s`` and rate limit, its rate scaled by the
    effectiveness (exact for the unlimited first-order response)."""
    step = error * (1.0 - np.exp(-h * effectiveness / tc_s))
    limit = rate_max * effectiveness * h
    return np.clip(step, -limit, limit)
