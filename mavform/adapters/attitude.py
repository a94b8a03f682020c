"""Commanded inertial acceleration → attitude and throttle, and back: what an attitude output can realise.

Pure (no clock, no I/O), vectorised over followers. NED throughout (x north, y east, z down), SI units,
radians.

The mapping (issue 11), for a commanded inertial acceleration ``a`` (NED, gravity excluded, the paper's u
after :func:`mavform.frames.enu_to_ned`) and the vehicle's ground velocity ``v`` and a wind estimate ``w``
(air mass velocity, NED, default zero):

* specific force (what thrust and aerodynamics must produce): ``f = a − g_ned`` with ``g_ned = (0, 0, +g)``
  (gravity points down in NED, so level unaccelerated flight needs ``f = (0, 0, −g)``: one g of lift, upward);
* the air-relative flight-path axes: ``x̂ = (v − w)/‖v − w‖``; ``ŷ`` horizontal, to the right of ``x̂``
  (``(−x̂_e, x̂_n, 0)`` normalised); ``ẑ_n = x̂ × ŷ`` (down for wings-level flight);
* bank ``φ = atan2(f·ŷ, −f·ẑ_n)`` (``atan(a_lat/g)`` in a level turn, right wing down positive);
* load factor ``n = ‖f − (f·x̂)x̂‖/g``; tangential specific force ``f_t = f·x̂ = (T − D)/m = a·x̂ + g sin γ``
  (γ the air-relative flight-path angle, ``sin γ = −x̂_d``);
* pitch ``θ = γ + α(n) cos φ + τ_θ γ̇``: the coordinated-flight, small-angle relation between the body pitch,
  the flight-path angle and the angle of attack (no sideslip; Stevens & Lewis, *Aircraft Control and
  Simulation*, wind-to-body axes to first order in α), with the **angle-of-attack estimate** from the lift the
  load factor asks for, on a linear lift curve: ``C_L = n (W/S) / (½ρV_a²)``, ``α = (C_L − C_L0)/C_Lα``, and a
  lead ``τ_θ γ̇`` (``γ̇ = (f_up − g cos γ)/V_a``) that cancels the lag of a first-order pitch loop of time
  constant τ_θ (``pitch_lead_s``, PX4 ``FW_P_TC``) while the path curves: one milliradian of pitch lag is
  ≈ 0.4 m/s² of normal acceleration on this airframe (C_Lα q S/m ≈ 380 m/s² per radian at 20 m/s);
* throttle from the energy rate: the specific total-energy rate is ``Ė = V·f_t`` (both autopilots' energy
  controllers — ArduPlane/PX4 TECS — feed this forward), so ``T/(mg) = f_t/g + D/(mg)`` and
  ``throttle = (f_t/g + D/(mg)) / (T_max/(mg))``; the drag ``D/(mg) = q (C_D0 + k C_L²)/(W/S)`` comes from the
  profile's polar. Without a polar (``cd0=None``) the drag term is the profile's constant ``trim_throttle ·
  T/W`` (what the autopilots' ``TRIM_THROTTLE`` / ``FW_THR_TRIM`` mean: the throttle of level cruise).

Limits are applied in this order, each with its own **saturation flag per vehicle** (set exactly when the
limit binds, never silently): load factor (the normal specific force is scaled to ``n_max``; a push-over below
``n_min`` is raised to it), bank (``|φ| ≤ φ_max``, keeping the vertical component of the normal force, so a
clipped turn does not also sink), pitch (``θ_min ≤ θ ≤ θ_max``), throttle (``thr_min ≤ throttle ≤ thr_max``).

The inverse, :func:`accel_bounds` / :func:`clip_accel`: the per-axis box of accelerations the output can
realise at the vehicle's current flight path — lateral ``≤ g·min(tan φ_max, √(n_max² − 1))``, normal from
``n_min … n_max`` (and the stall: ``n ≤ (V_a/V_s)²``), tangential from the thrust and the drag — so that the
control law can clip into it (as :func:`mavform.core.join._inside_envelope` does for the ideal airframe).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavform.frames import G_MPS2

_G_NED = np.array([0.0, 0.0, G_MPS2])


@dataclass(frozen=True)
class AttitudeProfile:
    """What an attitude-level output may command, and the aerodynamic estimates of the mapping.

    Defaults: the autopilots' defaults and the ArduPilot SITL plane (Skywalker 2013 coefficients, 2 kg); see
    ``docs/autopilots.md`` and :mod:`mavform.plant.airframe` for each value's source.
    """

    bank_limit_rad: float = np.deg2rad(50.0)        # PX4 FW_R_LIM 50°; ArduPlane ROLL_LIMIT_DEG 45°
    pitch_min_rad: float = np.deg2rad(-30.0)        # PX4 FW_P_LIM_MIN −30°; ArduPlane PTCH_LIM_MIN_DEG −25°
    pitch_max_rad: float = np.deg2rad(30.0)         # PX4 FW_P_LIM_MAX 30°; ArduPlane PTCH_LIM_MAX_DEG 20°
    load_factor_max: float = 2.5                    # structural/handling, small foam UAV
    load_factor_min: float = 0.2                    # no push-over to negative g
    throttle_min: float = 0.0                       # FW_THR_MIN / THR_MIN
    throttle_max: float = 1.0                       # FW_THR_MAX / THR_MAX
    thrust_to_weight: float = 1.0 / 0.7             # SIM_Plane: thrust_scale = m g / hover_throttle (0.7)
    trim_throttle: float = 0.4                      # used only without a polar (cd0 None)
    wing_loading_npm2: float = 2.0 * G_MPS2 / 0.45  # W/S: 2 kg on 0.45 m² (SIM_Plane)
    air_density_kgpm3: float = 1.225
    cl0: float = 0.56
    cl_alpha_per_rad: float = 6.9
    cl_max: float = 1.2                             # foam wing, flaps up
    cd0: float | None = 0.1                         # SIM_Plane c_drag_p
    k_induced: float = 1.0 / (np.pi * 0.9 * 1.88 ** 2 / 0.45)   # 1/(π e AR), e 0.9, AR 7.85
    pitch_lead_s: float = 0.4                       # the pitch loop's time constant (PX4 FW_P_TC 0.4 s)
    roll_lead_s: float = 0.4                        # the roll loop's time constant (PX4 FW_R_TC 0.4 s)
    roll_rate_max_radps: float = np.deg2rad(70.0)   # PX4 FW_R_RMAX 70°/s
    pitch_rate_max_radps: float = np.deg2rad(60.0)  # PX4 FW_P_RMAX_POS / _NEG 60°/s
    #: the sender leads its roll and pitch targets by the loops' time constants (:mod:`mavform.adapters.lead`),
    #: and the envelope design then sizes the loop to the rate limits (:func:`mavform.core.envelope.
    #: envelope_design`); False: the targets as mapped and the loop slowed to ω τ = 0.4 (the design before)
    attitude_lead: bool = True

    def stall_speed_mps(self, n=1.0):
        """V_s(n) = √(2 n (W/S) / (ρ C_Lmax)), m/s."""
        return np.sqrt(2.0 * np.asarray(n, dtype=float) * self.wing_loading_npm2
                       / (self.air_density_kgpm3 * self.cl_max))

    def drag_over_weight(self, airspeed, n):
        """D/(mg) at airspeed (m/s) and load factor n (arrays), from the polar (or the trim throttle)."""
        airspeed = np.asarray(airspeed, dtype=float)
        if self.cd0 is None:
            return np.full(np.broadcast(airspeed, n).shape, self.trim_throttle * self.thrust_to_weight)
        q = 0.5 * self.air_density_kgpm3 * np.maximum(airspeed, 1.0) ** 2
        cl = np.asarray(n) * self.wing_loading_npm2 / q
        return q * (self.cd0 + self.k_induced * cl * cl) / self.wing_loading_npm2

    def alpha_rad(self, airspeed, n):
        """Angle-of-attack estimate α(n, V) on the linear lift curve (module docstring)."""
        q = 0.5 * self.air_density_kgpm3 * np.maximum(np.asarray(airspeed, dtype=float), 1.0) ** 2
        return (np.asarray(n) * self.wing_loading_npm2 / q - self.cl0) / self.cl_alpha_per_rad

    def trim_throttle_at(self, airspeed):
        """Throttle of level unaccelerated flight at ``airspeed``: (D/(mg)) / (T/W)."""
        return self.drag_over_weight(airspeed, 1.0) / self.thrust_to_weight


@dataclass(frozen=True)
class AttitudeCommand:
    """The output of :func:`accel_to_attitude`, arrays (n,). Angles rad, throttle 0..1.

    ``yaw`` is the current air-relative heading (what the adapters put into q). The ``*_saturated`` flags say
    which limit bound for which vehicle; ``load_factor`` and ``tangential_mps2`` are after the limits."""

    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    throttle: np.ndarray
    load_factor: np.ndarray
    tangential_mps2: np.ndarray
    alpha: np.ndarray
    flight_path: np.ndarray
    airspeed: np.ndarray
    load_saturated: np.ndarray
    roll_saturated: np.ndarray
    pitch_saturated: np.ndarray
    throttle_saturated: np.ndarray

    @property
    def saturated(self) -> np.ndarray:
        """Any axis saturated, per vehicle."""
        return self.load_saturated | self.roll_saturated | self.pitch_saturated | self.throttle_saturated


def _rows(x, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = np.broadcast_to(x, (n, 3))
    if x.shape != (n, 3):
        raise ValueError(f"{name}: expected shape ({n}, 3), got {x.shape}")
    return x


def flight_path_axes(velocity_ned: np.ndarray, wind_ned=None):
    """(x̂, ŷ, ẑ_n, V_a) of the air-relative flight path: arrays (n, 3), (n, 3), (n, 3), (n,).

    ``ŷ`` is horizontal to the right of x̂; a vertical x̂ (no horizontal air velocity) takes ŷ = east."""
    v = np.asarray(velocity_ned, dtype=float)
    n = v.shape[0]
    va = v - (_rows(wind_ned, n, "wind_ned") if wind_ned is not None else 0.0)
    # per component, the operations np.linalg.norm, np.where and np.cross do, in their order (the same bits:
    # checked on 3000 draws with vertical and zero velocities; a call here is ≈ 20 µs instead of 32, and the
    # supervisor makes three per tick under an attitude output)
    vn, ve, vd = va[:, 0], va[:, 1], va[:, 2]
    speed = np.sqrt(vn * vn + ve * ve + vd * vd)
    s = np.maximum(speed, 1e-9)
    xn, xe, xd = vn / s, ve / s, vd / s
    y_norm = np.sqrt(xe * xe + xn * xn)
    level = y_norm > 1e-9
    y_s = np.maximum(y_norm, 1e-12)
    yn, ye, yd = np.where(level, -xe / y_s, 0.0), np.where(level, xn / y_s, 1.0), np.zeros(n)
    x_hat = np.column_stack([xn, xe, xd])
    y_hat = np.column_stack([yn, ye, yd])
    z_hat = np.column_stack([xe * yd - xd * ye, xd * yn - xn * yd, xn * ye - xe * yn])
    return x_hat, y_hat, z_hat, speed


def accel_to_attitude(accel_ned: np.ndarray, velocity_ned: np.ndarray,
                      profile: AttitudeProfile = AttitudeProfile(), wind_ned=None) -> AttitudeCommand:
    """Roll, pitch, throttle (and the current heading) that realise the inertial acceleration ``accel_ned``
    (n, 3) at ground velocity ``velocity_ned`` (n, 3); ``wind_ned`` (n, 3) or (3,) the wind estimate. See the
    module docstring for the formulas and the order of the limits."""
    v = np.asarray(velocity_ned, dtype=float)
    n_veh = v.shape[0]
    a = _rows(accel_ned, n_veh, "accel_ned")
    x_hat, y_hat, z_hat, airspeed = flight_path_axes(v, wind_ned)
    f = a - _G_NED
    f_t = np.einsum("ij,ij->i", f, x_hat)
    f_y = np.einsum("ij,ij->i", f, y_hat)
    f_up = -np.einsum("ij,ij->i", f, z_hat)            # normal force in the vertical plane, "up" positive
    g, p = G_MPS2, profile
    # load factor: scale the normal force into n_max; raise a push-over to n_min (vertical component)
    n_cmd = np.hypot(f_y, f_up) / g
    too_high = n_cmd > p.load_factor_max
    scale = np.where(too_high, p.load_factor_max / np.maximum(n_cmd, 1e-12), 1.0)
    f_y, f_up = f_y * scale, f_up * scale
    too_low = f_up < p.load_factor_min * g
    f_up = np.where(too_low, p.load_factor_min * g, f_up)
    # bank: keep the vertical component, reduce the lateral one
    roll = np.arctan2(f_y, f_up)
    roll_sat = np.abs(roll) > p.bank_limit_rad
    roll = np.clip(roll, -p.bank_limit_rad, p.bank_limit_rad)
    f_y = np.where(roll_sat, f_up * np.tan(roll), f_y)
    load = np.hypot(f_y, f_up) / g
    # a bank clip can raise n (vertical kept): bring it back into n_max along the clipped bank
    over = load > p.load_factor_max
    shrink = np.where(over, p.load_factor_max / np.maximum(load, 1e-12), 1.0)
    f_y, f_up, load = f_y * shrink, f_up * shrink, load * shrink
    load_sat = too_high | too_low | over
    gamma = np.arcsin(np.clip(-x_hat[:, 2], -1.0, 1.0))
    alpha = p.alpha_rad(airspeed, load)
    gamma_rate = (f_up - g * np.cos(gamma)) / np.maximum(airspeed, 1.0)
    pitch = gamma + alpha * np.cos(roll) + p.pitch_lead_s * gamma_rate
    pitch_sat = (pitch < p.pitch_min_rad) | (pitch > p.pitch_max_rad)
    pitch = np.clip(pitch, p.pitch_min_rad, p.pitch_max_rad)
    throttle = (f_t / g + p.drag_over_weight(airspeed, load)) / p.thrust_to_weight
    throttle_sat = (throttle < p.throttle_min) | (throttle > p.throttle_max)
    throttle = np.clip(throttle, p.throttle_min, p.throttle_max)
    f_t = (throttle * p.thrust_to_weight - p.drag_over_weight(airspeed, load)) * g
    yaw = np.arctan2(x_hat[:, 1], x_hat[:, 0])
    return AttitudeCommand(roll, pitch, yaw, throttle, load, f_t, alpha, gamma, airspeed, load_sat, roll_sat,
                           pitch_sat, throttle_sat)


# ----------------------------------------------------------------------------------------------------------
# the inverse: what the output can realise, per axis

@dataclass(frozen=True)
class AccelBounds:
    """Per-vehicle box of realisable inertial accelerations in the flight-path axes, m/s², arrays (n,).

    ``lateral_max``: |a·ŷ|; ``normal_min/max``: a·(−ẑ_n) ("up" in the flight-path frame);
    ``tangential_min/max``: a·x̂. The box is conservative: each axis at the other axes' nominal values (a
    level turn at the bank limit, a pull-up at n_max wings level, full/idle throttle at n = 1)."""

    lateral_max: np.ndarray
    normal_min: np.ndarray
    normal_max: np.ndarray
    tangential_min: np.ndarray
    tangential_max: np.ndarray


def accel_bounds(velocity_ned: np.ndarray, profile: AttitudeProfile = AttitudeProfile(), wind_ned=None
                 ) -> AccelBounds:
    """The per-axis bound on u that the attitude output can realise at the flight path (module doc)."""
    p, g = profile, G_MPS2
    x_hat, _, _, airspeed = flight_path_axes(np.asarray(velocity_ned, dtype=float), wind_ned)
    sin_g = -x_hat[:, 2]
    cos_g = np.sqrt(np.maximum(1.0 - sin_g * sin_g, 0.0))
    n_stall = (airspeed / p.stall_speed_mps(1.0)) ** 2               # C_L ≤ C_Lmax
    n_max = np.minimum(p.load_factor_max, n_stall)
    lateral = g * np.minimum(np.tan(p.bank_limit_rad),
                             np.sqrt(np.maximum(n_max * n_max - cos_g * cos_g, 0.0)))
    normal_max = g * (n_max - cos_g)
    normal_min = g * (p.load_factor_min - cos_g)
    drag = p.drag_over_weight(airspeed, 1.0)
    tangential_max = g * (p.throttle_max * p.thrust_to_weight - drag - sin_g)
    tangential_min = g * (p.throttle_min * p.thrust_to_weight - drag - sin_g)
    return AccelBounds(lateral, normal_min, np.maximum(normal_max, normal_min), tangential_min,
                       tangential_max)


def clip_accel(accel_ned: np.ndarray, velocity_ned: np.ndarray, bounds: AccelBounds, wind_ned=None,
               margin_mps2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``accel_ned`` (n, 3) clipped per axis into ``bounds`` (less ``margin_mps2``); returns (clipped,
    saturated mask (n,)). The control law calls this before :func:`accel_to_attitude`, so the command it
    integrates in its observers is the one the output realises."""
    v = np.asarray(velocity_ned, dtype=float)
    a = _rows(accel_ned, v.shape[0], "accel_ned")
    x_hat, y_hat, z_hat, _ = flight_path_axes(v, wind_ned)
    at, ay, an = (np.einsum("ij,ij->i", a, x_hat), np.einsum("ij,ij->i", a, y_hat),
                  -np.einsum("ij,ij->i", a, z_hat))
    m = margin_mps2
    lat = np.maximum(bounds.lateral_max - m, 0.0)
    at_c = np.clip(at, bounds.tangential_min + m,
                   np.maximum(bounds.tangential_max - m, bounds.tangential_min + m))
    ay_c = np.clip(ay, -lat, lat)
    an_c = np.clip(an, bounds.normal_min + m, np.maximum(bounds.normal_max - m, bounds.normal_min + m))
    sat = (at_c != at) | (ay_c != ay) | (an_c != an)
    out = at_c[:, None] * x_hat + ay_c[:, None] * y_hat - an_c[:, None] * z_hat
    return out, sat


