"""Telemetry logs (``.tlog``): the standard format of MAVProxy / QGroundControl / pymavlink's ``mavlogdump.py``.

Each record is an 8-byte big-endian timestamp (µs since the Unix epoch, wall clock) followed by ONE raw MAVLink
packet. The supervisor writes everything it receives (split into packets) and everything it sends, and flushes
whole records every tick (:class:`TlogWriter`), so a run killed by a signal — even ``kill -9`` — leaves a log that
parses to its last whole record (``kill -9`` in the middle of a write can tear the last record: see the writer).
The records are read by :func:`~mavform.supervisor.tlog_reader.iter_tlog`, which resynchronises after damaged
bytes (overwritten, inserted, in front, a torn tail) and counts what it skipped (:class:`TlogDamage`).

:func:`read_runlog` rebuilds a :class:`~mavform.runlog.RunLog` from a supervisor tlog, for the metrics
(DESIGN §7) and the figures, from what is on the wire only:

* the formation clock: NAMED_VALUE_INT ``mf_t0`` (value = the telemetry ``time_boot_ms`` T_r that is t = 0;
  ``mf_armed`` = 1 if this supervisor armed the fleet itself, so the vehicles' flight time τ equals t);
* the estimator's lag: NAMED_VALUE_INT ``mf_lag`` (samples; 0 without :mod:`mavform.supervisor.lagged`): the
  estimator fields of ``mf_state`` are of that many samples earlier, and are read back to their own samples;
* one tick per DEBUG_FLOAT_ARRAY ``mf_state`` (time_usec = t in µs; per follower [f̂ ENU x, y, z, ‖z‖, trigger
  fired, detected, in its funnel], :data:`STATE_FIELDS` floats each, chunked by ``array_id``) and the funnels
  from ``mf_funnel`` (each follower's t0, ρ0 when they change) and ``mf_fspec`` (ρ∞, l, M of the funnels flown:
  an attitude output's envelope design, not the file's), so the funnel violations are counted against the
  funnels the supervisor flew (reopened at entries, not at all while joining or out), not a nominal one;
* Ξ from the LOCAL_POSITION_NED received (a sample missing at a tick is the carried state moved on one step with
  the acceleration in force over that step, :func:`propagate_samples`, exactly as the supervisor did), the
  leader's acceleration from
  its POSITION_TARGET_LOCAL_NED, u from the SET_POSITION_TARGET_LOCAL_NED sent;
* the true fault f and wind d (only known to the simulator, so passed in as ``truth``) replayed from the
  scenario, step by step from τ = 0
  as ``mavform.reproduce`` does (``f = faults.total(u_all, t)``, ``d = wind.value(t)``, ``wind.advance(dt)``),
  with the commands that were sent. Faults injected live by PARAM_SET (``SIM_FLT_*``) are NOT in that
  reconstruction, nor is anything when the supervisor took over a fleet already flying (``mf_armed`` = 0):
  ``f_true``/``d_true`` are then None, and so they are when a follower's SIM_DIST_SEED (asked at every start)
  is not the scenario's (``meta["wind_seed_mismatch"]``: a fleet started with another ``--seed``).
* guard counters from the last NAMED_VALUE_INT ``mf_guard`` / ``mf_reinit``;
* faults injected live: a vehicle broadcasts PARAM_VALUE on every link when a parameter changes (as ArduPilot
  does), so a non-zero ``SIM_FLT_AX/AY/AZ/DELTA`` in the tlog is a live fault whose onset is the vehicle's next
  step (``meta["live_faults"]``); the metrics count its detection as a detection, not a false alarm.
* the vehicles' fault clock (their flight time τ, which schedules the scenario's faults; it equals t only when
  this supervisor armed the fleet, ``mf_armed`` = 1): ``meta["flight_time_at_start_s"]`` is each follower's τ at
  t = 0 (0 for all when armed here; at a take-over known only for a follower that announced a scheduled fault's
  activation, STATUSTEXT ``scheduled fault active at τ s``, while this supervisor listened — its sample gives
  τ − t; None otherwise), ``meta["fault_activations"]`` those announcements, and ``meta["fault_params_at_start"]``
  each follower's ``SIM_FLT_*`` values in force at the start (the answers to the take-over's PARAM_REQUEST_READ,
  or values broadcast before ``mf_t0``; None: no answer): non-zero while a fault acts, ``SIM_FLT_START`` its
  onset in τ. The metrics map the scheduled onsets into t with them (mavform/metrics.py).

Only the first formation segment (from the first ``mf_t0`` to the next) is read.
"""

