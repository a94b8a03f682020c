"""Validation of one scenario document (parsed TOML, its base already applied) into a
:class:`~mavform.scenario.Scenario`; pure.

Every error is one line, ``field: problem``, with the field spelled as in the file (``funnel.decay_per_s``,
``faults[2].uav``). What a file must give and what it may leave out is in ``docs/scenarios.md``:

* every table of :data:`REQUIRED_TABLES` must be there, and every key in it (the leader's only those its ``kind``
  uses);
* ``[perturbation]`` may be left out (no gain perturbation); if given, all its keys are;
* ``[[faults]]`` may be left out (no fault); in a fault only ``uav`` and ``onset_s`` are required;
* ``[control]`` may be left out, and any of its keys (the implementation choices of docs/control.md).
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numpy as np

from mavform.errors import ScenarioError
from mavform.scenario_model import (FAULT_SHAPES, Control, Disturbance, FaultSpec, Funnel, Leader, Scenario,
                              preflight)

REQUIRED_TABLES = ("scenario", "graph", "leader", "formation", "initial", "funnel", "detection", "trigger",
                   "disturbance", "limits")
OPTIONAL_TABLES = ("perturbation", "faults", "control")

#: keys of [leader] each kind uses (the others are not read)
LEADER_KEYS = {"spiral": ("radius_m", "speed_mps", "climb_mps", "altitude_m"),
               "circle": ("radius_m", "speed_mps", "altitude_m"),
               "line": ("speed_mps", "climb_mps", "altitude_m")}

#: the string-typed choices of [control] (the first is the default)
CONTROL_CHOICES = {"gains": ("synthesized", "hand"),
                   "observer_G": ("designed", "lmi", "printed"),
                   "trigger": ("static", "dynamic", "periodic"),
                   "trigger_hold": ("model", "zoh"),
                   "leader_accel": ("published", "derivative", "none"),
                   "compensate": ("after_detection", "always", "never"),
                   "neighbour_signal": ("S_j eps_j", "S_i eps_j"),
                   "funnel_start": ("predicted", "measured"),
                   "threshold": ("sampled", "paper"),
                   "output": ("accel", "px4-attitude", "ardupilot-attitude", "ardupilot-slew"),
                   "design": ("envelope", "paper")}


# ------------------------------------------------------------------------------------------------ readers
def _num(table: dict, key: str, where: str, *, positive: bool = False, nonneg: bool = False,
         default: Any = None) -> float:
    """``table[key]`` as a float; missing is an error unless a ``default`` is given."""
    if key not in table:
        if default is not None:
            return float(default)
        raise ScenarioError(f"{where}.{key}: missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key}: expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise ScenarioError(f"{where}.{key}: expected > 0, got {value!r}")
    if nonneg and value < 0:
        raise ScenarioError(f"{where}.{key}: expected >= 0, got {value!r}")
    return float(value)


def _array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: expected a numeric array of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ScenarioError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}: non-finite value")
    return arr


def _required_array(table: dict, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    if key not in table:
        raise ScenarioError(f"{where}.{key}: missing")
    return _array(table[key], shape, f"{where}.{key}")


def _check_keys(table: dict, allowed, where: str) -> None:
    """An unknown key is ``where.key: unknown key``; at the top of the file (``where`` empty) it is
    ``key: unknown table or key``."""
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        name, what = (f"{where}.{unknown[0]}", "unknown key") if where else (unknown[0], "unknown table or key")
        raise ScenarioError(f"{name}: {what} (expected one of: {', '.join(sorted(allowed))})")


def _table(doc: dict, key: str) -> dict | None:
    value = doc.get(key)
    if value is not None and not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table [{key}], got {value!r}")
    return value


def _dataclass_from(cls, table: dict, where: str, *, required=None):
    """``cls`` from ``table``: every field is required unless ``required`` names the ones that are."""
    names = {f.name: f for f in fields(cls)}
    _check_keys(table, names, where)
    kwargs = {}
    for name, f in names.items():
        if name not in table:
            if required is None or name in required:
                raise ScenarioError(f"{where}.{name}: missing")
            continue
        value = table[name]
        if isinstance(f.default, str):
            if not isinstance(value, str):
                raise ScenarioError(f"{where}.{name}: expected a string, got {value!r}")
            kwargs[name] = value
        elif isinstance(f.default, tuple):
            kwargs[name] = tuple(float(x) for x in _array(value, (len(f.default),), f"{where}.{name}"))
        else:
            kwargs[name] = _num(table, name, where)
    return cls(**kwargs)


def _choice(value: str, choices: tuple[str, ...], where: str) -> None:
    if value not in choices:
        raise ScenarioError(f"{where}: expected one of {choices}, got {value!r}")


# ------------------------------------------------------------------------------------------------- tables
def _missing_tables(doc: dict) -> None:
    missing = [t for t in REQUIRED_TABLES if t not in doc]
    if missing:
        also = f" (also missing: {', '.join(f'[{t}]' for t in missing[1:])})" if missing[1:] else ""
        raise ScenarioError(f"{missing[0]}: missing table [{missing[0]}]{also}; a scenario file gives every "
                            f"required table, or names the scenario it changes with base = \"paper\"")


def _graph(doc: dict) -> tuple[np.ndarray, np.ndarray]:
    graph = _table(doc, "graph")
    _check_keys(graph, {"pinning", "adjacency"}, "graph")
    if "pinning" not in graph:
        raise ScenarioError("graph.pinning: missing")
    pinning = np.asarray(graph["pinning"], dtype=float) if isinstance(graph["pinning"], list) else None
    if pinning is None or pinning.ndim != 1 or pinning.size == 0:
        raise ScenarioError(f"graph.pinning: expected a list of N pinning gains, got {graph['pinning']!r}")
    n = pinning.size
    pinning = _array(pinning, (n,), "graph.pinning")
    if np.any(pinning < 0):
        raise ScenarioError("graph.pinning: gains must be >= 0")
    adjacency = _required_array(graph, "adjacency", (n, n), "graph")
    if np.any(adjacency < 0):
        raise ScenarioError("graph.adjacency: weights must be >= 0")
    if np.any(np.diag(adjacency) != 0):
        raise ScenarioError("graph.adjacency: the diagonal must be zero (no self-loops)")
    return pinning, adjacency


def _leader(doc: dict) -> Leader:
    table = _table(doc, "leader")
    if "kind" not in table:
        raise ScenarioError("leader.kind: missing")
    kind = table["kind"]
    if kind not in LEADER_KEYS:
        raise ScenarioError(f"leader.kind: expected one of {tuple(LEADER_KEYS)}, got {kind!r}")
    leader = _dataclass_from(Leader, table, "leader", required=("kind",) + LEADER_KEYS[kind])
    if leader.speed_mps <= 0 or (kind != "line" and leader.radius_m <= 0):
        raise ScenarioError("leader.speed_mps / leader.radius_m: expected > 0")
    return leader


def _perturbation(doc: dict) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(W, M, observer amplitude, ω); no table: no perturbation (M = 0, amplitude 0)."""
    pert = _table(doc, "perturbation")
    if pert is None:
        return np.eye(3), np.zeros((3, 6)), 0.0, 1.0
    _check_keys(pert, {"W", "M", "observer_amplitude", "frequency_radps"}, "perturbation")
    return (_required_array(pert, "W", (3, 3), "perturbation"), _required_array(pert, "M", (3, 6), "perturbation"),
            _num(pert, "observer_amplitude", "perturbation", nonneg=True),
            _num(pert, "frequency_radps", "perturbation", nonneg=True))


