"""Fill the declared tables from the registry: the newest matching artifact per row, formatted cells."""

from __future__ import annotations

import math
from dataclasses import dataclass

from s2s.core.registry import Registry, Version
from s2s.core.report.tables import Column, Row, Table

MISSING = "—"


@dataclass(frozen=True)
class Built:
    """A table with its cells as text, the artifact behind each row (or None) and what would fill the gaps."""

    table: Table
    cells: list[list[str]]  # one list per row: the row labels, then one cell per column
    sources: list[Version | None]

    @property
    def missing(self) -> list[Row]:
        return [row for row, source in zip(self.table.rows, self.sources) if source is None]

    @property
    def header(self) -> list[str]:
        return [*self.table.row_headers, *(c.header for c in self.table.columns)]


def build(registry: Registry, table: Table) -> Built:
    cells, sources = [], []
    for row in table.rows:
        version = registry.newest(table.kind, where=lambda v, row=row: _matches(v, {**table.base, **row.select}))
        sources.append(version)
        cells.append([*row.labels, *(_cell(version, c) for c in table.columns)])
    return Built(table, cells, sources)


def _matches(version: Version, select: dict[str, object]) -> bool:
    meta = version.metadata
    return all(key in meta and _same(meta[key], value) for key, value in select.items())


def _same(stored: object, wanted: object) -> bool:
    if isinstance(wanted, bool) or isinstance(stored, bool):
        return bool(stored) == bool(wanted) and isinstance(stored, bool) == isinstance(wanted, bool)
    if isinstance(wanted, (int, float)) and isinstance(stored, (int, float)):
        return math.isclose(float(stored), float(wanted))
    return stored == wanted


def _cell(version: Version | None, column: Column) -> str:
    if version is None or column.metric not in version.metrics:
        return MISSING
    value = version.metrics[column.metric]
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return MISSING
    text = f"{value * column.scale:.{column.digits}f}"
    spread = version.metrics.get(f"{column.metric}_std")
    if column.spread and isinstance(spread, (int, float)) and math.isfinite(spread):
        text += f" ± {spread * column.scale:.{column.digits}f}"
    return text
