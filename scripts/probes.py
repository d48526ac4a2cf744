"""What the model probes in this folder share (``step_steer.py``, ``ice_switch.py``): the models named on the
command line, and an open-loop rollout of a model under a car's logged commands."""

from __future__ import annotations

import argparse

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.models import load_model
from s2s.core.registry import Registry


def models_from_args(doc: str) -> dict[str, DynamicsModel]:
    """Parse ``MODEL… [--registry R]`` (the script's first docstring paragraph as its description) and load
    each dynamics artifact."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="dynamics artifacts (refs)")
    parser.add_argument("--registry", default="registry")
    args = parser.parse_args()
    registry = Registry(args.registry)
    return {ref: load_model(registry.get(ref, kind="dynamics").root) for ref in args.models}


@torch.no_grad()
def model_states(model: DynamicsModel, states: np.ndarray, actions: np.ndarray, start: int,
                 surface: np.ndarray | None = None) -> np.ndarray:
    """``[T + 1 - start, 6]`` STATE the model predicts from step ``start`` on under the logged ``actions
    [T, 2]`` (ACTION) and surface labels ``[T]`` (asphalt when omitted), its history the logged ``states
    [T + 1, 6]`` (STATE) before ``start``."""
    rows = []
    for k in range(start - model.spec.horizon + 1, start + 1):
        delta = cv.body_delta(torch.as_tensor(states[k - 1]), torch.as_tensor(states[k]))
        rows.append(torch.cat([delta.float(), torch.as_tensor(states[k, cv.BODY_VELOCITY], dtype=torch.float32),
                               torch.as_tensor(actions[k - 1], dtype=torch.float32)]))
    history = torch.stack(rows)[None]
    state = torch.as_tensor(states[start], dtype=torch.float64)[None]
    out = [state[0].numpy().copy()]
    for k in range(start, len(actions)):
        action = torch.as_tensor(actions[k], dtype=torch.float32)[None]
        label = torch.tensor([cv.ASPHALT if surface is None else int(surface[k])])
        delta = model(history, action, label if model.conditional else None)
        state = cv.apply_body_delta(state, delta.double())
        out.append(state[0].numpy().copy())
        row = torch.cat([delta[0], state[0, cv.BODY_VELOCITY].float(), action[0]])  # conventions.HISTORY
        history = torch.cat([history[:, 1:], row[None, None]], 1)
    return np.asarray(out)
