"""One control tick for all followers: detection (15), DET observer (21)+(23), PPC (11)-(13), law (26) or (50).

:class:`FormationCore` is the pure heart shared by the offline loop (``mavform reproduce``) and the MAVLink
supervisor, so both produce the same commands from the same samples. Time is an argument (seconds since the
formation started); nothing here touches a clock or a socket.

A follower far from its slot (outside the nominal funnel start) is first flown by the join guidance
(:mod:`mavform.core.join`), outside the graph and the funnel, and handed to the funnel once inside it::

    joining --error inside the join box--> in the funnel (ρ0 reopened around the present error, t0 = now)

Fault lifecycle per follower (a table, STYLE 3)::

    healthy --‖z‖ > γ--> detected --(compensate)--> estimated: u includes −f̂
    (``compensate="always"`` applies −f̂ from the start; ``"never"`` never does)
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from mavform.core.control import LeaderAccel, limit_norm, network_feedback
from mavform.core.detection import FaultCleared, FaultDetected, FaultDetector
from mavform.core.gains import G_PRINTED, GainSet
from mavform.core.graph import Topology
from mavform.core.join import JoinSpec, join_accel, join_done, needs_join
from mavform.core.observer import EventTriggeredObserver, TriggerFired
from mavform.core.ppc import Funnels, FunnelSpec, cap_for_factor, predict_transient, transient_rho0

VARIANTS = ("proposed", "baseline_hinf", "baseline_hinf_matched")


@dataclass
class TickResult:
    u: np.ndarray                      # (N, 3) command, ENU, m/s²
    h: np.ndarray                      # (N, 6) tracking error
    bound: np.ndarray                  # (N, 6) funnel M ρ
    f_hat: np.ndarray                  # (N, 3)
    residual: np.ndarray               # (N,)
    saturated: np.ndarray              # (N,) command limited
    detections: list[FaultDetected] = field(default_factory=list)
    triggers: list[TriggerFired] = field(default_factory=list)
    capped: np.ndarray | None = None   # (N, 6) guard active
    joined: list[int] = field(default_factory=list)     # followers (0-based) whose join ended at this tick
    cleared: list[FaultCleared] = field(default_factory=list)


def observer_gains(scn, gains: GainSet) -> tuple[np.ndarray, np.ndarray]:
    """(L, G) for the observer per ``control.observer_G``: the gain set's ("designed"), the LMI design ("lmi",
    certified with the trigger error, slower) or the paper's printed G_i with the gain set's L ("printed")."""
    choice = scn.control.observer_G
    if choice == "printed":
        return gains.L, G_PRINTED
    if choice == "lmi":
        from mavform.core.synthesis import design_observer_lmi

        lmi = design_observer_lmi(scn)
        return lmi.L, lmi.G
    return gains.L, gains.G


class FormationCore:
    """Supervisor-side state for N followers; ``tick`` once per telemetry sample."""

    def __init__(self, scn, gains: GainSet, variant: str = "proposed", *, realisable="airframe"):
        """``realisable``: what the output can fly — an object with ``clip(u (N, 3), velocity (N, 3)) -> (u,
        saturated (N,))`` in ENU: ``"airframe"`` (default) the ideal point mass's envelope
        (:class:`mavform.core.envelope.PointMassEnvelope`), :class:`mavform.adapters.realisable.Realisable` for an
        attitude output, None for none (the paper: the command as computed, whatever the airframe does with it).
        The command is clipped into it after the norm cap, the funnels are frozen while it binds (as for the cap),
        and the clipped command is what the detector and the observer integrate. If it also has
        ``compensable(f̂ (N, 3), velocity (N, 3)) -> f̂`` (:class:`mavform.adapters.realisable.SlewRealisable`),
        the law compensates only that part of the fault estimate (the rest the autopilot's own loops reject)."""
        if variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
        self.scn, self.gains, self.variant = scn, gains, variant
        ctl = scn.control
        self.n = n = scn.n_followers
        self.dt = scn.dt_s
        self.topology = Topology.from_scenario(scn)
        self.topology.check()
        self.active = np.ones(n, dtype=bool)
        self._graph = self.topology
        self.offsets = np.hstack([scn.offsets_m, np.zeros((n, 3))])
        spec = FunnelSpec.from_scenario(scn.funnel)
        s_hi = gains.s_range[1]
        cap = min(cap_for_factor(s_hi), 0.999)
        r_cap = np.repeat([min(ctl.r_cap_position, cap), min(ctl.r_cap_velocity, cap)], 3)
        self.funnels = Funnels(spec, n, r_cap=r_cap, floor=ctl.gain_floor)
        #: the gain floor keeps s ≥ √floor: the design is certified only for s ≥ s_range[0] (docs/synthesis.md)
        self.within_certified_range = variant != "proposed" or ctl.gain_floor >= gains.s_range[0] ** 2 - 1e-12
        self.normaliser = spec.normaliser
        if variant == "baseline_hinf":
            # (50) as the paper compares: the same K1, K2 (in the paper's coordinates, K D∞) on raw errors,
            # perturbed as printed
            self.K1, self.K2 = gains.K1 * self.normaliser, gains.K2 * self.normaliser
            self.WM = scn.W @ scn.M
        else:
            # the paper's perturbation acts on S ε; on the normalised signal y it is M' = M D∞⁻¹
            self.K1, self.K2 = gains.K1, gains.K2
            self.WM = scn.W @ (scn.M / self.normaliser)
        self.omega = scn.perturbation_omega_radps
        self.u_max = scn.command_limit_mps2
        self.detector = FaultDetector.for_scenario(scn)
        L_obs, G_obs = observer_gains(scn, gains)
        self.observer = EventTriggeredObserver(
            n, L=L_obs, G=G_obs, dt=self.dt, eta=scn.eta, pi_gain=scn.pi_gain,
            min_interval_s=scn.min_interval_s, rule=ctl.trigger, hold=ctl.trigger_hold,
            perturbation_amplitude=scn.observer_perturbation, perturbation_omega=self.omega)
        self.leader_accel = LeaderAccel(ctl.leader_accel if variant != "baseline_hinf" else "none")
        self.compensate = ctl.compensate if variant == "proposed" else "never"
        self.join_spec = JoinSpec.from_scenario(scn)
        self.joining = np.zeros(n, dtype=bool)
        #: joining followers whose join must not end yet, whatever their error (the caller sets and clears it:
        #: mavform.supervisor.saturation keeps a follower beyond its authority here until it has authority)
        self.join_held = np.zeros(n, dtype=bool)
        self._last_u: np.ndarray | None = None
        if isinstance(realisable, str):
            if realisable != "airframe":
                raise ValueError(f"realisable: expected 'airframe', None or an envelope, got {realisable!r}")
            from mavform.core.envelope import PointMassEnvelope

            realisable = PointMassEnvelope(self.join_spec, self.dt)
        self.realisable = realisable
        self._compensable = getattr(realisable, "compensable", None)
        if hasattr(realisable, "join_limits"):      # an attitude output: the join flies what its airframe can
            self.join_spec = replace(self.join_spec, **realisable.join_limits(scn.leader.speed_mps))

    # -- graph changes (lost / re-admitted followers) ----------------------------------------------------
    def set_active(self, active: np.ndarray) -> list[int]:
        """Use only the ``active`` followers; returns the active followers the leader can no longer reach."""
        self.active = np.asarray(active, dtype=bool).copy()
        self._graph = self.topology.restricted(self.active)
        return self._graph.unreachable(self.active)

    def readmit(self, uav: int, xi: np.ndarray) -> None:
        """Re-initialise follower ``uav`` (1-based) at its sample Ξ (N, 6) when it comes back."""
        rows = np.zeros(self.n, dtype=bool)
        rows[uav - 1] = True
        self.observer.reset(xi, rows)
        if self.detector.x_hat is not None:
            self.detector.x_hat[uav - 1] = xi[uav - 1]
            self.detector.z[uav - 1] = 0.0

    def enter(self, i: int, t: float, h_i: np.ndarray) -> list[int]:
        """Follower i (0-based) enters the graph at t with error h_i (6,): its funnel opens around the error, and
        so do those of the followers that use its state (a newcomer's error drives its neighbours through the
        consensus terms of (26): their settled funnels would be left). Returns those neighbours."""
        f, spec = self.funnels, self.funnels.spec
        f.rho0[i] = np.maximum(spec.rho0, np.abs(h_i) / (spec.M * 0.8))
        f.t0[i] = t
        users = [j for j in np.flatnonzero(self.topology.adjacency[:, i]).tolist() if self.active[j] and j != i]
        if users:
            rho_now = f.rho(t)[0][users]
            f.rho0[users] = np.maximum(spec.rho0, rho_now)
            f.t0[users] = t
        return users

    def start_rho0(self, t: float, h: np.ndarray, a0: np.ndarray) -> np.ndarray | None:
        """The start width each follower's funnel needs beyond the first errors (``control.funnel_start =
        "predicted"``): :func:`~mavform.core.ppc.transient_rho0` of the start-up transient that (26)'s linear part
        (y = h, the gain floor; the scenario's ΔK; the norm cap) gives on the nominal model from the errors h
        (N, 6) of all followers. None with ``"measured"``, or when some follower is joining or out (its error is
        not the start of a transient in the graph)."""
        if (self.scn.control.funnel_start != "predicted" or self.variant != "proposed" or not self.active.all()
                or self.joining.any()):
            return None
        g = self._graph

        def feedback(tk: float, hk: np.ndarray) -> np.ndarray:
            dK = np.sin(self.omega * tk) * self.WM
            return network_feedback(self.K1 + dK, self.K2 + dK, g.pinning, g.adjacency, hk, degree=g.degree)

        spec = self.funnels.spec
        tau, env = predict_transient(h, feedback, dt=self.dt, u_max=self.u_max, a0=a0, t0=t,
                                     settled=1e-3 * 0.8 * spec.M * spec.rho_inf)
        return transient_rho0(self.funnels.spec, tau + t, env)       # the funnels' t0 is 0

    def begin_join(self, rows: np.ndarray) -> None:
        """Followers ``rows`` (N,) bool join: flown to their slots by the join guidance, outside the graph (the
        caller removes them with :meth:`set_active`) and the funnel, until inside the join box."""
        self.joining |= np.asarray(rows, dtype=bool)

    def end_join(self, i: int) -> None:
        """Follower i (0-based) stops joining without entering the graph (it is out or lost)."""
        self.joining[i] = False

    def needs_join(self, h: np.ndarray) -> np.ndarray:
        """Followers (N,) whose error h (N, 6) is outside the nominal funnel start (they must join first)."""
        return needs_join(h, self.funnels.spec.M * self.funnels.spec.rho0, self.join_spec)

    # -- the estimator half, for a caller that runs it behind the control (a real-time link) ---------------
    def measure(self, t: float, xi: np.ndarray, fresh: np.ndarray | None = None) -> tuple[list, list]:
        """Detection (15) and the observer's trigger at the sample Ξ (N, 6) of time t; (detections, triggers).

        :meth:`tick` does this itself; a caller that passes ``estimate=False`` to :meth:`tick` calls
        :meth:`measure` and :meth:`advance` for each past sample instead, once that sample and the command the
        vehicle really flew after it are known (``mavform.supervisor.lagged``).
        """
        member = self.active | self.joining if self.joining.any() else self.active
        fresh = member if fresh is None else np.asarray(fresh, dtype=bool) & member
        return self.detector.measure(t, xi, fresh), self.observer.sample(t, xi, fresh)

    def advance(self, t: float, xi: np.ndarray, u: np.ndarray) -> None:
        """Propagate the detector and the observer from the sample of time t to the next, with the command u
        (N, 3) each follower applied over that step."""
        self.detector.predict(xi, u)
        self.observer.propagate(t, u)

    def resync(self, xi: np.ndarray, rows: np.ndarray) -> None:
        """The residual of ``rows`` restarts at the sample Ξ (N, 6): the detector's prediction is set to it, so
        z = 0 there. For a follower whose input over a past step is not known: a residual integrated with a
        guessed input is not evidence of a fault. The observer is left as it is (its f̂ keeps compensating)."""
        det = self.detector
        if det.x_hat is not None and rows.any():
            det.x_hat[rows] = xi[rows]
            det.z[rows] = 0.0

    # -- the tick ----------------------------------------------------------------------------------------
    def tick(self, t: float, xi: np.ndarray, xi0: np.ndarray, *, leader_accel: np.ndarray | None = None,
             fresh: np.ndarray | None = None, applied: np.ndarray | None = None,
             estimate: bool = True, f_hat: np.ndarray | None = None) -> TickResult:
        """Compute the commands for the samples Ξ (N, 6) and Ξ0 (6,) taken at time t (s since start).

        ``applied`` (N, 3), optional: the command each follower reports it actually applied over the step that
        ended at this sample (its POSITION_TARGET_LOCAL_NED echo). Over a real link a setpoint can arrive after
        the step it was meant for; the detector and the observer then propagated the wrong input, and the
        difference would look like a fault. They are corrected by the difference first (in lockstep it is 0).

        ``estimate=False``: the control only, from the detector's and the observer's present state; the caller
        runs them itself with :meth:`measure` and :meth:`advance` (``fresh`` and ``applied`` are then unused).

        ``f_hat`` (N, 3), optional: the fault estimate the law compensates with, instead of the observer's (the
        lagged supervisor's observer run forward to t); the result's ``f_hat`` is the observer's either way.
        """
        xi = np.asarray(xi, dtype=float)
        if not (np.isfinite(xi).all() and np.isfinite(xi0).all()):
            # the edges refuse non-finite samples; this is the last line: nothing non-finite enters a state
            raise ValueError("FormationCore.tick: non-finite sample (refused before it reaches any state)")
        if estimate and applied is not None and self._last_u is not None:
            du = np.asarray(applied, dtype=float) - self._last_u
            if np.isfinite(du).all() and np.abs(du).max() > 1e-4:
                du = np.where(np.abs(du) > 1e-4, du, 0.0)
                self.detector.correct_input(du)
                self.observer.correct_input(du)
        h = xi - xi0 - self.offsets
        a0 = self.leader_accel.update(t, xi0[3:], leader_accel)
        if estimate:
            detections, triggers = self.measure(t, xi, fresh)
        else:
            detections, triggers = [], []
        f_obs = self.observer.f_hat
        f_hat = f_obs if f_hat is None else f_hat
        if self._compensable is not None:   # the part of f̂ the autopilot's own loops do not reject already
            f_hat = self._compensable(f_hat, xi[:, 3:])
        g = self._graph
        dK = np.sin(self.omega * t) * self.WM          # ΔK = W F(t) M, F(t) = sin(ωt) I
        K1, K2 = self.K1 + dK, self.K2 + dK
        capped = None
        if self.variant == "proposed":
            if not self.funnels.started:
                self.funnels.start(h, rho0_min=self.start_rho0(t, h, a0))
            ppc = self.funnels.transform(t, h, self.active)
            y, bound, capped = ppc.y, ppc.bound, ppc.capped
            y_neigh = None
            if self.scn.control.neighbour_signal == "S_i eps_j":
                # (25): S_i ε_j, i.e. follower i's own factor on the neighbour's transformed error
                scale = self.normaliser * ppc.S
                y_neigh = scale[:, None, :] * ppc.epsilon[None, :, :]
            u = a0 - network_feedback(K1, K2, g.pinning, g.adjacency, y, y_neigh, degree=g.degree)
            if self.compensate == "always":
                u = u - f_hat
            elif self.compensate == "after_detection":
                u = u - self.detector.latched[:, None] * f_hat
        else:
            bound = self.funnels.rho(t)[0] * self.funnels.spec.M
            u = a0 - network_feedback(K1, K2, g.pinning, g.adjacency, h, degree=g.degree)
        if not self.active.all():
            u = np.where(self.active[:, None], u, 0.0)
        u, sat = limit_norm(u, self.u_max)
        if self.realisable is not None:
            u, out = self.realisable.clip(u, xi[:, 3:])
            sat = sat | out
        if self.variant == "proposed" and sat.any():
            self.funnels.freeze(self.dt, sat)
        joined: list[int] = []
        if self.joining.any():
            u, joined = self._join(t, xi, xi0, a0, h, u, f_hat)
        if estimate:
            self.advance(t, xi, u)
        self._last_u = u
        return TickResult(u, h, bound, f_obs, self.detector.residual.copy(), sat, detections, triggers, capped,
                          joined, self.detector.cleared if estimate else [])

    def _join(self, t, xi, xi0, a0, h, u, f_hat):
        """Joining rows get the join guidance (this tick still, also those that leave it now: they enter the graph
        from the next tick, by :meth:`enter`, which opens their funnel)."""
        rows = self.joining
        spec = self.funnels.spec
        u = u.copy()
        others = np.vstack([xi0[None, :], xi])
        u[rows] = join_accel(xi[rows], xi0, self.offsets[rows, :3], a0, self.join_spec, others)
        if self.compensate != "never":          # a detected fault is compensated during the join too
            comp = self.detector.latched if self.compensate == "after_detection" else np.ones(self.n, bool)
            # within the command limit, as the law's command is (the guidance is, but with the compensation of a
            # large fault it asked more than the limit, and the vehicle flew it clamped)
            u[rows] = limit_norm(u[rows] - comp[rows, None] * f_hat[rows], self.u_max)[0]
        done = rows & ~self.join_held & join_done(h, spec.M * spec.rho0, self.join_spec)
        if done.any():
            self.joining = rows & ~done
        return u, np.flatnonzero(done).tolist()
