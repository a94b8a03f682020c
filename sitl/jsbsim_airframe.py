"""Six-degree-of-freedom fixed-wing airframes from JSBSim behind the :class:`mavform.plant.airframe.Airframe`
protocol (issue 14): ``n`` aircraft, each a ``jsbsim.FGFDMExec``, flown by the PX4-shaped attitude loop of
:mod:`sitl.fw_attitude_loop` at the physics rate.

No clock and no file of ours: time advances only in :meth:`JsbsimAirframe.step` by the caller's ``dt`` (an
integer number of physics steps), and the turbulence generator is seeded from the arguments, so the same
arguments give the same state arrays bit for bit. JSBSim reads its aircraft files from the root directory
(the wheel's, or the caller's aircraft directory) when the object is built.

**Frames.** The local NED frame has its origin at :class:`~sitl.ned_origin.NedOrigin` (``lat_deg``, ``lon_deg``, ``alt_m``);
JSBSim's geodetic state (WGS-84 latitude φ, longitude λ, height above sea level h) maps to it flat-earth
about the origin, with the WGS-84 radii of curvature at the origin latitude φ₀:

    R_N = a / √(1 − e² sin²φ₀)   (prime vertical),   R_M = R_N (1 − e²) / (1 − e² sin²φ₀)   (meridian),
    north = (φ − φ₀)(R_M + h₀),   east = (λ − λ₀)(R_N + h₀) cos φ₀,   down = h₀ − h,

and the initial positions use the exact inverse. Over a few km the error against the true tangent plane is
below a metre (second order in distance / radius); every reading and writing goes through this one pair.

**Inputs** (:meth:`step`): the attitude setpoints go to the attitude loop, the throttle to JSBSim's throttle
lever ``fcs/throttle-cmd-norm`` (0..1; a piston engine and a fixed-pitch propeller, so the thrust is the
model's function of it, not a linear fraction of the maximum as the protocol's point mass has it); the wind,
m/s NED, to ``atmosphere/wind-{north,east,down}-fps`` (the air mass's velocity), held over the step.

**Faults.** ``thrust_loss`` δ scales the engine's volumetric efficiency by (1 − δ)^0.82 (measured on J3Cub at
25–30 m/s: thrust ∝ efficiency^1.22, so the thrust is ≈ (1 − δ) of the healthy one; δ = 1 stops the power, the
propeller windmills). ``roll_effectiveness`` / ``pitch_effectiveness`` (1 healthy) scale the aileron /
elevator deflection the loop commands about the trim: a partial surface loss, which the rate integrators
partly absorb (so the attitude-rate loss is *smaller* than the protocol's point mass, until saturation).
:meth:`set_surface_faults` adds a stuck aileron / elevator (held at a normalised position) and an additive
surface bias (a hard-over of a part of the surface). The paper's additive acceleration u_a
(``extra_accel_ned`` of :meth:`JsbsimAirframe.step`, as the point mass takes it) is a force m·a at the centre
of gravity in the local NED frame, which JSBSim applies only where the aircraft file declares it:
:func:`additive_force_xml` is the ``<external_reactions>`` block to add to a copy of the model in a user
aircraft directory; the stock models declare none, and a non-zero ``extra_accel_ned`` on them raises
:class:`JsbsimModelError`.

**Counters.** A stall is an entry into α > ``stall_alpha_rad`` (the model's lift peak: J3Cub 0.218 rad, the
maximum 1.62 of its C_L(α) table at the low Reynolds number) or into V < V_s √n_z, the 1-g stall speed
V_s = √(2 W / (ρ S C_L,max)) (J3Cub at 300 m: 16.4 m/s) at the load factor ``accelerations/Nz``; an over-bank
an entry into |φ| > bank limit + 10°.

**Initial wind.** ``wind_ned`` at construction is set before the trim: the aircraft starts in equilibrium in
the air mass; a wind that changes in :meth:`step` is a gust (sideslip first, drift later).
"""

from __future__ import annotations

