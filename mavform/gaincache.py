"""The gains cache: a synthesized :class:`~mavform.core.gains.GainSet` kept on disk, so that ``supervise``,
``demo``, ``reproduce`` and a campaign solve the LMIs once per scenario, not at every start. I/O at the edge.

Theory of operation. An entry is the file ``gains-<key>.json`` in :func:`cache_dir`, where ``key`` is the SHA-256 of
a canonical JSON document of everything the gains depend on (:func:`cache_inputs`):

* the scenario, every field but those that only say which run it is and what happens in it — ``name``, ``seed``,
  ``duration_s``, ``faults``, ``source`` and ``control.gains`` (:data:`NOT_SYNTHESIS_INPUTS`). The synthesis reads
  the graph, ``dt_s``, the funnel, the perturbation ``W``, ``M`` and observer amplitude, ``eta`` and ``pi_gain``
  (``mavform/core/synthesis/``); the other fields are kept in the key on purpose, so that a later synthesis that
  reads one more of them cannot be handed a stale entry;
* the synthesis options (``rho_target``; the printed-Theorem-3 re-proof is a diagnostic, not an input of the gains,
  so it is not in the key: an entry written by ``mavform synthesize`` carries its verdict);
* the code version (:func:`code_version`): the package version, the SHA-256 of the sources the synthesis runs
  (``mavform/core/synthesis/*.py``, ``core/gains.py``, ``core/model.py``, ``core/graph.py``) and the versions of
  the solver stack (cvxpy, clarabel, numpy, scipy), so that any change there solves again.

A hit returns the stored gains (bit for bit: JSON floats round-trip); a miss solves and writes the entry
atomically (a temporary file in the same folder, then ``os.replace``: a reader never sees half a file). An entry
that cannot be read or parsed, or that is not the one its name promises, is ignored with one warning line, solved
again and overwritten; a cache folder that cannot be written costs a warning, never the run. Entries are never
evicted: :func:`clear` (``mavform cache clear``) removes them all.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np

import mavform
from mavform.core.gains import GainSet
from mavform.errors import MavformError
from mavform.gainsfile import gains_document

log = logging.getLogger(__name__)

#: the environment variable that names the cache folder (first choice; then $XDG_CACHE_HOME/mavform)
CACHE_DIR_ENV = "MAVFORM_CACHE_DIR"
#: the layout of an entry; a change makes every old entry a miss
FORMAT = 1
#: the scenario's fields that are not inputs of the synthesis: which run it is and what happens in it
NOT_SYNTHESIS_INPUTS = ("name", "seed", "duration_s", "faults", "source", "control.gains")
#: the sources the synthesized gains are computed by, relative to the package folder
CODE_FILES = ("core/synthesis/*.py", "core/gains.py", "core/model.py", "core/graph.py")
#: the solver stack whose versions are part of the code version
SOLVER_PACKAGES = ("cvxpy", "clarabel", "numpy", "scipy")

_PREFIX, _SUFFIX = "gains-", ".json"
_GAINSET_FIELDS = tuple(f.name for f in dataclasses.fields(GainSet) if f.name != "extra")


def cache_dir() -> Path:
    """``$MAVFORM_CACHE_DIR``, else ``$XDG_CACHE_HOME/mavform``, else ``~/.cache/mavform`` (not created here)."""
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and Path(xdg).is_absolute():          # the XDG spec: a relative value is to be ignored
        return Path(xdg) / "mavform"
    return Path.home() / ".cache" / "mavform"


# ------------------------------------------------------------------------------------------------------ the key
def _canonical(x):
    """``x`` as plain JSON values: dataclasses as dicts, arrays and tuples as lists, every number as a float
    (an int 1 and a float 1.0 from a TOML file are the same input)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _canonical(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, np.ndarray):
        return _canonical(x.astype(float).tolist())
    if isinstance(x, (list, tuple)):
        return [_canonical(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _canonical(v) for k, v in x.items()}
    if isinstance(x, (bool, np.bool_, str)) or x is None:
        return x.item() if isinstance(x, np.bool_) else x
    if isinstance(x, (int, float, np.integer, np.floating)):
        return float(x)
    raise TypeError(f"gains cache key: cannot serialise {type(x).__name__} {x!r}")


def scenario_inputs(scn) -> dict:
    """The scenario's part of the key: every field but :data:`NOT_SYNTHESIS_INPUTS`."""
    doc = _canonical(scn)
    for name in NOT_SYNTHESIS_INPUTS:
        table, _, key = name.rpartition(".")
        (doc[table] if table else doc).pop(key, None)
    return doc


def _package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def sources_digest(root: Path) -> str:
    """The SHA-256 of the :data:`CODE_FILES` under the package folder ``root``: their paths and contents."""
    digest = hashlib.sha256()
    for path in sorted({p for pattern in CODE_FILES for p in root.glob(pattern)}):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """The package version, :func:`sources_digest` of the installed package and the solver stack's versions
    (read from the installed metadata: nothing is imported). Computed once per process."""
    return {"mavform": mavform.__version__, "sources_sha256": sources_digest(Path(mavform.__file__).resolve().parent),
            **{name: _package_version(name) for name in SOLVER_PACKAGES}}


def cache_inputs(scn, options: dict) -> dict:
    """Everything the gains depend on (see the module docstring), as the document whose hash is the key."""
    return {"format": FORMAT, "scenario": scenario_inputs(scn), "options": _canonical(options),
            "code": code_version()}


def _digest(inputs: dict) -> str:
    text = json.dumps(inputs, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_key(scn, options: dict) -> str:
    """The SHA-256 (hex) of the canonical JSON of :func:`cache_inputs`."""
    return _digest(cache_inputs(scn, options))


def entry_path(key: str) -> Path:
    return cache_dir() / f"{_PREFIX}{key}{_SUFFIX}"


# ------------------------------------------------------------------------------------------- reading, writing
def load(key: str) -> GainSet | None:
    """The gains stored under ``key``; None if there are none, or (with one warning line) if the entry cannot
    be read, does not parse or is not the entry of ``key``."""
    path = entry_path(key)
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != FORMAT or doc.get("key") != key:
            raise ValueError(f"not the entry of this key (format {doc.get('format')!r})")
        stored = doc["gains"]
        extra = {k: v for k, v in stored.items() if k not in _GAINSET_FIELDS}
        gains = GainSet.from_json(stored, source=stored["source"])
        return dataclasses.replace(gains, extra=extra)
    except (FileNotFoundError, NotADirectoryError):     # no entry (the write says why a folder is a file)
        return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, MavformError) as exc:
        log.warning("mavform: gains cache: ignoring %s (%s); solving again", path, " ".join(str(exc).split()))
        return None


def store(key: str, gains: GainSet, inputs: dict | None = None) -> Path | None:
    """Write ``gains`` as the entry of ``key``, atomically; returns its path, or None (one warning line) if the
    cache folder cannot be written. ``inputs`` (:func:`cache_inputs`) is kept in the entry for the reader."""
    path = entry_path(key)
    doc = {"format": FORMAT, "key": key, "inputs": inputs, "gains": gains_document(gains)}
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=path.parent, prefix=f".{_PREFIX}", suffix=".tmp",
                                         delete=False) as f:
            tmp = f.name
            json.dump(doc, f)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return path
    except OSError as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        why = exc.strerror or exc
        blocker = next((p for p in (path.parent, *path.parent.parents) if p.exists() and not p.is_dir()), None)
        if blocker is not None:             # e.g. MAVFORM_CACHE_DIR naming a file: 'File exists' said nothing
            why = f"{blocker} is a file, not a folder; set {CACHE_DIR_ENV} to a folder"
        log.warning("mavform: gains cache: cannot write %s (%s); the gains are not cached", path, why)
        return None


def cached(scn, options: dict, solve: Callable[[], GainSet], *, use_cache: bool = True) -> GainSet:
    """The gains of ``scn`` under ``options``: from the cache, else ``solve()`` and stored. ``use_cache=False``
    solves and leaves the cache as it is."""
    if not use_cache:
        return solve()
    inputs = cache_inputs(scn, options)
    key = _digest(inputs)
    gains = load(key)
    if gains is None:
        gains = solve()
        store(key, gains, inputs)
    return gains


def entries() -> list[Path]:
    """The cache's entries (and any temporary file a killed writer left behind)."""
    folder = cache_dir()
    if not folder.is_dir():
        return []
    return sorted([*folder.glob(f"{_PREFIX}*{_SUFFIX}"), *folder.glob(f".{_PREFIX}*.tmp")])


def clear() -> int:
    """Remove every entry of the cache (only the cache's own files; the folder stays); returns how many."""
    removed = 0
    for path in entries():
        path.unlink(missing_ok=True)
        removed += 1
    return removed
