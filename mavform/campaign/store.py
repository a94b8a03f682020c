"""A campaign's folder on disk: its inputs, the scenario file of every draw, the results as Parquet part files
and the consolidated table. I/O at the edge.

Layout of ``DIR`` (docs/campaigns.md)::

    campaign.json            what was asked (family, runs, controllers) and where it stands (status, done, errors)
    family.toml, base.toml   the family file as given, and its base scenario as one complete scenario file
    scenarios/r000042.toml   draw 42 as an ordinary scenario file: mavform reproduce --scenario … re-runs it
    parts/part-00007.parquet the rows of the runs that completed, one file per flushed batch
    results.parquet          every part, one run once (the consolidated table)

Theory of operation. A part file is written to a temporary name and renamed (``os.replace``), so a stop at any
moment leaves only whole parts; a run is *done* when its rows are in a part. The parts are the record;
``results.parquet`` is derived from them by :func:`consolidate`, which keeps each run's rows from the first part
that has it (so a run delivered twice, were it ever, is still there once). ``--resume`` reads the done runs from
the parts and runs the others.
"""

from __future__ import annotations

import json
import os
import tempfile
import tomllib
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from mavform.campaign.draw import scenario_doc
from mavform.campaign.families import BUILTIN
from mavform.campaign.family import Family, FamilyError, parse_family
from mavform.campaign.rows import SCHEMA
from mavform.campaign.tomlout import dumps
from mavform.core.formation import VARIANTS
from mavform.errors import MavformError
from mavform.scenario import builtin_dir, builtin_names, load_scenario

CAMPAIGN_JSON, FAMILY_TOML, BASE_TOML, RESULTS = "campaign.json", "family.toml", "base.toml", "results.parquet"
SCENARIOS, PARTS = "scenarios", "parts"
#: the mode of the files written (those of an ordinary ``open``, with the usual umask 022)
FILE_MODE = 0o644


class CampaignError(MavformError, ValueError):
    """A campaign folder or its options do not fit together (one line, as every user error)."""