def _fault(table: Any, i: int, n: int) -> FaultSpec:
    where = f"faults[{i}]"
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table ([[faults]]), got {table!r}")
    _check_keys(table, {"uav", "onset_s", "amplitude_mps2", "shape", "omega_radps", "delta"}, where)
    uav = table.get("uav")
    if not isinstance(uav, int) or isinstance(uav, bool) or not 1 <= uav <= n:
        raise ScenarioError(f"{where}.uav: expected a follower id 1..{n}, got {uav!r}")
    onset = _num(table, "onset_s", where, nonneg=True)
    amp = tuple(float(a) for a in _array(table.get("amplitude_mps2", [0, 0, 0]), (3,), f"{where}.amplitude_mps2"))
    shape = table.get("shape", ["const"] * 3)
    if isinstance(shape, str):
        shape = [shape] * 3
    if not isinstance(shape, list) or len(shape) != 3 or any(s not in FAULT_SHAPES for s in shape):
        raise ScenarioError(f"{where}.shape: expected 3 of {FAULT_SHAPES}, got {shape!r}")
    omega = tuple(float(w) for w in _array(table.get("omega_radps", [0, 0, 0]), (3,), f"{where}.omega_radps"))
    delta = _num(table, "delta", where, default=0.0)
    if not 0.0 <= delta <= 1.0:
        raise ScenarioError(f"{where}.delta: expected 0 <= delta <= 1, got {delta}")
    if not any(amp) and delta == 0:
        raise ScenarioError(f"{where}: no amplitude_mps2 and no delta: the fault would be zero")
    for axis, (a, s, w) in enumerate(zip(amp, shape, omega)):
        if a and s in ("sin", "one_minus_cos") and w == 0:
            raise ScenarioError(f"{where}.omega_radps: axis {axis} is {s!r} with omega 0 (it would be zero)")
    return FaultSpec(uav, onset, amp, tuple(shape), omega, delta)


