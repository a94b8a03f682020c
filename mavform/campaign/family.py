"""Scenario families: a TOML document of distributions over what a scenario holds (issue 13), parsed and
checked; pure (the file is read by :mod:`mavform.campaign.store`).

A family file has a ``[family]`` table (name, the ``base`` scenario the draws change, the campaign ``seed``, the
run ``duration_s``, the ``gains`` design and the ``controllers`` to compare) and one table per part of a scenario
that a draw varies (``[followers]``, ``[graph]``, ``[formation]``, ``[leader]``, ``[sampling]``, ``[detection]``,
``[wind]``, ``[perturbation]``, ``[faults]``); every key there maps to one field of
:class:`~mavform.campaign.draw.DrawSpec` (:data:`KEYS`), and a key left out keeps the seed sweep's range. A range
is ``[lo, hi]`` with lo ≤ hi. Draw k of a family uses ``numpy.random.default_rng(seed + k)`` and scenario seed
``seed + k`` (:func:`run_seed`), so the built-in family without its ``[leader]`` ranges draws the seed sweep's
scenarios. docs/campaigns.md describes the format.

Every error is one line naming the file and the field: ``family file F: faults.count: expected ...``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavform.campaign.draw import DURATION_S, FAULT_KINDS, GRAPH_CHOICES, DrawSpec
from mavform.core.formation import VARIANTS
from mavform.errors import ScenarioError
from mavform.scenario_schema import CONTROL_CHOICES


class FamilyError(ScenarioError):
    """A family file is malformed; the message names the file and the field."""


#: how a key's value is read: an integer range, a float range, a number, a probability, a list of choices
INT_RANGE, RANGE, NUMBER, PROBABILITY, CHOICES, BOOL = ("int range", "range", "number", "probability", "choices",
                                                        "boolean")

#: (table, key) -> (DrawSpec field, kind[, allowed choices]); the tables a family may have besides [family]
KEYS: dict[tuple[str, str], tuple] = {
    ("followers", "count"): ("followers", INT_RANGE),
    ("graph", "kinds"): ("graph_kinds", CHOICES, GRAPH_CHOICES),
    ("graph", "unit_weight_probability"): ("unit_weight_probability", PROBABILITY),
    ("formation", "pitch_m"): ("pitch_m", RANGE),
    ("formation", "jitter"): ("jitter", NUMBER),
    ("formation", "vertical_m"): ("vertical_m", NUMBER),
    ("formation", "min_spacing_m"): ("min_spacing_m", NUMBER),
    ("leader", "radius_m"): ("leader_radius_m", RANGE),
    ("leader", "speed_mps"): ("leader_speed_mps", RANGE),
    ("leader", "climb_mps"): ("leader_climb_mps", RANGE),
    ("sampling", "rate_hz"): ("rate_hz", INT_RANGE),
    ("detection", "gamma_gain"): ("gamma_gain", RANGE),
    ("wind", "d_bar_mps2"): ("d_bar_mps2", RANGE),
    ("wind", "level"): ("wind_level", RANGE),
    ("wind", "omega_scale"): ("wind_omega_scale", RANGE),
    ("perturbation", "observer_amplitude"): ("observer_amplitude", RANGE),
    ("perturbation", "frequency_radps"): ("perturbation_radps", RANGE),
    ("faults", "count"): ("fault_count", INT_RANGE),
    ("faults", "kinds"): ("fault_kinds", CHOICES, FAULT_KINDS),
    ("faults", "onset_first_s"): ("onset_first_s", NUMBER),
    ("faults", "onset_before_end_s"): ("onset_before_end_s", NUMBER),
    ("faults", "magnitude_dbar"): ("magnitude_dbar", RANGE),
    ("faults", "ramp_rate_dbar_per_s"): ("ramp_rate_dbar_per_s", RANGE),
    ("faults", "ramp_end_mps2"): ("ramp_end_mps2", NUMBER),
    ("faults", "delta"): ("delta", RANGE),
    ("faults", "max_loss_per_uav"): ("max_loss_per_uav", NUMBER),
    ("faults", "omega_radps"): ("omega_radps", RANGE),
    ("faults", "within_authority"): ("within_authority", BOOL),
}
#: ranges drawn log-uniformly (their lower end must be > 0)
LOG_UNIFORM = ("gamma_gain",)
FAMILY_KEYS = ("name", "base", "seed", "duration_s", "gains", "controllers")


@dataclass(frozen=True)
class Family:
    """A parsed family: where its draws come from and what a campaign of it compares."""

    name: str
    base: str                                  # a built-in scenario name or a .toml path (relative to the file)
    seed: int = 0
    duration_s: float = DURATION_S
    gains: str = "synthesized"
    controllers: tuple[str, ...] = VARIANTS
    spec: DrawSpec = field(default_factory=DrawSpec)
    source: str = "<dict>"


def run_seed(family: Family, index: int) -> int:
    """The seed of draw ``index`` (0-based): its Generator is ``default_rng(run_seed)``, its scenario's seed too."""
    return family.seed + index


