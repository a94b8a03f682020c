"""gains.json (DESIGN §9) on disk: the only place that reads or writes the file; the document itself is
:meth:`GainSet.to_json` / :meth:`GainSet.from_json` in the pure core."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mavform.core.gains import GainSet
from mavform.errors import MavformError


def read_gains(path: str | Path) -> GainSet:
    """The gain set stored at ``path`` (its source is ``"file:<path>"``); a typed error names the file."""
    try:
        return GainSet.from_json(json.loads(Path(path).read_text()), source=f"file:{path}")
    except (OSError, ValueError, MavformError) as exc:      # ValueError: not JSON; MavformError: not gains
        raise MavformError(f"gains file {str(path)!r}: {exc}") from None


def _plain(x):
    """The JSON-ready copy of ``x``: numpy arrays and scalars as Python values, non-finite floats as null."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def gains_document(gains: GainSet) -> dict:
    """The gains.json document of ``gains`` (DESIGN §9) as plain JSON values (non-finite floats as null)."""
    return _plain(gains.to_json())


def write_gains(gains: GainSet, path: str | Path) -> None:
    """Write ``gains`` to ``path`` as gains.json (DESIGN §9): indented JSON and a final newline."""
    Path(path).write_text(json.dumps(gains_document(gains), indent=2) + "\n")
