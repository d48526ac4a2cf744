"""Deployment metrics (paper §Sim2Sim2Sim Transfer Evaluation): per run, then mean ± std over runs.

Per run (over its control steps; errors of s_{t+1} against the first waypoint given at t):
    cte_m           mean |d|, the distance from the centre-line
    pte_m           mean distance to the waypoint
    he_rad          mean |heading − waypoint heading|
    ste_mps         mean |speed − waypoint speed|
    steer_d1        mean |δ_t − δ_{t−1}| of the normalised steering command
    latency_ms      mean wall time of one policy step (observation + forward), and its 95th percentile
    distance_pct    share of the lap driven before loss of control (100 when the lap is completed)
    lap_completed   1 when the lap was completed, else 0
    lap_time_s      simulated time of a completed lap (NaN otherwise)
"""

from __future__ import annotations

import math

import numpy as np

from s2s.core.transfer.lap import LapResult

RUN_METRICS = ("cte_m", "pte_m", "he_rad", "ste_mps", "steer_d1", "latency_ms", "latency_p95_ms", "distance_pct",
               "lap_completed", "lap_time_s", "max_cte_m")


def run_metrics(result: LapResult, lap_length_m: float) -> dict[str, float]:
    trace = {k: np.asarray(v, dtype=np.float64) for k, v in result.trace.items() if k != "surface"}
    completed = result.outcome == "lap"
    d1 = trace["steer_d1"][np.isfinite(trace["steer_d1"])]
    return {
        "cte_m": float(trace["cte_m"].mean()), "pte_m": float(trace["pte_m"].mean()),
        "he_rad": float(trace["he_rad"].mean()), "ste_mps": float(trace["ste_mps"].mean()),
        "steer_d1": float(d1.mean()) if len(d1) else 0.0, "latency_ms": float(trace["latency_ms"].mean()),
        "latency_p95_ms": float(np.percentile(trace["latency_ms"], 95)),
        "distance_pct": 100.0 if completed else float(100.0 * result.progress_m / lap_length_m),
        "lap_completed": float(completed), "lap_time_s": result.duration_s if completed else math.nan,
        "max_cte_m": float(trace["cte_m"].max()),
    }


def summarize(runs: list[dict[str, float]]) -> dict[str, float]:
    """Mean and standard deviation (``<metric>_std``, population) over runs; ``laps_completed`` counts; a
    metric that is NaN in every run (lap time when no lap was completed) is left out."""
    out: dict[str, float] = {"runs": len(runs), "laps_completed": int(sum(r["lap_completed"] for r in runs))}
    for key in RUN_METRICS:
        values = np.array([r[key] for r in runs], dtype=np.float64)
        values = values[np.isfinite(values)]
        if len(values):
            out[key] = float(values.mean())
            out[f"{key}_std"] = float(values.std())
    return out