def run_id(index: int) -> str:
    """The name of draw ``index`` in the table, its scenario file and its scenario (``r000042``)."""
    return f"r{index:06d}"


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FamilyError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _value(kind: str, value, where: str, choices=()):
    if kind == BOOL:
        if not isinstance(value, bool):
            raise FamilyError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind in (RANGE, INT_RANGE):
        if not isinstance(value, list) or len(value) != 2:
            raise FamilyError(f"{where}: expected a range [lo, hi], got {value!r}")
        lo, hi = (_number(v, where) for v in value)
        if kind == INT_RANGE:
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise FamilyError(f"{where}: expected an integer range [lo, hi], got {value!r}")
            lo, hi = int(lo), int(hi)
        if lo > hi:
            raise FamilyError(f"{where}: expected lo <= hi, got {value!r}")
        return (lo, hi)
    if kind == CHOICES:
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise FamilyError(f"{where}: expected a non-empty list of names from {list(choices)}, got {value!r}")
        bad = [v for v in value if v not in choices]
        if bad:
            raise FamilyError(f"{where}: unknown {bad[0]!r}; expected names from {list(choices)}")
        return tuple(value)
    number = _number(value, where)
    if number < 0 or (kind == PROBABILITY and number > 1):
        raise FamilyError(f"{where}: expected a number in {'[0, 1]' if kind == PROBABILITY else '>= 0'}, "
                          f"got {value!r}")
    return number


def _family_table(table, where: str) -> dict:
    if not isinstance(table, dict):
        raise FamilyError(f"{where}family: expected a table [family]")
    unknown = sorted(set(table) - set(FAMILY_KEYS))
    if unknown:
        raise FamilyError(f"{where}family.{unknown[0]}: unknown key; expected one of {list(FAMILY_KEYS)}")
    out = {"name": table.get("name", "family"), "base": table.get("base", "paper")}
    for key in ("name", "base"):
        if not isinstance(out[key], str) or not out[key]:
            raise FamilyError(f"{where}family.{key}: expected a non-empty string, got {out[key]!r}")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise FamilyError(f"{where}family.seed: expected an integer >= 0, got {seed!r}")
    out["seed"] = seed
    duration = _number(table.get("duration_s", DURATION_S), f"{where}family.duration_s")
    if duration <= 0:
        raise FamilyError(f"{where}family.duration_s: expected > 0, got {duration!r}")
    out["duration_s"] = duration
    gains = table.get("gains", "synthesized")
    if gains not in CONTROL_CHOICES["gains"]:
        raise FamilyError(f"{where}family.gains: expected one of {list(CONTROL_CHOICES['gains'])}, got {gains!r}")
    out["gains"] = gains
    out["controllers"] = _value(CHOICES, table.get("controllers", list(VARIANTS)), f"{where}family.controllers",
                                VARIANTS)
    twice = duplicate(out["controllers"])
    if twice:                                   # each would fly again and double its rows and the report's counts
        raise FamilyError(f"{where}family.controllers: {twice!r} given twice; each controller once")
    return out


def duplicate(names) -> str | None:
    """The first name that ``names`` holds twice, else None."""
    seen = set()
    for name in names:
        if name in seen:
            return name
        seen.add(name)
    return None


def _check(spec: DrawSpec, duration_s: float, where: str) -> None:
    """Relations between fields: what no single key's check sees."""
    if spec.followers[0] < 1:
        raise FamilyError(f"{where}followers.count: expected at least 1 follower, got {list(spec.followers)}")
    if spec.rate_hz[0] < 1:
        raise FamilyError(f"{where}sampling.rate_hz: expected >= 1 Hz, got {list(spec.rate_hz)}")
    for name in LOG_UNIFORM:
        if getattr(spec, name)[0] <= 0:
            raise FamilyError(f"{where}detection.{name}: a log-uniform range needs lo > 0, got "
                              f"{list(getattr(spec, name))}")
    if spec.onset_first_s >= duration_s - spec.onset_before_end_s:
        raise FamilyError(f"{where}faults.onset_first_s: onsets are drawn in [onset_first_s, duration_s - "
                          f"onset_before_end_s] = [{spec.onset_first_s:g}, "
                          f"{duration_s - spec.onset_before_end_s:g}] s, which is empty")


def parse_family(doc: dict, source: str = "<dict>") -> Family:
    """Validate a parsed family TOML document (module docstring); errors name ``source`` and the field."""
    where = f"family file {source}: "
    if "family" not in doc:
        raise FamilyError(f"{where}family: missing table [family]")
    head = _family_table(doc["family"], where)
    tables = {t for t, _ in KEYS}
    values = {}
    for table, body in doc.items():
        if table == "family":
            continue
        if table not in tables:
            raise FamilyError(f"{where}{table}: unknown table; expected [family] or one of {sorted(tables)}")
        if not isinstance(body, dict):
            raise FamilyError(f"{where}{table}: expected a table [{table}], got {body!r}")
        for key, value in body.items():
            if (table, key) not in KEYS:
                known = [k for t, k in KEYS if t == table]
                raise FamilyError(f"{where}{table}.{key}: unknown key; expected one of {known}")
            name, kind, *choices = KEYS[(table, key)]
            values[name] = _value(kind, value, f"{where}{table}.{key}", *choices)
    spec = DrawSpec(**values)
    _check(spec, head["duration_s"], where)
    return Family(spec=spec, source=source, **head)
