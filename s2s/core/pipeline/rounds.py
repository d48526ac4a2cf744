"""What each re-distillation round gave (``s2s dagger``'s summary): the model's open-loop error on the driver's
held-out data and on the policy's (before and after the round), the policy's closed-loop success in its
learned env, and its transfer to the held-out track."""

from __future__ import annotations

from typing import Any

from s2s.core.pipeline.dagger import round_of
from s2s.core.pipeline.reproduce import Outcome

# (column header, stage, metric): one row per round, blank where a round has no such artifact.
COLUMNS = (
    ("ADE@10 driver (m)", "distill", "ade10_m"),
    ("ADE@10 driver, ice (m)", "distill", "ice_ade10_m"),
    ("ADE@10 policy data, before (m)", "distill", "init_more_ade10_m"),
    ("ADE@10 policy data, after (m)", "distill", "more_ade10_m"),
    ("ADE@10 policy data ice, before (m)", "distill", "init_more_ice_ade10_m"),
    ("ADE@10 policy data ice, after (m)", "distill", "more_ice_ade10_m"),
    ("Mini-val success (%)", "evaluate", "success_pct"),
    ("Dist. (%)", "deploy", "distance_pct"),
    ("Laps", "deploy", "laps_completed"),
    ("CTE (m)", "deploy", "cte_m"),
)


def rounds_table(outcomes: list[Outcome]) -> list[dict[str, Any]]:
    """``[{round, policy, <header>: value, …}]`` from the outcomes of :func:`s2s.core.pipeline.dagger.run`."""
    made = {(round_of(o.step), o.step.stage): o.version for o in outcomes if o.version is not None}
    rows = []
    for r in sorted({r for r, _ in made}):
        policy = made.get((r, "train")) or _deployed_policy(made.get((r, "deploy")))
        row: dict[str, Any] = {"round": r, "policy": policy}
        for header, stage, metric in COLUMNS:
            version = made.get((r, stage))
            row[header] = version.metrics.get(metric) if version else None
        rows.append(row)
    return rows


def render(rows: list[dict[str, Any]]) -> list[str]:
    """The rows as a Markdown table."""
    headers = ["Round", "Policy", *(c[0] for c in COLUMNS)]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in rows:
        cells = [str(row["round"]), str(row["policy"] or "–")]
        cells += ["–" if row[c[0]] is None else f"{row[c[0]]:.3f}" if c[2].endswith("_m") else f"{row[c[0]]:.1f}"
                  for c in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _deployed_policy(deployment) -> str | None:  # noqa: ANN001
    return deployment.metadata.get("policy") if deployment is not None else None
