"""Scenario files: the built-in one is the pinned Section 5; bad input names the field; a file means what it
says (complete on its own, or layered over the base it names); help texts describe the scenario in use."""

import tomllib

import numpy as np
import pytest

from mavform.errors import FunnelError, ScenarioError, TopologyError
from mavform.scenario import FaultSpec, default_scenario_path, load_scenario, parse_scenario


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
    assert kinds == {1: "step", 2: "loss", 3: "loss+sine"}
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
    (lambda d: d.setdefault("control", {}).update(funnel_start="guessed"), "control.funnel_start"),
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


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def paper_text(*drop: str) -> str:
    """The built-in file's text without the tables (and [[faults]]) named in ``drop``."""
    text = default_scenario_path().read_text()
    blocks = text.split("\n[")
    keep = [blocks[0]] + [b for b in blocks[1:] if b.split("]")[0].strip("[") not in drop]
    return "\n[".join(keep)


def test_a_file_with_base_says_only_what_it_changes(tmp_path):
    path = write(tmp_path, "faster_funnel.toml",
                 'base = "paper"\n[funnel]\ndecay_per_s = 1.0\n[control]\ntrigger = "static"\n')
    s = load_scenario(path)
    assert s.name == "faster_funnel" and s.funnel.decay_per_s == 1.0 and s.control.trigger == "static"
    assert s.funnel.position_rho0_m == 9.0 and s.n_followers == 4 and len(s.faults) == 3
    assert load_scenario(write(tmp_path, "calm.toml", 'base = "paper"\nfaults = []\n')).faults == ()
    # a base given by path, relative to the file, and chained
    write(tmp_path, "mid.toml", 'base = "paper"\n[detection]\ngamma_gain = 6.0\n')
    top = load_scenario(write(tmp_path, "top.toml", 'base = "mid.toml"\n[trigger]\neta = 0.3\n'))
    assert (top.gamma_gain, top.eta, top.name) == (6.0, 0.3, "top")


def test_a_file_without_base_does_not_fly_the_paper(tmp_path):
    """The issue's cases: a partial file used to be layered silently over the built-in one."""
    with pytest.raises(ScenarioError) as exc:
        load_scenario(write(tmp_path, "funnel_only.toml", "[funnel]\ndecay_per_s = 1.0\n"))
    assert str(exc.value).startswith("scenario: missing table [scenario]") and "base = " in str(exc.value)
    # a complete file without [[faults]] flies no fault (not the paper's three)
    s = load_scenario(write(tmp_path, "no_faults.toml", paper_text("faults")))
    assert s.faults == () and s.n_followers == 4
    # ... and with 2 followers it loads, instead of failing on faults[2].uav, a fault the file never wrote
    two = paper_text("faults", "graph", "formation") + """
[graph]
pinning = [1, 1]
adjacency = [[0, 1], [1, 0]]
[formation]
offsets_m = [[-30.0, 30.0, 0.0], [-30.0, -30.0, 0.0]]
safe_distance_m = 10.0
"""
    assert load_scenario(write(tmp_path, "two.toml", two)).n_followers == 2


def test_a_missing_table_is_named(tmp_path):
    for table in ("graph", "funnel", "limits"):
        with pytest.raises(ScenarioError) as exc:
            load_scenario(write(tmp_path, f"no_{table}.toml", paper_text(table)))
        msg = str(exc.value)
        assert msg.startswith(f"{table}: missing table [{table}]") and "\n" not in msg, msg
        assert "offsets_m" not in msg
    # optional tables: no [perturbation] is no gain perturbation; no [control] the documented defaults
    s = load_scenario(write(tmp_path, "plain.toml", paper_text("perturbation")))
    assert s.observer_perturbation == 0 and not s.M.any()


def test_a_missing_key_is_named(tmp_path):
    text = paper_text().replace("decay_per_s = 0.6\n", "")
    with pytest.raises(ScenarioError, match=r"^funnel\.decay_per_s: missing$"):
        load_scenario(write(tmp_path, "no_decay.toml", text))


def test_base_errors_say_where_the_value_came_from(tmp_path):
    six = write(tmp_path, "six.toml", 'base = "paper"\n[graph]\npinning = [1, 1, 0, 1, 1, 1]\n')
    with pytest.raises(ScenarioError) as exc:
        load_scenario(six)
    msg = str(exc.value)
    assert msg.startswith("graph.adjacency: expected shape (6, 6), got (4, 4)") and "from base 'paper'" in msg
    with pytest.raises(ScenarioError, match=r"^funnel\.decay: unknown key"):
        load_scenario(write(tmp_path, "typo.toml", 'base = "paper"\n[funnel]\ndecay = 1.0\n'))
    with pytest.raises(ScenarioError, match=r"^base: expected a built-in scenario \(paper"):
        load_scenario(write(tmp_path, "nobase.toml", 'base = "papper"\n'))
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(write(tmp_path, "gone.toml", 'base = "missing.toml"\n'))
    with pytest.raises(ScenarioError, match="base of itself"):
        load_scenario(write(tmp_path, "loop.toml", 'base = "loop.toml"\n'))


