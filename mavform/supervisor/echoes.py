"""What the followers' echoes say about the setpoints they fly (``accel`` output). Pure; used by
:class:`~mavform.supervisor.run.RunPhase`, whose machine's attributes it uses.

Every echo (POSITION_TARGET_LOCAL_NED: the acceleration the vehicle flew over the last step) that is not the
command computed at the last tick is matched against the follower's last :data:`COMMAND_HISTORY` commands:

* **late**: it is one of them, :data:`LATE_STEPS` or more ticks old (the vehicles step before the answer arrives:
  a fleet faster than the supervisor, a slow link);
* **clamped**: it is one of them scaled down along itself (the vehicle's own acceleration limit, e.g. the
  SITL's ``SIM_ACC_MAX`` set below what the law asks); below what flying the leader's path against the wind
  bound needs, the follower cannot fly the formation at all;
* **at its speed bound**: it is the last command less a component along the follower's velocity (the ideal
  airframe at 40 or 12 m/s clamps its tangential acceleration; a wind or a fault can take it there whatever the
  law asks, and a lateral command held over a step then has a component along the track of ≈ 1e-3 m/s²);
* **not the supervisor's**: it is none of them (another client commanding the vehicle, or a setpoint more than
  the history late).

An average per follower (:class:`~mavform.supervisor.linkhealth.LinkHealth`, degraded at one half of the
steps, recovered below one fifth; over 2 s, 1 s for the clamp) decides when each is said; a follower clamped
below that need also leaves the formation and is held (LOITER): its neighbours no longer chase an aircraft that
cannot follow them (a follower clamped at 1 m/s² under a 4 m/s² turn dragged the formation to 4.7 m of
separation, 227 violations).
"""

from __future__ import annotations

import numpy as np

from mavform.link.codec import mavlink
from mavform.supervisor.linkhealth import LinkHealth

ECHO_TOLERANCE_MPS2 = 1e-3         # echo vs command computed: beyond float32 rounding, the setpoint was late
#: a setpoint this many steps old is late enough to say (peer pair, a constant delay from the supervisor to every
#: follower, error after 5 s: 1 and 2 steps 0.033 and 0.039 m against 0.028 m, 3 steps 0.22 m, 5 steps 1.5 m)
LATE_STEPS = 3
COMMAND_HISTORY = 8                # commands kept per follower to tell how many steps old an echoed one is
CLAMP_SCALE = 0.999                # an echo at most this fraction of a command, along it, is that command clamped
#: a zero echo is "along" every command: below this norm an echo is not judged a clamp (a limit that small is
#: no autopilot's; a zero echo is a setpoint from elsewhere or an airframe's own envelope)
CLAMP_MIN_MPS2 = 0.2
#: the clamp's average window, s: half the steps clamped after ≈ 0.3 s of clamping. It is no timing noise, and
#: every step of it flies less than the law asks: with a 2 s window a follower clamped at 1 m/s² had left its
#: funnel and its neighbours theirs before it was taken out; with 1 s, in real time, it had left its own
#: (6 samples, |h|/bound up to 1.55); whether it goes is decided by its limit against the need, not the window
CLAMP_WINDOW_S = 0.4
#: an echo that differs from the last command by a vector within this angle of the velocity is a speed-band clamp
#: (the vehicle's own envelope): the velocity of the sample that ended the step, ≈ 1e-3 rad from the step's mean
ALONG_TRACK_RAD = 0.01


def same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether the vectors of ``a`` and ``b`` (…, 3) agree on every axis to :data:`ECHO_TOLERANCE_MPS2`: the
    max over the last axis, written per component (numpy's reduction over an axis of 3 is ≈ 8 × slower; this
    runs at every tick with an echo)."""
    d = np.abs(a - b)
    return np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2]) <= ECHO_TOLERANCE_MPS2


def _along_track(diff: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Whether each difference (r, 3) between an echo and the command lies along the velocity (r, 3), within
    :data:`ALONG_TRACK_RAD` (a zero difference does not: it is a match, judged before)."""
    speed2 = (velocity * velocity).sum(axis=1)
    dot = (diff * velocity).sum(axis=1)
    d2 = (diff * diff).sum(axis=1)
    perp2 = d2 - dot * dot / np.maximum(speed2, 1.0)      # below 1 m/s there is no track (False below)
    return (d2 > 0) & (speed2 > 1.0) & (perp2 <= (ALONG_TRACK_RAD ** 2) * d2)


