"""The synthesis of a scenario's gains end to end (tracking, observer, verification, the printed-LMI diagnostic),
and the CLI's human-readable report of a :class:`~mavform.core.gains.GainSet`."""

from __future__ import annotations

import numpy as np

from mavform.core.gains import GainSet, perturbation_in_y
from mavform.core.synthesis.observer import design_observer
from mavform.core.synthesis.printed import PrintedTheorem3, printed_theorem3
from mavform.core.synthesis.solver import _NOT_OURS, SOLVER, one_line
from mavform.core.synthesis.spectrum import graph_spectrum
from mavform.core.synthesis.tracking import design_tracking
from mavform.core.synthesis.verify import composite_index, verify_tracking
from mavform.errors import SynthesisInfeasible

I3 = np.eye(3)


def _printed_diagnostic(scn) -> PrintedTheorem3:
    """:func:`printed_theorem3`, never raising: the re-proof is a diagnostic and must not block the gains."""
    try:
        return printed_theorem3(scn)
    except _NOT_OURS:
        raise
    except BaseException as exc:
        return PrintedTheorem3("error", one_line(exc))


def synthesize_for_scenario(scn, *, rho_target: float = 0.4, printed: bool = False) -> GainSet:
    """Sound synthesis of K1 = K2, L, G for ``scn``, verified before it is returned (docs/synthesis.md).

    ``printed=True`` also re-proves the infeasibility of the printed Theorem 3 (:func:`printed_theorem3`, a
    diagnostic whose size grows with N; a failure of it is recorded, never raised); by default it is not run and
    gains.json records ``{"status": "not run", ...}``.

    Raises :class:`GraphAssumptionError` for a graph without a pinned spanning tree and :class:`SynthesisInfeasible`
    (with the solver status and message, on one line) when no certified design exists, a solver fails or a
    verification fails.
    """
    gs = graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = perturbation_in_y(scn)
    T = scn.dt_s
    s_lo = 1.0
    trk = design_tracking(gs, W, Mp, T, rho_target, s_lo)
    K = np.hstack([trk.kp * I3, trk.kv * I3])
    s_range = (s_lo, trk.s_hi)
    obs = design_observer(scn)
    ver = verify_tracking(gs, K, s_range, W, Mp, T)
    if not ver.max_re_continuous < 0:
        raise SynthesisInfeasible("verification_failed", f"continuous tracking loop not Hurwitz: {ver.to_json()}")
    if not ver.max_radius_discrete < 1:
        raise SynthesisInfeasible("verification_failed",
                                  f"sampled tracking loop unstable at T = {T}: {ver.to_json()}")
    gamma = trk.gamma_mode
    verified = max(ver.hinf_network, ver.hinf_random_F)
    # network-level guarantee of the modal LMI: κ(V)·γ (V not unitary for a non-normal H + C), or the Schur
    # cascade bound, which needs no eigenvectors (the only one for a defective H + C); the smaller of the two
    coupling = (float(np.linalg.norm(K, 2)) + float(np.linalg.norm(W, 2) * np.linalg.norm(Mp, 2))) * trk.s_hi**2
    network_bound = min(gamma * gs.kappa, gs.cascade_bound(gamma, coupling))
    rho = gamma if verified <= gamma * (1 + 1e-6) else network_bound
    if not verified <= rho * (1 + 1e-6):
        raise SynthesisInfeasible("verification_failed",
                                  f"frequency-sweep H∞ {verified:.4g} exceeds the LMI level {rho:.4g}")
    rho_comp = composite_index(gs, K, obs.L, obs.G, s_range)
    if printed:
        pt = _printed_diagnostic(scn)
    else:
        pt = PrintedTheorem3("not run", "the printed Theorem 3 re-proof is a diagnostic, run only on request "
                             "(synthesize_for_scenario(scn, printed=True)); its LMI (47) grows with N and its "
                             "constant blocks N66, N77 are indefinite for every N (docs/synthesis.md §1)")
    solve_time = trk.lmi_solve_time_s + obs.lmi_solve_time_s
    extra = {
        "H": gs.H.tolist(), "C": np.diag(gs.C).tolist(), "W": np.asarray(scn.W).tolist(),
        "M": np.asarray(scn.M).tolist(), "M_prime": Mp.tolist(),
        "printed_theorem3": pt.to_json(),
        "spectrum": [[float(z.real), float(z.imag)] for z in gs.eigenvalues],
        "kappa_V": gs.kappa if not gs.defective else None,
        "graph": {"defective": gs.defective, "components": [len(m) for m in gs.components],
                  "schur_residual": gs.schur_residual},
        "rho_mode": gamma, "rho_network_bound": network_bound if np.isfinite(network_bound) else None,
        "tracking": trk.to_json(),
        "observer": obs.to_json(),
        "verification": ver.to_json(), "sample_period_s": T,
    }
    return GainSet(K, K.copy(), obs.L, obs.G, s_range, "synthesized", rho=rho, verified_hinf=verified,
                   rho_composite=rho_comp, solver=SOLVER, status="optimal", solve_time_s=solve_time, extra=extra)


