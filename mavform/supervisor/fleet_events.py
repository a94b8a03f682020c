"""What the fleet does that ends or changes the formation, as the machine says it (:class:`FleetEvents`, mixed into
:class:`~mavform.supervisor.machine.SupervisorMachine`, whose attributes it uses). Pure.

Each is found on the wire by the receiving side (:mod:`mavform.supervisor.receive`) and ends here:

* a vehicle that refuses the output (an attitude output on the ideal airframe), whose autopilot is not the
  output's (``px4-attitude`` to ArduPilot vehicles, ``ardupilot-*`` to PX4 ones), or that flies the default
  ``accel`` output through attitude loops: the formation is not flown;
* a vehicle that signs while this supervisor has no key: nothing could be commanded;
* a vehicle whose clock began again (a fleet or autopilot restarted under the supervisor): the leader's ends
  the formation, a follower's takes it out for the run;
* a SITL follower whose wind bound (its ``SIM_DIST_MAX``, asked at every start and broadcast when a GCS changes
  it) is above the scenario's d̄: said, since the detector's threshold assumes the scenario's
  (:meth:`FleetEvents.wind_bound`).

:meth:`FleetEvents.abort` is the one way a formation is given up: once, followers held if it flies, an
:class:`~mavform.supervisor.state.Aborted` event for the edge (which exits 2 or 1: ``mavform.cli.live``).
"""

from __future__ import annotations

from mavform.link.codec import mavlink
from mavform.supervisor import autopilots, followers
from mavform.supervisor.state import Aborted, FState, Phase