def uavs(numbers: list[int], most: int = 8) -> str:
    """"UAV 1, 2, 3": at most ``most`` numbers, then how many more ("UAV 1, 2, …, 8 and 92 more")."""
    shown = ", ".join(str(k) for k in numbers[:most])
    return f"UAV {shown}" + (f" and {len(numbers) - most} more" if len(numbers) > most else "")


class EchoWatch:
    """The echoes' verdicts of one formation (module docstring): counters in the machine's ``counters``,
    STATUSTEXT through its ``event``; followers to take out in :attr:`clamped_out` (the caller acts on them
    after the tick)."""

    def __init__(self, n: int, dt_s: float):
        self.history = np.full((COMMAND_HISTORY, n, 3), np.nan)   # [k]: the command of k + 1 ticks ago
        self.late_health = LinkHealth(n, dt_s, degraded=0.5, recovered=0.2)
        self.clamp_health = LinkHealth(n, dt_s, degraded=0.5, recovered=0.2, window_s=CLAMP_WINDOW_S)
        self._seen = np.zeros((2, n), dtype=np.int64)       # stale echoes found in the history / in none of it
        self._foreign_said = np.zeros(n, dtype=bool)        # "setpoints not the supervisor's" said
        self._limit = np.zeros(n)                           # the largest clamped echo's norm, m/s²
        self.clamped_out: list[int] = []                    # follower rows found clamped, not yet taken out
        self._clamp_seen = False                            # any clamp yet (before: no clamp average to keep)

    def push(self, u: np.ndarray) -> None:
        """The commands of this tick, (n, 3) ENU."""
        h = self.history
        h[1:] = h[:-1]
        h[0] = u

    def watch(self, m, t: float, applied: np.ndarray, echoed: np.ndarray, late: np.ndarray,
              velocity: np.ndarray | None = None) -> None:
        """One tick's echoes: ``applied`` (n, 3) ENU, ``echoed`` the rows with an echo, ``late`` those whose echo
        is not the last command, ``velocity`` (n, 3) ENU the followers' at the tick (None: no speed-band test).
        On time (the usual tick) nothing is matched; a clamp is looked for only among the echoes that are none of
        the recent commands, and its average kept only once one was seen."""
        stale = clamped = None
        if late.any():
            rows = np.flatnonzero(late)
            echo = applied[rows]
            match = same(self.history[:, rows], echo)                                      # (H, r)
            found = match.any(axis=0)
            steps = np.where(found, match.argmax(axis=0), COMMAND_HISTORY)
            clamp = np.zeros(rows.size, dtype=bool)
            banded = np.zeros(rows.size, dtype=bool)
            if not found.all():
                clamp[~found] = self._clamps(rows[~found], echo[~found])
                if clamp.any():
                    self._clamp_seen = True
                    clamped = np.zeros(late.size, dtype=bool)
                    clamped[rows[clamp]] = True
                rest = ~found & ~clamp
                if velocity is not None and rest.any():
                    banded[rest] = _along_track(echo[rest] - self.history[0, rows[rest]], velocity[rows[rest]])
                    m.counters.setpoints_envelope += int(np.count_nonzero(banded))
            old = (steps >= LATE_STEPS) & ~clamp & ~banded
            stale = np.zeros(late.size, dtype=bool)
            stale[rows] = old
            unmatched = ~found & ~clamp & ~banded
            self._seen[0, rows] += found & old
            self._seen[1, rows] += unmatched
            m.counters.setpoints_stale += int(np.count_nonzero(old))
            m.counters.setpoints_unmatched += int(np.count_nonzero(unmatched))
            m.counters.setpoints_clamped += int(np.count_nonzero(clamp))
        self._say_late(m, self.late_health.update(t, echoed if stale is None else echoed & ~stale, echoed))
        if self._clamp_seen:
            self._say_clamped(m, self.clamp_health.update(t, echoed if clamped is None else echoed & ~clamped,
                                                          echoed))

    def _clamps(self, rows: np.ndarray, echo: np.ndarray) -> np.ndarray:
        """Which of the echoes (r, 3) of follower ``rows`` (none of their recent commands) are one of them
        scaled down along itself (a clamp); their norms kept as the limit seen."""
        hist = self.history[:, rows]                                        # (H, r, 3)
        norm_e = np.sqrt((echo * echo).sum(axis=1))
        norm_h = np.sqrt((hist * hist).sum(axis=2))
        scale = norm_e / np.where(norm_h > 1e-9, norm_h, np.inf)
        along = same(hist * scale[..., None], echo)
        clamp = (along & (scale <= CLAMP_SCALE)).any(axis=0) & (norm_e >= CLAMP_MIN_MPS2)
        np.maximum.at(self._limit, rows[clamp], norm_e[clamp])
        return clamp

    def _say_late(self, m, changes) -> None:
        if not changes:
            return
        worse = [i for i, is_worse, _ in changes if is_worse]
        back = [i + 1 for i, is_worse, _ in changes if not is_worse]
        if worse:
            frac = max(f for _, is_worse, f in changes if is_worse)
            seen = self._seen[:, worse].tolist()
            foreign = [i + 1 for i, found, none in zip(worse, *seen) if none > found]
            old = [i + 1 for i, found, none in zip(worse, *seen) if none <= found]
            self._seen[:, worse] = 0
            self._foreign_said[[i - 1 for i in foreign]] = True
            if old:
                m.event(mavlink.MAV_SEVERITY_WARNING,
                        f"setpoints late: {uavs(old)} flew setpoints {LATE_STEPS} or more steps old "
                        f"(≥ {LATE_STEPS * m.dt_ms} ms) at up to {frac:.0%} of the steps over the last 2 s: the "
                        f"vehicles step before the supervisor's answer arrives (a fleet faster than the "
                        f"supervisor, flown better with --lockstep or at a lower --speedup, or a link slower than "
                        f"that)")
            if foreign:
                m.event(mavlink.MAV_SEVERITY_WARNING,
                        f"setpoints not the supervisor's: {uavs(foreign)} flew setpoints that are none of its "
                        f"last {COMMAND_HISTORY} commands at up to {frac:.0%} of the steps over the last 2 s: "
                        f"another client is commanding them (a second offboard script or GCS sending "
                        f"SET_POSITION_TARGET_LOCAL_NED), or they are more than {COMMAND_HISTORY * m.dt_ms} ms "
                        f"late (a fleet faster than the supervisor: --lockstep or a lower --speedup)")
        if back:
            rows = [i - 1 for i in back]
            said = self._foreign_said[rows].tolist()
            self._foreign_said[rows] = False
            on_time = [i for i, f in zip(back, said) if not f]
            ours = [i for i, f in zip(back, said) if f]
            if on_time:
                m.event(mavlink.MAV_SEVERITY_INFO, f"setpoints on time again: {uavs(on_time)}")
            if ours:
                m.event(mavlink.MAV_SEVERITY_INFO, f"flying the supervisor's setpoints again: {uavs(ours)}")

    def _say_clamped(self, m, changes) -> None:
        """A follower clamped at half its steps: out (and held) if its limit is below what flying the leader's
        path against the wind bound needs (‖a_L‖ + d̄, as :mod:`mavform.authority`: no law can hold it there);
        else said once, and it stays (a transient asks more than it can fly; it converges, slower)."""
        for i, is_worse, frac in changes:
            if is_worse:
                need = float(np.linalg.norm(m.table.accel_enu[0])) + float(m.scn.disturbance.d_bar_mps2)
                limit = self._limit[i]
                what = (f"UAV {i + 1}: flies its commands clamped to {limit:.1f} m/s² at {frac:.0%} of the steps "
                        f"over the last {CLAMP_WINDOW_S:g} s (the vehicle's own acceleration limit, e.g. "
                        f"SIM_ACC_MAX)")
                if limit < need:
                    m.event(mavlink.MAV_SEVERITY_CRITICAL,
                            f"{what}, below the {need:.1f} m/s² the leader's path and the wind need: out of the "
                            f"formation, holding (LOITER); switch it back to OFFBOARD to rejoin once its limit "
                            f"allows")
                    self.clamped_out.append(i)
                    self.clamp_health.forget(i)
                else:
                    m.event(mavlink.MAV_SEVERITY_WARNING,
                            f"{what}, above the {need:.1f} m/s² the leader's path and the wind need: it stays in "
                            f"the formation, slower where the law asks more")
            self._limit[i] = 0.0
