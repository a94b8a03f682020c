"""What the live commands (``demo``, ``supervise``) share: the status block, log routing, the run folder from the
supervisor's tlog, and the end-of-run summary.

While a supervisor flies, a status line per vehicle (mode, position error, fault state, trigger rate) is
refreshed in place on a terminal. On a terminal, log records (warnings from anywhere, the supervisor's events —
vehicles found, take-over, formation start, faults — and the vehicles' STATUSTEXTs) would tear the refreshed
block apart if they went to stderr as they happen; while the block is on screen they are buffered
(:class:`LogBuffer`) and printed above it at the next refresh, where they scroll like a log. Plain output (a pipe,
a file) is unchanged: records go to stderr as usual.

Stopping (:class:`StopSignals`): Ctrl-C (SIGINT) and SIGTERM (``kill``, ``docker stop``, systemd, ``timeout``)
stop a live run the same clean way — the followers are commanded to hold (LOITER), the tlog is closed, the run
folder (metrics.json, figures) is written from it; the exit status is 0 after SIGTERM (a requested stop, as
``mavform-sitl``) and 130 after Ctrl-C (the shell's convention for an interrupted command).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import sys
import time
from pathlib import Path

from mavform.cli.runfolder import METRICS_JSON, SUPERVISOR_TLOG, summary_table, write_run_folder
from mavform.plant.world import fleet_faults, fleet_wind
from mavform.supervisor import Supervisor, read_runlog
from mavform.supervisor.echoes import LATE_STEPS


EXIT_INTERRUPTED = 130        # after Ctrl-C (SIGINT); after SIGTERM the exit status is 0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """SIGINT and SIGTERM for a live run (``supervise``, ``demo``): the first one stops it cleanly, in the event
    loop (:meth:`install`: the followers hold, the tlog is closed) or outside it (:meth:`outside_loop`: a
    KeyboardInterrupt before the loop, ignored while the run folder is written); repeats within ``grace_s`` — a
    double tap, or a wrapper such as ``timeout`` that signals the whole process group — are ignored with a note,
    so nothing is lost; a later one aborts.
    """

    def __init__(self, cmd: str, grace_s: float = 3.0):
        self.cmd, self.grace_s = cmd, grace_s
        self.signum: int | None = None       # the first stop signal received
        self.first: float | None = None      # its monotonic time
        self._task: asyncio.Task | None = None
        self._sup: Supervisor | None = None
        self._loop_closed = False            # after run_loop: the run is over, the run folder is being written

    @property
    def stopped(self) -> bool:
        return self.signum is not None

    def exit_status(self, otherwise: int = 0) -> int:
        """0 after SIGTERM, 130 after SIGINT, ``otherwise`` without a stop signal."""
        if self.signum is None:
            return otherwise
        return EXIT_INTERRUPTED if self.signum == signal.SIGINT else 0

    def _note_first(self, signum: int) -> None:
        self.signum, self.first = signum, time.monotonic()

    def _repeat_within_grace(self) -> bool:
        if time.monotonic() - self.first < self.grace_s:
            print(f"mavform {self.cmd}: still stopping (writing the run folder); a signal again after "
                  f"{self.grace_s:g} s aborts", file=sys.stderr, flush=True)
            return True
        return False

    # -- in the event loop -------------------------------------------------------------------------------
    def install(self, loop: asyncio.AbstractEventLoop, sup: Supervisor) -> None:
        """From inside the run's task: a stop signal makes ``sup`` stop (its ``run()`` returns, and its
        ``async with`` commands the hold) once the formation has started; before that it cancels the task."""
        self._task, self._sup = asyncio.current_task(), sup
        for sig in STOP_SIGNALS:
            with contextlib.suppress(NotImplementedError, RuntimeError):    # Windows: the default actions
                loop.add_signal_handler(sig, self._in_loop, sig)

    def _in_loop(self, signum: int) -> None:
        if self.signum is None:
            self._note_first(signum)
            if self._sup is not None and self._sup.t_s is not None:
                print(f"mavform {self.cmd}: {signal.Signals(signum).name}: stopping: followers hold (LOITER), "
                      f"writing the run folder", file=sys.stderr, flush=True)
                self._sup.stop()
            elif self._task is not None:
                self._task.cancel()
        elif not self._repeat_within_grace() and self._task is not None:
            self._task.cancel()

    def load(self, ns):
        """The run's inputs (:class:`~mavform.cli.options.RunInputs`) and gains, loaded (and synthesized on a cache
        miss) outside the loop; None if a stop signal came first (the caller returns :meth:`exit_status`)."""
        from mavform.cli.options import (check_observer_interval, load_inputs, warn_beyond_authority,
                                         warn_unprofiled_airframe, warn_unstable_gains)

        try:
            with self.outside_loop():
                inputs = load_inputs(ns)
                warn_beyond_authority(inputs.scn, self.cmd, getattr(ns, "output", None),
                                      getattr(ns, "airframe", None))
                warn_unprofiled_airframe(inputs.scn, self.cmd, getattr(ns, "output", None),
                                         getattr(ns, "airframe", None))
                gains = inputs.gains()
                warn_unstable_gains(inputs.scn, gains, self.cmd)
                check_observer_interval(inputs.scn, gains, self.cmd)
                return inputs, gains
        except KeyboardInterrupt:
            print(f"mavform {self.cmd}: stopped before the run started", file=sys.stderr)
            return None

    # -- outside it --------------------------------------------------------------------------------------
    @contextlib.contextmanager
    def outside_loop(self):
        """Before the loop (loading, synthesis): the first stop signal raises KeyboardInterrupt; after it (the
        run folder), the first one is noted (the exit status) and the run folder is finished; repeats within the
        grace period are ignored, later ones abort. Run the loop itself with
        :meth:`run_loop`, which puts these handlers back when the loop closes."""
        previous = {sig: signal.signal(sig, self._outside) for sig in STOP_SIGNALS}
        try:
            yield
        finally:
            for sig, h in previous.items():
                signal.signal(sig, h)

    def _outside(self, signum, frame) -> None:
        if self.signum is None:
            self._note_first(signum)
            if self._loop_closed:            # the flight is over: finish the run folder it flew for
                print(f"mavform {self.cmd}: {signal.Signals(signum).name}: writing the run folder first; a "
                      f"signal again after {self.grace_s:g} s aborts", file=sys.stderr, flush=True)
                return
            raise KeyboardInterrupt
        if not self._repeat_within_grace():
            raise KeyboardInterrupt

    def run_loop(self, main):
        """``asyncio.run(main)`` inside :meth:`outside_loop`; returns its result, or None if a stop signal ended
        it. Closing the loop restores Python's default handlers (SIGINT raises KeyboardInterrupt, SIGTERM kills
        the process), under which the repeat of a stop signal — ``timeout`` signals the child and then its whole
        process group — would abort the run folder being written: ours are put back first."""
        try:
            return asyncio.run(self._handing_back(main))
        except (KeyboardInterrupt, asyncio.CancelledError):
            if not self.stopped:                     # cancelled by something else than our signals
                raise
            return None
        finally:
            self._loop_closed = True
            for sig in STOP_SIGNALS:
                signal.signal(sig, self._outside)


    async def _handing_back(self, main):
        """``main``, then our handlers back while the loop still runs, with the stop signals blocked meanwhile.
        Left to the loop's close, its self-pipe was closed before its handlers (and Python's wakeup fd on that
        pipe) were removed: a repeated signal in between, as ``timeout`` sends to the process group, printed
        "Exception ignored when trying to write to the signal wakeup fd: OSError: [Errno 9]" with a traceback
        (a loaded test run); a signal that arrives here waits for our handler instead."""
        try:
            return await main
        finally:
            loop = asyncio.get_running_loop()
            blocked = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            try:
                self._loop_closed = True         # the flight is over: a first signal now finishes the run folder
                for sig in STOP_SIGNALS:
                    with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                        loop.remove_signal_handler(sig)          # the last one resets the wakeup fd
                    signal.signal(sig, self._outside)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def status_lines(sup: Supervisor, fleet=None) -> list[str]:
    """The status block: a head line (formation time or phase, the leader, link counters; the simulation clock
    when the ``fleet`` runs in this process), then one line per follower, all from what ``sup`` knows."""
    t = sup.t_s
    head = f"t = {t:6.2f} s" if t is not None else f"{sup.phase.value:>10s}"
    if fleet is not None:
        head += f"  sim {fleet.t_s:6.2f} s"
    head += f"  leader {sup.leader_status():<14s} ticks {sup.counters.ticks}  missing {sup.counters.samples_missing}"
    lines = [head]
    for s in sup.status():
        lines.append(f"  UAV {s.uav} (sysid {s.sysid})  {s.mode:<8s} {'armed' if s.armed else 'disarmed':<8s} "
                     f"{s.state:<6s} err {s.error_m:7.3f} m  {s.fault:<8s}  trigger {s.trigger_rate:5.1%}")
    return lines


class LogBuffer(logging.Handler):
    """Holds log records while the in-place status block is on a terminal (printed above it by the refresh).

    Takes WARNING and above from any logger and INFO from ``mavform.supervisor`` (events, vehicles' STATUSTEXT).
    """

    def __init__(self):
        super().__init__(logging.INFO)
        self.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno < logging.WARNING and not record.name.startswith("mavform.supervisor"):
            return
        try:
            self.lines.extend(self.format(record).splitlines())
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)

    def take(self) -> list[str]:
        out, self.lines = self.lines, []
        return out


@contextlib.contextmanager
def routed_logs(enabled: bool, *, plain: bool = False):
    """While the block is refreshed in place: log records into a :class:`LogBuffer` instead of stderr.

    ``plain`` (not enabled: not on a terminal): the supervisor's events, INFO and up (join starts / done, a fault
    cleared, a follower back), printed one per line on stderr, unless logging is configured already (without it
    Python prints only warnings)."""
    if not enabled:
        if not plain or logging.getLogger().handlers:
            yield None
            return
        sup_log = logging.getLogger("mavform.supervisor")
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        saved = sup_log.level, sup_log.propagate
        sup_log.addHandler(handler)
        sup_log.setLevel(logging.INFO)
        sup_log.propagate = False
        try:
            yield None
        finally:
            sup_log.removeHandler(handler)
            sup_log.setLevel(saved[0])
            sup_log.propagate = saved[1]
        return
    buf = LogBuffer()
    root, sup_log = logging.getLogger(), logging.getLogger("mavform.supervisor")
    saved_handlers, saved_level = root.handlers[:], sup_log.level
    for h in saved_handlers:            # a configured stderr handler would tear the block too
        if isinstance(h, logging.StreamHandler) and getattr(h, "stream", None) in (sys.stderr, sys.stdout):
            root.removeHandler(h)
    root.addHandler(buf)
    if sup_log.getEffectiveLevel() > logging.INFO:
        sup_log.setLevel(logging.INFO)
    try:
        yield buf
    finally:
        root.removeHandler(buf)
        for h in saved_handlers:
            if h not in root.handlers:
                root.addHandler(h)
        sup_log.setLevel(saved_level)


def is_tty(stream) -> bool:
    return hasattr(stream, "isatty") and stream.isatty()


class StatusDisplay:
    """The per-vehicle status block: refreshed in place on a terminal (log lines printed above it), printed every
    ``period_plain`` s of simulation time otherwise (never when ``period_plain`` is None)."""

    def __init__(self, stream, logs: LogBuffer | None = None, period_plain: float | None = 5.0):
        self.stream, self.logs, self.period_plain = stream, logs, period_plain
        self.tty = is_tty(stream)
        self.printed = 0
        self._last_plain = -1e9

    @property
    def shown(self) -> bool:
        """Whether anything is displayed on this stream at all."""
        return self.tty or self.period_plain is not None

    def refresh(self, lines: list[str], t_sim: float, *, final: bool = False) -> None:
        stream = self.stream
        if self.tty:
            if self.printed:
                stream.write(f"\x1b[{self.printed}A")
            # new log lines overwrite the top of the old block and stay above the new one (they scroll)
            above = self.logs.take() if self.logs is not None else []
            stream.write("".join(f"\x1b[2K{line}\n" for line in above + lines) + "\x1b[J")
            self.printed = len(lines)
        elif self.period_plain is None:
            return
        elif final or t_sim - self._last_plain >= self.period_plain * 0.999:
            self._last_plain = t_sim
            stream.write("\n".join(lines) + "\n")
        stream.flush()


def _clock(sup: Supervisor, fleet) -> float:
    """The time the plain display is paced by: the fleet's simulation clock, else the formation time."""
    if fleet is not None:
        return fleet.t_s
    return sup.t_s if sup.t_s is not None else 0.0