#: what ``--resume`` reads from ``campaign.json``: key -> (what it must be, its check)
STATE_KEYS = {
    "family": ("a non-empty string", lambda v: isinstance(v, str) and bool(v)),
    "family_file": ("a non-empty string", lambda v: isinstance(v, str) and bool(v)),
    "runs": ("an integer >= 1", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1),
    "seed": ("an integer >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
    "controllers": (f"a non-empty list of distinct names from {list(VARIANTS)}",
                    lambda v: isinstance(v, list) and bool(v) and all(isinstance(c, str) and c in VARIANTS
                                                                      for c in v) and len(set(v)) == len(v)),
}


def check_state(doc, source: str) -> dict:
    """``doc`` (a parsed campaign.json) if it holds what :data:`STATE_KEYS` says; else one line naming
    ``source`` and the first key that is missing or wrong."""
    if not isinstance(doc, dict):
        raise CampaignError(f"{source}: damaged, expected a JSON object, got {type(doc).__name__}")
    for key, (expected, ok) in STATE_KEYS.items():          # a wrong value first: the likelier edit
        if key in doc and not ok(doc[key]):
            raise CampaignError(f"{source}: damaged, {key}: expected {expected}, got {doc[key]!r}")
    missing = [key for key in STATE_KEYS if key not in doc]
    if missing:
        raise CampaignError(f"{source}: damaged, missing {', '.join(missing)} (expected the keys "
                            f"{', '.join(STATE_KEYS)})")
    return doc


def read_family(path: Path) -> tuple[Family, str]:
    """The family in ``path`` and the file's text; one-line errors naming the file."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise FamilyError(f"family file {str(path)!r}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:     # TOML is UTF-8 text
        raise FamilyError(f"family file {str(path)!r}: not UTF-8 text (byte {exc.start}); a family is a TOML "
                          f"file") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FamilyError(f"family file {str(path)!r}: invalid TOML ({exc})") from None
    return parse_family(doc, str(path)), text


def open_family(arg: str | None) -> tuple[Family, str, object]:
    """``--family``: the name of a built-in family (:mod:`mavform.campaign.families`; None: ``paper``) or the path
    of a family file. Returns the family, its text and its base scenario."""
    name = arg or "paper"
    if name in BUILTIN:
        family = parse_family(tomllib.loads(BUILTIN[name]), f"<built-in family {name!r}>")
        return family, BUILTIN[name], load_base(family, builtin_dir())
    path = Path(name)
    if path.suffix != ".toml" and not path.exists():
        raise FamilyError(f"--family {name!r}: expected a built-in family ({', '.join(BUILTIN)}) or a family "
                          f"file (.toml)")
    family, text = read_family(path)
    return family, text, load_base(family, path.parent)


def load_base(family: Family, here: Path):
    """The family's base scenario: a built-in scenario's name, or a ``.toml`` path relative to ``here`` (the
    family file's folder)."""
    if family.base.endswith(".toml"):
        return load_scenario(here / family.base)
    if family.base not in builtin_names():
        raise FamilyError(f"family file {family.source}: family.base: expected a built-in scenario "
                          f"({', '.join(builtin_names())}) or a .toml path, got {family.base!r}")
    return load_scenario(builtin_dir() / f"{family.base}.toml")


def _atomic_write(path: Path, write) -> None:
    """``write(tmp_path)`` then rename onto ``path`` (same folder): a reader never sees a partial file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        os.chmod(tmp, FILE_MODE)                 # mkstemp's 0600 would make the results private to their writer
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


class CampaignDir:
    """The folder of one campaign (module docstring)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.parts = self.root / PARTS
        self.scenarios = self.root / SCENARIOS

    # -- creating and reopening
    def exists(self) -> bool:
        return (self.root / CAMPAIGN_JSON).exists()

    def check_new(self) -> None:
        """Refuse ``--out`` for a new campaign unless it is an empty folder or can be made one; writes nothing
        (the command checks the scheduler between this and :meth:`create`)."""
        for folder in (self.root, *self.root.parents):
            if folder.exists() and not folder.is_dir():
                what = "a file" if folder == self.root else f"under {folder}, a file"
                raise CampaignError(f"--out {self.root}: {what}, not a folder")
            if folder.exists():
                break
        if self.root.exists() and any(self.root.iterdir()):
            hint = "; add --resume to finish it" if self.exists() else ""
            raise CampaignError(f"--out {self.root}: not empty{hint} (a campaign folder is never overwritten)")

    def create(self, family_text: str, base, state: dict) -> None:
        """A new campaign: refuses a folder that holds anything but an empty folder."""
        self.check_new()
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
            self.scenarios.mkdir(exist_ok=True)
        except OSError as exc:
            raise CampaignError(f"--out {self.root}: cannot create the folder ({exc.strerror})") from None
        write_text(self.root / FAMILY_TOML, family_text)
        write_text(self.root / BASE_TOML, dumps(scenario_doc(base), "The base scenario of this campaign's family."))
        self.write_state(state)

    def reopen(self) -> tuple[Family, object, dict]:
        """The stored family (its base from ``base.toml``) and state of an existing campaign (``--resume``)."""
        if self.root.exists() and not self.root.is_dir():
            raise CampaignError(f"--resume: --out {self.root} is a file, not a campaign folder")
        if not self.exists():
            raise CampaignError(f"--resume: {self.root} holds no campaign ({CAMPAIGN_JSON} is missing)")
        family, _ = read_family(self.root / FAMILY_TOML)
        return family, load_scenario(self.root / BASE_TOML), self.state()

    def state(self) -> dict:
        """``campaign.json``, checked (:func:`check_state`)."""
        path = self.root / CAMPAIGN_JSON
        try:
            doc = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CampaignError(f"{path}: damaged, not JSON ({exc}); --resume needs the file as the campaign "
                                f"wrote it") from None
        return check_state(doc, str(path))

    def write_state(self, state: dict) -> None:
        write_text(self.root / CAMPAIGN_JSON, json.dumps(state, indent=2) + "\n")

    # -- results
    def scenario_path(self, run_id: str) -> Path:
        return self.scenarios / f"{run_id}.toml"

    def write_scenario(self, run_id: str, text: str) -> None:
        write_text(self.scenario_path(run_id), text)

    def part_files(self) -> list[Path]:
        return sorted(self.parts.glob("part-*.parquet"))

    def write_part(self, table: pa.Table) -> Path:
        """One more part file (the next number), written whole or not at all."""
        last = self.part_files()
        number = int(last[-1].stem.split("-")[1]) + 1 if last else 1
        path = self.parts / f"part-{number:05d}.parquet"
        _atomic_write(path, lambda tmp: pq.write_table(table, tmp))
        return path

    def read_parts(self) -> pa.Table:
        """Every part, concatenated as written (a run in two parts would be there twice: see :func:`consolidate`)."""
        tables = [pq.read_table(p, schema=SCHEMA) for p in self.part_files()]
        return pa.concat_tables(tables) if tables else SCHEMA.empty_table()

    def done_runs(self) -> set[int]:
        return set(pc.unique(self.read_parts()["run"]).to_pylist())

    def consolidate(self) -> pa.Table:
        """``results.parquet`` from the parts, each run once (the first part's rows of it); returns the table."""
        seen, keep = set(), []
        for path in self.part_files():
            table = pq.read_table(path, schema=SCHEMA)
            runs = set(pc.unique(table["run"]).to_pylist()) - seen
            keep.append(table.filter(pc.is_in(table["run"], pa.array(sorted(runs), pa.int64()))))
            seen |= runs
        result = (pa.concat_tables(keep) if keep else SCHEMA.empty_table()).sort_by(
            [("run", "ascending"), ("controller", "ascending"), ("uav", "ascending")])
        _atomic_write(self.root / RESULTS, lambda tmp: pq.write_table(result, tmp))
        return result
