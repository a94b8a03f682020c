"""The built-in campaign families: ``mavform campaign --family NAME`` for a NAME here (docs/campaigns.md); pure.

Each is the text of a family file (:mod:`mavform.campaign.family`), kept in a module rather than as a ``.toml`` in
``mavform/scenarios/``: every ``.toml`` there is a scenario a ``base`` may name (``mavform.scenario.builtin_names``),
and a family is not a scenario. A campaign folder keeps the text it ran as ``family.toml``, the file to copy and
change.
"""

from __future__ import annotations

#: the seed sweep's ranges (docs/robustness.md) around the paper's Section 5, plus the leader's
PAPER = """# The built-in campaign family (mavform campaign --family paper): random scenarios around the paper's Section 5.
# Every range is [lo, hi] (closed; integer ranges include both ends); a key left out keeps the seed sweep's value
# (docs/robustness.md). Frame ENU, SI units. docs/campaigns.md describes the format.

[family]
name = "paper"
base = "paper"                       # the scenario the draws change: mavform/scenarios/paper.toml
seed = 0                             # draw k: numpy.random.default_rng(seed + k), scenario seed seed + k
duration_s = 40.0                    # each run, s
gains = "synthesized"                # the LMI design of each draw (gains cache), or "hand"
controllers = ["proposed", "baseline_hinf", "baseline_hinf_matched"]

[followers]
count = [3, 12]

[graph]
kinds = ["tree", "chain", "cross"]   # random pinned digraphs; "cross": a tree plus cross edges (cycles allowed)
unit_weight_probability = 0.5        # else every weight U[0.5, 1.5]

[formation]
pitch_m = [25.0, 70.0]               # grid pitch behind the leader
jitter = 0.1                         # ± fraction of the pitch, per horizontal axis
vertical_m = 5.0                     # ± m
min_spacing_m = 25.0                 # and condition (10) (>= 41.2 m with the paper's funnel)

[leader]
radius_m = [80.0, 120.0]             # the spiral's radius
speed_mps = [18.0, 22.0]             # horizontal speed
climb_mps = [1.0, 2.0]

[sampling]
rate_hz = [40, 50]                   # T = 1 / rate

[detection]
gamma_gain = [0.6, 20.0]             # Γ, log-uniform

[wind]
d_bar_mps2 = [0.3, 1.0]              # the bound d̄
level = [0.5, 2.0]                   # sine / fast-sine / noise levels: the paper's fractions of d̄ times this

[perturbation]
observer_amplitude = [0.5, 1.0]      # ΔL = a sin(ωt) I6
frequency_radps = [0.5, 2.0]         # ω

[faults]
count = [1, 4]
kinds = ["step", "loss", "sine", "ramp", "loss+step", "loss+sine"]
onset_first_s = 6.0                  # onsets U[6 s, duration - 8 s]
onset_before_end_s = 8.0
magnitude_dbar = [2.5, 5.0]          # additive part, multiples of d̄ (a sine peaks at it)
ramp_rate_dbar_per_s = [1.0, 3.0]    # ramp slope, d̄ per s, capped so that it ends at <= ramp_end_mps2
ramp_end_mps2 = 10.0
delta = [0.2, 0.5]                   # loss of effectiveness
max_loss_per_uav = 0.9               # a follower's losses add up to at most this
omega_radps = [0.5, 2.0]             # a sine fault's frequency
within_authority = false             # true: redraw fault sets that leave a follower less command than the
                                     # formation needs (mavform/authority.py)
"""

BUILTIN = {"paper": PAPER}
