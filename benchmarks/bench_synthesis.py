"""Synthesis timing, verification included (run by hand: python benchmarks/bench_synthesis.py [--threads N]).

Goals (issue 3): N = 4 (Section 5) under 2 s, N = 100 (random connected digraph with a pinned spanning tree)
under 10 s. The LMI has the same size for both: only the spectrum box of H + C changes. Also timed: the
100-follower fleet of ``load_scenario().with_followers(100)`` (extra followers pinned, chained both ways).

Figures are the best of ``--repeat`` runs (default 3), printed with the load average. BLAS threads: by default
this script runs numpy's OpenBLAS single-threaded (``OPENBLAS_NUM_THREADS=1``, unless the environment sets it):
on a loaded 2-core machine a multi-threaded 100 × 100 SVD is 10-50 times slower than a single-threaded one
(the threads spin-wait for cores the other processes hold). ``--threads 0`` keeps OpenBLAS' default.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    _t = next((sys.argv[i + 1] for i, a in enumerate(sys.argv[:-1]) if a == "--threads"), "1")
    if _t != "0":
        os.environ.setdefault("OPENBLAS_NUM_THREADS", _t)

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from mavform.core.synthesis import graph_spectrum, synthesize_for_scenario  # noqa: E402
from mavform.scenario import load_scenario  # noqa: E402


def random_pinned_digraph(n: int, seed: int = 1, p_edge: float = 0.06, p_oneway: float = 0.1,
                          p_pin: float = 0.3, gain: float = 2.0):
    """A random connected digraph with a pinned spanning tree: a random tree rooted at pinned follower 0
    (bidirectional links), extra random links, a fraction p_oneway of all links made one-way (so H + C is not
    symmetric), random extra pinnings; each row of [C_a | c_i0] is normalised to sum 2 (bounded spectrum)."""
    rng = np.random.default_rng(seed)
    A = np.zeros((n, n))
    for i in range(1, n):
        j = rng.integers(0, i)
        A[i, j] = A[j, i] = 1.0
    extra = np.triu(rng.random((n, n)) < p_edge, 1)
    A[extra] = 1.0
    A = np.maximum(A, A.T)
    oneway = np.triu(rng.random((n, n)) < p_oneway, 1) & (A > 0)
    oneway &= np.triu(np.ones((n, n), bool), 1)
    A[oneway] = 0.0                                   # keep only j -> i for these pairs (i > j)
    pin = (rng.random(n) < p_pin).astype(float)
    pin[0] = 1.0
    # the spanning tree from the leader: every i > 0 still hears its tree parent (rows were kept below diagonal);
    # rows normalised to `gain` so that the spectrum stays in a band the sampled loop can serve
    tot = A.sum(axis=1) + pin
    return gain * A / tot[:, None], gain * pin / tot


def bench(scn, label, repeat):
    gs = graph_spectrum(scn.adjacency, scn.pinning)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        g = synthesize_for_scenario(scn, printed=False)
        times.append(time.perf_counter() - t0)
    lam = gs.eigenvalues
    load = os.getloadavg()[0]
    print(f"{label}: N = {scn.n_followers}, |lambda| in [{abs(lam).min():.3f}, {abs(lam).max():.3f}], "
          f"max |arg| = {np.degrees(np.abs(np.angle(lam)).max()):.1f} deg, kappa(V) = {gs.kappa:.2f}")
    obs = g.extra["observer"]
    print(f"  best {min(times):.2f} s of {repeat} (all: {', '.join(f'{t:.2f}' for t in times)}; load {load:.2f}); "
          f"LMI {g.solve_time_s:.2f} s, {g.extra['tracking']['lmi_solves']} tracking solves; "
          f"K = [{g.K1[0, 0]:.3f} I, {g.K1[0, 3]:.3f} I], s_range = {g.s_range}, rho = {g.rho:.3f}, "
          f"verified = {g.verified_hinf:.3f}, rho_composite = {g.rho_composite:.3f}, "
          f"observer tau = {obs['slowest_tau_s']:.3f} s, eta certified = "
          f"{obs['certificate']['repeated_scalar']['eta_certified']:.4f}")
    return min(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", default="1", help="OpenBLAS threads (0: library default)")
    ns = ap.parse_args()
    print(f"OPENBLAS_NUM_THREADS = {os.environ.get('OPENBLAS_NUM_THREADS', '(default)')}, "
          f"load average {os.getloadavg()[0]:.2f}")
    scn = load_scenario()
    bench(scn, "Section 5", ns.repeat)
    A, pin = random_pinned_digraph(100, p_pin=0.6, gain=4.0)
    bench(replace(scn, adjacency=A, pinning=pin, offsets_m=np.zeros((100, 3)), faults=()), "random N = 100",
          ns.repeat)
    bench(scn.with_followers(100), "with_followers(100)", ns.repeat)


if __name__ == "__main__":
    main()
