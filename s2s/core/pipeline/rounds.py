"""What each re-distillation round gave (``s2s dagger``'s summary): the columns of the report's
``redistill-model`` table from the round's model, its policy's closed-loop success in the learned env, and
the columns of ``redistill-transfer`` from the round's deployment (whichever track it ran on)."""

from __future__ import annotations

from typing import Any

from s2s.core.pipeline.dagger import round_of
from s2s.core.pipeline.reproduce import Outcome
from s2s.core.report.tables import BY_KEY, Column

# (the step whose artifact fills it, the column): one row per round, blank where a round has no such step.
COLUMNS: tuple[tuple[str, Column], ...] = (
    *(("distill", c) for c in BY_KEY["redistill-model"].columns),
    ("evaluate", Column("Closed-loop success (%)", "success_pct", 1)),
    *(("deploy", c) for c in BY_KEY["redistill-transfer"].columns),
)


def rounds_table(outcomes: list[Outcome]) -> list[dict[str, Any]]:
    """``[{round, policy, <header>: value, …}]`` from the outcomes of :func:`s2s.core.pipeline.dagger.run`."""
    made = {(round_of(o.step), o.step.stage): o.version for o in outcomes if o.version is not None}
    rows = []
    for r in sorted({r for r, _ in made}):
        deployment = made.get((r, "deploy"))
        trained = made.get((r, "train"))
        row: dict[str, Any] = {"round": r, "policy": trained.ref if trained else
                               deployment.metadata.get("policy") if deployment else None}
        for stage, column in COLUMNS:
            version = made.get((r, stage))
            row[column.header] = version.metrics.get(column.metric) if version else None
        rows.append(row)
    return rows


def render(rows: list[dict[str, Any]]) -> list[str]:
    """The rows as a Markdown table."""
    headers = ["Round", "Policy", *(column.header for _, column in COLUMNS)]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in rows:
        cells = [str(row["round"]), row["policy"] or "–"]
        cells += ["–" if row[c.header] is None else f"{row[c.header] * c.scale:.{c.digits}f}" for _, c in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return lines
