"""Gain synthesis: the printed Theorem 3 is infeasible; the sound synthesis is feasible and verified."""

import json

import numpy as np
import pytest

from mavform.core import synthesis as sy
from mavform.core.gains import LAMBDA, PFRAK, observer_error_matrix
from mavform.core.graph import pinned_digraph_sample
from mavform.errors import MavformError, SynthesisInfeasible
from mavform.gainsfile import read_gains, write_gains
from mavform.scenario import load_scenario


@pytest.fixture(scope="module")
def scn():
    return load_scenario()


@pytest.fixture(scope="module")
def gains(scn):
    return sy.synthesize_for_scenario(scn, printed=False)


def test_printed_theorem3_is_infeasible(scn):
    out = sy.printed_theorem3(scn)
    assert out.status == "infeasible"
    assert "N66" in out.reason and out.blocks["N66 = [[-rho^2 I, I], [I, -I]]"] > 0
    assert out.to_json() == {"status": out.status, "reason": out.reason}


def test_synthesis_feasible_on_section5(gains):
    assert gains.status == "optimal" and gains.solver == "CLARABEL"
    assert gains.s_range[0] == 1.0 and gains.s_range[1] >= 1.5
    np.testing.assert_array_equal(gains.K1, gains.K2)
    assert np.allclose(gains.G[:, :3], 0)


def test_verified_hinf_below_reported_level(gains):
    assert 0 < gains.verified_hinf <= gains.rho


def test_composite_index_not_below_one(gains):
    assert gains.rho_composite >= 1.0


def _grid_check(scn, gains):
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = sy.perturbation_in_y(scn)
    Lg = gs.H + gs.C
    n = Lg.shape[0]
    Phi, Gam = sy.zoh(LAMBDA, PFRAK, scn.dt_s)
    rng = np.random.default_rng(3)
    Fs = [np.eye(3), -np.eye(3)] + [F / np.linalg.norm(F, 2) for F in rng.standard_normal((3, 3, 3))]
    grid = np.linspace(*gains.s_range, 4)
    worst_re, worst_rad = -np.inf, 0.0
    for F in Fs:
        Kb = gains.K1 + W @ F @ Mp
        for sp in grid:
            for sv in grid:
                S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
                Ac = np.kron(np.eye(n), LAMBDA) - np.kron(Lg, PFRAK @ Kb @ S2)
                Ad = np.kron(np.eye(n), Phi) - np.kron(Lg, Gam @ Kb @ S2)
                worst_re = max(worst_re, np.linalg.eigvals(Ac).real.max())
                worst_rad = max(worst_rad, np.abs(np.linalg.eigvals(Ad)).max())
    return worst_re, worst_rad


def test_tracking_loop_hurwitz_over_s_range_and_vertices(scn, gains):
    worst_re, worst_rad = _grid_check(scn, gains)
    assert worst_re < 0
    assert worst_rad < 1


def test_observer_hurwitz_and_fast(scn, gains):
    for f in (-1.0, 0.0, 1.0):
        A = observer_error_matrix(gains.L + f * scn.observer_perturbation * np.eye(6), gains.G)
        slowest = -1.0 / np.linalg.eigvals(A).real.max()
        assert 0 < slowest < 1.0


def test_graph_without_pinned_spanning_tree_gets_one_typed_line():
    # a follower not reached from the leader: Re λ = 0
    with pytest.raises(sy.GraphAssumptionError, match="Assumption 1") as exc:
        sy.graph_spectrum(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([1.0, 0.0]))
    assert "UAV 2" in str(exc.value) and "\n" not in str(exc.value)
    assert issubclass(sy.GraphAssumptionError, MavformError) and issubclass(sy.GraphAssumptionError, ValueError)


def test_defective_graph_is_accepted_with_its_exact_spectrum():
    # a chain with equal pinning: H + C = [[1, 0], [-1, 1]] is a Jordan block; its Schur form is a permutation
    gs = sy.graph_spectrum(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([1.0, 0.0]))
    assert gs.defective and gs.V is None and gs.schur_residual == 0.0
    np.testing.assert_array_equal(gs.eigenvalues, [1.0, 1.0])
    np.testing.assert_allclose(gs.Q @ gs.T @ gs.Q.conj().T, gs.H + gs.C)
    assert np.allclose(np.tril(gs.T, -1), 0)