def test_several_faults_per_uav_are_a_list_in_onset_order(tmp_path):
    two = 'base = "paper"\n[[faults]]\nuav = 1\nonset_s = 10.0\ndelta = 0.3\n' \
          '[[faults]]\nuav = 1\nonset_s = 16.0\namplitude_mps2 = [1.0, 0.0, 0.0]\n'
    s = load_scenario(write(tmp_path, "two_on_one.toml", two))
    assert [(f.uav, f.onset_s, f.kind) for f in s.faults] == [(1, 10.0, "loss"), (1, 16.0, "step")]
    backwards = two.replace("onset_s = 16.0", "onset_s = 5.0")
    with pytest.raises(ScenarioError, match=r"^faults\[1\]\.onset_s: UAV 1's faults must be listed in onset order"):
        load_scenario(write(tmp_path, "backwards.toml", backwards))
    too_much = two.replace("amplitude_mps2 = [1.0, 0.0, 0.0]", "delta = 0.8")
    with pytest.raises(ScenarioError, match=r"^faults\[1\]\.delta: UAV 1's losses add up to 1.1 > 1"):
        load_scenario(write(tmp_path, "too_much.toml", too_much))
    nothing = 'base = "paper"\n[[faults]]\nuav = 1\nonset_s = 10.0\n'
    with pytest.raises(ScenarioError, match=r"^faults\[0\]: no amplitude_mps2 and no delta"):
        load_scenario(write(tmp_path, "nothing.toml", nothing))


@pytest.mark.parametrize("delta, amplitude, shape, kind", [
    (0.0, (2, -1.5, 1), ("const",) * 3, "step"),
    (0.4, (0, 0, 0), ("const",) * 3, "loss"),
    (0.2, (1, 0, 0), ("const",) * 3, "loss+step"),
    (0.2, (1.5, 1.0, 0.8), ("sin", "sin", "one_minus_cos"), "loss+sine"),
    (0.0, (1, 1, 0), ("const", "ramp", "sin"), "step+ramp"),
    (0.0, (1, 1, 0), ("sin", "ramp", "const"), "sine+ramp"),
])
def test_fault_kind_says_what_the_fault_is(delta, amplitude, shape, kind):
    assert FaultSpec(1, 0.0, amplitude, shape, (0.5, 0.5, 0.5), delta).kind == kind


def six_follower_file(tmp_path):
    s6 = load_scenario().with_followers(6)
    return write(tmp_path, "six.toml", f"""base = "paper"
[scenario]
duration_s = 25.0
[graph]
pinning = {s6.pinning.tolist()}
adjacency = {s6.adjacency.tolist()}
[formation]
offsets_m = {s6.offsets_m.tolist()}
""")


