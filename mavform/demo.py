"""``mavform demo``: the SITL fleet and the supervisor on loopback in ONE event loop, then the run folder.

The fleet (``sitl.fleet.Fleet``) sends its supervisor link to one ephemeral supervisor port (demultiplexed by
sysid) and its GCS link to the GCS address (default 127.0.0.1:14550, so QGroundControl or MAVProxy can watch);
the supervisor sends its STATUSTEXT / NAMED_VALUE_FLOAT there too. While it flies, a status line per vehicle
(mode, position error, fault state, trigger rate) is refreshed in place on a terminal, printed every few
seconds otherwise. After ``duration_s`` of formation time the run folder gets ``supervisor.tlog``,
``metrics.json`` (DESIGN §7, computed from the tlog) and the figures of ``mavform.report``.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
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


async def _status_loop(sup, fleet, stream, period_tty: float = 0.2, period_plain: float = 5.0) -> None:
    tty = hasattr(stream, "isatty") and stream.isatty()
    printed = 0
    last_plain = -1e9
    while True:
        lines = status_lines(sup, fleet)
        if tty:
            if printed:
                stream.write(f"\x1b[{printed}A")
            stream.write("".join(f"\x1b[2K{line}\n" for line in lines))
            printed = len(lines)
        elif fleet.t_s - last_plain >= period_plain * 0.999:
            last_plain = fleet.t_s
            stream.write("\n".join(lines) + "\n")
        stream.flush()
        await asyncio.sleep(period_tty if tty else 0.25)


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
        async with Fleet(scn, fopts) as fleet, asyncio.TaskGroup() as tg:
            status = None if quiet else tg.create_task(_status_loop(sup, fleet, stream))
            try:
                await sup.run()
            finally:
                if status is not None:
                    status.cancel()
            if not quiet:
                stream.write("\n".join(status_lines(sup, fleet)) + "\n")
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


def new_run_dir(kind: str = "demo") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path("runs") / f"{kind}-{stamp}"
    k = 1
    while path.exists():
        path = Path("runs") / f"{kind}-{stamp}-{k}"
        k += 1
    return path
