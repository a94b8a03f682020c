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
