"""Scenario files: the built-in one is the pinned Section 5; bad input names the field."""

import tomllib

import numpy as np
import pytest

from mavform.errors import FunnelError, ScenarioError, TopologyError
from mavform.scenario import default_scenario_path, load_scenario, parse_scenario


def doc():
    return tomllib.loads(default_scenario_path().read_text())


def test_builtin_is_the_pinned_section5():
    s = load_scenario()
    assert s.n_followers == 4 and s.dt_s == 0.02 and s.duration_s == 40.0
    np.testing.assert_array_equal(s.pinning, [1, 1, 0, 1])
    np.testing.assert_array_equal(s.adjacency, [[0, 0, 0, 1], [1, 0, 1, 0], [1, 1, 0, 1], [1, 1, 1, 0]])
    np.testing.assert_array_equal(s.offsets_m[2], [-60, 60, 0])
    assert (s.funnel.position_rho0_m, s.funnel.position_rho_inf_m, s.funnel.decay_per_s) == (9, 0.5, 0.6)
    assert s.gamma_gain == 5 and s.eta == 0.5 and s.min_interval_s == 0.025
    assert s.disturbance.d_bar_mps2 == 0.6 and s.command_limit_mps2 == 30
    kinds = {f.uav: f.kind for f in s.faults}
    assert kinds == {1: "step", 2: "mult", 3: "sine"}
    np.testing.assert_array_equal(s.M[:, :3], np.diag([0.8, 0.6, 0.4]))


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["graph"].update(pinning=[1, 1, 0]), "graph.adjacency"),
    (lambda d: d["funnel"].update(decay_per_s=-1), "funnel.decay_per_s"),
    (lambda d: d["scenario"].update(dt_s="fast"), "scenario.dt_s"),
    (lambda d: d["leader"].update(wingspan=3), "leader.wingspan"),
    (lambda d: d.update(extra={}), "extra"),
    (lambda d: d["faults"][0].update(uav=9), "faults[0].uav"),
    (lambda d: d["faults"][0].update(shape=["square"] * 3), "faults[0].shape"),
    (lambda d: d["faults"][1].update(delta=1.5), "faults[1].delta"),
    (lambda d: d["control"].update(trigger="sometimes") if "control" in d else d.update(control={"trigger": "x"}),
     "control.trigger"),
    (lambda d: d["trigger"].update(eta=2), "trigger.eta"),
])
def test_bad_input_names_the_field(mutate, field):
    d = doc()
    mutate(d)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(d)
    assert field in str(exc.value)


def test_unreachable_follower_is_refused_before_flight():
    d = doc()
    d["graph"]["pinning"] = [1, 1, 0, 1]
    d["graph"]["adjacency"] = [[0, 0, 0, 1], [1, 0, 0, 0], [0, 0, 0, 0], [1, 1, 0, 0]]
    with pytest.raises(TopologyError, match="UAV 3"):
        parse_scenario(d)


def test_infeasible_funnel_is_refused_before_flight():
    d = doc()
    d["funnel"]["position_rho0_m"] = 20.0
    with pytest.raises(FunnelError, match="UAV"):
        parse_scenario(d)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname=1")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(bad)


def test_with_followers_extends_the_graph_reachably():
    s = load_scenario().with_followers(10)
    assert s.n_followers == 10
    from mavform.core.graph import Topology
    Topology(s.adjacency, s.pinning).check()


def test_a_file_says_only_what_it_changes(tmp_path):
    path = tmp_path / "faster_funnel.toml"
    path.write_text("[funnel]\ndecay_per_s = 1.0\n[control]\ntrigger = \"static\"\n")
    s = load_scenario(path)
    assert s.name == "faster_funnel" and s.funnel.decay_per_s == 1.0 and s.control.trigger == "static"
    assert s.funnel.position_rho0_m == 9.0 and s.n_followers == 4 and len(s.faults) == 3
    no_faults = tmp_path / "calm.toml"
    no_faults.write_text("faults = []\n")
    assert load_scenario(no_faults).faults == ()
