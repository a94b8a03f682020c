"""The plant: what both sides of the wire fly. Pure (no clock, no I/O).

* :mod:`mavform.plant.physics` — the fixed-wing point mass (1)-(2), RK4, faults (4) and wind (5), vectorised.
* :mod:`mavform.plant.trajectory` — the leader's reference trajectory and its tracking guidance.
* :mod:`mavform.plant.world` — a scenario's initial states, wind and fault schedule as physics objects.
* :mod:`mavform.plant.airframe` — the :class:`~mavform.plant.airframe.Airframe` protocol (attitude and throttle in)
  and :class:`~mavform.plant.airframe.PointMassAirframe`, the realistic small UAV beside the ideal point mass.

The SITL fleet (``sitl/``) and the offline closed loop (``mavform.reproduce``) both build their vehicles from
here, so the same scenario and seed give the same flight on both paths; nothing in ``mavform`` imports ``sitl``.
"""