from __future__ import annotations

import os
import re
import struct
import sys
import time
from pathlib import Path

import numpy as np

from mavform.frames import ned_to_enu
from mavform.plant.world import wind_seed
from mavform.link.codec import mavlink
from mavform.link.params import ParamEncoding, decode_param
from mavform.core.detection import threshold
from mavform.runlog import RunLog
from mavform.supervisor.publish import FOLLOWERS_PER_CHUNK, FUNNEL_NAME, FUNNEL_SPEC_NAME, STATE_FIELDS, STATE_NAME
from mavform.supervisor.samples import propagate_samples
from mavform.supervisor.tlog_reader import TlogDamage, iter_tlog

_TS = struct.Struct(">Q")


class TlogWriter:
    """Append-only tlog writer, in whole records; ``write`` stamps a packet with the wall clock (µs) unless told.

    Records are collected in memory and written by :meth:`flush` with one ``os.write`` of whole records (the
    shell flushes every tick), never through a buffered file that empties itself when *its* buffer is full — that
    cut records anywhere, at every buffer boundary. A kill now loses at most the records not yet flushed (the
    current tick), and a caught signal (SIGTERM, SIGINT) always leaves the file on a record boundary. Between
    flushes the buffer is written by itself when it holds :data:`AUTO_FLUSH_BYTES` or its oldest record is
    :data:`AUTO_FLUSH_AGE_US` old (before the formation starts nobody flushes per tick).

    ``kill -9`` *during* a write is the one exception, and no tlog writer can avoid it without padding records:
    Linux checks for a fatal signal before it copies each page (folio) of a ``write`` and returns what it has
    copied (``generic_perform_write``), so the last record can be cut where it crosses a page boundary. The file
    then ends on a page boundary with less than one record torn off, and readers stop there, as with the torn
    tail of any append-only log: :func:`iter_tlog` and pymavlink's tlog reader (so ``mavlogdump.py``) yield
    every whole record and no BAD_DATA (a test cuts a log at every byte of its last records); ``iter_tlog``
    counts the torn bytes (:class:`TlogDamage`), and :func:`read_runlog` says so on stderr.
    """

    AUTO_FLUSH_BYTES = 1 << 16
    AUTO_FLUSH_AGE_US = 500_000

    def __init__(self, path, *, clock_us=None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_BINARY", 0),
                                       0o644)
        self._clock_us = clock_us or (lambda: time.time_ns() // 1000)
        self._buf = bytearray()
        self._first_us: int | None = None      # stamp of the oldest record not yet written
        self.records = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        self.write_many((packet,), t_us)

    def write_many(self, packets, t_us: int | None = None) -> None:
        if self._fd is None:
            return
        t = self._clock_us() if t_us is None else t_us
        stamp = _TS.pack(t)
        buf = self._buf
        for p in packets:
            buf += stamp
            buf += p
            self.records += 1
        if self._first_us is None:
            self._first_us = t
        if len(buf) >= self.AUTO_FLUSH_BYTES or t - self._first_us >= self.AUTO_FLUSH_AGE_US:
            self.flush()

    def flush(self) -> None:
        """Write every whole record collected so far (one ``os.write``, repeated only for a short write)."""
        if self._fd is None or not self._buf:
            return
        done, n = 0, len(self._buf)
        with memoryview(self._buf) as view:
            while done < n:
                done += os.write(self._fd, view[done:])
        self._buf.clear()
        self._first_us = None

    def close(self) -> None:
        if self._fd is not None:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: the fault parameters whose PARAM_VALUE (broadcast by a vehicle when set) marks a live fault's onset
LIVE_FAULT_PARAMS = ("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ", "SIM_FLT_DELTA")
#: what a take-over asks every follower at its start (RunPhase._start): the fault acting now and its onset in τ
FAULT_STATE_PARAMS = LIVE_FAULT_PARAMS + ("SIM_FLT_START",)
#: what every start asks every follower (RunPhase._request_params): the SITL's wind seed, against the scenario's
WIND_SEED_PARAM = "SIM_DIST_SEED"
#: and its wind bound, against the scenario's d̄ (FleetEvents.wind_bound)
WIND_BOUND_PARAM = "SIM_DIST_MAX"
#: a PARAM_VALUE later than this after the start answers no request of the start (a lost answer, then a change)
ANSWER_MS = 1000
#: the STATUSTEXT a SITL vehicle sends when its scheduled fault starts acting (sitl/vehicle.py check_timers)
_ACTIVATION = re.compile(r"scheduled fault active at (-?[0-9.]+) s")


def _name_id(msg) -> str:
    name = msg.param_id
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return name.rstrip("\x00")


def _name(msg) -> str:
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return name.rstrip("\x00")


def read_runlog(path, scn, *, supervisor_sysid: int = 200, truth=None, warn: bool = True) -> RunLog:
    """Rebuild the run of the first formation segment of a supervisor tlog (see the module docstring).

    ``truth``: what only the simulator knows, ``(faults, wind)`` as made for the scenario by the plant
    (``fleet_faults(scn), fleet_wind(scn)``), fresh (the wind is advanced here); None: ``f_true``/``d_true`` None.
    Damaged bytes in the part read are skipped (:mod:`mavform.supervisor.tlog_reader`), recorded in
    ``meta["tlog_damage"]`` (:meth:`TlogDamage.as_dict`; absent from a clean log) and, with ``warn``, told in one
    line on stderr (``warning: FILE: 1000 bytes skipped in 1 damaged region(s) (records after them kept)``).
    """
    n = scn.n_followers
    t0_ms = None
    armed = False
    ticks: dict[int, np.ndarray] = {}          # t_us -> (n, 6)
    samples: list[dict[int, np.ndarray]] = [dict() for _ in range(n + 1)]   # per vehicle: tb -> NED (6,)
    leader_acc: dict[int, np.ndarray] = {}
    setpoints: list[dict[int, np.ndarray]] = [dict() for _ in range(n)]
    echoes: list[dict[int, np.ndarray]] = [dict() for _ in range(n)]   # POSITION_TARGET_LOCAL_NED per follower
    guard = reinit = 0
    last_tb = [-1] * (n + 1)
    param_seen: dict[tuple[int, str], float] = {}
    live: list[dict] = []                      # faults injected by PARAM_SET during the run (SIM_FLT_*)
    funnel_events: list[tuple] = []            # (t_us, follower, t0, ρ0 (6)): a follower's funnel changed
    funnel_spec = None                         # mf_fspec: ρ∞, l, M (6 each) of the funnels flown (None: the file's)
    lag = 0                                    # mf_lag: the estimator's lag, samples
    requested: set[tuple[int, str]] = set()    # (sysid, name) of the take-over's PARAM_REQUEST_READs unanswered
    wind_seeds: list[int | None] = [None] * n  # each follower's SIM_DIST_SEED, as it answered (None: no answer)
    autopilot: list[int | None] = [None] * (n + 1)   # HEARTBEAT autopilot per vehicle (how its params are encoded)
    at_start: list[dict | None] = [None] * n   # per follower: SIM_FLT_* in force at the start
    activations: list[tuple[int, float, int]] = []   # (follower, τ announced, time_boot_ms of its sample)
    damage = TlogDamage()
    for _, msg in iter_tlog(path, damage):
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if src == supervisor_sysid:
            if mtype == "NAMED_VALUE_INT":
                name = _name(msg)
                if name == "mf_t0":
                    if t0_ms is not None:
                        break
                    t0_ms = int(msg.value)
                elif name == "mf_lag":
                    lag = max(int(msg.value), 0)
                elif name == "mf_armed":
                    armed = bool(msg.value)
                elif name == "mf_guard":
                    guard = int(msg.value)
                elif name == "mf_reinit":
                    reinit = int(msg.value)
            elif mtype == "DEBUG_FLOAT_ARRAY" and t0_ms is not None and _name(msg) == FUNNEL_NAME:
                if 0 <= msg.array_id < n:
                    funnel_events.append((int(msg.time_usec), int(msg.array_id), float(msg.data[0]),
                                          np.asarray(msg.data[1:7], dtype=float)))
            elif mtype == "DEBUG_FLOAT_ARRAY" and t0_ms is not None and _name(msg) == FUNNEL_SPEC_NAME:
                if funnel_spec is None:
                    funnel_spec = np.asarray(msg.data[:18], dtype=float).reshape(3, 6)
            elif mtype == "DEBUG_FLOAT_ARRAY" and t0_ms is not None and _name(msg) == STATE_NAME:
                row = ticks.setdefault(int(msg.time_usec), np.zeros((n, STATE_FIELDS)))
                lo = msg.array_id * FOLLOWERS_PER_CHUNK
                k = min(FOLLOWERS_PER_CHUNK, n - lo)
                if k > 0:
                    row[lo:lo + k] = np.asarray(msg.data[:k * STATE_FIELDS]).reshape(k, STATE_FIELDS)
            elif mtype == "PARAM_REQUEST_READ" and 2 <= msg.target_system <= n + 1:
                requested.add((msg.target_system, _name_id(msg)))
            elif mtype == "SET_POSITION_TARGET_LOCAL_NED" and 2 <= msg.target_system <= n + 1:
                setpoints[msg.target_system - 2].setdefault(int(msg.time_boot_ms),
                                                            np.array([msg.afx, msg.afy, msg.afz]))
        elif 1 <= src <= n + 1:
            if mtype == "LOCAL_POSITION_NED":
                samples[src - 1].setdefault(int(msg.time_boot_ms),
                                            np.array([msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz]))
                last_tb[src - 1] = max(last_tb[src - 1], int(msg.time_boot_ms))
            elif mtype == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS:
                autopilot[src - 1] = int(msg.autopilot)
            elif mtype == "PARAM_VALUE" and src >= 2 and _name_id(msg) == WIND_SEED_PARAM:
                # an INT32: PX4 puts its bytes in the float, ArduPilot casts it (mavform.link.params)
                encoding = (ParamEncoding.C_CAST if autopilot[src - 1] == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                            else ParamEncoding.BYTEWISE)
                is_int = msg.param_type == mavlink.MAV_PARAM_TYPE_INT32
                wind_seeds[src - 2] = int(decode_param(float(msg.param_value), is_int, encoding))
            elif mtype == "PARAM_VALUE" and src >= 2 and _name_id(msg) in FAULT_STATE_PARAMS:
                name, value = _name_id(msg), float(msg.param_value)
                answer = (src, name) in requested and (t0_ms is None or last_tb[src - 1] - t0_ms <= ANSWER_MS)
                if t0_ms is None or answer:         # the state at the start, not a change
                    requested.discard((src, name))
                    at_start[src - 2] = {**(at_start[src - 2] or {}), name: value}
                    param_seen[(src, name)] = value
                elif name in LIVE_FAULT_PARAMS and value != param_seen.get((src, name), 0.0):
                    param_seen[(src, name)] = value
                    if value != 0.0:            # a live fault's onset: it acts from the vehicle's next step
                        live.append({"uav": src - 1, "param": name, "value": value,
                                     "onset_s": round((last_tb[src - 1] - t0_ms) / 1000.0 + scn.dt_s, 6)})
            elif mtype == "STATUSTEXT" and src >= 2 and last_tb[src - 1] >= 0:
                text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else msg.text
                hit = _ACTIVATION.search(text)
                if hit:                             # sent at the sample it acts from, before that sample
                    activations.append((src - 2, float(hit.group(1)), last_tb[src - 1] + round(scn.dt_s * 1000)))
            elif mtype == "POSITION_TARGET_LOCAL_NED" and src == 1:
                leader_acc.setdefault(int(msg.time_boot_ms), np.array([msg.afx, msg.afy, msg.afz]))
            elif mtype == "POSITION_TARGET_LOCAL_NED":
                echoes[src - 2].setdefault(int(msg.time_boot_ms), np.array([msg.afx, msg.afy, msg.afz]))
    if damage.regions and warn:
        print(f"warning: {path}: {damage.describe()}", file=sys.stderr)
    step_ms = round(scn.dt_s * 1000)
    for i in range(n):
        if not setpoints[i]:
            # a ground station's log: the setpoints went to the vehicles only, but each vehicle echoes the command
            # it flies (at sample k the one of sample k - 1, sitl/fleet_model.py), at the GCS link's rate: u from
            # those, so the positions between samples are not propagated as if nothing accelerated them
            setpoints[i] = {tb - step_ms: a for tb, a in echoes[i].items()}
    if t0_ms is None or not ticks:
        raise ValueError(f"{path}: no formation ticks (no mf_t0 / mf_state records from sysid {supervisor_sysid})")

    t_us = np.array(sorted(ticks))
    K = len(t_us)
    t = t_us / 1e6
    tb = t0_ms + np.round(t_us / 1000).astype(np.int64)
    state = np.stack([ticks[k] for k in t_us])               # (K, n, 6)

    def series(table: dict[int, np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value in force at each tick (latest key <= tb), its age in s and its key (-1 before the first; the
        value is NaN there)."""
        keys = np.array(sorted(table), dtype=np.int64)
        out = np.full((K, width), np.nan)
        age = np.zeros(K)
        key = np.full(K, -1, dtype=np.int64)
        if keys.size:
            vals = np.stack([table[k] for k in keys])
            idx = np.searchsorted(keys, tb, side="right") - 1
            ok = idx >= 0
            out[ok] = vals[idx[ok]]
            age[ok] = (tb[ok] - keys[idx[ok]]) / 1000.0
            key[ok] = keys[idx[ok]]
        return out, age, key

    acc0, _, _ = series(leader_acc, 3)
    acc0 = np.nan_to_num(ned_to_enu(acc0))
    u = np.zeros((K, n, 3))
    for i in range(n):
        sp, _, _ = series(setpoints[i], 3)
        u[:, i] = np.nan_to_num(ned_to_enu(sp))
    # Ξ as the supervisor used it (Supervisor._carry): the sample of the tick, or the carried state moved on one
    # step with the acceleration in force over that step (the leader's published target, a follower's last
    # command); a sample newer than the carried state replaces it.
    smp = np.zeros((K, n + 1, 6))
    ages = np.zeros((K, n + 1))
    keys = np.zeros((K, n + 1), dtype=np.int64)
    acc = np.zeros((K, n + 1, 3))
    for v in range(n + 1):
        s, ages[:, v], keys[:, v] = series(samples[v], 6)
        smp[:, v] = np.nan_to_num(np.concatenate([ned_to_enu(s[:, :3]), ned_to_enu(s[:, 3:])], axis=1))
        acc[:, v] = acc0 if v == 0 else np.vstack([np.zeros((1, 3)), u[:-1, v - 1]])
    xi_all = np.zeros((K, n + 1, 6))
    dr = np.zeros((n + 1, 6))
    prev_tb = -1
    for k in range(K):
        newer = keys[k] > prev_tb
        from_sample = propagate_samples(smp[k], ages[k], acc[k])
        if newer.all():
            dr = from_sample
        else:
            step = propagate_samples(dr, np.full(n + 1, max(tb[k] - prev_tb, 0) / 1000.0), acc[k])
            dr = np.where(newer[:, None], from_sample, step)
        xi_all[k] = dr
        prev_tb = tb[k]
    leader, xi = xi_all[:, 0], xi_all[:, 1:]
    offsets = np.hstack([scn.offsets_m, np.zeros((n, 3))])
    h = xi - leader[:, None, :] - offsets
    in_funnel = state[:, :, 6] > 0.5
    est = _unlag(state[:, :, :6], lag)
    f_hat = est[:, :, 0:3]
    residual = est[:, :, 3]
    triggers = est[:, :, 4] > 0.5
    detected = est[:, :, 5] > 0.5
    bound = _funnel_bounds(t_us, n, funnel_events, scn, funnel_spec)
    detect_time = np.full(n, np.nan)
    for i in range(n):
        hit = np.flatnonzero(detected[:, i])
        if hit.size:
            detect_time[i] = t[hit[0]]

    f_true = d_true = None
    expected = [wind_seed(scn, i + 1) for i in range(n)]
    other_wind = [i + 1 for i in range(n) if wind_seeds[i] is not None and wind_seeds[i] != expected[i]]
    clock = _fault_clock(n, t0_ms, armed, activations, at_start, scn.dt_s)
    other_faults = _schedule_mismatch(scn, armed, wind_seeds, clock["fault_activations"], live, float(t[-1]))
    if armed and truth is not None and not other_wind and not other_faults:
        faults, wind = truth
        f_true, d_true = np.zeros((K, n, 3)), np.zeros((K, n, 3))
        dt = scn.dt_s
        steps = np.round(t / dt).astype(int)
        k_sim = 0
        for k in range(K):
            while k_sim < steps[k]:       # ticks the supervisor never saw: keep the wind in step
                wind.advance(dt)
                k_sim += 1
            tk = steps[k] * dt
            u_all = np.vstack([acc0[k], u[k]])
            f_true[k] = faults.total(u_all, tk)[1:]
            d_true[k] = wind.value(tk)[1:]
            wind.advance(dt)
            k_sim += 1
    gamma = threshold(scn.gamma_gain, scn.disturbance.d_bar_mps2, scn.dt_s, scn.control.threshold)
    meta = {"variant": "proposed", "source": str(path), "t0_ms": t0_ms, "armed_by_supervisor": armed,
            "live_faults": live, "wind_seed_mismatch": other_wind, "fault_schedule_mismatch": other_faults, **clock}
    if damage.regions:
        meta["tlog_damage"] = damage.as_dict()
    return RunLog(t, leader, xi, u, h, f_hat, residual, triggers, f_true, d_true, detect_time, gamma,
                  guard, reinit, None, meta=meta, bound=bound, in_funnel=in_funnel)


def _fault_clock(n: int, t0_ms: int, armed: bool, activations, at_start, dt_s: float) -> dict:
    """The meta fields of the vehicles' fault clock (module docstring): τ at t = 0 per follower, the activations
    announced (τ and t), the SIM_FLT_* values at the start."""
    tau0: list[float | None] = [0.0 if armed else None] * n
    seen = []
    for i, tau, tb in activations:
        t_act = (tb - t0_ms) / 1000.0
        offset = tau - t_act          # τ and t are whole samples: τ − t too (the text rounds τ to 10 ms)
        if dt_s > 0.0105:
            offset = round(offset / dt_s) * dt_s
        seen.append({"uav": i + 1, "flight_time_s": tau, "t_s": round(t_act, 6)})
        if not armed and tau0[i] is None:
            tau0[i] = round(offset, 6)
    return {"flight_time_at_start_s": tau0, "fault_activations": seen, "fault_params_at_start": at_start}


def _schedule_mismatch(scn, armed: bool, wind_seeds, seen: list[dict], live: list[dict], t_end: float) -> list:
    """The followers whose scheduled fault, as the fleet announced it (``scheduled fault active at τ s``), is not
    the scenario's: a fleet started with another ``--scenario`` (the metrics would judge detection against faults
    that were never flown: a real detection counted as a false alarm, a fault that never acted "never
    detected"). Judged only where it can be: this supervisor armed the fleet (τ = t), the follower is a mavform
    SITL (it answered SIM_DIST_SEED), and no fault was set live on it (which replaces the schedule). The
    scenario's first fault of a follower is announced at its onset (to the 10 ms the text gives, a sample
    later at most); one due in the run's last two samples may not have been. Returns ``[{"uav", "announced_s",
    "scenario_s"}]`` (None: none)."""
    if not armed:
        return []
    dt = scn.dt_s
    first: dict[int, float] = {}
    for f in scn.faults:
        if f.delta > 0 or any(a != 0 for a in f.amplitude_mps2):
            first.setdefault(f.uav, float(f.onset_s))
    told: dict[int, float] = {}
    for a in seen:
        told.setdefault(a["uav"], a["flight_time_s"])
    live_uavs = {int(lf["uav"]) for lf in live}
    out = []
    for i, answered in enumerate(wind_seeds):
        uav = i + 1
        if answered is None or uav in live_uavs:
            continue
        want, got = first.get(uav), told.get(uav)
        if got is None and want is not None and want > t_end - 2 * dt:
            want = None                                   # due at the run's end: its announcement may not have come
        if (want is None) != (got is None) or (want is not None and abs(want - got) > dt + 0.011):
            out.append({"uav": uav, "announced_s": got, "scenario_s": want})
    return out


def _funnel_bounds(t_us: np.ndarray, n: int, events: list[tuple], scn, published=None) -> np.ndarray | None:
    """Every follower's funnel bound M ρ_i(t) (K, N, 6) at the ticks ``t_us``, from its ``mf_funnel`` events: an
    event published at tick t applies from the next tick on (the first, at t = 0, from t = 0). None without any.
    ρ∞, l and M are the ``published`` ones (``mf_fspec``, rows ρ∞, l, M), else the scenario's (a tlog of a
    supervisor before 16 Dec 2026, which flew the file's unless its output was an attitude one)."""
    if not events:
        return None
    from mavform.core.ppc import FunnelSpec

    spec = FunnelSpec.from_scenario(scn.funnel)
    if published is not None:
        spec = FunnelSpec(spec.rho0, published[0], published[1], published[2])
    K = len(t_us)
    t0 = np.full((K, n, 6), np.nan)
    rho0 = np.full((K, n, 6), np.nan)
    events = sorted(events, key=lambda e: e[0])
    first = events[0][0]
    for t_ev, i, t0_i, rho0_i in events:
        lo = int(np.searchsorted(t_us, t_ev, side="left" if t_ev == first else "right"))
        t0[lo:, i] = t0_i
        rho0[lo:, i] = rho0_i
    t = (t_us / 1e6)[:, None, None]
    rho = (rho0 - spec.rho_inf) * np.exp(-spec.decay * (t - t0)) + spec.rho_inf
    return np.where(np.isnan(rho), np.inf, spec.M * rho)


def _unlag(est: np.ndarray, lag: int) -> np.ndarray:
    """The estimator's fields (K, n, 6) of mf_state moved back to the samples they are of: with a lag of ``lag``
    samples (``mf_lag``; mavform.supervisor.lagged) the record of tick k carries the estimate of sample k − lag.
    The last ``lag`` samples, not yet estimated when the run stopped, repeat the last estimate (no trigger)."""
    if lag <= 0 or lag >= len(est):
        return est
    out = np.empty_like(est)
    out[:-lag] = est[lag:]
    out[-lag:] = est[-1]
    out[-lag:, :, 4] = 0.0
    return out
