"""A fixed-wing attitude controller in the shape of PX4's (``FixedwingAttitudeControl`` and the ECL roll,
pitch and yaw controllers, ``src/modules/fw_att_control/ecl_*_controller.cpp``); pure numpy, vectorised over
``n``.

Theory of operation, per axis (PX4 parameter names in brackets), all at the physics rate:

1. **Attitude → Euler rate.** The setpoints are clamped to the limits: φ_c ∈ ±``roll_limit`` [FW_R_LIM],
   θ_c ∈ [``pitch_min``, ``pitch_max``] [FW_P_LIM_MIN/MAX]. Then φ̇_sp = (φ_c − φ)/τ_φ [FW_R_TC],
   θ̇_sp = (θ_c − θ)/τ_θ [FW_P_TC], each clamped to its maximum rate [FW_R_RMAX, FW_P_RMAX_POS/NEG]
   (``ECL_RollController::control_attitude``).
2. **Turn coordination.** ψ̇_sp = g tan φ̃ cos θ / max(V, V_min), φ̃ = φ clamped to ±80° and to ±|φ_c|
   (``ECL_YawController::control_attitude``: the yaw rate of a level turn with no side force).
3. **Euler rate → body rate** (the kinematic Jacobian, as ``control_euler_rate`` does):
   p_sp = φ̇_sp − sin θ ψ̇_sp;  q_sp = cos φ θ̇_sp + cos θ sin φ ψ̇_sp;
   r_sp = −sin φ θ̇_sp + cos φ cos θ ψ̇_sp.
4. **Rate loop** (``control_bodyrate``), with the airspeed scaler s = V_trim / max(V, V_min) [FW_AIRSPD_TRIM]:
   u = k_ff s ω_sp + k_p s² (ω_sp − ω) + I,  İ = k_i s² (ω_sp − ω), I clamped to ±I_max [FW_RR_IMAX …];
   the integrator only moves toward the centre while the unclamped output is beyond ±1 (anti-windup);
   the output is clamped to ±1 (a normalised surface).
5. **Throttle** passes through, clamped to [``throttle_min``, ``throttle_max``] [FW_THR_MIN/MAX]: the energy
   loop is the sender's (PX4 offboard with SET_ATTITUDE_TARGET bypasses TECS, issue 11).

Outputs are PX4's normalised torques (roll right, pitch up, yaw right positive); :meth:`surfaces` turns them
into the airframe's surface commands with the model's signs (JSBSim: +aileron rolls right, +elevator pitches
down, +rudder yaws left) around the trimmed surface positions.

Not copied from PX4: the limit-cycle detector (gain compression), the reference model, the wheel controller,
the body-rate feed-forward of the thrust vector; the yaw damper is the PI rate loop on r_sp, the
coordinated-turn rate.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from mavform.frames import G_MPS2

_DEG = np.pi / 180.0
#: PX4's ECL_YawController constrains the roll used in the coordinated-turn rate to ±80°
_COORDINATION_ROLL_MAX_RAD = 80.0 * _DEG


@dataclass(frozen=True)
class AttitudeGains:
    """Gains and limits of :class:`FwAttitudeLoop`; PX4's parameter in each comment, SI units, radians.

    Defaults are PX4's defaults (``fw_att_control_params.c``) but for the airspeeds and limits, which belong
    to an airframe; use :data:`MODEL_GAINS` for a tuned set.
    """

    roll_tc_s: float = 0.4                 # FW_R_TC
    pitch_tc_s: float = 0.4                # FW_P_TC
    roll_rate_p: float = 0.05              # FW_RR_P
    roll_rate_i: float = 0.1               # FW_RR_I
    roll_rate_ff: float = 0.5              # FW_RR_FF
    roll_rate_imax: float = 0.2            # FW_RR_IMAX
    pitch_rate_p: float = 0.08             # FW_PR_P
    pitch_rate_i: float = 0.1              # FW_PR_I
    pitch_rate_ff: float = 0.5             # FW_PR_FF
    pitch_rate_imax: float = 0.4           # FW_PR_IMAX
    yaw_rate_p: float = 0.05               # FW_YR_P
    yaw_rate_i: float = 0.1                # FW_YR_I
    yaw_rate_ff: float = 0.3               # FW_YR_FF
    yaw_rate_imax: float = 0.2             # FW_YR_IMAX
    roll_rate_max_radps: float = 70.0 * _DEG       # FW_R_RMAX
    pitch_rate_max_up_radps: float = 60.0 * _DEG   # FW_P_RMAX_POS
    pitch_rate_max_down_radps: float = 60.0 * _DEG  # FW_P_RMAX_NEG
    roll_limit_rad: float = 50.0 * _DEG    # FW_R_LIM
    pitch_max_rad: float = 30.0 * _DEG     # FW_P_LIM_MAX
    pitch_min_rad: float = -30.0 * _DEG    # FW_P_LIM_MIN
    airspeed_trim_mps: float = 15.0        # FW_AIRSPD_TRIM
    airspeed_min_mps: float = 10.0         # FW_AIRSPD_MIN
    throttle_min: float = 0.0              # FW_THR_MIN
    throttle_max: float = 1.0              # FW_THR_MAX

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value):
                raise ValueError(f"{f.name}: expected a finite number, got {value!r}")
        for name in ("roll_tc_s", "pitch_tc_s", "roll_rate_max_radps", "pitch_rate_max_up_radps",
                     "pitch_rate_max_down_radps", "roll_limit_rad", "airspeed_trim_mps", "airspeed_min_mps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if not self.pitch_min_rad < self.pitch_max_rad:
            raise ValueError(f"pitch limits: expected pitch_min_rad < pitch_max_rad, got "
                             f"{self.pitch_min_rad!r} and {self.pitch_max_rad!r}")
        if not 0.0 <= self.throttle_min <= self.throttle_max <= 1.0:
            raise ValueError(f"throttle limits: expected 0 <= min <= max <= 1, got {self.throttle_min!r}, "
                             f"{self.throttle_max!r}")


#: Gains per JSBSim model, tuned on the step responses of ``docs/jsbsim.md`` (25 m/s, 300 m, 100 Hz).
#: J3Cub: the time constants are PX4's 0.4 s; the rate gains are larger than PX4's defaults (which fit a
#: 1–2 kg foam wing with 30° surfaces) because the Cub's full aileron gives p ≈ 0.9 rad/s at 25 m/s and its
#: elevator q ≈ 0.3 rad/s per unit (measured); the bank limit is 45° (R = V²/(g tan φ) = 64 m at 25 m/s),
#: pitch ±20°.
MODEL_GAINS: dict[str, AttitudeGains] = {
    "J3Cub": AttitudeGains(
        roll_tc_s=0.4, pitch_tc_s=0.4,
        roll_rate_p=1.0, roll_rate_i=0.5, roll_rate_ff=1.2, roll_rate_imax=0.3,
        pitch_rate_p=1.5, pitch_rate_i=3.0, pitch_rate_ff=1.5, pitch_rate_imax=0.5,
        yaw_rate_p=1.0, yaw_rate_i=0.3, yaw_rate_ff=1.0, yaw_rate_imax=0.3,
        roll_rate_max_radps=60.0 * _DEG, pitch_rate_max_up_radps=30.0 * _DEG,
        pitch_rate_max_down_radps=30.0 * _DEG,
        roll_limit_rad=45.0 * _DEG, pitch_max_rad=20.0 * _DEG, pitch_min_rad=-20.0 * _DEG,
        airspeed_trim_mps=25.0, airspeed_min_mps=18.0),
    # c172p (852 kg, stall 24.3 m/s, trims from 26 m/s) at its 45 m/s cruise
    "c172p": AttitudeGains(
        roll_tc_s=0.4, pitch_tc_s=0.4,
        roll_rate_p=0.8, roll_rate_i=0.5, roll_rate_ff=1.3, roll_rate_imax=0.3,
        pitch_rate_p=0.8, pitch_rate_i=2.5, pitch_rate_ff=1.2, pitch_rate_imax=0.5,
        yaw_rate_p=1.0, yaw_rate_i=0.1, yaw_rate_ff=1.0, yaw_rate_imax=0.2,
        roll_rate_max_radps=70.0 * _DEG, pitch_rate_max_up_radps=60.0 * _DEG,
        pitch_rate_max_down_radps=60.0 * _DEG,
        roll_limit_rad=45.0 * _DEG, pitch_max_rad=20.0 * _DEG, pitch_min_rad=-20.0 * _DEG,
        airspeed_trim_mps=45.0, airspeed_min_mps=30.0),
}


def gains_for(model: str) -> AttitudeGains:
    """The tuned gains of ``model`` (:data:`MODEL_GAINS`), else PX4's defaults with a 45° bank limit."""
    return MODEL_GAINS.get(model, AttitudeGains(roll_limit_rad=45.0 * _DEG))


