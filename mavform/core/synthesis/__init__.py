"""Gain synthesis for the law (26) and the observer (21): the printed Theorem 3 and a sound replacement.

Coordinates are those of :mod:`mavform.core.gains` (K acts on the normalised PPC signal y ≈ S² h). The derivation,
every interpretation of the printed LMI and the assumptions are in ``docs/synthesis.md``. The modules:

* :mod:`.spectrum` — the Schur form of H + C from the graph's components, spec(H + C), Assumption 1, the cascade
  bound (defective H + C included);
* :mod:`.printed` — the LMI (47) of Theorem 3 on the Section 5 data as printed, for Clarabel to decide (infeasible);
* :mod:`.tracking` — the decomposed robust H∞ LMI of the tracking loop and the search for K = [kp I, kv I];
  :mod:`.sampled` its cheap sampled-data (ZOH) pre-checks;
* :mod:`.observer` — the observer LMI, the certificates of a given observer gain and the design used;
* :mod:`.verify` — independent verification (eigenvalues continuous/ZOH, H∞ by frequency sweep, index (32));
* :mod:`.driver` — :func:`synthesize_for_scenario` and :func:`format_report`;
* :mod:`.solver` — the one solver call (Clarabel, status returned, failures typed).

Results are frozen dataclasses; their ``to_json()`` gives the entries of gains.json (DESIGN §9). Writing the file
is :mod:`mavform.gainsfile`'s job: the core does no I/O.
"""

from mavform.core.gains import perturbation_in_y
from mavform.core.model import zoh
from mavform.core.synthesis.driver import format_report, synthesize_for_scenario
from mavform.core.synthesis.observer import (
    CERT_ALPHA,
    OBSERVER_POLE,
    ObserverCertificate,
    ObserverDesign,
    ObserverLMIDesign,
    ObserverPolytopeCertificate,
    certify_observer,
    design_observer,
    design_observer_lmi,
    observer_lmi,
    observer_slowest_tau,
    trigger_loop_gain,
)
from mavform.core.synthesis.printed import PRINTED_SOLVE_MAX_N, PrintedTheorem3, printed_theorem3
from mavform.core.synthesis.sampled import (
    _ad_bd,
    _diag_perturbations,
    _max_abs_eig2,
    _sampled_radius,
    _sampled_radius_batch,
    discrete_radius,
    mode_matrix,
    sampled_ok,
)
from mavform.core.synthesis.solver import GROWING_LMI_SETTINGS, SOLVER, _solve, _solve_time
from mavform.core.synthesis.spectrum import KAPPA_DEFECTIVE, GraphAssumptionError, GraphSpectrum, graph_spectrum
from mavform.core.synthesis.tracking import (
    GAIN_MARGIN,
    S_HI_CANDIDATES,
    SpectrumBox,
    TrackingDesign,
    TrackingLMI,
    TrackingProblem,
    _axis_blocks,
    _c_vertices,
    _realify,
    _spectrum_partition,
    compiled_tracking_lmi,
    design_tracking,
    tracking_lmi,
    tracking_lmi_full,
)
from mavform.core.synthesis.verify import (
    TrackingVerification,
    _extreme_modes,
    _freqs,
    _golden_max,
    _per_axis,
    _random_F,
    _refine,
    _resolvent_fro,
    composite_index,
    hinf_axis_network,
    hinf_dense,
    hinf_network_3axis,
    verify_tracking,
)

__all__ = [
    "CERT_ALPHA", "GAIN_MARGIN", "GROWING_LMI_SETTINGS", "KAPPA_DEFECTIVE", "OBSERVER_POLE", "PRINTED_SOLVE_MAX_N",
    "SOLVER", "S_HI_CANDIDATES",
    "GraphAssumptionError", "GraphSpectrum", "ObserverCertificate", "ObserverDesign", "ObserverLMIDesign",
    "ObserverPolytopeCertificate", "PrintedTheorem3", "SpectrumBox", "TrackingDesign", "TrackingLMI",
    "TrackingProblem", "TrackingVerification",
    "certify_observer", "compiled_tracking_lmi", "composite_index", "design_observer", "design_observer_lmi", "design_tracking",
    "discrete_radius", "format_report", "graph_spectrum", "hinf_axis_network", "hinf_dense",
    "hinf_network_3axis", "mode_matrix",
    "observer_lmi", "observer_slowest_tau", "perturbation_in_y", "printed_theorem3", "sampled_ok",
    "synthesize_for_scenario", "tracking_lmi", "tracking_lmi_full", "trigger_loop_gain", "verify_tracking", "zoh",
    # private helpers the unit tests exercise directly
    "_ad_bd", "_axis_blocks", "_c_vertices", "_diag_perturbations", "_extreme_modes", "_freqs", "_golden_max",
    "_max_abs_eig2", "_per_axis", "_random_F", "_realify", "_refine", "_resolvent_fro", "_sampled_radius",
    "_sampled_radius_batch", "_solve", "_solve_time", "_spectrum_partition",
]
