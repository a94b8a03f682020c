"""Output adapters: how the supervisor's commanded acceleration reaches an autopilot (issue 11). Pure.

* :mod:`mavform.adapters.attitude` — the mapping a → roll, pitch, throttle, its limits and saturation flags,
  and the inverse bound on ‖u‖ per axis.
* :mod:`mavform.adapters.base` — the common interface (:class:`~mavform.adapters.base.OutputAdapter`), the
  per-vehicle state the adapters read, the fast framers.
* one module per output: :mod:`~mavform.adapters.accel` (today's SET_POSITION_TARGET_LOCAL_NED, mavform's own
  extension), :mod:`~mavform.adapters.px4_attitude`, :mod:`~mavform.adapters.ardupilot_attitude`,
  :mod:`~mavform.adapters.ardupilot_slew`; :func:`~mavform.adapters.base.make_adapter` builds one by name.

This package imports nothing of itself eagerly (``mavform.plant.airframe`` uses the mapping alone).
"""

#: output names (``--output``) → adapter classes, imported on first use
OUTPUTS = {"accel": ("mavform.adapters.accel", "AccelAdapter"),
           "px4-attitude": ("mavform.adapters.px4_attitude", "Px4AttitudeAdapter"),
           "ardupilot-attitude": ("mavform.adapters.ardupilot_attitude", "ArdupilotAttitudeAdapter"),
           "ardupilot-slew": ("mavform.adapters.ardupilot_slew", "ArdupilotSlewAdapter")}


def make_adapter(name: str, framer, **options):
    """The output adapter called ``name`` (one of :data:`OUTPUTS`), framing with ``framer``."""
    import importlib

    if name not in OUTPUTS:
        raise ValueError(f"output: expected one of {', '.join(OUTPUTS)}, got {name!r}")
    module, cls = OUTPUTS[name]
    return getattr(importlib.import_module(module), cls)(framer, **options)
