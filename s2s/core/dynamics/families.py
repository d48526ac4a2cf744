"""The five model families by name: what each is called in tables and whether it takes the surface label.

One table, read by distillation (which dataset a family learns from), training (which families a mixed
surface schedule needs), the reproduce plan and the report's rows; torch-free, so the CLI can name the
families in its help without loading a model. The classes that implement them are in
:mod:`s2s.core.dynamics.models`, which checks at import that it builds exactly these.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Family:
    """``name``: what ``--model`` takes and the artifact's ``family`` metadata; ``label``: the paper's name
    in tables; ``conditional``: takes the surface label σ, so it is distilled from the mixed dataset;
    ``base``: the family under its residual, if it is one (distill's ``base`` is a trained model of it)."""

    name: str
    label: str
    conditional: bool = False
    base: str = ""


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("bicycle", "Bicycle"),
    Family("ddm", "DDM"),
    Family("trans", "Trans"),
    Family("trans-c", "Trans C", conditional=True),
    Family("ddm-re-c", "DDM + Re-C", conditional=True, base="ddm"),
)}
NAMES = tuple(FAMILIES)
PLAIN = tuple(name for name, f in FAMILIES.items() if not f.conditional)  # distilled from asphalt only
CONDITIONAL = tuple(name for name, f in FAMILIES.items() if f.conditional)
RESIDUAL = tuple(name for name, f in FAMILIES.items() if f.base)  # built on a model of another family