def _faults(doc: dict, n: int) -> tuple[FaultSpec, ...]:
    """The [[faults]] in file order; several on one UAV add up, listed in onset order, losses summing to ≤ 1."""
    raw = doc.get("faults", [])
    if not isinstance(raw, list):
        raise ScenarioError("faults: expected an array of tables ([[faults]])")
    faults = tuple(_fault(f, i, n) for i, f in enumerate(raw))
    last: dict[int, int] = {}
    loss: dict[int, float] = {}
    for i, f in enumerate(faults):
        j = last.get(f.uav)
        if j is not None and f.onset_s < faults[j].onset_s:
            raise ScenarioError(f"faults[{i}].onset_s: UAV {f.uav}'s faults must be listed in onset order "
                                f"(faults[{j}] starts at {faults[j].onset_s:g} s, this one at {f.onset_s:g} s)")
        last[f.uav] = i
        loss[f.uav] = loss.get(f.uav, 0.0) + f.delta
        if loss[f.uav] > 1.0 + 1e-12:
            raise ScenarioError(f"faults[{i}].delta: UAV {f.uav}'s losses add up to {loss[f.uav]:g} > 1")
    return faults


def _control(doc: dict) -> Control:
    control = _dataclass_from(Control, _table(doc, "control") or {}, "control", required=())
    for name, choices in CONTROL_CHOICES.items():
        _choice(getattr(control, name), choices, f"control.{name}")
    for cap in ("r_cap_position", "r_cap_velocity"):
        if not 0 < getattr(control, cap) < 1:
            raise ScenarioError(f"control.{cap}: expected 0 < cap < 1, got {getattr(control, cap)}")
    if not isinstance(control.airframe, str) or control.airframe not in ("ideal", "realistic") and not (
            control.airframe.startswith("jsbsim:") and len(control.airframe) > len("jsbsim:")):
        raise ScenarioError(f"control.airframe: expected ideal, realistic or jsbsim:<model>, "
                            f"got {control.airframe!r}")
    if not 0 <= control.gain_floor <= 1:
        raise ScenarioError(f"control.gain_floor: expected 0 <= floor <= 1, got {control.gain_floor}")
    return control


