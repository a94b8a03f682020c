"""mavform.campaign, the pure parts: family files and their one-line errors, deterministic draws, the
materialised scenario re-run bit for bit (loader + simulate, and ``mavform reproduce``), Wilson intervals and
percentiles, error rows, the TOML writer, the folder's consolidation. Families here are short (2 s runs, hand
gains) so that every test flies in well under a second per draw."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from mavform.campaign.draw import DrawSpec, draw_scenario, scenario_doc
from mavform.campaign.family import FamilyError, parse_family, run_id
from mavform.campaign.rows import SCHEMA, comparable, controller_rows, draw_params, to_table
from mavform.campaign.stats import distribution, ecdf, wilson
from mavform.campaign.store import CampaignDir, open_family
from mavform.campaign.task import run_draw, scenario_text
from mavform.campaign.tomlout import dumps
from mavform.cli import main
from mavform.errors import SynthesisInfeasible
from mavform.gains_default import default_gains
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate
from mavform.scenario import load_scenario
from mavform.scenario_schema import validate

BASE = load_scenario()
SHORT = {"family": {"name": "short", "duration_s": 2.0, "gains": "hand"},
         "followers": {"count": [3, 5]}, "faults": {"onset_first_s": 0.5, "onset_before_end_s": 0.5}}


def short(**family) -> object:
    return parse_family({**SHORT, "family": {**SHORT["family"], **family}}, "short.toml")


# ---------------------------------------------------------------------------------------------- families
def test_builtin_family_parses_and_states_the_sweep_ranges_plus_the_leader():
    family, text, base = open_family(None)
    assert base.name == "paper" and text.startswith("# The built-in campaign family")
    assert family.name == "paper" and family.base == "paper" and family.duration_s == 40.0
    assert family.controllers == ("proposed", "baseline_hinf", "baseline_hinf_matched")
    assert replace(family.spec, leader_radius_m=None, leader_speed_mps=None, leader_climb_mps=None) == DrawSpec()
    assert family.spec.leader_radius_m == (80.0, 120.0)


@pytest.mark.parametrize("doc, message", [
    ({}, "family: missing table [family]"),
    ({"family": {}, "wind": {"gust": [1, 2]}}, "wind.gust: unknown key; expected one of ['d_bar_mps2'"),
    ({"family": {}, "weather": {}}, "weather: unknown table"),
    ({"family": {"colour": 1}}, "family.colour: unknown key"),
    ({"family": {}, "followers": {"count": [5, 3]}}, "followers.count: expected lo <= hi, got [5, 3]"),
    ({"family": {}, "followers": {"count": [3.0, 5]}}, "followers.count: expected an integer range"),
    ({"family": {}, "followers": {"count": [0, 3]}}, "followers.count: expected at least 1 follower"),
    ({"family": {}, "wind": {"d_bar_mps2": 0.5}}, "wind.d_bar_mps2: expected a range [lo, hi], got 0.5"),
    ({"family": {}, "graph": {"kinds": ["star"]}}, "graph.kinds: unknown 'star'"),
    ({"family": {}, "graph": {"unit_weight_probability": 1.5}}, "graph.unit_weight_probability: expected a "
                                                                "number in [0, 1]"),
    ({"family": {"controllers": ["pid"]}}, "family.controllers: unknown 'pid'"),
    ({"family": {"gains": "lucky"}}, "family.gains: expected one of ['synthesized', 'hand']"),
    ({"family": {"duration_s": 10.0}}, "faults.onset_first_s: onsets are drawn in [onset_first_s, duration_s - "
                                       "onset_before_end_s] = [6, 2] s, which is empty"),
    ({"family": {}, "detection": {"gamma_gain": [0.0, 2.0]}}, "detection.gamma_gain: a log-uniform range needs "
                                                              "lo > 0"),
])
def test_bad_family_is_one_line_naming_the_field(doc, message):
    with pytest.raises(FamilyError) as err:
        parse_family(doc, "bad.toml")
    text = str(err.value)
    assert text.startswith("family file bad.toml: ") and message in text and "\n" not in text


def test_bad_family_file_on_the_command_line_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[family]\nname = 'x'\n[faults]\ncount = [4, 1]\n")
    assert main(["campaign", "--family", str(bad), "--runs", "3", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "faults.count: expected lo <= hi" in err
    bad.write_text("[family\n")
    assert main(["campaign", "--family", str(bad), "--out", str(tmp_path / "d")]) == 2
    assert "invalid TOML" in capsys.readouterr().err
    assert main(["campaign", "--family", "papr", "--out", str(tmp_path / "e")]) == 2
    assert "--family 'papr': expected a built-in family (paper) or a family file" in capsys.readouterr().err


def test_a_family_file_that_is_not_utf8_is_one_line(tmp_path, capsys):
    """It was a UnicodeDecodeError traceback, exit 1."""
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00[family]\n")
    assert main(["campaign", "--family", str(binary), "--runs", "2", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "binary.toml': not UTF-8 text (byte 0)" in err, err


# ---------------------------------------------------------------------------------------------- draws
def test_draws_are_deterministic_per_seed_and_differ_between_seeds():
    family = short()
    texts = [scenario_text(family, BASE, i)[0] for i in range(5)]
    assert texts == [scenario_text(family, BASE, i)[0] for i in range(5)]
    assert len(set(texts)) == 5
    assert scenario_text(replace(family, seed=3), BASE, 0)[0] == texts[3].replace("r000003", "r000000").replace(
        "Draw 3 of", "Draw 0 of")


def test_a_family_without_the_optional_ranges_draws_the_seed_sweeps_scenarios():
    family = parse_family({"family": {"name": "sweep", "gains": "synthesized"}}, "sweep.toml")
    for i in (0, 7):
        doc = tomllib.loads(scenario_text(family, BASE, i)[0])
        sweep = scenario_doc(draw_scenario(np.random.default_rng(i), BASE, seed=i))
        doc["scenario"].pop("name"), sweep["scenario"].pop("name")
        assert scenario_doc(validate(doc, "<test>", "x")) == scenario_doc(validate(sweep, "<test>", "x"))


# ------------------------------------------------------------------------------- the materialised scenario
def test_materialised_scenario_re_runs_bit_for_bit_through_the_loader_and_simulate(tmp_path):
    family = short(controllers=["proposed", "baseline_hinf"])
    result = run_draw(family, BASE, 4)
    assert result["error"] is None
    path = tmp_path / f"{run_id(4)}.toml"
    path.write_text(result["scenario_toml"])
    scn = load_scenario(path)
    gains = default_gains(scn)
    params = draw_params(scn, *scenario_text(family, BASE, 4)[1:])
    rows = []
    for c in family.controllers:
        log = simulate(scn, gains, c)
        rows += controller_rows({"run": 4, "run_id": run_id(4), "seed": 4}, params, scn, c, log,
                                controller_metrics(log, scn))
    for row in rows:
        row["wall_s"] = None
    assert to_table(rows).equals(to_table(result["rows"]))


def test_materialised_scenario_re_runs_bit_for_bit_with_mavform_reproduce(tmp_path, capsys):
    result = run_draw(short(), BASE, 2)
    path = tmp_path / "r000002.toml"
    path.write_text(result["scenario_toml"])
    assert main(["reproduce", "--scenario", str(path), "--out", str(tmp_path / "run"), "--no-figures"]) == 0
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())["controllers"]["proposed"]
    for row, per_uav in zip(result["rows"], doc["per_uav"]):
        assert (row["mean_abs_err_m"], row["max_abs_err_m"]) == (per_uav["mean_abs_err_m"], per_uav["max_abs_err_m"])
    assert result["rows"][0]["settle_time_s"] == doc["settle_time_s"]
    assert result["rows"][0]["min_separation_m"] == doc["min_separation_m"]


# ---------------------------------------------------------------------------------------------- statistics
def test_wilson_interval_known_values():
    assert wilson(0, 10)["hi"] == pytest.approx(1.959963984540054 ** 2 / (10 + 1.959963984540054 ** 2))
    w = wilson(5, 10)
    assert (w["lo"], w["hi"]) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert wilson(10, 10)["hi"] == 1.0 and wilson(0, 0)["rate"] is None


def test_percentiles_and_cdf():
    d = distribution([*range(1, 101), None, math.nan])
    assert (d["count"], d["p50"], d["p95"], d["p99"], d["max"]) == (100, 50.5, 95.05, 99.01, 100.0)
    x, y = ecdf([3.0, None, 1.0, 2.0])
    assert x.tolist() == [1.0, 2.0, 3.0] and y.tolist() == pytest.approx([1 / 3, 2 / 3, 1.0])
    assert distribution([])["p50"] is None


# ---------------------------------------------------------------------------------------------- errors
def test_an_invalid_scenario_is_a_recorded_error_row():
    family = parse_family({**SHORT, "detection": {"gamma_gain": [0.1, 0.2]}}, "bad-gamma.toml")
    result = run_draw(family, BASE, 0)
    assert result["error"].startswith("ScenarioError: detection.gamma_gain: expected > 0.5")
    assert [(r["controller"], r["uav"], r["error"]) for r in result["rows"]] == [
        (c, None, result["error"]) for c in family.controllers]
    assert to_table(result["rows"]).schema == SCHEMA


def test_a_failed_solve_is_a_recorded_error_row_with_the_draws_parameters(monkeypatch):
    def infeasible(scn):
        raise SynthesisInfeasible("primal infeasible", "test")

    monkeypatch.setattr("mavform.campaign.task.default_gains", infeasible)
    result = run_draw(short(controllers=["proposed", "baseline_hinf"]), BASE, 1, clock=iter([1.0, 3.5]).__next__)
    assert result["error"] == "SynthesisInfeasible: synthesis infeasible (solver status: primal infeasible): test"
    assert len(result["rows"]) == 2 and all(r["uav"] is None and r["n_followers"] >= 3 and r["wall_s"] == 2.5
                                            for r in result["rows"])


# ---------------------------------------------------------------------------------------------- files
def test_toml_writer_round_trips_a_scenario_document():
    doc = scenario_doc(BASE)
    doc["scenario"]["note"] = 'a "quoted" ünïcode line'
    doc["funnel"]["decay_per_s"] = math.inf
    back = tomllib.loads(dumps(doc, "header line\n"))
    assert back == doc
    empty = {**scenario_doc(BASE), "faults": []}
    assert tomllib.loads(dumps(empty))["faults"] == []
    with pytest.raises(TypeError, match="scenario.bad: cannot write"):
        dumps({"scenario": {"bad": object()}})


def test_consolidate_keeps_each_run_once_and_parts_are_whole(tmp_path):
    cdir = CampaignDir(tmp_path / "c")
    cdir.create("[family]\n", BASE, {"runs": 2})
    rows = run_draw(short(), BASE, 0)["rows"] + run_draw(short(), BASE, 1)["rows"]
    cdir.write_part(to_table(rows))
    cdir.write_part(to_table(rows[:1]))                       # run 0 again (a duplicate delivery)
    assert [p.name for p in cdir.part_files()] == ["part-00001.parquet", "part-00002.parquet"]
    table = cdir.consolidate()
    assert table.num_rows == len(rows) and comparable(table).equals(comparable(to_table(rows)))
    assert cdir.done_runs() == {0, 1} and not list(cdir.parts.glob("*.tmp"))
    with pytest.raises(Exception, match="not empty; add --resume"):
        cdir.create("[family]\n", BASE, {})


def test_pure_campaign_modules_do_no_io():
    from pathlib import Path

    from test_purity import test_pure_module_does_no_io

    root = Path(__file__).resolve().parents[2] / "mavform" / "campaign"
    pure = ("draw", "family", "families", "tomlout", "rows", "task", "stats", "summary")
    checked = []
    for name in pure:
        path = root / f"{name}.py"
        assert path.is_file(), path
        test_pure_module_does_no_io(path)        # raises AssertionError on a socket, clock, thread or file import
        checked.append(name)
    assert checked == list(pure)


# ---------------------------------------------------------------------------------------------- the report
def test_win_rate_counts_smaller_worst_errors_and_ties():
    from mavform.campaign.summary import win_rate

    w = win_rate({0: 1.0, 1: 2.0, 2: 3.0, 3: None}, {0: 2.0, 1: 2.0, 2: 1.0, 3: 1.0})
    assert (w["k"], w["n"], w["ties"]) == (1, 3, 1)


def test_report_has_every_section_and_its_figures(tmp_path):
    from mavform.campaign.report import FIG_DELAY, FIG_ERROR, FIG_RATES, write_report

    cdir = CampaignDir(tmp_path / "c")
    cdir.create("[family]\n", BASE, {})
    family = parse_family({**SHORT, "detection": {"gamma_gain": [0.3, 0.8]}}, "mixed.toml")
    cdir.write_part(to_table([row for i in range(6) for row in run_draw(family, BASE, i)["rows"]]))
    state = {"family": "mixed", "family_file": "mixed.toml", "runs": 6, "seed": 0,
             "controllers": list(family.controllers)}
    text = write_report(cdir, cdir.consolidate(), state).read_text()
    for section in ("## Rates (Wilson 95 % intervals)", "## Distributions", "## Detection delay per fault kind",
                    "## Proposed vs baseline", "worst draws", "mavform reproduce --scenario", "## Runs that failed"):
        assert section in text, section
    assert "| traditional H∞ (50) |" in text and "ScenarioError" in text
    assert all((cdir.root / name).stat().st_size > 10_000 for name in (FIG_DELAY, FIG_ERROR, FIG_RATES))


def test_a_scheduler_that_is_not_an_address_is_one_line(tmp_path, capsys):
    """``--scheduler foo`` was a ValueError traceback from distributed, exit 1; the folder is not written (the
    scheduler is checked first), so the same command with a good address then runs."""
    assert main(["campaign", "--runs", "1", "--out", str(tmp_path / "c"), "--scheduler", "foo"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == ("mavform campaign: error: --scheduler 'foo': missing port number in address 'foo' "
                       "(expected tcp://HOST:8786)"), err
    assert not (tmp_path / "c").exists()


def _error_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    return err[0]


def test_a_controller_given_twice_is_refused_naming_controllers(tmp_path, capsys):
    """``--controllers proposed,proposed`` flew it twice: every row doubled (22 rows for 11 followers)."""
    with pytest.raises(SystemExit) as exit_:
        main(["campaign", "--runs", "1", "--out", str(tmp_path / "c"), "--controllers", "proposed,proposed"])
    assert exit_.value.code == 2
    line = _error_line(capsys)
    assert line.startswith("mavform campaign: error: argument --controllers: 'proposed' given twice"), line
    assert not (tmp_path / "c").exists()
    with pytest.raises(FamilyError, match="family.controllers: 'baseline_hinf' given twice"):
        parse_family({"family": {"controllers": ["baseline_hinf", "proposed", "baseline_hinf"]}}, "twice.toml")


@pytest.mark.parametrize("text, message", [
    ("garbage\n", "damaged, not JSON (Expecting value: line 1 column 1"),
    ('{"runs": "x"}', "damaged, runs: expected an integer >= 1, got 'x'"),
    ('{"runs": 2}', "damaged, missing family, family_file, seed, controllers"),
    ('{"family": "f", "family_file": "f.toml", "runs": 2, "seed": 0, "controllers": ["pid"]}',
     "damaged, controllers: expected a non-empty list of distinct names"),
    ("[1, 2]", "damaged, expected a JSON object, got list"),
    ("\udcff", "damaged, not JSON ('utf-8' codec can't decode"),
])
def test_a_damaged_campaign_json_is_one_line_naming_the_file_on_resume(tmp_path, capsys, text, message):
    """Were tracebacks: json.decoder.JSONDecodeError for garbage, KeyError: 'seed' for {"runs": "x"}."""
    cdir = CampaignDir(tmp_path / "c")
    cdir.create("[family]\n", BASE, {})
    (cdir.root / "campaign.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    assert main(["campaign", "--out", str(cdir.root), "--resume"]) == 2
    line = _error_line(capsys)
    assert line.startswith(f"mavform campaign: error: {cdir.root / 'campaign.json'}: {message}"), line


def test_out_that_is_a_file_or_under_one_is_one_line_naming_out(tmp_path, capsys):
    """Was: 'Not a directory: c1/report.md', which did not say which option."""
    report = tmp_path / "c1" / "report.md"
    report.parent.mkdir()
    report.write_text("# a report\n")
    assert main(["campaign", "--runs", "1", "--out", str(report)]) == 2
    assert _error_line(capsys) == f"mavform campaign: error: --out {report}: a file, not a folder"
    assert main(["campaign", "--runs", "1", "--out", str(report / "sub")]) == 2
    assert _error_line(capsys) == (f"mavform campaign: error: --out {report / 'sub'}: under {report}, a file, "
                                   f"not a folder")
    assert main(["campaign", "--out", str(report), "--resume"]) == 2
    assert _error_line(capsys).startswith(f"mavform campaign: error: --resume: --out {report} is a file")
    assert report.read_text() == "# a report\n"