def test_infeasible_is_typed(scn):
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = sy.perturbation_in_y(scn)
    with pytest.raises(SynthesisInfeasible) as exc:
        sy.design_tracking(gs, W, 50 * Mp, scn.dt_s)     # a gain perturbation far larger than any gain
    assert exc.value.status
    assert "keeps the sampled loop stable" in str(exc.value)


def test_infeasible_lmi_says_what_was_tried_in_words(scn):
    """The paper's scenario sampled at 10 Hz: the sampled check passes some K, the robust LMI none of them."""
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = sy.perturbation_in_y(scn)
    with pytest.raises(SynthesisInfeasible) as exc:
        sy.design_tracking(gs, W, Mp, 0.1)
    message = str(exc.value)
    assert "the robust LMI refused every K" in message and "s_hi 1 (kp" in message
    assert "scenario.dt_s" in message and "perturbation.M" in message and "--gains hand" in message
    assert "[(" not in message                                     # not a Python list of tuples


def test_infeasible_with_no_stable_candidate_says_so(scn):
    """At T = 1 s no K on the grid keeps the sampled loop stable under the perturbation: said in words."""
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = sy.perturbation_in_y(scn)
    with pytest.raises(SynthesisInfeasible, match=r"keeps the sampled loop stable at T = 1 s .* a shorter "
                                                  r"scenario\.dt_s"):
        sy.design_tracking(gs, W, 20 * Mp, 1.0)


def test_gains_json_roundtrip(gains, tmp_path):
    path = tmp_path / "gains.json"
    write_gains(gains, path)
    d = json.loads(path.read_text())
    for key in ("solver", "status", "solve_time_s", "rho", "verified_hinf", "rho_composite", "K1", "K2", "L", "G",
                "s_range", "H", "C", "W", "M", "printed_theorem3"):
        assert key in d
    assert "status" in d["printed_theorem3"] and "reason" in d["printed_theorem3"]
    assert "rho" in sy.format_report(gains)
    back = read_gains(path)
    assert back.source == f"file:{path}"
    np.testing.assert_array_equal(back.K1, gains.K1)
    np.testing.assert_array_equal(back.L, gains.L)
    assert back.s_range == gains.s_range and back.rho == gains.rho


def test_split_tracking_lmi_matches_the_full_one_and_is_dpp(scn):
    # the per-axis split is lossless (sign-flip symmetry): same gamma as the full 6-state LMI
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = sy.perturbation_in_y(scn)
    tp = sy.TrackingProblem(*gs.box(), W, Mp, 1.0)
    lmi = sy.TrackingLMI(False, W, Mp)
    assert lmi.problem.is_dpp() and len(lmi.blocks) == 1 and lmi.blocks[0][0] == "axis"
    for kp, kv, s_hi in ((10.0, 5.0, 1.5), (10.042, 5.021, 1.75)):
        st, g, _ = lmi.solve(kp, kv, s_hi, tp)            # re-solve of the compiled problem
        st_f, g_f, _ = sy.tracking_lmi_full(kp, kv, s_hi, tp)
        assert st == st_f == "optimal"
        assert g == pytest.approx(g_f, rel=1e-4)


def test_axis_split_only_for_per_axis_perturbations():
    assert sy._axis_blocks(np.eye(3), np.hstack([np.diag([3.2, 2.4, 1.6]), np.zeros((3, 3))])) == [(1.0, 3.2, 0.0)]
    coupled = np.zeros((3, 6))
    coupled[0, 1] = 1.0
    assert sy._axis_blocks(np.eye(3), coupled) is None
    assert sy._axis_blocks(np.ones((3, 3)), np.zeros((3, 6))) is None


def test_pruned_network_sweep_is_at_least_the_plain_grid_maximum(scn):
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    Lg = gs.H + gs.C
    n = Lg.shape[0]
    for a, b in ((10.0, 5.0), (6.8, 5.0), (30.6, 15.4)):
        w = sy._freqs()
        Mx = Lg[None] * (a + 1j * w * b)[:, None, None] - (w**2)[:, None, None] * np.eye(n)[None]
        plain = np.max(np.sqrt(1 + w**2) / np.linalg.svd(Mx, compute_uv=False)[:, -1])
        got = sy.hinf_axis_network(Lg, a, b)
        assert plain <= got <= plain * 1.05


