"""Synthesis over a sample of random pinned digraphs (run by hand: python benchmarks/bench_graphs.py [--count 120]).

Acceptance (issue "most pinned graphs are refused"): every graph of the sample of
:func:`mavform.core.graph.pinned_digraph_sample` (trees, chains, trees with cross edges; 2-30 followers; weights
in [0.5, 1.5] rounded to 2 decimals, so defective H + C are common) synthesizes and verifies; graphs without a
pinned spanning tree fail with one typed line (:class:`GraphAssumptionError`); no solver writes to stderr (a
Clarabel panic prints its message there even when it is caught); no graph takes more than about 3 s. The unit test
``tests/unit/test_synthesis_graphs.py`` runs part of the same sample. Also timed: N = 100 (a random tree, a unit
chain and ``with_followers(100)``).

BLAS threads: single-threaded unless the environment sets ``OPENBLAS_NUM_THREADS`` (see bench_synthesis.py).
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from mavform.core.graph import Topology, pinned_digraph_sample, random_pinned_digraph  # noqa: E402
from mavform.core.synthesis import GraphAssumptionError, synthesize_for_scenario  # noqa: E402
from mavform.errors import MavformError  # noqa: E402
from mavform.scenario import load_scenario  # noqa: E402


def scenario_for(base, top: Topology):
    """``base`` with ``top``'s graph (offsets and faults from ``base.with_followers``)."""
    return replace(base.with_followers(top.n), adjacency=top.adjacency, pinning=top.pinning)


@contextmanager
def captured_stderr():
    """Everything written to file descriptor 2 (Python and native code alike) while inside; yields a getter."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        text: list[str] = []
        try:
            yield lambda: "".join(text)
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text.append(tmp.read().decode(errors="replace"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=120, help="graphs in the sample (default 120)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--unreached", type=int, default=10, help="graphs without a pinned spanning tree")
    parser.add_argument("--no-large", action="store_true", help="skip the N = 100 timings")
    args = parser.parse_args()
    base = load_scenario()
    print(f"load average {os.getloadavg()[0]:.1f}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")

    times, failures, defective, rows = [], [], 0, []
    with captured_stderr() as err:
        for label, top in pinned_digraph_sample(args.count, args.seed):
            t0 = time.perf_counter()
            try:
                g = synthesize_for_scenario(scenario_for(base, top))
            except MavformError as exc:
                failures.append((label, str(exc)))
                continue
            dt = time.perf_counter() - t0
            times.append(dt)
            defective += bool(g.extra["graph"]["defective"])
            rows.append((dt, label, g))
        rng = np.random.default_rng(args.seed + 1)
        typed = []
        for k in range(args.unreached):
            top = random_pinned_digraph(rng, int(rng.integers(3, 31)), "unreached")
            try:
                synthesize_for_scenario(scenario_for(base, top))
                typed.append((k, "synthesized (wrong)"))
            except GraphAssumptionError as exc:
                typed.append((k, "one line" if "\n" not in str(exc) else "several lines"))
    stderr_text = err()

    t = np.array(times)
    print(f"sample: {len(times)}/{args.count} synthesized and verified ({defective} with a defective H + C)")
    for label, msg in failures:
        print(f"  FAILED {label}: {msg}")
    if t.size:
        print(f"time per graph (s): min {t.min():.2f}, median {np.median(t):.2f}, p90 {np.percentile(t, 90):.2f}, "
              f"max {t.max():.2f}; > 3 s: {int((t > 3).sum())}")
        for dt, label, g in sorted(rows, key=lambda r: -r[0])[:5]:
            print(f"  slowest: {label:16s} {dt:.2f} s  K = [{g.K1[0, 0]:.2f} I, {g.K1[0, 3]:.2f} I], "
                  f"s_range = {g.s_range}, verified H-inf = {g.verified_hinf:.3g}")
    bad = [k for k, verdict in typed if verdict != "one line"]
    print(f"without a pinned spanning tree: {len(typed) - len(bad)}/{len(typed)} refused with one typed line"
          + (f" (not: {bad})" if bad else ""))
    print(f"solver output on stderr: {len(stderr_text)} characters" + (f"\n{stderr_text[:2000]}" if stderr_text else ""))

    if not args.no_large:
        rng = np.random.default_rng(args.seed + 2)
        chain = np.zeros((100, 100))
        chain[np.arange(1, 100), np.arange(99)] = 1.0
        cases = [("random tree, N = 100", scenario_for(base, random_pinned_digraph(rng, 100, "tree"))),
                 ("tree + cross edges, N = 100", scenario_for(base, random_pinned_digraph(rng, 100, "cross"))),
                 ("unit chain, N = 100", scenario_for(base, Topology(chain, np.eye(100)[0]))),
                 ("with_followers(100)", base.with_followers(100))]
        for label, scn in cases:
            t0 = time.perf_counter()
            g = synthesize_for_scenario(scn)
            print(f"{label:28s} {time.perf_counter() - t0:.2f} s  K = [{g.K1[0, 0]:.2f} I, {g.K1[0, 3]:.2f} I], "
                  f"s_range = {g.s_range}, defective = {g.extra['graph']['defective']}")
    return 0 if not failures and not bad and not stderr_text else 1


if __name__ == "__main__":
    sys.exit(main())