class FleetEvents:
    """The fleet events of :class:`~mavform.supervisor.machine.SupervisorMachine` (module docstring)."""

    def output_refused(self, k: int, text: str) -> None:
        """Vehicle ``k`` says it does not fly this output (``receive.OUTPUT_REFUSED``): every follower of such a
        fleet would fly its own guidance under a formation that believes it flies the law (a test pairing the
        ideal airframe with an attitude output flew to 8.5 m of separation). Stop, once: hold the followers if
        the formation runs, and say what to do."""
        self.abort(f"UAV {k}: its airframe refuses SET_ATTITUDE_TARGET (the fleet flies the ideal airframe, "
                   f"which takes acceleration setpoints): start mavform-sitl with --airframe realistic (or "
                   f"jsbsim:MODEL), or use --output accel; not flying --output {self.output}",
                   f"UAV {k} refuses SET_ATTITUDE_TARGET")

    def accel_lagged(self, k: int) -> None:
        """Vehicle ``k`` flies the acceleration setpoints through attitude loops (``receive.ACCEL_LAGGED``: the
        SITL's realistic or JSBSim airframe), where the paper's law diverges: ``mavform demo --airframe realistic``
        with the accel output flew to 4.8 m of separation and 46-85 m of error, warned only that the setpoints
        were "not the supervisor's". With the output left to its default, stop before anything is armed (or hold
        the followers); with ``--output accel`` asked for, say it once and fly (the comparison of
        docs/autopilots.md §5b)."""
        first = not self.lagged.any()
        self.lagged[k - 1] = True          # its echo is what its attitude realised, not a command to match
        what = (f"UAV {k}: flies the acceleration setpoints through its attitude loops (the fleet's airframe is "
                f"not the ideal point mass), where the paper's law does not hold")
        if self.options.output is None:
            self.abort(f"{what}: use --output px4-attitude (PX4) or ardupilot-attitude (ArduPilot), or "
                       f"--output accel to fly it anyway", f"UAV {k} flies accel setpoints lagged")
        elif first:                        # said once, for the first follower that says so
            self.event(mavlink.MAV_SEVERITY_WARNING, f"{what} (--output accel as asked; an attitude output flies "
                       f"it as designed)")

    def wrong_autopilot(self) -> bool:
        """At discovery: an attitude output meant for one autopilot and a vehicle whose HEARTBEAT says it is the
        other. Before, ``--output ardupilot-attitude`` against PX4 vehicles armed them, had OFFBOARD refused 13
        times (PX4 waits for a setpoint stream it does not get), flew 10 s of nothing with the followers in
        POSCTL (100-180 m of "error") and exited 0. True (and aborted) if so."""
        want = autopilots.OUTPUT_AUTOPILOT.get(self.output)
        if want is None:
            return False
        other = [k for k, ap in enumerate(self.autopilot)
                 if ap in autopilots.NAMES and ap != want]
        if not other:
            return False
        k = other[0]
        who = "the leader (sysid 1)" if k == 0 else f"UAV {k} (sysid {k + 1})"
        fix = "px4-attitude" if want == autopilots.ARDUPILOT else "ardupilot-attitude (or ardupilot-slew)"
        self.abort(f"{who} runs {autopilots.NAMES[self.autopilot[k]]} (its HEARTBEAT says so), but --output "
                   f"{self.output} is {autopilots.NAMES[want]}'s interface: use --output {fix} or accel, or start "
                   f"mavform-sitl with --autopilot {'ardupilot' if want == autopilots.ARDUPILOT else 'px4'}",
                   f"{who}: {autopilots.NAMES[self.autopilot[k]]}, not {autopilots.NAMES[want]}")
        return True

    def vehicle_restarted(self, k: int, old_ms: int, new_ms: int) -> None:
        """Vehicle k's clock began again (:meth:`Receiving._restart_evidence`). The formation's sample sets are
        the vehicles' time_boot_ms: the leader's restart ends the formation (the followers hold; start supervise
        again once the fleet flies); a follower's takes it out for the rest of the run, its samples ignored."""
        self.restarted.add(k)
        what = f"restarted (its time_boot_ms went back from {old_ms / 1000:.1f} s to {new_ms / 1000:.1f} s)"
        who = "the leader (sysid 1)" if k == 0 else f"UAV {k} (sysid {k + 1})"
        if k == 0 or self.phase is not Phase.RUN:       # no formation to keep flying (or none started yet)
            self.abort(f"{who} {what}: the formation ends; start supervise again once the fleet flies",
                       f"{who} restarted")
            return
        i = k - 1
        self.event(mavlink.MAV_SEVERITY_CRITICAL, f"UAV {k}: {what}: out of the formation for this run")
        if self.fstate[i] != FState.LOST:
            T = int(self.table.last_tb[0])
            followers.leave(self, i, FState.LOST)
            self.lost_T[i] = T
            followers.apply_graph(self, T)

    def signed_fleet(self, sysid: int) -> None:
        """A vehicle signs its packets and this supervisor has no key: the vehicle refuses every unsigned command
        (ARM, modes, setpoints), so nothing could be flown; a test flew 'the formation' with no follower armed,
        exit 0. Stop before anything is sent as a command, once."""
        who = "the leader" if sysid == 1 else f"UAV {sysid - 1}"
        self.abort(f"{who} (sysid {sysid}) signs its MAVLink 2 packets and refuses unsigned commands: start "
                   f"supervise with the fleet's --signing-key FILE", f"sysid {sysid} signs, no key here")

    def wind_bound(self, k: int, value: float) -> None:
        """Follower k's PARAM_VALUE of ``SIM_DIST_MAX`` (an answer to the start's request, or a GCS's change): the
        SITL's bound d̄ of its wind, a contract with the scenario, whose d̄ the detector's
        threshold γ is derived from: a fleet started with another scenario (or changed from a GCS) broke it
        without a word (a fleet of d̄ 1.5 against a supervisor of 0.6: false alarms on all four followers within
        0.25 s, unexplained). Above the scenario's: said once per value (a WARNING), and when it is back within
        (INFO); nothing else changes, the scenario stays the contract (a real autopilot has no such parameter, and
        nothing is said). The other contract, ``SIM_ACC_MAX``, shows in the echoes (:mod:`echoes`)."""
        bound = float(self.scn.disturbance.d_bar_mps2)
        beyond = value > bound * (1 + 1e-6) + 1e-6        # REAL32: 0.6 is 0.60000002
        said = self._wind_said.get(k)
        if beyond and said != value:
            self.event(mavlink.MAV_SEVERITY_WARNING,
                       f"UAV {k}: its wind bound SIM_DIST_MAX {value:g} m/s² is above this scenario's d̄ "
                       f"{bound:g} m/s²: the fault detector's threshold holds for winds up to d̄ only, so its "
                       f"alarms may be false (supervise --scenario with the fleet's)")
            self._wind_said[k] = value
            self.windy.add(k)
        elif not beyond and said is not None:
            self.event(mavlink.MAV_SEVERITY_INFO,
                       f"UAV {k}: its wind bound SIM_DIST_MAX {value:g} m/s² is within this scenario's d̄ again")
            del self._wind_said[k]

    def abort(self, reason: str, short: str) -> None:
        """The formation cannot be flown (:class:`Aborted`, once): hold the followers if it runs, else do not
        start; nothing more is streamed (``_tick``)."""
        if self.aborted is not None:
            return
        self.aborted = reason
        if self.phase is Phase.RUN:
            self.phase = Phase.HOLD
            self.hold_followers(f"{short}: followers hold (LOITER)")
        else:
            self.event(mavlink.MAV_SEVERITY_CRITICAL, f"{short}: not starting")
        self._events.append(Aborted(reason))
