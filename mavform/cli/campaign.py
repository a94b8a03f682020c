"""``mavform campaign``: Monte Carlo runs of a scenario family on Dask (issue 13, docs/campaigns.md).

    mavform campaign --family FILE --runs N --out DIR [--scheduler tcp://HOST:8786 [--connect-timeout S]] [--resume]

Draws ``seed … seed + N − 1`` of the family (:mod:`mavform.campaign`), each flown offline with the chosen
controllers on an embedded LocalCluster (one single-threaded worker per core) or on the scheduler given; the
results stream into ``DIR`` as Parquet, ``DIR/report.md`` and its figures at the end. SIGTERM or Ctrl-C stops
cleanly (the table holds the runs that completed, each once) with exit code 128 + the signal; ``--resume``
finishes the campaign without redoing what is done.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
import time
from pathlib import Path

from mavform.cli.options import CACHE_HELP, add_command, non_negative_int
from mavform.core.formation import VARIANTS

DEFAULT_RUNS = 1000
#: ``--connect-timeout`` (mavform.campaign.runner.CONNECT_TIMEOUT_S, not imported: --help needs no Dask)
CONNECT_TIMEOUT_S = 30.0


def _controllers(text: str) -> tuple[str, ...]:
    from mavform.campaign.family import duplicate

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in VARIANTS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(VARIANTS)}, got {text!r}")
    twice = duplicate(names)
    if twice:                       # it would fly twice: every row doubled, the report's counts too
        raise argparse.ArgumentTypeError(f"{twice!r} given twice in {text!r}; name each controller once")
    return names


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    if not text.strip().isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return int(text)


def add_parser(sub) -> None:
    p = add_command(sub, "campaign", help="Monte Carlo runs of a scenario family on Dask, a table and a report",
                    description="Draw N scenarios from a family file, fly each offline with the chosen controllers "
                                "on Dask (an embedded LocalCluster, or --scheduler), stream the results into "
                                "DIR/results.parquet (one row per run x controller x follower) and write "
                                "DIR/report.md. Every draw is kept as DIR/scenarios/<run>.toml: mavform reproduce "
                                f"--scenario <run>.toml re-runs it bit for bit. The {CACHE_HELP}.")
    p.add_argument("--family", metavar="FILE", default=None,
                   help="family TOML file, or the name of a built-in family (default: 'paper', random "
                        "scenarios around the paper's Section 5; DIR/family.toml keeps the text a campaign ran)")
    p.add_argument("--runs", type=_positive_int, default=None, metavar="N",
                   help=f"number of draws (default: {DEFAULT_RUNS}; with --resume: the campaign's, or more)")
    p.add_argument("--out", metavar="DIR", required=True, help="campaign folder (new or empty; or --resume)")
    p.add_argument("--scheduler", metavar="URL", default=None,
                   help="a running Dask scheduler, tcp://HOST:8786 (default: an embedded LocalCluster); checked "
                        "before DIR is written")
    p.add_argument("--connect-timeout", type=_seconds, default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"seconds the --scheduler has to answer, TCP connect and Dask's handshake included "
                        f"(default: {CONNECT_TIMEOUT_S:g})")
    p.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                   help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--controllers", type=_controllers, default=None, metavar="LIST",
                   help=f"comma-separated controllers to fly (default: the family's, {','.join(VARIANTS)})")
    p.add_argument("--seed", type=non_negative_int, default=None, metavar="N",
                   help="first draw's seed (default: the family's): draw k uses default_rng(seed + k)")
    p.add_argument("--resume", action="store_true",
                   help="finish the campaign in DIR: run only the draws whose results are not in its table")
    p.add_argument("--no-report", action="store_true", help="skip report.md and its figures")
    p.set_defaults(func=run)


def _setup(ns):
    """(campaign dir, family, base scenario, state, the family file's text or None) for a new campaign or
    ``--resume``, checked; nothing is written (a new campaign's folder is made once the Dask client is up)."""
    from mavform.campaign.store import CampaignDir, CampaignError, open_family

    cdir = CampaignDir(Path(ns.out))
    text = None
    if ns.resume:
        family, base, state = cdir.reopen()
        if ns.family is not None or ns.seed is not None or ns.controllers is not None:
            raise CampaignError("--resume: the family, seed and controllers are the campaign's own; give only "
                                "--out (and --runs to extend it)")
        if ns.runs is not None and ns.runs < state["runs"]:
            raise CampaignError(f"--runs {ns.runs}: the campaign in {cdir.root} has {state['runs']} runs; "
                                "--resume can only extend it")
        state["runs"] = ns.runs or state["runs"]
    else:
        family, text, base = open_family(ns.family)
        state = {"family": family.name, "family_file": ns.family or "paper", "runs": ns.runs or DEFAULT_RUNS,
                 "seed": family.seed if ns.seed is None else ns.seed,
                 "controllers": list(ns.controllers or family.controllers), "status": "new"}
        cdir.check_new()
    family = dataclasses.replace(family, seed=state["seed"], controllers=tuple(state["controllers"]))
    return cdir, family, base, state, text


def run(ns: argparse.Namespace) -> int:
    from mavform.campaign.progress import Progress
    from mavform.campaign.runner import close_cluster, open_client, run_campaign

    cdir, family, base, state, family_text = _setup(ns)
    from mavform.cli.options import note_offline_airframe

    note_offline_airframe(base, "campaign")
    done = cdir.done_runs() if ns.resume else set()
    todo = [i for i in range(state["runs"]) if i not in done]
    stop, received = threading.Event(), []

    def on_signal(signum, _frame):
        received.append(signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    client = cluster = outcome = None
    try:
        if todo:                    # the scheduler first: a bad --scheduler leaves --out as it was
            client, cluster = open_client(ns.scheduler, ns.workers, stop=stop, connect_timeout_s=ns.connect_timeout)
        if client is None and family_text is not None:
            print(f"mavform campaign: stopped before the first draw; nothing written to {cdir.root}",
                  file=sys.stderr)
            return 128 + (received[0] if received else signal.SIGTERM)
        if family_text is not None:
            cdir.create(family_text, base, state)
        state["status"] = "running"
        cdir.write_state(state)
        print(f"mavform campaign: {family.name}, {len(todo)} of {state['runs']} draws to run "
              f"({len(done)} done), controllers {','.join(family.controllers)}, into {cdir.root}", file=sys.stderr)
        if client is not None:
            progress = Progress(state["runs"], len(done), sys.stderr, time.monotonic())
            outcome = run_campaign(client, family, base, cdir, todo, stop=stop, progress=progress)
        table = cdir.consolidate()
        runs_done = len(set(table["run"].to_pylist()))
        state.update(done=runs_done, errors=len({r for r, e in zip(table["run"].to_pylist(),
                                                                  table["error"].to_pylist()) if e}),
                     status="complete" if runs_done >= state["runs"] else "interrupted")
        cdir.write_state(state)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            close_cluster(cluster, stopped=stop.is_set())
        for s, handler in previous.items():
            signal.signal(s, handler)
    session = f"; this session {outcome.ran} in {outcome.wall_s:.1f} s" if outcome else ""
    print(f"mavform campaign: {runs_done}/{state['runs']} runs in {cdir.root / 'results.parquet'} "
          f"({state['errors']} with errors){session}", file=sys.stderr)
    if state["status"] != "complete":
        print(f"mavform campaign: stopped; finish with: mavform campaign --out {cdir.root} --resume", file=sys.stderr)
        return 128 + (received[0] if received else signal.SIGTERM)
    if not ns.no_report:
        from mavform.campaign.report import write_report

        report = write_report(cdir, table, state)
        print(f"mavform campaign: report in {report}", file=sys.stderr)
    return 0