# ----------------------------------------------------------------------------------------------------------
# Euler angles <-> quaternion (MAVLink: w, x, y, z; NED -> body FRD; ZYX order)

def euler_to_quaternion(roll, pitch, yaw) -> np.ndarray:
    """q = (w, x, y, z), shape (n, 4), of the ZYX Euler angles (as MAVLink's SET_ATTITUDE_TARGET.q)."""
    hr, hp, hy = np.asarray(roll) / 2, np.asarray(pitch) / 2, np.asarray(yaw) / 2
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy], axis=-1)


def quaternion_to_euler(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) of q = (w, x, y, z) (..., 4), as ArduPilot's
    ``Quaternion::get_euler_roll/pitch/yaw`` and PX4's ``matrix::Eulerf``: roll = atan2(2(wx + yz),
    1 − 2(x² + y²)), pitch = asin(2(wy − zx)), yaw = atan2(2(wz + xy), 1 − 2(y² + z²))."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def jsbsim_j3cub_profile() -> AttitudeProfile:
    """The profile of JSBSim's Piper J-3 Cub (``--airframe jsbsim:J3Cub``; docs/jsbsim.md), measured on the
    trimmed model at 400 m (ISA, ρ 1.179 kg/m³) (``tests/unit/test_jsbsim_fleet.py`` checks the trim α, lever,
    stall speed and wing loading against the model): limits of :data:`sitl.fw_attitude_loop.MODEL_GAINS` ["J3Cub"]
    (FW_R_LIM 45°, pitch ±20°); 967 lbf on 178.5 ft² (W/S 259 N/m²); full-throttle thrust 0.128 W at 20-30 m/s
    (the lever's thrust is ≈ linear above a quarter, so the trim lever at 25 m/s is predicted 0.53 against
    0.51); the polar from the trim thrust at 20, 25, 30 m/s (C_D0 0.021, k 0.054); the lift line from the trim
    α (C_L0 0.54, C_Lα 7.8 /rad); C_L,max 1.62 (its lift table's peak). A light aircraft's structure
    (utility category 4.4 g) is not what binds: the stall is (n ≤ (V/V_s)², 2.3 at 25 m/s), so n_max 2.5.
    No attitude lead: the lead inverts a first-order loop, and the JSBSim model's loops were not measured as
    one."""
    return AttitudeProfile(bank_limit_rad=np.deg2rad(45.0), pitch_min_rad=np.deg2rad(-20.0),
                           pitch_max_rad=np.deg2rad(20.0), load_factor_max=2.5, load_factor_min=0.2,
                           thrust_to_weight=0.128, trim_throttle=0.51, wing_loading_npm2=259.4,
                           air_density_kgpm3=1.179, cl0=0.54, cl_alpha_per_rad=7.8, cl_max=1.62, cd0=0.021,
                           k_induced=0.054, pitch_lead_s=0.4, attitude_lead=False)


#: the margin the law's clip keeps inside a measured airframe's box (:class:`mavform.adapters.realisable.
#: Realisable`; the default 0.5 m/s² is for the estimated Skywalker): the Cub's whole forward margin at 25 m/s
#: is 0.59 m/s², and its profile is measured, not estimated
CLIP_MARGIN_MPS2 = 0.2


def profile_for_airframe(airframe: str) -> AttitudeProfile | None:
    """The attitude profile the supervisor designs for when the scenario names the airframe
    (``control.airframe``); None: the output's own default (the realistic Skywalker)."""
    return {"jsbsim:J3Cub": jsbsim_j3cub_profile}.get(airframe, lambda: None)()
