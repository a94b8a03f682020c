"""The gains cache (mavform/gaincache.py): a second call does not solve, a synthesis input changes the key and a
run-only field does not, the code version is in the key, a corrupt entry is solved again and rewritten, and a
write is atomic. Every test's cache folder is its ``tmp_path`` (via $MAVFORM_CACHE_DIR), never the user's."""

import dataclasses
import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

import mavform
from mavform import gaincache, gains_default
from mavform.cli import main
from mavform.core.gains import hand_gains
from mavform.scenario import FaultSpec, load_scenario

SCN = load_scenario()
OPTIONS = gains_default.SYNTHESIS_OPTIONS


@pytest.fixture(autouse=True)
def cache_dir(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv(gaincache.CACHE_DIR_ENV, str(folder))
    monkeypatch.setattr(gains_default, "_MEMO", {})         # each test starts as a new process
    return folder


class CountingSolver:
    """A stand-in for the synthesis: returns a fixed gain set and counts the calls."""

    def __init__(self):
        self.calls = 0
        self.gains = dataclasses.replace(hand_gains(), source="synthesized", rho=0.25,
                                         extra={"spectrum": [[1.0, 0.0]], "kappa_V": None})

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.gains


def same_gains(a, b):
    for name in ("K1", "K2", "L", "G"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.s_range, a.source, a.rho, a.extra) == (b.s_range, b.source, b.rho, b.extra)


def test_second_call_hits_the_cache(cache_dir):
    solve = CountingSolver()
    first = gaincache.cached(SCN, OPTIONS, solve)
    second = gaincache.cached(SCN, OPTIONS, solve)
    assert solve.calls == 1
    same_gains(first, second)
    assert [p.name for p in cache_dir.iterdir()] == [f"gains-{gaincache.cache_key(SCN, OPTIONS)}.json"]


def test_default_gains_solves_once_across_processes(monkeypatch):
    """The path of the commands: default_gains → the cache; a new process (empty memo) reads the entry."""
    solve = CountingSolver()
    monkeypatch.setattr(gains_default, "synthesize", solve)
    first = gains_default.default_gains(SCN)
    monkeypatch.setattr(gains_default, "_MEMO", {})
    second = gains_default.default_gains(SCN, "synthesized")
    assert solve.calls == 1
    same_gains(first, second)


def test_no_cache_solves_and_leaves_the_cache_alone(monkeypatch, cache_dir):
    solve = CountingSolver()
    monkeypatch.setattr(gains_default, "synthesize", solve)
    gains_default.default_gains(SCN, use_cache=False)
    gains_default.default_gains(SCN, use_cache=False)
    assert solve.calls == 2
    assert not cache_dir.exists()


def test_a_real_synthesis_round_trips_bit_for_bit(monkeypatch):
    """The real solve once; the entry read by a 'new process' gives the same arrays and the same gains.json."""
    from mavform.gainsfile import gains_document

    solved = gains_default.default_gains(SCN)
    monkeypatch.setattr(gains_default, "_MEMO", {})
    monkeypatch.setattr(gains_default, "synthesize", lambda *a, **k: pytest.fail("solved again"))
    read = gains_default.default_gains(SCN)
    for name in ("K1", "K2", "L", "G"):
        np.testing.assert_array_equal(getattr(solved, name), getattr(read, name))
    assert gains_document(read) == gains_document(solved)
    assert read.source == "synthesized"


@pytest.mark.parametrize("change", [
    lambda s: dataclasses.replace(s, eta=s.eta * 0.9),
    lambda s: dataclasses.replace(s, pi_gain=s.pi_gain + 0.1),
    lambda s: dataclasses.replace(s, dt_s=0.01),
    lambda s: dataclasses.replace(s, adjacency=s.adjacency * 1.5),
    lambda s: dataclasses.replace(s, pinning=np.roll(s.pinning, 1)),
    lambda s: dataclasses.replace(s, funnel=dataclasses.replace(s.funnel, decay_per_s=1.0)),
    lambda s: dataclasses.replace(s, funnel=dataclasses.replace(s.funnel, position_rho_inf_m=0.4)),
    lambda s: dataclasses.replace(s, W=s.W * 2),
    lambda s: dataclasses.replace(s, M=s.M + 0.01),
    lambda s: dataclasses.replace(s, observer_perturbation=s.observer_perturbation + 0.05),
    lambda s: dataclasses.replace(s, control=dataclasses.replace(s.control, gain_floor=0.5)),
    lambda s: s.with_followers(6),
], ids=["eta", "pi_gain", "dt_s", "adjacency", "pinning", "funnel.decay", "funnel.rho_inf", "W", "M",
        "observer_amplitude", "control.gain_floor", "followers"])
def test_a_synthesis_input_changes_the_key(change):
    assert gaincache.cache_key(change(SCN), OPTIONS) != gaincache.cache_key(SCN, OPTIONS)


def test_the_options_are_in_the_key():
    assert gaincache.cache_key(SCN, {"rho_target": 0.3}) != gaincache.cache_key(SCN, OPTIONS)


@pytest.mark.parametrize("change", [
    lambda s: dataclasses.replace(s, duration_s=7.0),
    lambda s: dataclasses.replace(s, seed=s.seed + 1),
    lambda s: dataclasses.replace(s, name="other", source="/elsewhere/other.toml"),
    lambda s: dataclasses.replace(s, faults=()),
    lambda s: dataclasses.replace(s, faults=(FaultSpec(uav=2, onset_s=3.0, delta=0.4),)),
    lambda s: dataclasses.replace(s, control=dataclasses.replace(s.control, gains="hand")),
    lambda s: dataclasses.replace(s, adjacency=s.adjacency.astype(int).astype(float)),   # the same values
], ids=["duration", "seed", "name+source", "no faults", "other fault", "control.gains", "same values"])
def test_a_run_only_field_keeps_the_key(change):
    solve = CountingSolver()
    gaincache.cached(SCN, OPTIONS, solve)
    gaincache.cached(change(SCN), OPTIONS, solve)
    assert solve.calls == 1


def test_the_code_version_is_in_the_key(monkeypatch):
    before = gaincache.cache_key(SCN, OPTIONS)
    version = gaincache.code_version()
    assert version["mavform"] == mavform.__version__ and len(version["sources_sha256"]) == 64
    assert {"cvxpy", "clarabel", "numpy", "scipy"} <= version.keys()
    for field, value in (("sources_sha256", "0" * 64), ("mavform", "9.9.9"), ("cvxpy", "0.0")):
        monkeypatch.setattr(gaincache, "code_version", lambda: {**version, field: value})
        assert gaincache.cache_key(SCN, OPTIONS) != before, field


def test_a_source_change_changes_the_code_digest(tmp_path):
    """The digest covers the synthesis sources: an edit of one of them (not of another module) changes it."""
    root = Path(mavform.__file__).resolve().parent
    copy = tmp_path / "mavform"
    shutil.copytree(root / "core", copy / "core", ignore=shutil.ignore_patterns("__pycache__"))
    before = gaincache.sources_digest(copy)
    assert before == gaincache.sources_digest(root)
    (copy / "core" / "ppc.py").write_text("# not a synthesis input\n")
    assert gaincache.sources_digest(copy) == before
    tracking = copy / "core" / "synthesis" / "tracking.py"
    tracking.write_text(tracking.read_text() + "\n# edited\n")
    assert gaincache.sources_digest(copy) != before


@pytest.mark.parametrize("content", ["", "{not json", '{"format": 1}', "[]",
                                     '{"format": 1, "key": "KEY", "gains": {"K1": [[1]]}}'])
def test_a_corrupt_entry_is_solved_again_and_rewritten(content, caplog):
    solve = CountingSolver()
    key = gaincache.cache_key(SCN, OPTIONS)
    path = gaincache.entry_path(key)
    path.parent.mkdir(parents=True)
    path.write_text(content.replace("KEY", key))
    with caplog.at_level(logging.WARNING, logger="mavform.gaincache"):
        gains = gaincache.cached(SCN, OPTIONS, solve)
    assert solve.calls == 1
    same_gains(gains, solve.gains)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and str(path) in warnings[0].getMessage()
    assert json.loads(path.read_text())["key"] == key              # overwritten with a good entry
    gaincache.cached(SCN, OPTIONS, solve)
    assert solve.calls == 1


def test_an_entry_under_another_name_is_not_trusted(caplog):
    """A file copied to another key's name is ignored: the key inside must match the name."""
    solve = CountingSolver()
    other = dataclasses.replace(SCN, eta=0.3)
    gaincache.cached(other, OPTIONS, solve)
    shutil.copy(gaincache.entry_path(gaincache.cache_key(other, OPTIONS)),
                gaincache.entry_path(gaincache.cache_key(SCN, OPTIONS)))
    with caplog.at_level(logging.WARNING, logger="mavform.gaincache"):
        gaincache.cached(SCN, OPTIONS, solve)
    assert solve.calls == 2 and "not the entry of this key" in caplog.text


def test_the_write_is_atomic(cache_dir, monkeypatch, caplog):
    """No temporary file is left; a write that fails half way leaves the old entry whole and the run going."""
    solve = CountingSolver()
    key = gaincache.cache_key(SCN, OPTIONS)
    gaincache.cached(SCN, OPTIONS, solve)
    assert [p.name for p in cache_dir.iterdir()] == [f"gains-{key}.json"]
    good = gaincache.entry_path(key).read_text()

    def broken_dump(doc, f):
        f.write('{"format": 1, "key": "')            # half a document, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(gaincache.json, "dump", broken_dump)
    with caplog.at_level(logging.WARNING, logger="mavform.gaincache"):
        assert gaincache.store(key, solve.gains) is None
    assert "No space left on device" in caplog.text
    assert [p.name for p in cache_dir.iterdir()] == [f"gains-{key}.json"]
    assert gaincache.entry_path(key).read_text() == good


def test_an_unwritable_cache_costs_a_warning_not_the_run(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(gaincache.CACHE_DIR_ENV, str(blocker / "cache"))
    solve = CountingSolver()
    with caplog.at_level(logging.WARNING, logger="mavform.gaincache"):
        gains = gaincache.cached(SCN, OPTIONS, solve)
    assert gains is solve.gains and "cannot write" in caplog.text
    # the warning names the file in the way (it said 'Not a directory' / 'File exists'), and nothing more
    assert f"{blocker} is a file, not a folder; set {gaincache.CACHE_DIR_ENV} to a folder" in caplog.text
    assert "ignoring" not in caplog.text and len(caplog.records) == 1


def test_the_cache_folder(tmp_path, monkeypatch):
    monkeypatch.setenv(gaincache.CACHE_DIR_ENV, str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert gaincache.cache_dir() == tmp_path / "mine"
    monkeypatch.delenv(gaincache.CACHE_DIR_ENV)
    assert gaincache.cache_dir() == tmp_path / "xdg" / "mavform"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")            # ignored, as the XDG spec says
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert gaincache.cache_dir() == tmp_path / "home" / ".cache" / "mavform"


def test_cache_path_and_clear_commands(cache_dir, capsys):
    solve = CountingSolver()
    gaincache.cached(SCN, OPTIONS, solve)
    gaincache.cached(dataclasses.replace(SCN, eta=0.3), OPTIONS, solve)
    (cache_dir / "unrelated.txt").write_text("kept")
    assert main(["cache", "path"]) == 0
    assert capsys.readouterr().out.strip() == str(cache_dir)
    assert main(["cache", "clear"]) == 0
    assert "removed 2 entries" in capsys.readouterr().out
    assert [p.name for p in cache_dir.iterdir()] == ["unrelated.txt"]
    gaincache.cached(SCN, OPTIONS, solve)
    assert solve.calls == 3


def test_no_cache_option():
    from mavform.cli import build_parser
    from mavform.cli.options import load_inputs

    for cmd in ("reproduce", "supervise", "demo"):
        assert load_inputs(build_parser().parse_args([cmd, "--no-cache"])).use_cache is False
        assert load_inputs(build_parser().parse_args([cmd])).use_cache is True
    assert "mavform cache clear" in build_parser().format_help()


def test_a_cached_run_imports_no_solver(cache_dir, tmp_path):
    """`mavform reproduce` with the gains in the cache, in a new process: the entry is read, cvxpy, Clarabel and
    (no figures) matplotlib are never imported."""
    import os
    import subprocess
    import sys

    solve = CountingSolver()
    gaincache.cached(SCN, OPTIONS, solve)                   # the entry a previous run would have left
    code = ("import sys; from mavform.cli import main; "
            f"rc = main(['reproduce', '--duration', '1', '--no-figures', '--out', {str(tmp_path / 'run')!r}]); "
            "print(sorted(m for m in ('cvxpy', 'clarabel', 'matplotlib') if m in sys.modules)); sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, gaincache.CACHE_DIR_ENV: str(cache_dir)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"
    written = json.loads((tmp_path / "run" / "gains.json").read_text())
    assert written["rho"] == solve.gains.rho and written["spectrum"] == [[1.0, 0.0]]     # the cached entry's