def _as_vector(name: str, value, n: int) -> np.ndarray:
    out = np.asarray(value, dtype=float)
    if out.ndim == 0:
        return np.full(n, float(out))
    if out.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},) or a scalar, got {out.shape}")
    return out


class FwAttitudeLoop:
    """PX4-shaped roll, pitch and yaw (turn coordination) controllers for ``n`` aircraft (module docstring).

    State: the three rate integrators (n,) and the last unclamped outputs (for the anti-windup rule).
    """

    def __init__(self, n: int, gains: AttitudeGains = AttitudeGains()):
        if n < 0:
            raise ValueError(f"n: expected >= 0, got {n}")
        self.n = n
        self.gains = gains
        self.integrator = np.zeros((n, 3))
        self.last_output = np.zeros((n, 3))
        self.rate_setpoint = np.zeros((n, 3))
        g = gains
        self._k_p = np.array([g.roll_rate_p, g.pitch_rate_p, g.yaw_rate_p])
        self._k_i = np.array([g.roll_rate_i, g.pitch_rate_i, g.yaw_rate_i])
        self._k_ff = np.array([g.roll_rate_ff, g.pitch_rate_ff, g.yaw_rate_ff])
        self._i_max = np.array([g.roll_rate_imax, g.pitch_rate_imax, g.yaw_rate_imax])

    def reset(self) -> None:
        self.integrator[:] = 0.0
        self.last_output[:] = 0.0
        self.rate_setpoint[:] = 0.0

    def clamp_setpoints(self, roll_cmd, pitch_cmd, throttle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The commands within the profile's limits (non-finite values become level flight / idle)."""
        g = self.gains
        n = self.n
        roll = _as_vector("roll_cmd", roll_cmd, n)
        pitch = _as_vector("pitch_cmd", pitch_cmd, n)
        thr = _as_vector("throttle", throttle, n)
        roll = np.where(np.isfinite(roll), roll, 0.0)
        pitch = np.where(np.isfinite(pitch), pitch, 0.0)
        thr = np.where(np.isfinite(thr), thr, g.throttle_min)
        return (np.minimum(np.maximum(roll, -g.roll_limit_rad), g.roll_limit_rad),
                np.minimum(np.maximum(pitch, g.pitch_min_rad), g.pitch_max_rad),
                np.minimum(np.maximum(thr, g.throttle_min), g.throttle_max))

    def update(self, roll_cmd, pitch_cmd, roll: np.ndarray, pitch: np.ndarray, body_rates: np.ndarray,
               airspeed_mps: np.ndarray, dt: float) -> np.ndarray:
        """One controller step; the normalised torques (n, 3) in [−1, 1]: roll right, pitch up, yaw right.

        ``roll_cmd``, ``pitch_cmd`` (n,) rad (clamped here); ``roll``, ``pitch`` (n,) rad; ``body_rates``
        (n, 3) p, q, r rad/s; ``airspeed_mps`` (n,) true airspeed; ``dt`` s.
        """
        roll_cmd, pitch_cmd, _ = self.clamp_setpoints(roll_cmd, pitch_cmd, 0.0)
        return self.update_clamped(roll_cmd, pitch_cmd, roll, pitch, body_rates, airspeed_mps, dt)

    def update_clamped(self, roll_cmd: np.ndarray, pitch_cmd: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
                       body_rates: np.ndarray, airspeed_mps: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`update` for setpoints already through :meth:`clamp_setpoints` (the physics sub-steps)."""
        g = self.gains
        minimum, maximum = np.minimum, np.maximum
        speed = maximum(airspeed_mps, g.airspeed_min_mps)
        scaler = g.airspeed_trim_mps / speed
        # 1. attitude error / time constant -> Euler rates, clamped to the maximum rates
        roll_rate_sp = minimum(maximum((roll_cmd - roll) * (1.0 / g.roll_tc_s), -g.roll_rate_max_radps),
                               g.roll_rate_max_radps)
        pitch_rate_sp = minimum(maximum((pitch_cmd - pitch) * (1.0 / g.pitch_tc_s),
                                        -g.pitch_rate_max_down_radps), g.pitch_rate_max_up_radps)
        # 2. coordinated turn: the yaw rate of a level turn at this bank (bounded by the commanded bank)
        bound = minimum(np.abs(roll_cmd), _COORDINATION_ROLL_MAX_RAD)
        roll_c = minimum(maximum(roll, -bound), bound)
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        yaw_rate_sp = np.tan(roll_c) * cp * G_MPS2 / speed
        # 3. Euler rates -> body rates
        sp_body = self.rate_setpoint
        sp_body[:, 0] = roll_rate_sp - sp * yaw_rate_sp
        sp_body[:, 1] = cr * pitch_rate_sp + cp * sr * yaw_rate_sp
        sp_body[:, 2] = -sr * pitch_rate_sp + cr * cp * yaw_rate_sp
        # 4. PI + feed-forward rate loops, P and I scaled by s², FF by s
        s = scaler[:, None]
        s2 = s * s
        error = sp_body - body_rates
        increment = error * (dt * self._k_i) * s2
        last = self.last_output
        # anti-windup: beyond ±1 the integrator may only move toward the centre
        increment = np.where(last < -1.0, maximum(increment, 0.0),
                             np.where(last > 1.0, minimum(increment, 0.0), increment))
        i_max = self._i_max
        self.integrator = minimum(maximum(self.integrator + increment, -i_max), i_max)
        out = sp_body * self._k_ff * s + error * self._k_p * s2 + self.integrator
        self.last_output = out
        return minimum(maximum(out, -1.0), 1.0)


@dataclass(frozen=True)
class SurfaceSigns:
    """Signs from PX4's torques (roll right, pitch up, yaw right) to a model's normalised surface commands."""

    aileron: float = 1.0
    elevator: float = -1.0
    rudder: float = -1.0


#: JSBSim's conventions (measured on J3Cub: +aileron → p > 0, +elevator → q < 0, +rudder → r < 0)
JSBSIM_SIGNS = SurfaceSigns()


def surfaces(torque: np.ndarray, trim: np.ndarray, signs: SurfaceSigns = JSBSIM_SIGNS) -> np.ndarray:
    """Normalised surface commands (n, 3) aileron, elevator, rudder = trim + sign · torque, clamped to ±1."""
    sign = np.array([signs.aileron, signs.elevator, signs.rudder])
    return np.minimum(np.maximum(trim + sign * torque, -1.0), 1.0)
