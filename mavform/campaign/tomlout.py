"""A scenario document written as TOML text that :mod:`tomllib` reads back to the same values; pure.

Only what a scenario document holds (:func:`mavform.campaign.draw.scenario_doc`): tables of strings, booleans,
integers, floats and (nested) lists of them, and arrays of tables (``[[faults]]``). Floats are written with
``repr`` (the shortest text that parses back to the same double: the round trip is exact), ``inf`` / ``nan`` as
TOML spells them. The standard library reads TOML but does not write it, and one small writer for this one
shape is less than a dependency.
"""

from __future__ import annotations

import json
import math


def _scalar(value, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)               # a JSON string is a TOML basic string (\uXXXX escapes included)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_scalar(v, where) for v in value) + "]"
    raise TypeError(f"{where}: cannot write {type(value).__name__} {value!r} as TOML")


def _is_table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _body(table: dict, where: str) -> list[str]:
    return [f"{key} = {_scalar(value, f'{where}.{key}')}" for key, value in table.items() if value is not None]


def dumps(doc: dict, header: str = "") -> str:
    """``doc`` as TOML text; ``header`` (lines without ``#``) becomes a leading comment. Keys whose value is
    None are left out (TOML has no null)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    top = {k: v for k, v in doc.items() if not isinstance(v, dict) and not _is_table_array(v)}
    lines += _body(top, "")
    for key, value in doc.items():
        if isinstance(value, dict):
            lines += ["", f"[{key}]", *_body(value, key)]
    for key, value in doc.items():
        if _is_table_array(value):
            for k, item in enumerate(value):
                lines += ["", f"[[{key}]]", *_body(item, f"{key}[{k}]")]
    return "\n".join(lines) + "\n"
