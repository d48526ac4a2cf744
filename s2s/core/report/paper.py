"""The paper's published numbers, for ``s2s report --paper``: per table, its LaTeX label and, per row (by
its labels), the cells as printed (BeamNG.tech + GPUDrive + WOMD; "—" where the paper has no such column).

The efficiency row restates §Training and Inference Efficiency, which gives one figure per quantity for
its PPO runs (≈ 6,000 SPS in the distilled env, ≈ 2 SPS in BeamNG, 150 M steps in ≈ 7 h).
"""

from __future__ import annotations

_EFFICIENCY = ("—", "≈ 6000", "≈ 2 (BeamNG)", "—", "≈ 3000", "≈ 7", "—")
# The expert ceilings are s2s's own rows (docs/deploy.md): the paper has no such controller.
_NO_EXPERT = {("Expert", "Track"): ("—",) * 7, ("Expert, privileged", "Track"): ("—",) * 7}
_NO_EXPERT_ICE = {("Expert", "Not trained"): ("—",) * 2, ("Expert, privileged", "Not trained"): ("—",) * 2}

PAPER: dict[str, tuple[str, dict[tuple[str, ...], tuple[str, ...]]]] = {
    "dynamics": ("tab:dynamics_error", {
        ("Bicycle",): ("0.035", "0.259", "0.537"),
        ("DDM",): ("0.010", "0.128", "0.334"),
        ("Trans",): ("0.007", "0.089", "0.206")}),
    "closed-loop": ("tab:closed_loop_results_full_state", {
        ("Bicycle",): ("0.27", "1.20", "1.85", "1.59", "0.04", "0.42", "91.72", "0.87", "1.65"),
        ("DDM",): ("0.30", "1.27", "1.96", "1.65", "0.03", "0.42", "92.07", "0.54", "1.65"),
        ("Trans",): ("0.19", "1.14", "1.62", "1.95", "0.03", "0.40", "94.42", "1.67", "2.12")}),
    "ice-turning": ("tab:conditional_training_env", {
        ("Trans C", "Asphalt"): ("0.99", "2.32", "7.87", "2.29", "0.16", "0.45", "27.50"),
        ("Trans C", "Asphalt + Ice"): ("0.59", "1.87", "5.92", "1.84", "0.15", "0.43", "39.00"),
        ("DDM + Re-C", "Asphalt"): ("0.52", "3.84", "12.54", "3.78", "0.22", "0.56", "18.00"),
        ("DDM + Re-C", "Asphalt + Ice"): ("0.52", "3.62", "11.97", "3.56", "0.20", "0.54", "19.50")}),
    "tracking": ("tab:tracking_and_latency_full_speed", {
        ("Bicycle", "Speed"): ("0.26 ± 0.03", "0.98 ± 0.09", "0.05 ± 0.008", "0.92 ± 0.11", "6.28 ± 0.71",
                               "1.90 ± 0.11", "10"),
        ("Bicycle", "Full"): ("0.09 ± 0.01", "0.99 ± 0.08", "0.01 ± 0.002", "0.24 ± 0.03", "1.79 ± 0.21",
                              "1.88 ± 0.12", "10"),
        ("DDM", "Speed"): ("0.10 ± 0.01", "0.92 ± 0.07", "0.01 ± 0.003", "0.30 ± 0.04", "1.46 ± 0.19",
                           "1.83 ± 0.11", "10"),
        ("DDM", "Full"): ("0.09 ± 0.01", "0.89 ± 0.06", "0.01 ± 0.003", "0.38 ± 0.04", "0.73 ± 0.11",
                          "1.84 ± 0.10", "10"),
        ("Trans", "Speed"): ("0.50 ± 0.05", "1.09 ± 0.10", "0.05 ± 0.007", "2.25 ± 0.23", "7.06 ± 0.82",
                             "1.91 ± 0.13", "10"),
        ("Trans", "Full"): ("0.09 ± 0.02", "0.95 ± 0.07", "0.02 ± 0.004", "0.30 ± 0.05", "3.37 ± 0.45",
                            "1.90 ± 0.14", "10"), **_NO_EXPERT}),
    "ice-patch": ("tab:putnam_ice_patch", {
        ("DDM", "Asphalt"): ("0.371 ± 0.249", "29.6 ± 26.1"),
        ("DDM + Re-C", "Asphalt"): ("0.217 ± 0.198", "40.4 ± 22.3"),
        ("DDM + Re-C", "Asphalt + Ice"): ("0.189 ± 0.185", "83.4 ± 15.4"),
        ("Trans C", "Asphalt"): ("0.319 ± 0.241", "19.0 ± 18.5"),
        ("Trans C", "Asphalt + Ice"): ("0.068 ± 0.030", "58.7 ± 12.7"), **_NO_EXPERT_ICE}),
    "label-ablation": ("tab:label_obs_ablation", {
        ("DDM + Re-C", "Yes"): ("0.235 ± 0.201", "28.8 ± 19.3", "1.15 ± 0.18"),
        ("DDM + Re-C", "No"): ("0.189 ± 0.185", "83.4 ± 15.4", "1.22 ± 0.14"),
        ("Trans C", "Yes"): ("0.246 ± 0.187", "53.5 ± 14.2", "2.03 ± 0.21"),
        ("Trans C", "No"): ("0.068 ± 0.030", "58.7 ± 12.7", "2.42 ± 0.19")}),
    "efficiency": ("sec:efficiency", {("Bicycle",): _EFFICIENCY, ("DDM",): _EFFICIENCY, ("Trans",): _EFFICIENCY}),
}