async def _status_loop(display: StatusDisplay, sup: Supervisor, fleet, period_tty: float = 0.2) -> None:
    while True:
        display.refresh(status_lines(sup, fleet), _clock(sup, fleet))
        await asyncio.sleep(period_tty if display.tty else 0.25)


async def run_with_status(sup: Supervisor, display: StatusDisplay | None, fleet=None) -> None:
    """``await sup.run()`` with ``display`` refreshed meanwhile (None or nothing shown: just run), and once more
    at the end."""
    if display is None or not display.shown:
        await sup.run()
        return
    async with asyncio.TaskGroup() as tg:
        status = tg.create_task(_status_loop(display, sup, fleet))
        try:
            await sup.run()
        finally:
            status.cancel()
    display.refresh(status_lines(sup, fleet), _clock(sup, fleet), final=True)


def supervisor_run_folder(out_dir: Path, scn, *, sup: Supervisor, sysid: int, gains_source: str, extra: dict,
                          figures: bool = True) -> dict:
    """The run folder of a supervisor run, from its tlog in ``out_dir``: metrics.json (with the link counters
    and the events) and the figures.

    The true faults and wind (for the estimate figures and metrics) are the SITL fleet's for ``scn``: what
    ``mavform demo`` flies, and ``mavform-sitl`` with the same scenario. Not with a loss fault under an attitude
    or slew output: the replay's f = −δu needs the acceleration command u, and such an airframe takes δ as a loss
    of thrust and attitude effectiveness instead (docs/autopilots.md), so the true f is unknown (None), not 0."""
    lossy = any(f.delta > 0 for f in scn.faults)
    truth = None if lossy and sup.machine.output != "accel" else (fleet_faults(scn), fleet_wind(scn))
    log = read_runlog(out_dir / SUPERVISOR_TLOG, scn, supervisor_sysid=sysid, truth=truth)
    other = log.meta.get("wind_seed_mismatch") or []
    if other and truth is not None:
        print(f"mavform: note: the fleet's wind seed (SIM_DIST_SEED) of UAV {', '.join(map(str, other))} is not "
              f"this scenario's (seed {scn.seed}): was the fleet started with another --seed? The metrics compare "
              f"no estimate with a true fault or wind", file=sys.stderr, flush=True)
    mismatch = log.meta.get("fault_schedule_mismatch") or []
    if mismatch and truth is not None:
        said = "; ".join(f"UAV {m['uav']}: " + ("none announced" if m["announced_s"] is None else
                                                 f"one announced at {m['announced_s']:g} s")
                         + ", the scenario's " + ("none" if m["scenario_s"] is None else f"at {m['scenario_s']:g} s")
                         for m in mismatch)
        print(f"mavform: note: the fleet's scheduled faults are not this scenario's ({said}): was the fleet "
              f"started with another --scenario? Those followers' detections are judged against the faults the "
              f"fleet announced (their size unknown)", file=sys.stderr, flush=True)
    if sup.core is not None:
        log.meta["within_certified_range"] = sup.core.within_certified_range
    est = sup.machine.estimator          # the detector runs this far behind: the run's last samples it never saw
    log.meta["estimator_lag_s"] = 0.0 if est is None else est.lag * scn.dt_s
    extra = {"source": "MAVLink SITL (supervisor tlog)", **extra,
             "formations": int(sup.machine.formations),   # > 1: restarted (leader back, a gap); metrics: the first
             "wind_bound_above_d_bar": sorted(sup.machine.windy),     # UAVs whose fleet's d̄ was above the file's
             "link": {k: int(v) for k, v in vars(sup.counters).items()},
             "events": [{"t_s": (None if t != t else t), "text": text} for t, text in sup.events]}
    return write_run_folder(out_dir, scn, {"proposed": log}, gains_source=gains_source, extra=extra,
                            figures=figures)