import contextlib
import importlib
import io
from dataclasses import dataclass

import numpy as np

from mavform.errors import MavformError
from sitl.fw_attitude_loop import AttitudeGains, FwAttitudeLoop, gains_for, surfaces
from sitl.ned_origin import NedOrigin  # noqa: F401 - the frames of this module (and its public name)

FT = 0.3048
#: the over-bank margin beyond the loop's bank limit
OVERBANK_MARGIN_RAD = np.deg2rad(10.0)
#: thrust ≈ (1 − δ) · healthy thrust when the volumetric efficiency is scaled by (1 − δ)**THRUST_EXPONENT
THRUST_EXPONENT = 1.0 / 1.22
#: angle of attack (rad) and C_L at the lift peak per model, read from its C_L(α) table (others: a generic
#: light aircraft, 0.26 rad and 1.5)
STALL_ALPHA_RAD = {"J3Cub": 0.218, "c172p": 0.28}
CL_MAX = {"J3Cub": 1.62, "c172p": 1.47}
DEFAULT_MODEL = "J3Cub"
#: the external force an aircraft file declares to take the additive acceleration (:func:`additive_force_xml`)
ADDITIVE_FORCE = "mavform_additive"
_SLUG_KG = 14.593903
_LBF_N = 4.4482216152605

_MISSING = "JSBSim airframes need the jsbsim package: pip install 'mavform[jsbsim]'"


class JsbsimMissing(MavformError, ImportError):
    """The optional ``jsbsim`` package is not installed."""


class JsbsimTrimFailed(MavformError, RuntimeError):
    """JSBSim's trim did not converge at the requested flight condition."""


class JsbsimModelError(MavformError, ValueError):
    """The aircraft model could not be loaded from the root directory."""


def _models_there(root, model: str) -> str:
    """", the models there: …" for an error about a ``model`` that is not (each ``aircraft/<m>/<m>.xml``), or ""
    when there are none, or the model is there (it failed to load for another reason, which JSBSim printed)."""
    import os

    folder = os.path.join(str(root), "aircraft")
    try:
        names = sorted((m for m in os.listdir(folder) if os.path.isfile(os.path.join(folder, m, f"{m}.xml"))),
                       key=str.lower)
    except OSError:
        return ""
    if not names or model in names:
        return ""
    return f"; the models there: {', '.join(names)}"


def load_jsbsim():
    """The ``jsbsim`` module, imported on first use; one clear line if it is missing."""
    try:
        jsbsim = importlib.import_module("jsbsim")
    except ImportError:
        raise JsbsimMissing(_MISSING) from None
    jsbsim.FGJSBBase().debug_lvl = 0     # no start-up banner on stdout (the fleet's stdout is the user's)
    return jsbsim


def additive_force_xml(name: str = ADDITIVE_FORCE) -> str:
    """The ``<external_reactions>`` block (put it inside ``<fdm_config>``) that lets
    :meth:`JsbsimAirframe.step` apply ``extra_accel_ned``: one force in the LOCAL (NED) frame; its location is
    moved to the centre of gravity and its direction and magnitude are written at every step."""
    return (f'<external_reactions>\n <force name="{name}" frame="LOCAL" unit="LBS">\n'
            '  <location unit="IN"><x>0</x><y>0</y><z>0</z></location>\n'
            '  <direction><x>1</x><y>0</y><z>0</z></direction>\n </force>\n</external_reactions>\n')