def test_resolvent_frobenius_matches_dense_inverse():
    rng = np.random.default_rng(0)
    T = np.triu(rng.standard_normal((7, 7)) + 1j * rng.standard_normal((7, 7))) + 3 * np.eye(7)
    mu = np.array([0.1 + 0.2j, -1.0, 2.0 - 1j])
    ref = [np.linalg.norm(np.linalg.inv(T - m * np.eye(7))) for m in mu]
    np.testing.assert_allclose(sy._resolvent_fro(T, mu), ref, rtol=1e-10)


def test_comparison_bound_is_an_upper_bound_exact_for_diagonal():
    rng = np.random.default_rng(1)
    T = np.triu(rng.standard_normal((9, 9)) + 1j * rng.standard_normal((9, 9)), 1) + np.diag(rng.uniform(1, 4, 9))
    mu = np.array([0.0, 0.3 + 0.1j, 2.0 - 0.5j, 5.0])
    ref = np.array([np.linalg.norm(np.linalg.inv(T - m * np.eye(9)), 2) for m in mu])
    assert np.all(sy.verify._comparison_bound(T, mu) >= ref * (1 - 1e-12))
    D = np.diag(np.diagonal(T))
    ref_d = [np.linalg.norm(np.linalg.inv(D - m * np.eye(9)), 2) for m in mu]
    np.testing.assert_allclose(sy.verify._comparison_bound(D, mu), ref_d, rtol=1e-12)


def test_pruned_sweep_equals_plain_grid_on_non_normal_graphs():
    """The pruning (comparison bound, Frobenius bound, Weyl bounds from each exact point) never loses the grid
    maximum: the sweep is at least the plain 162-point maximum on sample digraphs with cross edges and chains."""
    sample = pinned_digraph_sample(40, seed=0)
    for name, topo in [g for g in sample if "cross" in g[0]][:3] + [g for g in sample if "chain" in g[0]][:2]:
        gs = sy.graph_spectrum(topo.adjacency, topo.pinning)
        Lg = gs.H + gs.C
        n = Lg.shape[0]
        def plain(w):
            Mx = Lg[None] * (a + 1j * w * b)[:, None, None] - (w**2)[:, None, None] * np.eye(n)[None]
            return np.max(np.sqrt(1 + w**2) / np.linalg.svd(Mx, compute_uv=False)[:, -1])

        for a, b in ((10.0, 5.0), (3.0, 8.0), (30.0, 2.0)):
            got = sy.hinf_axis_network(Lg, a, b, schur=gs.T)
            assert plain(sy._freqs()) <= got <= plain(np.logspace(-3, 3, 6000)) * 1.01, name   # the peak refined


def test_modal_eigenvalues_reduced_to_2x2_equal_the_6x6_batch():
    rng = np.random.default_rng(2)
    lam = np.array([0.4, 1.3 + 0.2j, 1.3 - 0.2j, 4.5])
    K = np.hstack([8.0 * np.eye(3), 5.0 * np.eye(3)])
    Mp = np.hstack([np.diag([3.2, 2.4, 1.6]), np.zeros((3, 3))])
    KS = []
    for F in [np.eye(3), -np.eye(3), *sy._random_F(rng, 3, 3, 4)]:
        for sp, sv in ((1.0, 1.0), (1.0, 1.6), (1.6, 1.2)):
            KS.append((K + F @ Mp) @ np.diag([sp**2] * 3 + [sv**2] * 3))
    KS = np.array(KS)
    Phi, Gam = sy.zoh(LAMBDA, PFRAK, 0.02)
    l4 = lam[None, :, None, None]
    Ac = (LAMBDA[None, None] - l4 * np.einsum("ij,cjk->cik", PFRAK, KS)[:, None]).reshape(-1, 6, 6)
    Ad = (Phi[None, None] - l4 * np.einsum("ij,cjk->cik", Gam, KS)[:, None]).reshape(-1, 6, 6)
    re, rad = sy.verify._modal_extremes(lam, KS, 0.02)
    assert re == pytest.approx(float(np.max(np.linalg.eigvals(Ac).real)), rel=1e-9)
    assert rad == pytest.approx(float(np.max(np.abs(np.linalg.eigvals(Ad)))), rel=1e-12)
    KS[:, 0, 4] = 0.1                                      # a coupled velocity block: the 6 × 6 path
    re2, _ = sy.verify._modal_extremes(lam, KS, 0.02)
    assert np.isfinite(re2)