def print_summary(doc: dict, out: Path, wall_s: float) -> None:
    print(summary_table({"proposed": doc["controllers"]["proposed"]}, doc.get("detect_time_s")))
    windy = doc.get("wind_bound_above_d_bar")
    if windy and doc["controllers"]["proposed"]["fault"]["false_alarms"]:
        print(f"  (false alarms: the fleet's wind bound of UAV {', '.join(map(str, windy))} was above this "
              f"scenario's d̄, for which the threshold is made: alarms are expected there)")
    link = doc["link"]
    figures = doc.get("figures")
    # what went wrong on the link, said only when it did (an attitude output's echo is not the command sent)
    trouble = f"{link['dropped_ticks']} ticks blind (no sample set), " if link.get("dropped_ticks") else ""
    stale = link.get("setpoints_stale", 0)
    if doc.get("output", "accel") == "accel" and stale > 0.05 * link.get("echoes_used", 0):
        none = link.get("setpoints_unmatched", 0)
        theirs = f" ({none} of them none of the supervisor's recent commands)" if none else ""
        trouble += f"{stale} of {link['echoes_used']} steps flew a setpoint {LATE_STEPS} or more steps old{theirs}, "
    asked, reached = doc.get("speedup"), doc["t_final_s"] / max(wall_s, 1e-9)
    pace = ""                             # a --speedup the machine could not give is said, not left to infer
    if not doc.get("lockstep") and asked and reached < 0.8 * float(asked):
        pace = f" (--speedup {float(asked):g} asked, {reached:.1f}x reached: as fast as this machine flew it)"
    flew = f"flew {doc['t_final_s']:.1f} s in {wall_s:.1f} s wall{pace}"
    restarts = int(doc.get("formations") or 1) - 1
    if restarts > 0:                      # else a short first formation reads as the whole flight
        print(f"\nthe formation restarted {restarts} time{'s' if restarts > 1 else ''} (a leader lost and back, "
              f"or a telemetry gap: the events in {METRICS_JSON}); the metrics and figures describe the first "
              f"formation, the tlog holds every one")
        flew = f"the first formation flew {doc['t_final_s']:.1f} s ({wall_s:.1f} s wall in all)"
    print(f"\n{flew}; {link['ticks']} ticks, "
          f"{link['samples_missing']} samples missing, {link['samples_dropped']} dropped, {trouble}"
          f"{link['errors']} errors; "
          f"wrote {out / METRICS_JSON}, {out / SUPERVISOR_TLOG}"
          f"{', ' + str(len(figures)) + ' figures' if figures else ''}")
