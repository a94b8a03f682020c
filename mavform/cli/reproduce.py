"""``mavform reproduce``: the paper's Section 5 offline (no sockets), the proposed law and both H∞ baselines.

The gains come from the gains cache unless it has none for the scenario (:mod:`mavform.gaincache`). On a machine
with two cores the two baselines fly side by side in a forked process while this one flies the proposed law and
loads matplotlib for the figures (the closed loops are independent, deterministic functions of the scenario and the
gains: the logs are the same as in one process).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from mavform.cli.options import (CACHE_HELP, add_command, add_gains_option, add_run_folder_options,
                                 add_scenario_options, check_observer_interval, load_inputs, note_offline_airframe,
                                 warn_beyond_authority, warn_unstable_gains)
from mavform.cli.runfolder import GAINS_JSON, METRICS_JSON, make_run_dir, summary_table, write_run_folder
from mavform.gainsfile import write_gains
from mavform.reproduce import simulate, simulate_many

VARIANTS = ("proposed", "baseline_hinf", "baseline_hinf_matched")


def add_parser(sub) -> None:
    p = add_command(sub, "reproduce", help="the paper's Section 5 offline: proposed vs traditional H∞",
                    description="Fly the scenario with no network for the proposed law (26) and the traditional "
                                "H∞ law (50) (paper gains and matched gains); write metrics.json and figures. The "
                                f"{CACHE_HELP}.")
    add_scenario_options(p)
    add_gains_option(p)
    add_run_folder_options(p, contents="metrics.json, gains.json and the figures",
                           duration_help=lambda scn: f"time to simulate, s (default: the scenario's, "
                                                     f"{scn.duration_s:g} s)")
    p.set_defaults(func=run)


def _can_fork() -> bool:
    """Fork only a single-threaded process (a thread holding a lock at the fork leaves the child stuck on it)."""
    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


@contextlib.contextmanager
def _sigterm_unwinds():
    """While the forked worker lives, SIGTERM is ``SystemExit(143)`` here, so that leaving the pool's ``with``
    shuts the worker down: a parent killed outright left it waiting for work for ever, an orphan."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _exit(signum, frame):
        print("mavform reproduce: terminated", file=sys.stderr, flush=True)
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, _exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def simulate_variants(scn, gains, *, figures: bool = False, workers: int | None = None) -> dict:
    """variant → RunLog for :data:`VARIANTS`. ``workers`` (default: 2 on two cores or more, if this process may
    fork) > 1: the two baselines side by side (:func:`~mavform.reproduce.simulate_many`: one plant step for both)
    in a forked process, the proposed law here; ``figures``: meanwhile, load the figure module (matplotlib) here.
    With one worker the three fly side by side here."""
    if workers is None:
        workers = 2 if (os.cpu_count() or 1) >= 2 else 1
    if workers < 2 or not _can_fork():
        return simulate_many(scn, gains, VARIANTS)
    with _sigterm_unwinds(), ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork")) \
            as pool:
        baselines = pool.submit(simulate_many, scn, gains, VARIANTS[1:])
        logs = {VARIANTS[0]: simulate(scn, gains, VARIANTS[0])}
        if figures:
            import mavform.report  # noqa: F401  (matplotlib loaded while the baselines fly)
        logs.update(baselines.result())
    return logs


def run(ns: argparse.Namespace) -> int:
    inputs = load_inputs(ns)
    existed = ns.out is not None and Path(ns.out).is_dir()
    out = make_run_dir(ns.out, "reproduce")             # a bad --out before the synthesis, not after it
    created = not (existed and out.resolve() == Path(ns.out).resolve())
    try:
        return _reproduce(ns, inputs, out)
    except BaseException:               # a run that wrote nothing (out of memory, SIGTERM) leaves no empty folder
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def _reproduce(ns: argparse.Namespace, inputs, out: Path) -> int:
    warn_beyond_authority(inputs.scn, "reproduce", "accel", "ideal")     # offline: the paper's point mass
    note_offline_airframe(inputs.scn, "reproduce")
    scn, gains = inputs.scn, inputs.gains()
    warn_unstable_gains(scn, gains, "reproduce")
    check_observer_interval(scn, gains, "reproduce")
    t0 = time.perf_counter()
    logs = simulate_variants(scn, gains, figures=not ns.no_figures)
    t_sim = time.perf_counter() - t0
    doc = write_run_folder(out, scn, logs, gains_source=gains.source, extra={"departures": inputs.departures},
                           figures=not ns.no_figures)
    write_gains(gains, out / GAINS_JSON)
    figures = doc.get("figures", [])
    print(summary_table(doc["controllers"]))
    print(f"\nsimulated 3 × {scn.duration_s:.0f} s in {t_sim:.2f} s; wrote {out / METRICS_JSON}"
          f"{f' and {len(figures)} figures' if figures else ''}")
    return 0