def test_sampled_radius_of_all_pairs_is_the_per_pair_batch():
    lams = np.array([0.83, 1.7, 2.9 + 0.1j, 2.9 - 0.1j, 4.48])
    diag = np.array([-3.2, -2.4, 0.0, 2.4, 3.2])
    pairs = [(10.042, 5.021), (15.0, 5.0), (5.0, 2.5)]
    got = sy.sampled._sampled_radius_pairs(lams, pairs, 1.0, 1.75, diag, 0.02, 1.25)
    assert list(got) == [sy._sampled_radius_batch(lams, kp, kv, 1.0, 1.75, diag, 0.02, 1.25) for kp, kv in pairs]


def test_composite_index_per_axis_equals_three_axis(scn, gains):
    gs = sy.graph_spectrum(scn.adjacency, scn.pinning)
    L3 = gains.L.copy()
    L3[0, 1] = 1e-6                                  # breaks the I3 structure: the 3-axis path is used
    assert sy._per_axis(gains.L) is not None and sy._per_axis(L3) is None
    a = sy.composite_index(gs, gains.K1, gains.L, gains.G, gains.s_range)
    b = sy.composite_index(gs, gains.K1, L3, gains.G, gains.s_range)
    assert a == pytest.approx(b, rel=1e-4)


def test_observer_certificates_and_their_limit(gains):
    cert = gains.extra["observer"]["certificate"]
    rs = cert["repeated_scalar"]
    # ΔL = δ(t) I6 (polytope) is certified without the trigger error ...
    assert rs["without_trigger"] == "optimal"
    # ... but no certificate that uses only the sector bound of (23) exists at η = 0.5 (small gain)
    assert cert["trigger_loop_gain"] > 1 / np.sqrt(rs["eta"])
    assert rs["at_eta"] != "optimal" and 0 < rs["eta_certified"] < cert["eta_small_gain_limit"] < rs["eta"]


class _Panic(BaseException):
    """Stands in for Clarabel's pyo3_runtime.PanicException (a BaseException, not an Exception)."""


class _Exploding:
    def __init__(self, exc):
        self.exc = exc

    def solve(self, **_):
        raise self.exc


def test_a_solver_panic_is_a_typed_one_line_error():
    with pytest.raises(SynthesisInfeasible) as exc:
        sy._solve(_Exploding(_Panic("called `Result::unwrap()`\non an `Err` value")))
    assert exc.value.status == "solver_error"
    assert "\n" not in str(exc.value) and "_Panic: called `Result::unwrap()` on an `Err` value" in str(exc.value)
    with pytest.raises(KeyboardInterrupt):
        sy._solve(_Exploding(KeyboardInterrupt()))


def test_a_failing_printed_theorem3_is_recorded_not_raised(scn, monkeypatch):
    from mavform.core.synthesis import driver

    def boom(_scn):
        raise _Panic("solver\npanicked")
    monkeypatch.setattr(driver, "printed_theorem3", boom)
    out = driver._printed_diagnostic(scn)
    assert out.to_json() == {"status": "error", "reason": "_Panic: solver panicked"}


def test_an_eta_the_comparison_observer_lmi_cannot_meet_does_not_block_the_gains():
    """``trigger.eta = 1`` (the paper's range is [0, 1]): the observer LMI, a comparison design only, is infeasible,
    and that refused the whole synthesis with a dump of 12 tuples naming no key. Now the gains flown (the
    structured observer) come, the report says the comparison is infeasible, and ``observer_G = "lmi"``, which
    flies it, is refused in a line naming trigger.eta."""
    import dataclasses

    from mavform.core.synthesis import design_observer, design_observer_lmi
    from mavform.errors import SynthesisInfeasible
    from mavform.scenario import load_scenario

    scn = dataclasses.replace(load_scenario(), eta=1.0)
    obs = design_observer(scn)
    assert obs.lmi_design is None and obs.to_json()["lmi_design"] is None and obs.slowest_tau_s < 1.0
    with pytest.raises(SynthesisInfeasible, match=r"observer_G = 'lmi'.*trigger\.eta = 1 .*a smaller trigger\.eta"):
        design_observer_lmi(scn)