def test_demo_help_describes_the_scenario_in_use(tmp_path, capsys):
    from mavform.cli import main

    six = six_follower_file(tmp_path)
    assert load_scenario(six).n_followers == 6
    for argv in (["demo", "--scenario", str(six), "--help"], ["demo", "--help", f"--scenario={six}"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
        text = " ".join(capsys.readouterr().out.split())
        assert "leader + 6 followers" in text and "4 followers" not in text
        assert "(default: the scenario's, 25 s)" in text
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "leader + 4 followers" in text and "(default: the scenario's, 40 s)" in text
    with pytest.raises(SystemExit):                 # reproduce said 40 s whatever the file
        main(["reproduce", "--scenario", str(six), "--help"])
    assert "(default: the scenario's, 25 s)" in " ".join(capsys.readouterr().out.split())


def test_funnel_start_defaults_to_predicted_and_the_paper_start_is_selectable(tmp_path):
    assert load_scenario().control.funnel_start == "predicted"
    s = load_scenario(write(tmp_path, "paper_start.toml", 'base = "paper"\n[control]\nfunnel_start = "measured"\n'))
    assert s.control.funnel_start == "measured"


def test_an_unknown_table_is_named_as_the_files_own(tmp_path):
    """Not 'scenario file.bogus ... (scenario comes from base 'paper': this file does not set it ...)'."""
    for text in ('base = "paper"\n[bogus]\nx = 1\n', '[bogus]\nx = 1\n', 'base = "paper"\nfoo = 1\n'):
        with pytest.raises(ScenarioError) as exc:
            load_scenario(write(tmp_path, "typo.toml", text))
        msg = str(exc.value)
        assert msg.split(":")[0] in ("bogus", "foo") and "unknown table or key (expected one of: control" in msg
        assert "comes from base" not in msg


@pytest.mark.parametrize("text", ['scenario = 5\n', '[[scenario]]\nseed = 2\n', 'graph = "ring"\n',
                                  '[[leader]]\nspeed_mps = 20\n'])
def test_a_table_given_as_a_value_is_named_with_or_without_a_base(tmp_path, text):
    """Was, with ``base = "paper"`` only: TypeError / AttributeError tracebacks out of the base merge."""
    for prefix in ('base = "paper"\n', ""):
        with pytest.raises(ScenarioError, match=r"^(scenario|graph|leader): expected a table"):
            load_scenario(write(tmp_path, "value.toml", prefix + text))


def test_a_file_that_is_not_utf8_is_one_error_line(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00[scenario]\n")
    with pytest.raises(ScenarioError, match=r"binary\.toml': not UTF-8 text \(byte 0\)"):
        load_scenario(binary)


@pytest.mark.parametrize("speed, accepted", [(5.0, False), (14.0, False), (14.5, True), (20.0, True),
                                             (37.4, True), (38.0, False), (60.0, False)])
def test_a_leader_path_the_ideal_airframe_cannot_fly_with_room_to_correct_is_refused(tmp_path, speed, accepted):
    """The ideal airframe flies 12 … 40 m/s; the followers at their slots' speed need the velocity funnel's end
    + 0.5 m/s either side to correct their errors (14.5 … 37.5 m/s for the paper's funnel; the spiral climbs at
    1.5 m/s). Before, a leader at 5 m/s flew 1305 violating samples with 4 false alarms, one at 60 m/s 1112 and
    4.3 m of separation; now one line naming the key and the band. Another airframe keeps its own limits."""
    text = f'base = "paper"\n[leader]\nspeed_mps = {speed}\n'
    path = write(tmp_path, "lead.toml", text)
    if accepted:
        assert load_scenario(path).leader.speed_mps == speed
        return
    with pytest.raises(ScenarioError, match=r"^leader\.speed_mps: .* is outside 14\.5 … 37\.5 m/s: the ideal"):
        load_scenario(path)
    other = write(tmp_path, "lead_jsbsim.toml", text + '[control]\nairframe = "jsbsim:J3Cub"\n')
    assert load_scenario(other).leader.speed_mps == speed


def test_a_follower_too_close_to_the_leader_is_refused_before_flight(tmp_path):
    """Condition (10) was checked between followers only: a follower 8 m behind the leader (d_s 10 m, its
    funnel reaching 15.6 m) flew 8.0 m from it, accepted. The leader has no funnel, so the pair needs
    ‖ν_p‖ ≥ M‖ρ(0)‖ + d_s."""
    offsets = "[[-8.0, 0.0, 0.0], [-50.0, -50.0, 0.0], [-60.0, 60.0, 0.0], [-100.0, -100.0, 0.0]]"
    path = write(tmp_path, "near.toml", f'base = "paper"\n[formation]\noffsets_m = {offsets}\n')
    with pytest.raises(FunnelError, match=r"UAV 1 is 8\.0 m from the leader, but its funnel reaches 15\.6 m"):
        load_scenario(path)
    far = offsets.replace("[-8.0, 0.0, 0.0]", "[-26.0, 0.0, 0.0]")
    assert load_scenario(write(tmp_path, "far.toml", f'base = "paper"\n[formation]\noffsets_m = {far}\n'))


TWO_BACK = """base = "paper"
faults = []
[graph]
pinning = [1, 1]
adjacency = [[0, 1], [1, 0]]
[formation]
offsets_m = [[-60.0, 60.0, 0.0], [-60.0, -60.0, 0.0]]
"""


def test_extra_followers_never_take_a_files_slot_and_the_extension_is_checked(tmp_path, capsys):
    """Was: ``--followers 4`` on this file put UAVs 3 and 4 on the V pattern's (-60, ±60), UAVs 1 and 2's own
    slots: flown 0.0 m apart, accepted (the separation condition (10) was checked on the file, not on its
    extension)."""
    from mavform.cli import main
    from mavform.scenario_model import EXTRA_SPACING_M

    scn = load_scenario(write(tmp_path, "two.toml", TWO_BACK)).with_followers(4)
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(scn.offsets_m) for b in scn.offsets_m[i + 1:]]
    assert min(gaps) >= EXTRA_SPACING_M - 1e-9
    ref = load_scenario()                                    # the built-in's extension is what it was
    assert ref.with_followers(6).offsets_m[4:].tolist() == [[-90.0, 90.0, 0.0], [-90.0, -90.0, 0.0]]
    # an extension that fails (10) is refused before the flight, naming the option; dropped faults are said
    wide = write(tmp_path, "wide.toml", TWO_BACK.replace('[formation]', '[formation]\nsafe_distance_m = 45.0')
                 .replace("-60.0, 60.0", "-100.0, 100.0").replace("-60.0, -60.0", "-100.0, -100.0"))
    load_scenario(wide)                                      # the file itself is fine
    assert main(["reproduce", "--scenario", str(wide), "--followers", "4", "--no-figures",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "--followers 4: the formation extended to 4 followers fails:" in err and err.count("\n") == 1
    assert main(["reproduce", "--followers", "2", "--no-figures", "--duration", "2", "--gains", "hand",
                 "--out", str(tmp_path / "r2")]) == 0
    assert "--followers 2: the scenario's faults on UAV 3 are not flown (no such follower)" in capsys.readouterr().err
