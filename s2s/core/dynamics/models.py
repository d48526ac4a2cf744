"""The model families by name, and saving / loading a model without any training code."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import torch

from s2s.core.artifacts import DYNAMICS
from s2s.core import strict_json
from s2s.core.dynamics.base import DynamicsModel, ModelSpec
from s2s.core.dynamics.families import FAMILIES, NAMES
from s2s.core.dynamics.physics import DeepDynamics, KinematicBicycle
from s2s.core.dynamics.transformer import ResidualDynamics, TransformerDynamics
from s2s.core.errors import S2SError

# family → the module that implements it, built from its spec
BUILDERS: dict[str, Callable[[ModelSpec], DynamicsModel]] = {
    "bicycle": KinematicBicycle,
    "ddm": DeepDynamics,
    "trans": lambda spec: TransformerDynamics(spec, conditional=False),
    "trans-c": lambda spec: TransformerDynamics(spec, conditional=True),
    "ddm-re-c": ResidualDynamics,
}
if tuple(BUILDERS) != NAMES:
    raise ImportError(f"dynamics builders {tuple(BUILDERS)} do not match the families {NAMES}")
# A residual family's base is the module its base family builds (distill --base loads one into the other).
if any(getattr(BUILDERS[n], "BASE", None) is not BUILDERS[f.base] for n, f in FAMILIES.items() if f.base):
    raise ImportError("a residual family's base module is not the one its base family builds")


class ModelError(S2SError):
    """A model name or saved model that cannot be used."""


def make_model(spec: ModelSpec) -> DynamicsModel:
    """A fresh model of ``spec.family`` (statistics still to be set)."""
    build = BUILDERS.get(spec.family)
    if build is None:
        raise ModelError(f"unknown dynamics model {spec.family!r}; known: {', '.join(NAMES)}")
    return build(spec)


def save_model(model: DynamicsModel, folder: Path) -> None:
    """``model.pt`` (the state dict of the unwrapped module, buffers included) and ``model.json`` (its spec)."""
    torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, folder / DYNAMICS.weights)
    (folder / DYNAMICS.spec).write_text(strict_json.dumps(model.spec.to_dict(), sort_keys=True))


def load_model(folder: Path, device: str | torch.device = "cpu") -> DynamicsModel:
    """Rebuild a saved model from its folder, in eval mode, on ``device``."""
    try:
        spec = ModelSpec.from_dict(json.loads((folder / DYNAMICS.spec).read_text()))
        state = torch.load(folder / DYNAMICS.weights, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 — torch.load of a damaged file raises many kinds of error
        raise ModelError(f"dynamics model in {folder}: cannot be loaded ({type(err).__name__}: {err})") from None
    model = make_model(spec)
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        reason = str(err).split("\n\t")[-1][:200]
        raise ModelError(f"dynamics model in {folder}: weights do not fit {spec.family} ({reason}); a model "
                         f"written by another s2s version must be distilled again") from None
    return model.to(device).eval()
