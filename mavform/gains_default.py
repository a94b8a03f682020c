"""Which gains a run uses: the scenario's ``control.gains`` ("synthesized" by default, "hand" selectable).

The synthesis (``mavform.core.synthesis``) is solved once per process and scenario graph and cached; if it
cannot be had (no solver, infeasible), the caller gets the typed error — never a silent fallback.
"""

from __future__ import annotations

from mavform.core.gains import GainSet, hand_gains

_CACHE: dict[tuple, GainSet] = {}


def default_gains(scn, source: str | None = None) -> GainSet:
    """The gains for ``scn``: ``source`` overrides ``scn.control.gains``; a path loads a gains.json."""
    choice = source or scn.control.gains
    if choice == "hand":
        return hand_gains()
    if choice not in ("synthesized",):
        return GainSet.load(choice)
    key = (scn.adjacency.tobytes(), scn.pinning.tobytes(), scn.M.tobytes(), scn.W.tobytes(),
           scn.funnel, scn.dt_s)
    if key not in _CACHE:
        from mavform.core.synthesis import synthesize_for_scenario

        _CACHE[key] = synthesize_for_scenario(scn)
    return _CACHE[key]
