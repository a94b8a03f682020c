"""The event-triggered observer over events ℓ0 apart (trigger.min_interval_s): a radius ≥ 1 of the error over one
period diverges and is refused, one above the margin is warned (mavform/core/observer.py, docs/control.md). Was:
any ℓ0 > 0 accepted, and ℓ0 = 0.5 s flew f̂ to 1e31 m/s² and the followers 659 m off."""

import dataclasses

import numpy as np
import pytest

from mavform.cli import main
from mavform.core.formation import observer_gains
from mavform.core.gains import hand_gains
from mavform.core.observer import EVENT_INTERVAL_MARGIN, event_interval_radius
from mavform.reproduce import simulate
from mavform.scenario import load_scenario


def _radius(scn, l0):
    L, G = observer_gains(scn, hand_gains())
    return event_interval_radius(L, G, l0, scn.observer_perturbation)


def test_the_exponential_is_scipys():
    from scipy.linalg import expm

    from mavform.core.observer import _expm

    rng = np.random.default_rng(3)
    for scale in (0.01, 1.0, 20.0):
        M = rng.normal(size=(15, 15)) * scale
        assert np.allclose(_expm(M), expm(M), rtol=1e-10, atol=1e-12 * np.abs(expm(M)).max())


def test_the_radius_sorts_the_intervals_that_flew_from_those_that_diverged():
    scn = load_scenario()
    assert _radius(scn, scn.min_interval_s) < 0.8                     # Section 5's 0.025 s: 0.76
    for l0 in (0.2, 0.3):
        assert _radius(scn, l0) < EVENT_INTERVAL_MARGIN
    assert EVENT_INTERVAL_MARGIN < _radius(scn, 0.25) < 1.0
    for l0 in (0.35, 0.4, 0.5):
        assert _radius(scn, l0) > 1.2


@pytest.mark.parametrize("l0, diverges", [(0.3, False), (0.5, True)])
def test_the_flight_does_what_the_radius_says(l0, diverges):
    scn = dataclasses.replace(load_scenario(), duration_s=14.0, min_interval_s=l0)
    log = simulate(scn, hand_gains())
    late = log.t > 11.0                                 # UAV 1's step at 10 s, seen
    err = np.abs(log.f_hat[late, 0] - log.f_true[late, 0] - log.d_true[late, 0]).max()
    assert bool(err > 100.0) is diverges, err                  # 1.9 m/s² (the step's transient) or 5e10


def test_commands_refuse_a_diverging_interval_and_warn_one_without_margin(tmp_path, capsys):
    def run(l0, name):
        path = tmp_path / f"{name}.toml"
        path.write_text(f'base = "paper"\n[trigger]\nmin_interval_s = {l0}\n')
        code = main(["reproduce", "--scenario", str(path), "--gains", "hand", "--duration", "1", "--no-figures",
                     "--out", str(tmp_path / name)])
        return code, capsys.readouterr().err
    code, err = run(0.5, "diverges")
    assert code == 2 and err.count("\n") == 1 and not (tmp_path / "diverges").exists()
    assert "trigger.min_interval_s = 0.5:" in err and "diverge" in err and "<= 0.2 s keeps a margin" in err
    code, err = run(0.25, "no-margin")
    assert code == 0 and "warning: trigger.min_interval_s = 0.25:" in err and "<= 0.2 s keeps a margin" in err
    code, err = run(0.04, "section5")
    assert code == 0 and "min_interval_s" not in err
