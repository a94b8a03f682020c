"""Which gains a run uses: the scenario's ``control.gains`` ("synthesized" by default, "hand" selectable) or a
gains.json file.

The synthesis (``mavform.core.synthesis``, which loads cvxpy and Clarabel) runs only on a miss of the gains cache
(:mod:`mavform.gaincache`: on disk, keyed by a hash of the scenario's synthesis inputs, the options and the code
version), and at most once per process and key. If it cannot be had (infeasible, no solver), the caller gets the
typed error — never a silent fallback to the hand design. A missing module is a bug and surfaces as the
ImportError it is.
"""

from __future__ import annotations

from mavform import gaincache
from mavform.core.gains import GainSet, hand_gains
from mavform.gainsfile import read_gains

#: the options of the synthesis behind ``control.gains = "synthesized"`` (part of the cache key)
SYNTHESIS_OPTIONS = {"rho_target": 0.4}

_MEMO: dict[str, GainSet] = {}       # cache key -> gains, this process


def default_gains(scn, source: str | None = None, *, use_cache: bool = True) -> GainSet:
    """The gains for ``scn``: ``source`` overrides ``scn.control.gains``; a path loads a gains.json.

    ``use_cache=False`` solves the synthesis again and neither reads nor writes the gains cache."""
    choice = source or scn.control.gains
    if choice == "hand":
        return hand_gains()
    if choice != "synthesized":
        return read_gains(choice)
    return synthesized_gains(scn, use_cache=use_cache)


def synthesize(scn, *, printed: bool = False) -> GainSet:
    """:func:`~mavform.core.synthesis.synthesize_for_scenario` with :data:`SYNTHESIS_OPTIONS` (no cache)."""
    from mavform.core.synthesis import synthesize_for_scenario   # cvxpy: loaded only when solving

    return synthesize_for_scenario(scn, printed=printed, **SYNTHESIS_OPTIONS)


def synthesized_gains(scn, *, use_cache: bool = True) -> GainSet:
    """The synthesized gains of ``scn``: this process's, else the gains cache's, else solved (and cached)."""
    if not use_cache:
        return synthesize(scn)
    key = gaincache.cache_key(scn, SYNTHESIS_OPTIONS)
    if key not in _MEMO:
        _MEMO[key] = gaincache.cached(scn, SYNTHESIS_OPTIONS, lambda: synthesize(scn))
    return _MEMO[key]


def store_synthesized(scn, gains: GainSet) -> None:
    """Record ``gains``, solved by :func:`synthesize` for ``scn`` (``mavform synthesize``), in the gains cache."""
    key = gaincache.cache_key(scn, SYNTHESIS_OPTIONS)
    gaincache.store(key, gains, gaincache.cache_inputs(scn, SYNTHESIS_OPTIONS))
    _MEMO[key] = gains