def validate(doc: dict, source: str, default_name: str) -> Scenario:
    """A complete document (no ``base`` left) into a :class:`Scenario`, then :func:`preflight`."""
    _check_keys(doc, REQUIRED_TABLES + OPTIONAL_TABLES, "")
    for key in REQUIRED_TABLES + ("perturbation", "control"):
        _table(doc, key)
    _missing_tables(doc)
    sc = doc["scenario"]
    _check_keys(sc, {"name", "seed", "duration_s", "dt_s"}, "scenario")
    name = sc.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"scenario.name: expected a non-empty string, got {name!r}")
    if "seed" not in sc:
        raise ScenarioError("scenario.seed: missing")
    seed = sc["seed"]
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(f"scenario.seed: expected a non-negative integer, got {seed!r}")
    duration = _num(sc, "duration_s", "scenario", positive=True)
    dt = _num(sc, "dt_s", "scenario", positive=True)
    if dt > 0.1:
        raise ScenarioError(f"scenario.dt_s: expected <= 0.1 s, got {dt}")

    pinning, adjacency = _graph(doc)
    n = pinning.size
    leader = _leader(doc)

    form = doc["formation"]
    _check_keys(form, {"offsets_m", "safe_distance_m"}, "formation")
    offsets = _required_array(form, "offsets_m", (n, 3), "formation")
    ds = _num(form, "safe_distance_m", "formation", positive=True)

    init = doc["initial"]
    _check_keys(init, {"position_error_m", "velocity_error_mps"}, "initial")
    pe = _num(init, "position_error_m", "initial", nonneg=True)
    ve = _num(init, "velocity_error_mps", "initial", nonneg=True)

    funnel = _dataclass_from(Funnel, doc["funnel"], "funnel")
    for f_ in fields(Funnel):
        if getattr(funnel, f_.name) <= 0:
            raise ScenarioError(f"funnel.{f_.name}: expected > 0, got {getattr(funnel, f_.name)}")
    if funnel.position_rho_inf_m > funnel.position_rho0_m or funnel.velocity_rho_inf_mps > funnel.velocity_rho0_mps:
        raise ScenarioError("funnel: rho_inf must not exceed rho0 (Definition 2 needs a decreasing funnel)")
    if pe >= funnel.M * funnel.position_rho0_m or ve >= funnel.M * funnel.velocity_rho0_mps:
        raise ScenarioError("initial: the initial errors must lie inside the funnel M*rho(0)")

    det = doc["detection"]
    _check_keys(det, {"gamma_gain"}, "detection")
    gamma_gain = _num(det, "gamma_gain", "detection", positive=True)
    if gamma_gain <= 0.5:
        raise ScenarioError("detection.gamma_gain: expected > 0.5 so that Gamma - sym(Lambda) > 0 (ERRATA 4)")

    trig = doc["trigger"]
    _check_keys(trig, {"eta", "pi_gain", "min_interval_s"}, "trigger")
    eta = _num(trig, "eta", "trigger", nonneg=True)
    if eta > 1:
        raise ScenarioError(f"trigger.eta: expected 0 <= eta <= 1, got {eta}")
    pi_gain = _num(trig, "pi_gain", "trigger", positive=True)
    l0 = _num(trig, "min_interval_s", "trigger", positive=True)

    W, Mp, obs_amp, pert_w = _perturbation(doc)

    dist = _dataclass_from(Disturbance, doc["disturbance"], "disturbance")
    if dist.d_bar_mps2 <= 0:
        raise ScenarioError("disturbance.d_bar_mps2: expected > 0 (the detection threshold needs it)")
    if dist.noise_tau_s <= 0:
        raise ScenarioError("disturbance.noise_tau_s: expected > 0")

    lim = doc["limits"]
    _check_keys(lim, {"command_mps2"}, "limits")
    u_max = _num(lim, "command_mps2", "limits", positive=True)

    scn = Scenario(name=name, seed=seed, duration_s=duration, dt_s=dt, pinning=pinning,
                   adjacency=adjacency, leader=leader, offsets_m=offsets, safe_distance_m=ds,
                   position_error_m=pe, velocity_error_mps=ve, funnel=funnel, gamma_gain=gamma_gain,
                   eta=eta, pi_gain=pi_gain, min_interval_s=l0, W=W, M=Mp, observer_perturbation=obs_amp,
                   perturbation_omega_radps=pert_w, disturbance=dist, command_limit_mps2=u_max,
                   faults=_faults(doc, n), control=_control(doc), source=source)
    preflight(scn)
    return scn