def format_report(gains: GainSet) -> str:
    """Human-readable summary for the CLI."""
    e = gains.extra
    with np.printoptions(precision=3, suppress=True):         # local: no global print state is changed
        matrices = [f"K1 = K2 =\n{gains.K1}", f"L =\n{gains.L}", f"G =\n{gains.G}"]
    lines = [f"synthesis ({gains.solver}, {gains.status}) in {gains.solve_time_s:.3f} s of LMI solves",
             *matrices,
             f"s_range = [{gains.s_range[0]:.3g}, {gains.s_range[1]:.3g}] (PPC factor; barrier cap g(r_cap) = "
             f"{gains.s_range[1]**2:.3g})",
             f"rho (tracking, LMI) = {gains.rho:.4g}   verified H-inf = {gains.verified_hinf:.4g}   "
             f"rho_composite (index (32)) = {gains.rho_composite:.4g} (>= 1, ERRATA 18)"]
    if e:
        v = e.get("verification", {})
        lines.append(f"verification: max Re eig = {v.get('max_re_continuous', float('nan')):.4g}, "
                     f"ZOH spectral radius = {v.get('max_radius_discrete', float('nan')):.5f} at T = "
                     f"{e.get('sample_period_s')} s; observer slowest tau = "
                     f"{e.get('observer', {}).get('slowest_tau_s', float('nan')):.3f} s")
        obs = e.get("observer", {})
        lmi = obs.get("lmi_design")
        compare = ("infeasible at this trigger.eta (control.observer_G = \"lmi\" cannot fly it)" if lmi is None else
                   f"alpha = {lmi.get('alpha')}, g = {lmi.get('g')}, slowest tau = "
                   f"{lmi.get('slowest_tau_s', float('nan')):.3f} s (control.observer_G = \"lmi\")")
        lines.append(f"observer: {obs.get('design')} (poles at -{obs.get('pole')}); LMI certificate with the "
                     f"trigger error: {obs.get('lmi_certificate_with_trigger')}; LMI design for comparison: {compare}")
        cert = obs.get("certificate", {})
        rs = cert.get("repeated_scalar", {})
        if rs:
            lines.append(f"observer certificate (dL = delta(t) I6, decay {rs.get('alpha')}/s): without trigger "
                         f"{rs.get('without_trigger')}; with rule (23) at eta = {rs.get('eta')}: {rs.get('at_eta')} "
                         f"(certified for eta <= {rs.get('eta_certified', 0.0):.4f}; small-gain limit "
                         f"{cert.get('eta_small_gain_limit', float('nan')):.4f}, ||e -> Xi~||inf = "
                         f"{cert.get('trigger_loop_gain', float('nan')):.3g})")
        lines.append(f"printed Theorem 3: {e.get('printed_theorem3', {}).get('status')}")
    return "\n".join(lines)
