"""Fill the declared tables from the registry: the newest matching artifact per row, formatted cells.

A row is filled from its newest matching artifact. Where other training seeds of the same recipe were
measured the same way (``s2s reproduce --seeds N``), the row takes the newest artifact of each of them too,
and each cell is the mean over the seeds ± the standard deviation across seeds (n − 1): the spread another
training run would move the number by. "The same way" is strict, so nothing stale or unrelated is averaged
in: an integer ``train_seed`` (which a policy's evaluations carry), the same ``reproduce_profile`` stamp, and
the same stage config apart from the policy, the name and where it ran.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

from s2s.core.artifacts import recorded
from s2s.core.registry import Registry, Version
from s2s.core.report.tables import Column, Row, Table

MISSING = "—"


@dataclass(frozen=True)
class Built:
    """A table with its cells as text, the artifact behind each row (or None) and what would fill the gaps."""

    table: Table
    cells: list[list[str]]  # one list per row: the row labels, then one cell per column
    groups: list[list[Version]]  # per row: the newest matching artifact of each training seed (newest first)

    @property
    def sources(self) -> list[Version | None]:
        """Per row, the newest artifact that fills it (None: the row is empty)."""
        return [group[0] if group else None for group in self.groups]

    @property
    def seeds(self) -> list[int]:
        """Per row, how many training seeds its cells are taken over."""
        return [len(group) for group in self.groups]

    @property
    def missing(self) -> list[Row]:
        return [row for row, source in zip(self.table.rows, self.sources) if source is None]

    @property
    def header(self) -> list[str]:
        return [*self.table.row_headers, *(c.header for c in self.table.columns)]


def build(registry: Registry, table: Table) -> Built:
    cells, groups = [], []
    newest_first = sorted(registry.list(table.kind), key=lambda v: v.created, reverse=True)
    for row in table.rows:
        group = _newest_per_seed([v for v in newest_first if _matches(v, {**table.base, **row.select})])
        groups.append(group)
        cells.append([*row.labels, *(_cell(group, c) for c in table.columns)])
    return Built(table, cells, groups)


NOT_THE_MEASUREMENT = ("policy", "name", "device", "threads")  # config fields seeds of one recipe may differ in


def _newest_per_seed(versions: list[Version]) -> list[Version]:
    """The first (newest) of ``versions``, then the newest of each other training seed measured the same way
    as it (module doc)."""
    if not versions:
        return []
    anchor = versions[0]
    group = {anchor.metadata.get("train_seed"): anchor}
    if not _is_seed(anchor.metadata.get("train_seed")):
        return [anchor]
    for version in versions[1:]:
        seed = version.metadata.get("train_seed")
        if _is_seed(seed) and seed not in group and _same_measurement(version, anchor):
            group[seed] = version
    return list(group.values())


def _is_seed(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _same_measurement(a: Version, b: Version) -> bool:
    def what(v: Version) -> dict:
        return {k: value for k, value in v.config.items() if k not in NOT_THE_MEASUREMENT}
    return a.metadata.get("reproduce_profile") == b.metadata.get("reproduce_profile") and what(a) == what(b)


def _matches(version: Version, select: dict[str, object]) -> bool:
    """Every selected field recorded with the wanted value; a wanted None means the field is not recorded."""
    return all(recorded(version, key) is None if value is None else
               recorded(version, key) is not None and _same(recorded(version, key), value)
               for key, value in select.items())


def _same(stored: object, wanted: object) -> bool:
    if isinstance(wanted, bool) or isinstance(stored, bool):
        return bool(stored) == bool(wanted) and isinstance(stored, bool) == isinstance(wanted, bool)
    if isinstance(wanted, (int, float)) and isinstance(stored, (int, float)):
        return math.isclose(float(stored), float(wanted))
    return stored == wanted


def _cell(group: list[Version], column: Column) -> str:
    values = [v.metrics[column.metric] for v in group if _finite(v.metrics.get(column.metric))]
    if not values:
        return MISSING
    if len(group) > 1:  # across training seeds: mean ± std over the seeds that have the metric
        spread = statistics.stdev(values) if len(values) > 1 else math.nan
        return _format(statistics.fmean(values), spread, column)
    spread = group[0].metrics.get(f"{column.metric}_std")
    return _format(values[0], spread if column.spread and _finite(spread) else math.nan, column)


def _format(value: float, spread: float, column: Column) -> str:
    text = f"{value * column.scale:.{column.digits}f}"
    return text + (f" ± {spread * column.scale:.{column.digits}f}" if math.isfinite(spread) else "")


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
