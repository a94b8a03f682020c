"""Synthesis on random pinned digraphs: defective H + C accepted and verified, only graphs without a pinned
spanning tree refused (one typed line), solver failures typed, the printed-LMI diagnostic never in the way.

Part of the sample of :func:`mavform.core.graph.pinned_digraph_sample`; benchmarks/bench_graphs.py runs all of it.
"""

from dataclasses import replace

import cvxpy as cp
import numpy as np
import pytest

from mavform.core import synthesis as sy
from mavform.core.graph import Topology, pinned_digraph_sample, random_pinned_digraph
from mavform.core.model import LAMBDA, PFRAK
from mavform.core.synthesis import driver
from mavform.errors import SynthesisInfeasible
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate
from mavform.scenario import load_scenario

SAMPLE = pinned_digraph_sample(120)          # the benchmark's sample; the tests take its first 20 graphs
TESTED = SAMPLE[:20]


@pytest.fixture(scope="module")
def base():
    return load_scenario()


def scenario_for(base, top: Topology):
    return replace(base.with_followers(top.n), adjacency=top.adjacency, pinning=top.pinning)


def unit_chain(n: int) -> Topology:
    adjacency = np.zeros((n, n))
    adjacency[np.arange(1, n), np.arange(n - 1)] = 1.0
    return Topology(adjacency, np.eye(n)[0])


class _Panic(BaseException):
    """Stands in for Clarabel's pyo3_runtime.PanicException (a BaseException, not an Exception)."""


def test_the_sample_is_seeded_and_has_what_the_issue_asks_for():
    again = pinned_digraph_sample(120)
    assert [lbl for lbl, _ in again] == [lbl for lbl, _ in SAMPLE]
    assert all(np.array_equal(a.adjacency, b.adjacency) for (_, a), (_, b) in zip(again, SAMPLE))
    ns = [top.n for _, top in SAMPLE]
    assert min(ns) >= 2 and max(ns) <= 30 and {lbl.split("-")[0] for lbl, _ in SAMPLE} == {"tree", "chain", "cross"}
    for _, top in SAMPLE:
        assert top.unreachable() == []
        w = np.concatenate([top.adjacency[top.adjacency > 0], top.pinning[top.pinning > 0]])
        assert np.all((w >= 0.5) & (w <= 1.5)) and np.allclose(w, np.round(w, 2))
    defective = sum(sy.graph_spectrum(top.adjacency, top.pinning).defective for _, top in SAMPLE)
    assert defective >= 30                   # repeated in-weights are common: the case the issue is about


@pytest.mark.parametrize("label,top", TESTED, ids=[lbl for lbl, _ in TESTED])
def test_sample_graph_synthesizes_and_verifies(base, label, top):
    gains = sy.synthesize_for_scenario(scenario_for(base, top))
    ver = gains.extra["verification"]
    assert gains.status == "optimal" and ver["max_re_continuous"] < 0 and ver["max_radius_discrete"] < 1
    assert 0 < gains.verified_hinf <= gains.rho
    assert gains.extra["printed_theorem3"]["status"] == "not run"
    if top.n <= 8:
        # independent of the synthesis' block-triangular argument: eigenvalues of the whole 6N-state network at the
        # corners of the s-box (a Jordan block of size k ≤ 8 scatters them by ≈ ε^(1/k) ≈ 1e-2 at most)
        Lg = np.diag(top.adjacency.sum(axis=1)) - top.adjacency + np.diag(top.pinning)
        for sp in gains.s_range:
            for sv in gains.s_range:
                S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
                A = np.kron(np.eye(top.n), LAMBDA) - np.kron(Lg, PFRAK @ gains.K1 @ S2)
                assert np.linalg.eigvals(A).real.max() < -0.05


def test_tree_spectrum_is_read_off_exactly():
    top = random_pinned_digraph(np.random.default_rng(7), 25, "tree")
    gs = sy.graph_spectrum(top.adjacency, top.pinning)
    diag = top.adjacency.sum(axis=1) + top.pinning
    np.testing.assert_array_equal(np.sort(gs.eigenvalues.real), np.sort(diag))
    assert np.all(gs.eigenvalues.imag == 0) and gs.schur_residual == 0.0
    assert all(len(m) == 1 for m in gs.components)
    np.testing.assert_array_equal(np.tril(gs.T, -1), 0)


@pytest.mark.parametrize("seed", range(6))
def test_graph_without_pinned_spanning_tree_fails_with_one_typed_line(base, seed):
    rng = np.random.default_rng(100 + seed)
    top = random_pinned_digraph(rng, int(rng.integers(3, 31)), "unreached")
    with pytest.raises(sy.GraphAssumptionError, match="Assumption 1") as exc:
        sy.synthesize_for_scenario(scenario_for(base, top))
    assert "\n" not in str(exc.value) and "UAV" in str(exc.value)


def test_a_solver_panic_in_the_design_is_one_typed_line(base, monkeypatch):
    def panic(self, *args, **kwargs):
        raise _Panic("index out of bounds:\nthe len is 234 but the index is 18446744073709551615")
    monkeypatch.setattr(cp.Problem, "solve", panic)
    with pytest.raises(SynthesisInfeasible) as exc:
        sy.synthesize_for_scenario(scenario_for(base, unit_chain(6)))
    assert exc.value.status == "solver_error"
    assert "\n" not in str(exc.value) and "the len is 234" in str(exc.value)


@pytest.fixture(scope="module")
def eight(base):
    return scenario_for(base, random_pinned_digraph(np.random.default_rng(0), 8, "tree"))


def test_eight_followers_printed_diagnostic_only_on_request(eight):
    default = sy.synthesize_for_scenario(eight)
    assert default.extra["printed_theorem3"]["status"] == "not run"
    asked = sy.synthesize_for_scenario(eight, printed=True)
    pt = asked.extra["printed_theorem3"]
    assert pt["status"] == "infeasible" and "N66" in pt["reason"] and "not given to a solver" in pt["reason"]
    np.testing.assert_array_equal(asked.K1, default.K1)


def test_a_panicking_printed_diagnostic_does_not_block_the_gains(eight, monkeypatch):
    def boom(_scn):
        raise _Panic("index out of bounds")
    monkeypatch.setattr(driver, "printed_theorem3", boom)
    gains = sy.synthesize_for_scenario(eight, printed=True)
    assert gains.status == "optimal"
    assert gains.extra["printed_theorem3"] == {"status": "error", "reason": "_Panic: index out of bounds"}


@pytest.mark.parametrize("n", [6, 20])
def test_unit_weight_chain_synthesizes_and_flies(base, n):
    scn = scenario_for(base, unit_chain(n))
    gains = sy.synthesize_for_scenario(scn)
    assert gains.extra["graph"]["defective"] and gains.extra["kappa_V"] is None
    assert 0 < gains.verified_hinf <= gains.rho
    assert gains.extra["rho_network_bound"] is not None        # the Schur cascade bound: finite without V
    m = controller_metrics(simulate(scn, gains), scn)          # the full 40 s Section 5 run, faults included
    assert m["settle_time_s"] is not None and m["settle_time_s"] <= 3.6
    assert max(u["max_abs_err_after_5s_m"] for u in m["per_uav"]) <= 0.5
    assert m["funnel_violations"] == 0 and m["fault"]["false_alarms"] == 0
