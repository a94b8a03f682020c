"""The estimator run a few samples behind the control: what makes link jitter not look like a fault. Pure.

Over a real-time link a sample, or the applied-command echo that comes with it, can reach the supervisor after the
tick it belonged to, and a setpoint can reach its vehicle after the step it was meant for (the vehicle then flies
the previous one, and says so in its echo). An estimator that runs at the present must integrate what it has —
the command it computed, not the one flown — and the difference is indistinguishable from a fault: with 0-2 steps
of delay each way and 10 % loss every follower false-alarms (docs/supervisor.md, "Link jitter").

So with ``SupervisorOptions.estimator_lag_ms`` > 0 the fault detector (15) and the DET observer (21)+(23) run
``lag`` samples behind the formation's clock, on every sample and echo that arrived in the meantime, late ones
included; the control law keeps using the present (dead-reckoned) state and the estimates as they are. Per past
step k and follower the estimator needs Ξ_k (or knows it is missing: open loop, as before) and the command the
vehicle applied over [k, k + 1]:

* its echo (sent with Ξ_{k+1}): exact;
* no echo, but a later sample Ξ_{k+j} (j ≤ the look-ahead the lag allows) has come: the applied commands of the
  unknown steps up to it are *chosen* among the commands recently sent to that vehicle (a vehicle flies the
  latest setpoint it has received, so the truth is one of them) as the ones that explain Ξ_{k+j} best — the
  residual is linear in them, so each choice is a few products; at most :data:`MAX_UNKNOWN` unknown steps;
* otherwise (a longer silence, more unknown steps): the command computed, and the follower's residual restarts
  at its next fresh sample (``FormationCore.resync``; counted as ``estimator_resyncs``). A residual integrated
  with a guessed input is not evidence of a fault, so it must not raise one; the observer keeps its f̂.

A choice can absorb at most the difference between two recent commands over one step, so a fault still shows:
what it adds to the residual is not a command the supervisor sent. Detections carry the time of their sample;
they are announced ``lag`` samples later (80 ms at the default real-time lag of the command line).
"""

from __future__ import annotations

import itertools
from collections import deque

import numpy as np

from mavform.frames import ned_to_enu
from mavform.supervisor.samples import MAX_ACCEL_MPS2, plausible

MAX_UNKNOWN = 2          # unknown applied commands resolved by choice before the next fresh sample
CANDIDATES = 6           # the recent commands of a follower one unknown applied command is chosen among
FUTURE_STEPS = 50        # samples further ahead of the tick than this are not kept (a clock jump restarts anyway)


class _Step:
    """What is known of one telemetry step T: samples (as on the wire), echoes, the command computed there."""

    __slots__ = ("T", "xi_ned", "have", "echo_ned", "have_echo", "u", "measurable", "chosen", "have_chosen",
                 "xi_ctrl")

    def __init__(self, T: int, v: int):
        n = v - 1
        self.T = T
        self.xi_ned = np.zeros((v, 6))
        self.have = np.zeros(v, dtype=bool)
        self.echo_ned = np.zeros((n, 3))          # follower i's applied command over [T − dt, T]
        self.have_echo = np.zeros(n, dtype=bool)
        self.u: np.ndarray | None = None          # (n, 3) ENU: the command computed at the tick of T
        self.measurable = np.zeros(n, dtype=bool)  # in the graph or joining, and off the launch rail, at that tick
        self.xi_ctrl: np.ndarray | None = None    # (n, 6) ENU: Ξ the control used at that tick (dead-reckoned)
        self.chosen = np.zeros((n, 3))            # applied over [T, T + dt], chosen from a later sample
        self.have_chosen = np.zeros(n, dtype=bool)