@dataclass(frozen=True)
class JsbsimConfig:
    """What builds the fleet's JSBSim airframes; SI units.

    ``root_dir`` None is the wheel's data (``jsbsim.get_default_root_dir()``), else a directory holding
    ``aircraft/<model>/<model>.xml`` (and ``engine/``, ``systems/``). ``physics_rate_hz`` must divide the
    caller's step (100 Hz: 2 steps per 50 Hz telemetry sample; the step responses at 200 Hz are the same to
    0.01 s and 0.1 %, at twice the cost). Turbulence is JSBSim's MIL-F-8785C
    (``atmosphere/turb-type`` 3) with ``turbulence_severity`` 0 (off, the default) … 7 and the wind at 20 ft;
    its generator is seeded per aircraft from ``seeds``.
    """

    model: str = DEFAULT_MODEL
    root_dir: str | None = None
    physics_rate_hz: float = 100.0
    origin: NedOrigin = NedOrigin()
    turbulence_severity: int = 0
    turbulence_wind_20ft_mps: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.physics_rate_hz) and self.physics_rate_hz > 0):
            raise ValueError(f"physics_rate_hz: expected > 0, got {self.physics_rate_hz!r}")
        if self.turbulence_severity not in range(8):
            raise ValueError(f"turbulence_severity: expected 0..7, got {self.turbulence_severity!r}")
        if not (np.isfinite(self.turbulence_wind_20ft_mps) and self.turbulence_wind_20ft_mps >= 0):
            raise ValueError(f"turbulence_wind_20ft_mps: expected >= 0, got "
                             f"{self.turbulence_wind_20ft_mps!r}")


def _vector(name: str, value, n: int) -> np.ndarray:
    out = np.asarray(value, dtype=float)
    if out.ndim == 0:
        out = np.full(n, float(out))
    if out.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},) or a scalar, got {out.shape}")
    if not np.isfinite(out).all():
        raise ValueError(f"{name}: non-finite value")
    return out


# the state read after every physics step, in this order (the columns of JsbsimAirframe.state)
_STATE_PROPERTIES = (
    "position/lat-geod-rad", "position/long-gc-rad", "position/h-sl-meters",
    "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
    "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
    "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
    "velocities/vt-fps", "aero/alpha-rad", "accelerations/Nz",
)
(_LAT, _LON, _ALT, _VN, _VE, _VD, _PHI, _THETA, _PSI, _P, _Q, _R, _VT, _ALPHA,
 _NZ) = range(len(_STATE_PROPERTIES))
_COMMAND_PROPERTIES = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
                       "fcs/throttle-cmd-norm", "atmosphere/wind-north-fps", "atmosphere/wind-east-fps",
                       "atmosphere/wind-down-fps", "propulsion/engine/volumetric-efficiency")


@dataclass(frozen=True)
class Trim:
    """JSBSim's trim of each aircraft (n,) arrays: throttle lever, surfaces, attitude, angle of attack."""

    throttle: np.ndarray
    aileron: np.ndarray
    elevator: np.ndarray
    rudder: np.ndarray
    pitch_trim: np.ndarray
    pitch_rad: np.ndarray
    alpha_rad: np.ndarray
    airspeed_mps: np.ndarray


