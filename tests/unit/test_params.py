"""mavform.link.params: the one SIM_* table and its validator (served by sitl, checked by gcs_scripts)."""

from __future__ import annotations

import math

import pytest

from mavform.link.codec import mavlink
from mavform.link.params import FAULT_PARAM_NAMES, SIM_PARAMS, ParamValueError, check_param
from mavform.scenario import load_scenario
from sitl.params import param_specs


def test_the_design_names_are_in_the_table():
    for name in ("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ", "SIM_FLT_DELTA", "SIM_FLT_SHAPE", "SIM_FLT_FREQ",
                 "SIM_DIST_MAX", "SIM_DIST_SEED"):
        assert name in SIM_PARAMS
    assert set(FAULT_PARAM_NAMES) <= set(SIM_PARAMS)


@pytest.mark.parametrize("name, value", [("SIM_FLT_AX", -30.0), ("SIM_FLT_DELTA", 1), ("SIM_FLT_SHAPE", 3),
                                         ("SIM_FLT_START", -1), ("SIM_FLT_START", 12.5), ("SIM_DIST_SEED", 7)])
def test_accepted_values_come_back_as_floats(name, value):
    v = check_param(name, value)
    assert v == value and isinstance(v, float)


@pytest.mark.parametrize("name, value, words", [
    ("SIM_FLT_AX", 99.0, ["SIM_FLT_AX", "-30 .. 30", "99"]),
    ("SIM_FLT_DELTA", -0.1, ["SIM_FLT_DELTA", "0 .. 1", "-0.1"]),
    ("SIM_FLT_SHAPE", 1.5, ["SIM_FLT_SHAPE", "integer", "1.5"]),
    ("SIM_FLT_START", -2.0, ["SIM_FLT_START", "or -1", "-2"]),
    ("SIM_FLT_FREQ", math.nan, ["SIM_FLT_FREQ", "finite", "nan"]),
    ("SIM_DIST_MAX", math.inf, ["SIM_DIST_MAX", "finite", "inf"]),
    ("SIM_NOPE", 1.0, ["SIM_NOPE", "SIM_FLT_AX"]),
])
def test_refusals_name_the_parameter_the_range_and_the_value(name, value, words):
    with pytest.raises(ValueError) as info:
        check_param(name, value)
    assert isinstance(info.value, ParamValueError)
    for word in words:
        assert word in str(info.value)


def test_the_vehicle_serves_the_table_with_the_scenarios_defaults():
    scn = load_scenario()
    specs = {s.name: s for s in param_specs(2, scn)}
    for name, spec in SIM_PARAMS.items():
        served = specs[name]
        assert (served.minimum, served.maximum, served.is_int, served.allowed_extra) == \
            (spec.minimum, spec.maximum, spec.is_int, spec.allowed_extra)
    assert specs["SIM_DIST_MAX"].default == pytest.approx(scn.disturbance.d_bar_mps2)
    assert {s.name: s for s in param_specs(0, scn)}["SIM_DIST_MAX"].default == 0.0
    assert specs["SIM_FLT_SHAPE"].mav_type == mavlink.MAV_PARAM_TYPE_INT32
    assert specs["SIM_FLT_AX"].mav_type == mavlink.MAV_PARAM_TYPE_REAL32
