"""``mavform demo``: the SITL fleet and the supervisor on loopback in ONE event loop, then the run folder.

The fleet (``sitl.fleet.Fleet``) sends its supervisor link to one ephemeral supervisor port (demultiplexed by
sysid) and its GCS link to the GCS address (default 127.0.0.1:14550, so QGroundControl or MAVProxy can watch);
the supervisor sends its STATUSTEXT / NAMED_VALUE_FLOAT there too. While it flies, a status line per vehicle
(mode, position error, fault state, trigger rate) is refreshed in place on a terminal, printed every few
seconds otherwise. After ``duration_s`` of formation time the run folder gets ``supervisor.tlog``,
``metrics.json`` (DESIGN §7, computed from the tlog) and the figures of ``mavform.report``.

On a terminal, log records (warnings from anywhere, the supervisor's events and the vehicles' STATUSTEXTs) would
tear the refreshed block apart if they went to stderr as they happen; while the block is on screen they are
buffered (:class:`LogBuffer`) and printed above it at the next refresh, where they scroll like a log. Plain
output (a pipe, a file) is unchanged: records go to stderr as usual.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import sys
from pathlib import Path

from mavform.supervisor.supervisor import Supervisor, SupervisorOptions
from mavform.supervisor.tlog import read_runlog


def status_lines(sup: Supervisor, fleet) -> list[str]:
    t = sup.t_s
    head = (f"t = {t:6.2f} s" if t is not None else f"{sup.phase.value:>10s}") + \
        f"  sim {fleet.t_s:6.2f} s  leader {sup.leader_status():<14s} ticks {sup.counters.ticks}" \
        f"  missing {sup.counters.samples_missing}"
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
def routed_logs(enabled: bool):
    """While the block is refreshed in place: log records into a :class:`LogBuffer` instead of stderr."""
    if not enabled:
        yield None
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
    ``period_plain`` s of simulation time otherwise."""

    def __init__(self, stream, logs: LogBuffer | None = None, period_plain: float = 5.0):
        self.stream, self.logs, self.period_plain = stream, logs, period_plain
        self.tty = is_tty(stream)
        self.printed = 0
        self._last_plain = -1e9

    def refresh(self, lines: list[str], t_sim: float, *, final: bool = False) -> None:
        stream = self.stream
        if self.tty:
            if self.printed:
                stream.write(f"\x1b[{self.printed}A")
            # new log lines overwrite the top of the old block and stay above the new one (they scroll)
            above = self.logs.take() if self.logs is not None else []
            stream.write("".join(f"\x1b[2K{line}\n" for line in above + lines) + "\x1b[J")
            self.printed = len(lines)
        elif final or t_sim - self._last_plain >= self.period_plain * 0.999:
            self._last_plain = t_sim
            stream.write("\n".join(lines) + "\n")
        stream.flush()


async def _status_loop(display: StatusDisplay, sup, fleet, period_tty: float = 0.2) -> None:
    while True:
        display.refresh(status_lines(sup, fleet), fleet.t_s)
        await asyncio.sleep(period_tty if display.tty else 0.25)


async def fly(scn, gains, out_dir: Path, *, speedup: float = 1.0, lockstep: bool = False,
              duration_s: float | None = None, gcs_addr=("127.0.0.1", 14550), stream=sys.stdout,
              quiet: bool = False) -> Supervisor:
    """Fly the scenario over MAVLink on loopback; returns the supervisor (its tlog is in ``out_dir``)."""
    from sitl.fleet import Fleet, FleetOptions

    duration = scn.duration_s if duration_s is None else duration_s
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=gcs_addr, hold_on_exit=True,
                             set_timeout_s=0.010 if lockstep else min(0.010, 0.5 * scn.dt_s / speedup))
    out_dir.mkdir(parents=True, exist_ok=True)
    async with Supervisor(scn, gains, opts, tlog_path=out_dir / "supervisor.tlog", duration_s=duration) as sup:
        fopts = FleetOptions(gcs_addr=gcs_addr, gcs_base_port=0, sup_base_port=0,
                             sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=speedup,
                             lockstep=lockstep, lockstep_timeout_s=0.25)
        tty = not quiet and is_tty(stream)
        with routed_logs(tty) as logs:
            display = StatusDisplay(stream, logs)
            async with Fleet(scn, fopts) as fleet, asyncio.TaskGroup() as tg:
                status = None if quiet else tg.create_task(_status_loop(display, sup, fleet))
                try:
                    await sup.run()
                finally:
                    if status is not None:
                        status.cancel()
                if not quiet:
                    display.refresh(status_lines(sup, fleet), fleet.t_s, final=True)
    return sup


def write_run_folder(sup: Supervisor, scn, out_dir: Path, *, figures: bool = True, extra: dict | None = None
                     ) -> dict:
    """metrics.json (DESIGN §7) and the figures, from the supervisor's tlog."""
    from mavform.metrics import controller_metrics

    log = read_runlog(out_dir / "supervisor.tlog", scn, supervisor_sysid=sup.options.sysid)
    metrics = controller_metrics(log, scn)
    doc = {"scenario": scn.name, "seed": scn.seed, "t_final_s": float(log.t[-1]), "gains": sup.gains.source,
           "source": "MAVLink SITL (supervisor tlog)", **(extra or {}),
           "link": {k: int(v) for k, v in vars(sup.counters).items()},
           "events": [{"t_s": (None if t != t else t), "text": text} for t, text in sup.events],
           "controllers": {"proposed": metrics}}
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2))
    if figures:
        try:
            from mavform.report import write_figures
        except ImportError:
            write_figures = None
        if write_figures is not None:
            doc["figures"] = [str(p) for p in write_figures({"proposed": log}, scn, out_dir,
                                                            {"proposed": metrics})]
    return doc