class LaggedEstimator:
    """Samples, echoes and commands of the last few steps, and the estimator step ``lag`` samples behind.

    ``v`` vehicles (index k = sysid − 1, the leader k = 0); ``lag`` ≥ 1 samples. Telemetry time only.
    """

    def __init__(self, v: int, dt_ms: int, lag: int):
        if lag < 1:
            raise ValueError(f"LaggedEstimator: lag must be >= 1 sample, got {lag}")
        self.v, self.n, self.dt_ms, self.lag = v, v - 1, dt_ms, lag
        self.keep = lag + CANDIDATES + 2              # steps kept: the look-ahead and the candidates' commands
        self._steps: dict[int, _Step] = {}
        self._ticked: deque[int] = deque()
        self._resync_from = np.full(self.n, -1, dtype=np.int64)   # restart the residual at a sample ≥ this T
        self._readmit_from = np.full(self.n, -1, dtype=np.int64)  # restart detector and observer rows there
        self._moving_from = np.full(self.n, -1, dtype=np.int64)   # on the launch rail: measured only from here
        self._T_r = -1
        self.resyncs = 0
        self.chosen = 0
        self.late_samples = 0

    def reset(self, T_r: int, on_rail: np.ndarray) -> None:
        """A new formation (a new core) starts at T_r: forget everything. The followers ``on_rail`` (armed at T_r,
        not yet seen armed) are measured at T_r (their initial state) and then only once :meth:`release` says
        from which sample they move."""
        self.__init__(self.v, self.dt_ms, self.lag)
        self._T_r = T_r
        self._moving_from = np.where(on_rail, np.iinfo(np.int64).max, -1)

    def release(self, i: int, T_armed: int) -> None:
        """Follower i's first HEARTBEAT saying armed came with its sample ``T_armed``: it flew the step
        [T_armed − dt, T_armed], so it is measured from T_armed − dt on, where its rows restart (the frozen sample
        there is where the motion starts; the steps before it were frozen while the model said moving)."""
        # sample times are whole ms and dt need not be (21-22 ms apart at 46 Hz): "the sample before T_armed" is
        # the first one after T_armed − 1.5 dt, and a release after the first step is one seen 1.5 dt after T_r
        start = max(T_armed - (3 * self.dt_ms) // 2, self._T_r)
        self._moving_from[i] = start
        if T_armed - self._T_r > (3 * self.dt_ms) // 2:
            self._readmit_from[i] = start

    # -- what arrives --------------------------------------------------------------------------------------
    def _step(self, T: int) -> _Step | None:
        st = self._steps.get(T)
        if st is None:
            if self._ticked and T <= self._ticked[0]:
                return None                           # older than anything kept
            st = self._steps[T] = _Step(T, self.v)
        return st

    def add_sample(self, k: int, vals: tuple, *, late: bool, last_ned: np.ndarray | None, last_tb: int) -> None:
        """LOCAL_POSITION_NED ``vals`` = (T, x, y, z, vx, vy, vz) of vehicle k. On-time samples have passed the
        sample table's checks; a late one (older than that vehicle's latest) is checked here the same way
        (bounds, reach from the latest) and kept only if it is for a step still in the window."""
        T = vals[0]
        if late:
            if not self._ticked or T < self._ticked[0] or T > self._ticked[-1]:
                return
            if not plausible(vals, last_ned, last_tb):
                return
            self.late_samples += 1
        st = self._step(T)
        if st is not None and not st.have[k]:
            st.xi_ned[k] = vals[1:]
            st.have[k] = True

    def add_echo(self, k: int, T: int, accel_ned) -> None:
        """A follower's (k ≥ 1) POSITION_TARGET_LOCAL_NED at T: what it applied over [T − dt, T]."""
        if k < 1 or not self._ticked or T < self._ticked[0] or T > self._ticked[-1] + 3 * self.dt_ms:
            return
        ax, ay, az = accel_ned
        if not ax * ax + ay * ay + az * az <= MAX_ACCEL_MPS2 * MAX_ACCEL_MPS2:     # NaN fails too
            return
        st = self._step(T)
        if st is not None:
            st.echo_ned[k - 1] = accel_ned
            st.have_echo[k - 1] = True

    def readmit(self, i: int, T: int) -> None:
        """Follower i (0-based) admitted at T: its detector and observer rows restart at its first fresh sample
        from T on (what ``FormationCore.readmit`` does at once when the estimator runs at the present)."""
        self._readmit_from[i] = T

    # -- the tick ------------------------------------------------------------------------------------------
    def begin_tick(self, T: int, measurable: np.ndarray, xi_ctrl: np.ndarray) -> None:
        """The tick of T starts: which followers its samples may be measured for, and the followers' Ξ (n, 6,
        ENU) the control uses (the estimator's stand-in for a sample that never comes, as without a lag)."""
        st = self._step(T) or _Step(T, self.v)
        self._steps[T] = st
        st.measurable = np.asarray(measurable, dtype=bool).copy()
        st.xi_ctrl = np.array(xi_ctrl, dtype=float)
        self._ticked.append(T)

    def end_tick(self, T: int, u_enu: np.ndarray) -> None:
        """The command computed at the tick of T (what was sent)."""
        self._steps[T].u = np.array(u_enu, dtype=float)
        while len(self._ticked) > self.keep:
            self._steps.pop(self._ticked.popleft(), None)
        first, horizon = self._ticked[0], T + FUTURE_STEPS * self.dt_ms
        for T_old in [t for t in self._steps if t < first or t > horizon]:
            del self._steps[T_old]

    def run(self, core, T_r: int) -> tuple[list, list, list]:
        """The estimator step ``lag`` ticks back, if there is one: (detections, triggers, clearings)."""
        ticked = self._ticked
        if len(ticked) <= self.lag:
            return [], [], []
        idx = len(ticked) - 1 - self.lag
        st = self._steps[ticked[idx]]
        if st.u is None:
            return [], [], []
        ahead = [self._steps[ticked[j]] for j in range(idx + 1, len(ticked))]
        behind = [self._steps[ticked[j]] for j in range(max(0, idx - CANDIDATES + 1), idx + 1)]
        t = (st.T - T_r) / 1000.0
        fresh = st.have[1:] & st.measurable & ((st.T >= self._moving_from) | (st.T == self._T_r))
        xi = np.where(st.have[1:, None], _enu(st.xi_ned[1:]), st.xi_ctrl)
        det = core.detector
        if det.x_hat is None:
            # the first step: a follower without its sample of T_r starts from the control's dead-reckoned state,
            # which on the launch rail runs ahead of the frozen vehicle: its rows restart at its first sample
            late_start = ~fresh & (self._readmit_from < 0)
            self._readmit_from[late_start] = st.T
        else:
            readmit = fresh & (self._readmit_from >= 0) & (self._readmit_from <= st.T)
            if readmit.any():
                core.observer.reset(xi, readmit)
                core.resync(xi, readmit)
                self._readmit_from[readmit] = -1
            resync = fresh & (self._resync_from >= 0) & (self._resync_from <= st.T)
            if resync.any():
                core.resync(xi, resync)
                self._resync_from[resync] = -1
        detections, triggers = core.measure(t, xi, fresh)
        applied = self._applied(core, st, ahead, behind)
        core.advance(t, xi, applied)
        return detections, triggers, det.cleared

    def present_f_hat(self, core) -> np.ndarray:
        """f̂ at the present tick for the law to compensate with: a copy of the observer, which :meth:`run` left
        ``lag`` − 1 steps behind, run forward over the samples that have come since, with the commands known to
        have been applied (echo, chosen) or else the ones sent. Only the control uses it: it feeds no detection,
        so a guessed input costs a little compensation error for a few samples, never an alarm; the next tick
        starts again from the sound, lagged observer. Without a fault f̂ ≈ 0 either way; with one it compensates
        ``lag`` − 1 samples sooner (the post-fault error under 0-50 ms jitter, docs/supervisor.md)."""
        obs = core.observer
        ticked = self._ticked
        # the step the lagged observer has reached; before its first step, the formation's first sample (where
        # the clone's first sample() initialises it, as the observer itself will be)
        first = len(ticked) - self.lag if obs.x is not None else 0
        if first < 0 or len(ticked) < 2:
            return obs.f_hat
        fwd = obs.clone()
        member = core.active | core.joining
        readmit = self._readmit_from.copy()             # rows that restart at a sample ≥ this T (as in run())
        for j in range(first, len(ticked) - 1):
            a, nxt = self._steps[ticked[j]], self._steps[ticked[j + 1]]
            if a.u is None:
                break
            fresh = a.have[1:] & a.measurable & member & (a.T >= self._moving_from)
            xi = np.where(a.have[1:, None], _enu(a.xi_ned[1:]), a.xi_ctrl)
            rows = fresh & (readmit >= 0) & (readmit <= a.T)
            if rows.any() and fwd.x is not None:
                fwd.reset(xi, rows)
                readmit[rows] = -1
            fwd.sample((a.T - self._T_r) / 1000.0, xi, fresh)
            applied = np.where(a.have_chosen[:, None], a.chosen, a.u)
            applied = np.where(nxt.have_echo[:, None], _enu(nxt.echo_ned), applied)
            fwd.propagate((a.T - self._T_r) / 1000.0, applied)
        f_hat = fwd.f_hat
        restart = readmit >= 0                          # rows whose restart sample has not come yet
        f_hat[restart] = obs.f_hat[restart]
        return f_hat

    def _applied(self, core, st: _Step, ahead: list[_Step], behind: list[_Step]) -> np.ndarray:
        """The command each follower applied over [T, T + dt] (ENU, (n, 3)): echo, chosen, or computed."""
        applied = st.u.copy()
        nxt = ahead[0] if ahead else None
        known = st.have_chosen.copy()
        applied[known] = st.chosen[known]
        if nxt is not None:
            echo = nxt.have_echo & ~known
            if echo.any():
                applied[echo] = _enu(nxt.echo_ned[echo])
            known |= nxt.have_echo
        unknown = np.flatnonzero(~known & (core.active | core.joining))
        for i in unknown.tolist():
            if not self._choose(core, i, st, ahead, behind, applied):
                applied[i] = st.u[i]
                self._resync_from[i] = st.T + self.dt_ms
                self.resyncs += 1
        return applied

    def _choose(self, core, i: int, st: _Step, ahead: list[_Step], behind: list[_Step],
                applied: np.ndarray) -> bool:
        """Choose follower i's unknown applied commands from [T, T + dt] to its next fresh sample (within the
        look-ahead) as the recent commands that explain that sample best; False if there is no such sample or
        more than :data:`MAX_UNKNOWN` unknown steps."""
        steps = [st] + ahead
        target = None
        for j in range(1, len(steps)):
            if steps[j].have[i + 1] and steps[j].measurable[i] and steps[j].T >= self._moving_from[i]:
                target = j
                break
        if target is None:
            return False
        slots: list[int] = []                       # steps s (0-based from st) whose applied command is unknown
        inputs = []
        for s in range(target):
            a = steps[s]
            nxt = steps[s + 1]
            if s == 0:
                inputs.append(None)
                slots.append(0)
            elif a.have_chosen[i]:
                inputs.append(a.chosen[i])
            elif nxt.have_echo[i]:
                inputs.append(_enu(nxt.echo_ned[i]))
            else:
                inputs.append(None)
                slots.append(s)
        if len(slots) > MAX_UNKNOWN:
            return False
        history = behind[:-1] + steps[:target]      # the commands sent up to each slot
        base = len(behind) - 1                       # index of st in history
        options = []
        zero = np.zeros(3)
        for s in slots:
            window = history[max(0, base + s - CANDIDATES + 1): base + s + 1]
            cands = [h.u[i] for h in window if h.u is not None]
            if window[0].T - self._T_r < CANDIDATES * self.dt_ms:
                cands.insert(0, zero)              # the warm-up's zero setpoints, which may still arrive late
            options.append(_distinct(cands))
        det = core.detector
        phi, gam, a_z = det.phi, det.gam_u, det.a_z
        x_est = det.x_hat[i] + det.z[i]             # the detector's state at T after its measurement
        z_k = det.z[i]
        xi_target = _enu(steps[target].xi_ned[i + 1][None, :])[0]
        best, best_res, best_z = None, np.inf, None
        fits = []                                   # the predicted target residual of every consistent choice
        gamma2 = det.gamma * det.gamma
        for combo in itertools.product(*options):
            x = x_est
            it = iter(combo)
            for s in range(target):
                u = inputs[s] if inputs[s] is not None else next(it)
                x = x @ phi.T + u @ gam.T
            z = xi_target - x + z_k @ np.linalg.matrix_power(a_z, target).T
            r = float(z @ z)
            if r <= gamma2:
                fits.append(z)
            if r < best_res:
                best, best_res, best_z = combo, r, z
        # the choice is one of the histories a fault-free vehicle could have flown; the residual may be off by as
        # much as the others differ from it, so an alarm must clear that too (FaultDetector.margin)
        spread = max((float(np.linalg.norm(z - best_z)) for z in fits), default=0.0)
        det.margin[i] += spread
        for s, u in zip(slots, best):
            if s == 0:
                applied[i] = u
            else:
                steps[s].chosen[i] = u
                steps[s].have_chosen[i] = True
        self.chosen += len(slots)
        return True


def _enu(x_ned: np.ndarray) -> np.ndarray:
    """NED rows (…, 3) or (…, 6) → ENU."""
    if x_ned.shape[-1] == 3:
        return ned_to_enu(x_ned)
    return np.hstack([ned_to_enu(x_ned[..., :3]), ned_to_enu(x_ned[..., 3:])])


def _distinct(cands: list[np.ndarray]) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    for c in reversed(cands):                      # newest first
        if not any(np.array_equal(c, o) for o in out):
            out.append(c)
    return out
