"""JSON that every reader accepts: Python's ``json`` writes NaN and Infinity, which are not JSON; here they
become null (a lap time of a run that did not finish, a metric with nothing to average)."""

from __future__ import annotations

import json
import math
import numbers
from typing import Any


def finite(value: Any) -> Any:
    """``value`` with every non-finite float (numpy's too), at any depth of dicts, lists and tuples, replaced
    by None. Imports no numpy, so the CLI starts fast."""
    if isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral):  # float, numpy floats
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def dumps(data: Any, indent: int | None = 1, default: Any = float, sort_keys: bool = False) -> str:
    """Strict JSON text of ``data`` ending in a newline; ``default`` converts what json cannot (numpy scalars);
    ``indent=None`` writes it compact, on one line."""
    separators = (",", ":") if indent is None else None
    return json.dumps(finite(data), indent=indent, ensure_ascii=False, default=default, allow_nan=False,
                      sort_keys=sort_keys, separators=separators) + "\n"
