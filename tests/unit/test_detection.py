"""Fault detection (15): exact discretisation, the sampled threshold (ERRATA 4), detection and missing samples."""

import dataclasses
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import scipy.linalg as sl

from mavform.core.detection import (FaultDetector, check_threshold, paper_threshold,
                                    residual_gains, sampled_threshold, step_detection_time, threshold)
from mavform.core.gains import LAMBDA
from mavform.core.model import PFRAK, exp_lambda, zoh, zoh_double_integrator
from mavform.errors import ScenarioError
from mavform.gains_default import default_gains
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate
from mavform.scenario import default_scenario_path, load_scenario, parse_scenario

DT = 0.02


def fly(detector, steps, accel_fn, u_fn, x0=None, t0=0.0, fresh_fn=None):
    phi, gam = zoh_double_integrator(DT)
    x = np.array([[0, 0, 100, 20, 0, 1.5]], float) if x0 is None else x0
    events, residuals = [], []
    for k in range(steps):
        t = t0 + k * DT
        fresh = None if fresh_fn is None else fresh_fn(k)
        events += detector.measure(t, x, fresh)
        residuals.append(detector.residual[0])
        u = u_fn(t)
        detector.predict(x, u)
        x = x @ phi.T + (u + accel_fn(t)) @ gam.T
    return events, np.array(residuals)


def test_paper_threshold_is_dbar_over_4_5_for_gamma_5():
    assert paper_threshold(5.0, 0.6) == pytest.approx(0.6 / 4.5)
    assert threshold(5.0, 0.6, DT, "paper") == pytest.approx(0.6 / 4.5)


def test_discretisation_by_hand():
    phi, gam = zoh_double_integrator(0.1)
    np.testing.assert_allclose(phi[:3, 3:], 0.1 * np.eye(3))
    np.testing.assert_allclose(gam[:3], 0.005 * np.eye(3))
    np.testing.assert_allclose(gam[3:], 0.1 * np.eye(3))


@pytest.mark.parametrize("seed", [0, 1])
def test_closed_form_exponentials_are_scipys_to_the_last_ulps(seed):
    """exp_lambda and zoh_double_integrator (Λ² = 0: exact formulas) against scipy's Padé expm: within 4 ulp of
    each entry up to ΓT = 0.1 (Section 5: 0.1), within 16 up to ΓT = 1 (scipy's Padé: up to 9), the zeros
    exactly zero; beyond, scipy's scaling and squaring drifts (400-6500 ulp at ΓT = 2-8) and the norm agrees."""
    rng = np.random.default_rng(seed)
    for t, g in zip(10 ** rng.uniform(-3, 0, 300), 10 ** rng.uniform(-1, 2, 300)):
        for exact, closed in ((sl.expm((LAMBDA - g * np.eye(6)) * t), exp_lambda(t, g)),
                              (sl.expm(LAMBDA * t), exp_lambda(t)),
                              *zip(zoh(LAMBDA, PFRAK, t), zoh_double_integrator(t))):
            assert np.array_equal(exact == 0, closed == 0)
            if g * t <= 1:
                ulps = 4 if g * t <= 0.1 else 16
                assert (np.abs(exact - closed) <= ulps * np.spacing(np.abs(exact))).all(), (t, g)
            else:
                assert np.abs(exact - closed).max() <= 1e-12 * np.abs(exact).max(), (t, g)
    a, b = exp_lambda(0.3, 7.0), exp_lambda(0.2, 7.0)
    np.testing.assert_allclose(a @ b, exp_lambda(0.5, 7.0), rtol=1e-15, atol=0)     # the semigroup property


