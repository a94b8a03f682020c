"""Scenarios: frozen dataclasses loaded from TOML, validated with the field name in every error.

The built-in default is ``mavform/scenarios/paper.toml`` (the paper's Section 5 as pinned in
``shared/scenario-paper.md``). Frame: ENU (x east, y north, z up), SI units.

A file means what it says (docs/scenarios.md): it is complete on its own, or it names the scenario it changes with
``base = "paper"`` (a built-in name or a ``.toml`` path relative to the file) and is layered over it
(:func:`layered`). The validation of a complete document is in :mod:`mavform.scenario_schema`.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from mavform.errors import ScenarioError
from mavform.scenario_model import (  # noqa: F401  (the scenario's types, re-exported for its users)
    FAULT_SHAPES, Control, Disturbance, FaultSpec, Funnel, Leader, Scenario, preflight, with_followers_checked,
)
from mavform.scenario_schema import validate

# ----------------------------------------------------------------------------------------------------------
# loading: files, bases, layering

def parse_scenario(doc: dict, source: str = "<dict>") -> Scenario:
    """Validate a parsed TOML document into a :class:`Scenario` (errors name the field).

    A ``base`` in ``doc`` is applied first (a built-in name, or a path relative to ``source``'s folder)."""
    here = Path(source).parent if source.endswith(".toml") else Path.cwd()
    merged, inherited = _with_base(doc, here, ())
    try:
        return validate(merged, source, Path(source).stem if source.endswith(".toml") else "scenario")
    except ScenarioError as exc:
        raise _blame_the_base(exc, inherited, doc.get("base")) from None


def builtin_dir() -> Path:
    return Path(__file__).resolve().parent / "scenarios"


def default_scenario_path() -> Path:
    return builtin_dir() / "paper.toml"


def builtin_names() -> list[str]:
    """The names a ``base`` may give: the stems of ``mavform/scenarios/*.toml``."""
    return sorted(p.stem for p in builtin_dir().glob("*.toml"))


def _read_toml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"scenario file {str(path)!r}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:     # TOML is UTF-8 text
        raise ScenarioError(f"scenario file {str(path)!r}: not UTF-8 text (byte {exc.start}); "
                            f"a scenario is a TOML file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {str(path)!r}: invalid TOML ({exc})") from None


def _base_path(base, here: Path) -> Path:
    names = builtin_names()
    if isinstance(base, str) and base in names:
        return builtin_dir() / f"{base}.toml"
    if isinstance(base, str) and base.endswith(".toml"):
        return (here / base).resolve()
    raise ScenarioError(f"base: expected a built-in scenario ({', '.join(names)}) or a .toml path, got {base!r}")


def _with_base(doc: dict, here: Path, seen: tuple[Path, ...]) -> tuple[dict, set[str]]:
    """``doc`` with its ``base`` chain applied, and the fields it inherited (``table.key``, ``table`` for a
    whole table or array)."""
    if "base" not in doc:
        return doc, set()
    path = _base_path(doc["base"], here)
    if path in seen:
        raise ScenarioError(f"base: {doc['base']!r} is a base of itself")
    base, _ = _with_base(_read_toml(path), path.parent, seen + (path,))
    own = {k: v for k, v in doc.items() if k != "base"}
    inherited = set()
    for key, value in base.items():
        if key not in own:
            inherited.add(key)
        elif isinstance(value, dict) and isinstance(own[key], dict):
            inherited.update(f"{key}.{k}" for k in value if k not in own[key])
    merged = layered(own, base)
    own_scenario = own.get("scenario", {})
    if isinstance(merged.get("scenario"), dict) and isinstance(own_scenario, dict) and "name" not in own_scenario:
        merged["scenario"] = {k: v for k, v in merged["scenario"].items() if k != "name"}   # the file's own name
    return merged, inherited


def _blame_the_base(exc: ScenarioError, inherited: set[str], base) -> ScenarioError:
    """``exc`` with a note when the field it names came from the base, not from the file."""
    match = re.match(r"([A-Za-z_]+)(?:\[\d+\])?(?:\.([A-Za-z_0-9]+))?", str(exc))
    if not inherited or not match:
        return exc
    table, key = match.groups()
    if table in inherited or f"{table}.{key}" in inherited:
        field_name = table if table in inherited else f"{table}.{key}"
        return type(exc)(f"{exc} ({field_name} comes from base {base!r}: this file does not set it; "
                         f"give it here to match the file's other changes)")
    return exc


def layered(doc: dict, base: dict) -> dict:
    """``doc`` over ``base``: keys merge within a table (the file's replace the base's); an array
    (``[[faults]]``) replaces the base's whole, ``faults = []`` removes them."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for key, value in doc.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate a scenario TOML file; ``None`` gives the built-in paper scenario.

    A file is complete on its own or names its base (``base = "paper"``); see :func:`layered` and
    docs/scenarios.md. Its name defaults to the file's stem.
    """
    path = default_scenario_path() if path is None else Path(path)
    return parse_scenario(_read_toml(path), source=str(path))
