"""One draw of a campaign, start to end: drawn, materialised as a scenario file, loaded back, flown offline with
each controller, turned into rows; pure (the clock is a parameter, the file's text is returned, not written).

The run flies the scenario *as read back from its file's text* (``tomllib`` + the scenario loader's
:func:`~mavform.scenario.parse_scenario`), so ``mavform reproduce --scenario <run>.toml`` runs exactly what the
campaign ran: same scenario, same gains (the gains cache is keyed by the scenario's synthesis inputs), the same
:func:`~mavform.reproduce.simulate`. This is the function a Dask worker calls (:mod:`mavform.campaign.runner`)
and the serial loop calls in the same way (:func:`run_serial`).
"""

from __future__ import annotations

import tomllib

import numpy as np

from mavform.campaign.draw import draw_doc
from mavform.campaign.family import Family, run_id, run_seed
from mavform.campaign.rows import controller_rows, draw_params, error_rows
from mavform.campaign.tomlout import dumps
from mavform.gains_default import default_gains
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate_many
from mavform.scenario import parse_scenario


def scenario_text(family: Family, base, index: int) -> tuple[str, str, bool]:
    """The scenario file of draw ``index`` (complete: no ``base``), its graph kind and unit weights.

    Raises what the draw raises (a formation that cannot be placed: FunnelError)."""
    seed = run_seed(family, index)
    name = run_id(index)
    doc, kind, unit = draw_doc(np.random.default_rng(seed), base, seed=seed, duration_s=family.duration_s,
                               spec=family.spec, name=name)
    doc["control"]["gains"] = family.gains
    header = (f"Draw {index} of the campaign family {family.name!r} ({family.source}): "
              f"numpy.random.default_rng({seed}).\nRe-run it with: mavform reproduce --scenario {name}.toml\n"
              f"graph: {kind}, {'unit' if unit else 'random'} weights")
    return dumps(doc, header), kind, unit


def run_draw(family: Family, base, index: int, *, clock=None) -> dict:
    """Draw ``index``: ``{"run", "run_id", "seed", "scenario_toml", "rows", "error"}``.

    ``base`` is the family's base :class:`~mavform.scenario.Scenario`. A draw that raises anywhere (an invalid
    scenario, a failed synthesis, a failed flight) gives error rows (:func:`~mavform.campaign.rows.error_rows`)
    and the error text, never an exception. ``clock`` (seconds, e.g. ``time.perf_counter``) times the run into
    the rows' ``wall_s``; without it ``wall_s`` is null."""
    start = clock() if clock else None
    key = {"run": index, "run_id": run_id(index), "seed": run_seed(family, index)}
    out = {**key, "scenario_toml": None, "rows": [], "error": None}
    params = None
    try:
        text, kind, unit = scenario_text(family, base, index)
        out["scenario_toml"] = text
        scn = parse_scenario(tomllib.loads(text), f"{key['run_id']}.toml")
        params = draw_params(scn, kind, unit)
        gains = default_gains(scn)
        logs = simulate_many(scn, gains, tuple(family.controllers))     # side by side: one plant step for all
        for controller in family.controllers:
            log = logs[controller]
            out["rows"] += controller_rows(key, params, scn, controller, log, controller_metrics(log, scn))
    except Exception as exc:            # recorded, never raised: one bad draw must not end the campaign
        out["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        out["rows"] = error_rows(key, params, family.controllers, out["error"])
    wall = clock() - start if clock else None
    for row in out["rows"]:
        row["wall_s"] = wall
    return out


def run_serial(family: Family, base, indices, *, clock=None) -> list[dict]:
    """:func:`run_draw` for each index in turn, in this process (the reference a campaign is compared with)."""
    return [run_draw(family, base, i, clock=clock) for i in indices]