def test_the_supervisors_start_path_imports_no_scipy(tmp_path):
    """scipy's import costs ≈ 0.3 s of `mavform supervise`'s start (issue 12: start → listening ≤ 1 s), the fleet
    (sitl/) ≈ 0.1 s: a real `supervise` (hand gains, no fleet: it listens, finds nobody, exits 2) imports neither,
    nor cvxpy or matplotlib (the synthesis and the figures load them when they run)."""
    cmd = [sys.executable, "-X", "importtime", "-m", "mavform.cli", "supervise", "--gains", "hand",
           "--discover-timeout", "0.2", "--single-port", "--base-port", "0", "--no-figures",
           "--out", str(tmp_path / "run")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "listening on udp" in out.stderr and "no HEARTBEAT" in out.stderr
    imported = {line.split("|")[2].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}
    assert "mavform.core.detection" in imported                      # the report is read right
    heavy = sorted(m for m in imported if m.split(".")[0] in ("scipy", "sitl", "cvxpy", "matplotlib"))
    assert heavy == [], heavy[:10]


def test_no_fault_no_disturbance_residual_is_zero_at_speed():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    events, res = fly(det, 300, lambda t: np.zeros((1, 3)), lambda t: np.array([[np.sin(t), 3.0, -1.0]]))
    assert not events
    assert res.max() < 1e-9


def test_naive_zoh_discretisation_would_alarm_at_t0():
    """ERRATA 7: discretising (15) with Ξ held over the sample (ZOH input) lags the moving vehicle by ≈ vT/2 > γ."""
    gamma = threshold(5.0, 0.6, DT)
    A = LAMBDA - 5.0 * np.eye(6)
    aug = np.zeros((12, 12))
    aug[:6, :6] = A
    aug[:6, 6:] = 5.0 * np.eye(6)
    e = sl.expm(aug * DT)
    ad, bd = e[:6, :6], e[:6, 6:]
    phi, _ = zoh_double_integrator(DT)
    x = np.array([0, 0, 100, 20, 0, 0.0])
    xh = x.copy()
    worst = 0.0
    for _ in range(50):
        xh = ad @ xh + bd @ x
        x = phi @ x
        worst = max(worst, np.linalg.norm(x - xh))
    assert worst > gamma
    assert worst == pytest.approx(20 * DT / 2, rel=0.5)


def test_disturbance_at_the_bound_stays_below_gamma():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    d = lambda t: 0.6 * np.array([[np.cos(0.3 * t), np.sin(0.3 * t), 0.0]])   # ‖d‖ = d̄, slowly turning
    events, res = fly(det, 3000, d, lambda t: np.zeros((1, 3)))
    assert not events
    assert res.max() < det.gamma


def test_step_fault_detected_quickly_and_reported_once():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    f = lambda t: np.array([[2.0, -1.5, 1.0]]) * (t >= 1.0)
    events, _ = fly(det, 200, f, lambda t: np.zeros((1, 3)))
    assert len(events) == 1 and events[0].uav == 1
    assert 1.0 <= events[0].t_s <= 1.1
    assert events[0].residual > events[0].threshold


def test_missing_samples_are_propagated_not_mistaken_for_faults():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    rng = np.random.default_rng(3)
    drops = rng.random(500) < 0.3
    events, res = fly(det, 500, lambda t: np.zeros((1, 3)), lambda t: np.array([[1.0, 0, 0]]),
                      fresh_fn=lambda k: np.array([not drops[k]]))
    assert not events and res.max() < 1e-9


# ----------------------------------------------------------------------------------------------------------
# the sampled threshold: a bound of the residual actually computed

PAIRS = [(0.02, 5.0), (0.025, 6.0), (0.05, 2.0), (0.1, 20.0), (0.01, 10.0), (0.04, 6.0)]   # (T, Γ)
D_BAR = 0.6


def closed_form_gain(dt, g):
    r = np.exp(-g * dt)
    b = dt / (1 - r)
    a = dt ** 2 * (r / (1 - r) ** 2 + 1 / (2 * (1 - r)))
    return np.hypot(a, b)


@pytest.mark.parametrize("dt, g", PAIRS)
def test_gain_is_the_closed_form_and_below_the_l1_bound(dt, g):
    gains = residual_gains(g, dt)
    assert gains.disturbance == pytest.approx(closed_form_gain(dt, g), rel=1e-9)
    assert gains.disturbance <= gains.disturbance_sum <= 1.1 * gains.disturbance
    continuous = np.sqrt(1 / g ** 4 + 1 / g ** 2)
    assert gains.disturbance > continuous                 # the sampled residual's gain is larger (≈ 1 + ΓT/2)
    th = sampled_threshold(g, D_BAR, dt)
    assert th.gamma == pytest.approx(1.03 * th.bound) and th.bound > D_BAR * gains.disturbance


def fly_sub(detector, steps, d_fn, sub=1):
    """Exact double-integrator plant, d piecewise constant on T/sub (sub > 1: d varies within the sample)."""
    phi, gam = zoh_double_integrator(detector.dt / sub)
    x = np.array([[0, 0, 100, 20, 0, 1.5]], float)
    res = np.empty(steps)
    for k in range(steps):
        detector.measure(k * detector.dt, x)
        res[k] = detector.residual[0]
        detector.predict(x, np.zeros((1, 3)))
        for j in range(sub):
            x = x @ phi.T + d_fn(k, j)[None] @ gam.T
    return res


def disturbances(dt, g, steps, rng):
    """Worst-case-like d sequences, ‖d‖ ≤ d̄: name -> (d_fn(k, j) -> (3,), substeps)."""
    a_z = sl.expm((LAMBDA - g * np.eye(6)) * dt)
    _, gam_u = zoh_double_integrator(dt)
    # aligned with the impulse response for a generic output direction v: d_j ∥ (A_z^{N-1-j} Γ_u)ᵀ v
    v = rng.standard_normal(6)
    v /= np.linalg.norm(v)
    kernel = [gam_u]
    for _ in range(steps - 1):
        kernel.append(a_z @ kernel[-1])
    aligned = np.array([kernel[steps - 2 - k].T @ v if k < steps - 1 else v[:3] for k in range(steps)])
    aligned = D_BAR * aligned / np.linalg.norm(aligned, axis=1, keepdims=True)
    # per-axis bang-bang at ‖d‖ = d̄ with the signs of that aligned sequence
    bang = D_BAR / np.sqrt(3) * np.where(aligned >= 0, 1.0, -1.0)
    sphere = rng.standard_normal((steps, 3))
    sphere = D_BAR * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    ball = sphere * rng.random((steps, 1)) ** (1 / 3)
    inner = rng.standard_normal((steps, 4, 3))
    inner = D_BAR * inner / np.linalg.norm(inner, axis=2, keepdims=True)
    e = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    return {
        "constant": (lambda k, j: D_BAR * e, 1),
        "aligned": (lambda k, j: aligned[k], 1),
        "bang_bang": (lambda k, j: bang[k], 1),
        "random_sphere": (lambda k, j: sphere[k], 1),
        "random_ball": (lambda k, j: ball[k], 1),
        "sign_flip_within_step": (lambda k, j: D_BAR * e * (1 if j < 2 else -1), 4),
        "random_within_step": (lambda k, j: inner[k, j], 4),
    }


@pytest.mark.parametrize("dt, g", PAIRS)
def test_fault_free_residual_never_exceeds_the_bound(dt, g):
    steps = int(np.ceil(12 / (g * dt))) + 50              # ≫ the residual's time constant 1/Γ
    bound = D_BAR * residual_gains(g, dt).disturbance
    rng = np.random.default_rng(11)
    for name, (d_fn, sub) in disturbances(dt, g, steps, rng).items():
        det = FaultDetector(1, gamma_gain=g, d_bar=D_BAR, dt=dt)
        res = fly_sub(det, steps, d_fn, sub)
        assert res.max() <= bound * (1 + 1e-9), (name, res.max() / bound)
        assert not det.detected.any(), name
        if name == "constant":                            # the bound is attained: it is the sup, not a guess
            assert res[-1] >= bound * (1 - 1e-6)


def paper_doc():
    return tomllib.loads(default_scenario_path().read_text())


def minimal_doc(rule=None):
    doc = paper_doc()
    doc["scenario"]["dt_s"] = 0.025
    doc["detection"]["gamma_gain"] = 6.0
    doc["faults"] = []
    if rule is not None:
        doc.setdefault("control", {})["threshold"] = rule
    return doc


def test_validation_refuses_a_threshold_with_no_margin_in_one_line():
    assert parse_scenario(minimal_doc()).control.threshold == "sampled"
    with pytest.raises(ScenarioError) as err:
        parse_scenario(minimal_doc("paper"))
    msg = str(err.value)
    assert "\n" not in msg
    for name in ("control.threshold", "detection.gamma_gain", "scenario.dt_s", "disturbance.d_bar_mps2"):
        assert name in msg
    with pytest.raises(ScenarioError, match="control.threshold"):
        parse_scenario(minimal_doc("sometimes"))
    doc = paper_doc()                                      # Section 5: the paper's γ has a (small) margin
    doc.setdefault("control", {})["threshold"] = "paper"
    assert parse_scenario(doc).control.threshold == "paper"


def constant_wind(scn):
    """‖d‖ = d̄ constant: ω = 0 sines far above d̄, clipped to d̄ (the direction is the seeded phases')."""
    return dataclasses.replace(scn.disturbance, sine_amplitude_mps2=10.0, sine_omega_radps=(0.0, 0.0, 0.0),
                               fast_amplitude_mps2=0.0, noise_std_mps2=0.0)


def test_minimal_case_no_false_alarm_offline_and_the_paper_threshold_would_alarm():
    """Section 5 with no faults, T = 0.025 s, Γ = 6, a constant wind at d̄ (the issue's minimal case)."""
    scn = parse_scenario(minimal_doc())
    scn = dataclasses.replace(scn, disturbance=constant_wind(scn))
    gains = default_gains(scn, "hand")
    log = simulate(scn, gains, duration_s=6.0)
    assert np.allclose(np.linalg.norm(log.d_true, axis=2), 0.6)
    assert np.isnan(log.detect_time).all(), log.detect_time
    assert log.gamma == pytest.approx(sampled_threshold(6.0, 0.6, 0.025).gamma)
    assert 0.95 < log.residual.max() / log.gamma < 1.0
    paper = dataclasses.replace(scn, control=dataclasses.replace(scn.control, threshold="paper"))
    with pytest.raises(ScenarioError):
        check_threshold(paper)
    assert np.isfinite(simulate(paper, gains, duration_s=6.0).detect_time).all()   # what the refusal prevents


def test_section5_detection_delays_unchanged():
    """Before the sampled threshold: step 0.02 s, δ-fault 0.06 s, sine 0.88 s; within 10 %."""
    scn = load_scenario()
    fault = controller_metrics(simulate(scn, default_gains(scn, "synthesized")), scn)["fault"]
    delays = {ev["kind"]: ev["detect_delay_s"] for ev in fault["events"]}
    assert fault["false_alarms"] == 0
    for kind, before in {"step": 0.02, "loss": 0.06, "loss+sine": 0.88}.items():
        assert delays[kind] <= 1.1 * before + 1e-9, (kind, delays[kind])


def step_against_the_wind(g: float, dt: float, ratio: float, d_bar: float = 0.6) -> float:
    """Detection delay (s) of a step fault of ratio·d̄ against a constant wind at d̄ in the opposite direction,
    the wind on from t = 0 (its residual settled at the onset); inf: not detected within 20 s."""
    phi, gam = zoh_double_integrator(dt)
    det = FaultDetector(1, gamma_gain=g, d_bar=d_bar, dt=dt)
    e = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    x = np.array([[0, 0, 100, 20, 0, 1.5]], float)
    onset = int(round(max(12.0 / g, 2.0) / dt))
    for k in range(onset + int(20 / dt)):
        if det.measure(k * dt, x, None):
            return (k - onset) * dt
        acc = (ratio * (k >= onset) - 1.0) * d_bar * e
        det.predict(x, np.zeros((1, 3)))
        x = x @ phi.T + acc[None] @ gam.T
    return np.inf


@pytest.mark.parametrize("g, dt, ratio", [(0.6, 0.025, 2.5), (1.0, 0.02, 3.0), (5.0, 0.02, 2.5), (5.0, 0.02, 2.1),
                                          (20.0, 0.02, 4.0), (2.0, 0.025, 5.0)])
def test_a_step_is_detected_within_its_guaranteed_time_and_the_bound_is_tight(g, dt, ratio):
    """The guarantee holds against a wind that works against the fault, and that wind nearly attains it (the
    bound adds one sample for an onset between samples)."""
    guaranteed = step_detection_time(g, 0.6, dt, ratio * 0.6)
    flown = step_against_the_wind(g, dt, ratio)
    assert flown <= guaranteed + 1e-9
    assert flown >= guaranteed - 6 * dt, (flown, guaranteed)


def test_below_the_guaranteed_level_a_step_is_not_guaranteed_and_the_wind_can_hide_it():
    th = sampled_threshold(5.0, 0.6, DT)
    level = (th.gamma + th.bound) / th.disturbance_gain            # ≈ 2.03 d̄ (ERRATA 6)
    assert 2.0 * 0.6 < level < 2.1 * 0.6
    assert step_detection_time(5.0, 0.6, DT, 0.99 * level) == np.inf
    assert step_detection_time(5.0, 0.6, DT, 1.01 * level) < np.inf
    assert step_against_the_wind(5.0, DT, 0.97 * level / 0.6) == np.inf
    # the paper's Γ = 5, T = 0.02 s: 2.5 d̄ within 0.38 s; Γ ≥ 3.8 keeps it within 0.5 s, Γ = 3.7 does not
    assert step_detection_time(5.0, 0.6, DT, 1.5) == pytest.approx(0.38)
    assert step_detection_time(3.8, 0.6, DT, 1.5) <= 0.5 < step_detection_time(3.7, 0.6, DT, 1.5)