class JsbsimAirframe:
    """``n`` JSBSim aircraft, trimmed in level flight (or in a coordinated turn at ``roll_rad``), behind the
    :class:`~mavform.plant.airframe.Airframe` protocol (module docstring).

    ``position_ned`` (n, 3) m, ``speed_mps`` (n,) true airspeed, ``yaw_rad`` (n,) heading from north toward
    east; ``seeds`` (n,) ints seed each aircraft's turbulence (default 0, 1, …); ``wind_ned`` (n, 3) the
    initial wind. Trim: ``simulation/do_simple_trim`` = 1 (full, in the air; 5 in a turn) with the engine
    running; raises :class:`JsbsimTrimFailed` if it does not converge (e.g. below the model's stall speed)."""

    def __init__(self, position_ned, speed_mps, yaw_rad, *, config: JsbsimConfig = JsbsimConfig(),
                 gains: AttitudeGains | None = None, seeds=None, wind_ned=None, roll_rad=None):
        jsbsim = load_jsbsim()
        position_ned = np.array(position_ned, dtype=float, ndmin=2)
        n = position_ned.shape[0]
        if position_ned.shape != (n, 3) or not np.isfinite(position_ned).all():
            raise ValueError(f"position_ned: expected a finite (n, 3) array, got shape {position_ned.shape}")
        speed, yaw = _vector("speed_mps", speed_mps, n), _vector("yaw_rad", yaw_rad, n)
        roll = np.zeros(n) if roll_rad is None else _vector("roll_rad", roll_rad, n)   # ≠ 0: trimmed in a turn
        wind0 = np.zeros((n, 3)) if wind_ned is None else np.array(wind_ned, dtype=float, ndmin=2)
        if wind0.shape != (n, 3) or not np.isfinite(wind0).all():
            raise ValueError(f"wind_ned: expected a finite ({n}, 3) array, got shape {wind0.shape}")
        seeds = list(range(n)) if seeds is None else [int(s) for s in seeds]
        if len(seeds) != n:
            raise ValueError(f"seeds: expected {n} seeds, got {len(seeds)}")
        self.config = config
        self._n = n
        self.gains = gains if gains is not None else gains_for(config.model)
        self.loop = FwAttitudeLoop(n, self.gains)
        self.physics_dt_s = 1.0 / config.physics_rate_hz
        self.stall_alpha_rad = STALL_ALPHA_RAD.get(config.model, 0.26)
        cl_max = CL_MAX.get(config.model, 1.5)
        root = config.root_dir if config.root_dir is not None else jsbsim.get_default_root_dir()
        lat, lon, alt = config.origin.to_geodetic(position_ned)
        self._fdm, self._read, self._write, self._force = [], [], [], []
        trims = np.zeros((n, 8))
        stall_speed_fps = []
        for i in range(n):
            fdm = jsbsim.FGFDMExec(root, None)
            fdm.set_debug_level(0)
            if not fdm.load_model(config.model):
                raise JsbsimModelError(f"model {config.model!r}: not found or not loadable under {root!r}"
                                       + _models_there(root, config.model))
            fdm.set_dt(self.physics_dt_s)
            fdm["simulation/randomseed"] = seeds[i]
            fdm["ic/lat-geod-rad"] = lat[i]
            fdm["ic/long-gc-rad"] = lon[i]
            fdm["ic/h-sl-ft"] = alt[i] / FT
            fdm["ic/psi-true-rad"] = np.mod(yaw[i], 2 * np.pi)
            # in the air mass from the start: the atmosphere's wind, the initial condition's own (horizontal)
            # copy (magnitude, direction it blows toward), and the ground velocity = air velocity + wind
            for axis, value in zip(("north", "east", "down"), wind0[i]):
                fdm[f"atmosphere/wind-{axis}-fps"] = value / FT
            fdm["ic/vw-mag-fps"] = np.hypot(wind0[i, 0], wind0[i, 1]) / FT
            fdm["ic/vw-dir-deg"] = np.rad2deg(np.arctan2(wind0[i, 1], wind0[i, 0]))
            fdm["ic/vn-fps"] = (speed[i] * np.cos(yaw[i]) + wind0[i, 0]) / FT
            fdm["ic/ve-fps"] = (speed[i] * np.sin(yaw[i]) + wind0[i, 1]) / FT
            fdm["ic/vd-fps"] = wind0[i, 2] / FT
            fdm["ic/phi-rad"] = roll[i]
            fdm.run_ic()
            fdm["propulsion/set-running"] = -1
            try:                           # 5: JSBSim's coordinated-turn trim at ic/phi-rad; 1: full, level
                with contextlib.redirect_stdout(io.StringIO()):   # 5 prints its aim on std::cout (→ sys.stdout)
                    fdm["simulation/do_simple_trim"] = 5 if abs(roll[i]) > 1e-3 else 1
            except jsbsim.BaseError as exc:       # TrimFailureError, or BaseError when the trim cannot start
                raise JsbsimTrimFailed(f"{config.model}: trim failed at {speed[i]:.1f} m/s, {alt[i]:.0f} m, bank "
                                       f"{np.degrees(roll[i]):.0f}° ({exc})") from None
            if config.turbulence_severity:
                fdm["atmosphere/turb-type"] = 3
                fdm["atmosphere/turbulence/milspec/severity"] = config.turbulence_severity
                fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = (
                    config.turbulence_wind_20ft_mps / FT)
            stall_speed_fps.append(np.sqrt(2.0 * fdm["inertia/weight-lbs"] / (
                fdm["atmosphere/rho-slugs_ft3"] * fdm["metrics/Sw-sqft"] * cl_max)))
            trims[i] = [fdm[p] for p in ("fcs/throttle-cmd-norm", "fcs/aileron-cmd-norm",
                                         "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
                                         "fcs/pitch-trim-cmd-norm", "attitude/theta-rad", "aero/alpha-rad",
                                         "velocities/vt-fps")]
            manager = fdm.get_property_manager()
            force = f"external_reactions/{ADDITIVE_FORCE}/"
            if manager.hasNode(force + "magnitude"):
                for axis in "xyz":
                    fdm[f"{force}location-{axis}-in"] = fdm[f"inertia/cg-{axis}-in"]
                self._force.append([manager.get_node(force + p).set_double_value
                                    for p in ("x", "y", "z", "magnitude")])
            self._fdm.append(fdm)
            self._read.append([manager.get_node(p).get_double_value for p in _STATE_PROPERTIES])
            self._write.append([manager.get_node(p).set_double_value for p in _COMMAND_PROPERTIES])
        self.trim = Trim(trims[:, 0], trims[:, 1], trims[:, 2], trims[:, 3], trims[:, 4], trims[:, 5],
                         trims[:, 6], trims[:, 7] * FT)
        self._surface_trim = trims[:, 1:4].copy()
        #: the 1-g stall speed of each aircraft at its start (m/s)
        self.stall_speed_mps = np.array(stall_speed_fps) * FT
        self._volumetric_efficiency = np.array([f["propulsion/engine/volumetric-efficiency"]
                                                for f in self._fdm])
        #: the model declares the additive force (:func:`additive_force_xml`)
        self.has_additive_force = len(self._force) == n
        self._wind = wind0.copy()
        self.state = np.zeros((n, len(_STATE_PROPERTIES)))
        self._read_state()
        self.t_s = 0.0
        self.surface_command = self._surface_trim.copy()
        self._throttle = self.trim.throttle.copy()
        self.set_faults(np.zeros(n), np.ones(n), np.ones(n))
        self.set_surface_faults()
        self._stall_events = np.zeros(n, dtype=int)
        self._overbank_events = np.zeros(n, dtype=int)
        self._stalled = np.zeros(n, dtype=bool)
        self._overbanked = np.zeros(n, dtype=bool)

    # -- faults ------------------------------------------------------------------------------------------

    def set_faults(self, thrust_loss, roll_effectiveness, pitch_effectiveness) -> None:
        """The protocol's faults (n,): thrust loss δ ∈ [0, 1] (0 healthy), surface effectiveness (1 healthy)."""
        n = self._n
        loss = _vector("thrust_loss", thrust_loss, n)
        roll_e = _vector("roll_effectiveness", roll_effectiveness, n)
        pitch_e = _vector("pitch_effectiveness", pitch_effectiveness, n)
        for name, v in (("thrust_loss", loss), ("roll_effectiveness", roll_e),
                        ("pitch_effectiveness", pitch_e)):
            if ((v < 0) | (v > 1)).any():
                raise ValueError(f"{name}: expected values in [0, 1], got {v}")
        self.thrust_loss, self.roll_effectiveness, self.pitch_effectiveness = loss, roll_e, pitch_e
        # JSBSim's piston engine returns NaN at zero efficiency: a total loss keeps 1e-3 of it (no power)
        self._efficiency_scale = np.maximum((1.0 - loss) ** THRUST_EXPONENT, 1e-3)
        self._loe_faulty = bool((roll_e != 1).any() or (pitch_e != 1).any())

    def set_surface_faults(self, aileron_stuck=np.nan, elevator_stuck=np.nan, aileron_bias=0.0,
                           elevator_bias=0.0) -> None:
        """Surface faults (n,) or scalars, normalised units: a stuck surface held at the value (NaN: free) and
        an additive bias on the commanded deflection (after the effectiveness, before the ±1 clamp)."""
        n = self._n
        self.aileron_stuck = np.broadcast_to(np.asarray(aileron_stuck, dtype=float), (n,)).copy()
        self.elevator_stuck = np.broadcast_to(np.asarray(elevator_stuck, dtype=float), (n,)).copy()
        self.aileron_bias = _vector("aileron_bias", aileron_bias, n)
        self.elevator_bias = _vector("elevator_bias", elevator_bias, n)
        for name, v in (("aileron_stuck", self.aileron_stuck), ("elevator_stuck", self.elevator_stuck)):
            if (np.abs(v[~np.isnan(v)]) > 1).any() or np.isinf(v).any():
                raise ValueError(f"{name}: expected NaN (free) or a value in [-1, 1], got {v}")
        self._surface_faulty = bool((self.aileron_bias != 0).any() or (self.elevator_bias != 0).any()
                                    or (~np.isnan(self.aileron_stuck)).any()
                                    or (~np.isnan(self.elevator_stuck)).any())

    # -- stepping ----------------------------------------------------------------------------------------

    def _read_state(self) -> None:
        state = self.state
        for i, read in enumerate(self._read):
            state[i] = [r() for r in read]

    def _surfaces(self, torque: np.ndarray) -> np.ndarray:
        """Surface commands (n, 3) with the faults: effectiveness about the trim, bias, stuck surfaces."""
        out = surfaces(torque, self._surface_trim)
        if self._surface_faulty or self._loe_faulty:
            delta = out - self._surface_trim
            delta[:, 0] = delta[:, 0] * self.roll_effectiveness + self.aileron_bias
            delta[:, 1] = delta[:, 1] * self.pitch_effectiveness + self.elevator_bias
            out = np.minimum(np.maximum(self._surface_trim + delta, -1.0), 1.0)
            out[:, 0] = np.where(np.isnan(self.aileron_stuck), out[:, 0], self.aileron_stuck)
            out[:, 1] = np.where(np.isnan(self.elevator_stuck), out[:, 1], self.elevator_stuck)
        return out



    def step(self, roll_cmd, pitch_cmd, throttle, dt: float, wind_ned=None, extra_accel_ned=None) -> None:
        """Advance every aircraft by ``dt`` (a whole number of physics steps) holding the commands and wind.

        ``wind_ned`` (n, 3) m/s, None keeps the last one; ``extra_accel_ned`` (n, 3) m/s², an additive
        acceleration applied as a force at the centre of gravity (needs :func:`additive_force_xml` in the
        model).
        """
        n = self._n
        steps = round(dt / self.physics_dt_s)
        if steps < 1 or abs(steps * self.physics_dt_s - dt) > 1e-9 * max(dt, 1.0):
            raise ValueError(f"dt: expected a multiple of the physics step {self.physics_dt_s!r} s, "
                             f"got {dt!r}")
        wind = self._wind if wind_ned is None else np.asarray(wind_ned, dtype=float)
        if wind.shape != (n, 3) or not np.isfinite(wind).all():
            raise ValueError(f"wind_ned: expected a finite ({n}, 3) array, got shape {wind.shape}")
        self._wind = wind
        if extra_accel_ned is not None:
            self._apply_extra_accel(extra_accel_ned)
        roll_sp, pitch_sp, thr = self.loop.clamp_setpoints(roll_cmd, pitch_cmd, throttle)
        self._throttle = thr
        # what is held over the step, as Python floats (numpy scalar indexing costs more than the writes)
        efficiency = self._volumetric_efficiency * self._efficiency_scale
        held = np.column_stack([thr, wind / FT, efficiency]).tolist()
        state = self.state
        for _ in range(steps):
            torque = self.loop.update_clamped(roll_sp, pitch_sp, state[:, _PHI], state[:, _THETA],
                                              state[:, _P:_R + 1], state[:, _VT] * FT, self.physics_dt_s)
            command = self._surfaces(torque)
            self.surface_command = command
            for write, surface, h, fdm in zip(self._write, command.tolist(), held, self._fdm):
                for set_value, value in zip(write, surface + h):    # _COMMAND_PROPERTIES' order
                    set_value(value)
                fdm.run()
            self._read_state()
            self._count_events()
        self.t_s += steps * self.physics_dt_s

    def _apply_extra_accel(self, extra_accel_ned) -> None:
        """Write m·a (lbf, NED unit direction) to each aircraft's declared force, held over the step."""
        extra = np.asarray(extra_accel_ned, dtype=float)
        if extra.shape != (self._n, 3) or not np.isfinite(extra).all():
            raise ValueError(f"extra_accel_ned: expected a finite ({self._n}, 3) array, "
                             f"got shape {extra.shape}")
        if not self.has_additive_force:
            if extra.any():
                raise JsbsimModelError(f"extra_accel_ned: model {self.config.model!r} declares no force "
                                       f"{ADDITIVE_FORCE!r}; add additive_force_xml() to a copy of it")
            return
        norm = np.linalg.norm(extra, axis=1)
        unit = np.where(norm[:, None] > 0, extra / np.maximum(norm, 1e-300)[:, None], [1.0, 0.0, 0.0])
        for i, (fdm, write) in enumerate(zip(self._fdm, self._force)):
            mass_kg = fdm["inertia/mass-slugs"] * _SLUG_KG
            write[0](float(unit[i, 0]))
            write[1](float(unit[i, 1]))
            write[2](float(unit[i, 2]))
            write[3](float(mass_kg * norm[i] / _LBF_N))

    def _count_events(self) -> None:
        state = self.state
        stalled = ((state[:, _ALPHA] > self.stall_alpha_rad)
                   | (state[:, _VT] * FT < self.stall_speed_mps * np.sqrt(np.maximum(state[:, _NZ], 0.0))))
        over = np.abs(state[:, _PHI]) > self.gains.roll_limit_rad + OVERBANK_MARGIN_RAD
        self._stall_events += stalled & ~self._stalled
        self._overbank_events += over & ~self._overbanked
        self._stalled, self._overbanked = stalled, over

    # -- the protocol's outputs --------------------------------------------------------------------------

    @property
    def n(self) -> int:
        return self._n

    @property
    def position_ned(self) -> np.ndarray:
        s = self.state
        return self.config.origin.to_ned(s[:, _LAT], s[:, _LON], s[:, _ALT])

    @property
    def velocity_ned(self) -> np.ndarray:
        return self.state[:, _VN:_VD + 1] * FT

    @property
    def roll(self) -> np.ndarray:
        return self.state[:, _PHI].copy()

    @property
    def pitch(self) -> np.ndarray:
        return self.state[:, _THETA].copy()

    @property
    def yaw(self) -> np.ndarray:
        """Heading, rad, in (−π, π] (JSBSim gives [0, 2π))."""
        psi = self.state[:, _PSI]
        return np.where(psi > np.pi, psi - 2 * np.pi, psi)

    @property
    def body_rates(self) -> np.ndarray:
        """p, q, r (n, 3) rad/s."""
        return self.state[:, _P:_R + 1].copy()

    @property
    def alpha(self) -> np.ndarray:
        return self.state[:, _ALPHA].copy()

    @property
    def airspeed(self) -> np.ndarray:
        return self.state[:, _VT] * FT

    @property
    def throttle(self) -> np.ndarray:
        return self._throttle.copy()

    @property
    def stall_events(self) -> np.ndarray:
        return self._stall_events.copy()

    @property
    def overbank_events(self) -> np.ndarray:
        return self._overbank_events.copy()

    def thrust_lbf(self) -> np.ndarray:
        """The engine's thrust (n,), lbf (JSBSim's unit), for the fault checks."""
        return np.array([f["propulsion/engine/thrust-lbs"] for f in self._fdm])
