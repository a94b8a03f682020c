"""Which gains a run uses: the scenario's ``control.gains`` ("synthesized" by default, "hand" selectable) or a
gains.json file.

The synthesis (``mavform.core.synthesis``) is solved once per process and scenario graph and cached; if it
cannot be had (infeasible, no solver), the caller gets the typed error — never a silent fallback to the hand
design. A missing module is a bug and surfaces as the ImportError it is.
"""

from __future__ import annotations

from mavform.core.gains import GainSet, hand_gains
from mavform.gainsfile import read_gains

_CACHE: dict[tuple, GainSet] = {}


def default_gains(scn, source: str | None = None) -> GainSet:
    """The gains for ``scn``: ``source`` overrides ``scn.control.gains``; a path loads a gains.json."""
    choice = source or scn.control.gains
    if choice == "hand":
        return hand_gains()
    if choice != "synthesized":
        return read_gains(choice)
    key = (scn.adjacency.tobytes(), scn.pinning.tobytes(), scn.M.tobytes(), scn.W.tobytes(),
           scn.funnel, scn.dt_s)
    if key not in _CACHE:
        from mavform.core.synthesis import synthesize_for_scenario   # cvxpy: loaded only when solving

        _CACHE[key] = synthesize_for_scenario(scn)
    return _CACHE[key]
