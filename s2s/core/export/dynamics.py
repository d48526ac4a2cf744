"""A learned dynamics model as an exportable step: one step of the learned env, history and action in, the
next body-frame delta out — for running the learned env elsewhere.

Inputs (batch first; :func:`inputs_of`):

    history  [B, H, 11]  float32, conventions.HISTORY, oldest row first: the delta that arrived at each step
                         (body frame of the step before), the body velocities then, the command applied before
    action   [B, 2]      float32, conventions.ACTION: the command about to be held for one step
    surface  [B]         int64, 0 asphalt, 1 ice at the current step — surface-conditioned families only

Output: ``delta [B, 6]`` conventions.DELTA, the body-frame change over the next step (SI units). The
model's normalisation statistics are inside.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from s2s.core import conventions as cv
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.windows import Steps, Windows
from s2s.core.policy.step import Tensor

HISTORY = Tensor("history", ("B", "H", len(cv.HISTORY)), cv.HISTORY, "body frame of each step",
                 "The last H steps, oldest first: the delta that arrived, the velocities, the command before.")
ACTION = Tensor("action", ("B", 2), cv.ACTION, "-", "The command held over the next step.")
SURFACE = Tensor("surface", ("B",), cv.Layout(("surface",), ("id",)), "-",
                 "The surface under the car now: 0 asphalt, 1 ice.", dtype="int64")
DELTA = Tensor("delta", ("B", len(cv.DELTA)), cv.DELTA, "body frame at the current step",
               "The change of the car's state over the next step.")


def inputs_of(model: DynamicsModel) -> tuple[Tensor, ...]:
    return (HISTORY, ACTION, *((SURFACE,) if model.conditional else ()))


class DynamicsStep(nn.Module):
    """``forward(history, action[, surface])`` → ``delta`` for ``model`` (the label only where it takes one)."""

    def __init__(self, model: DynamicsModel):
        super().__init__()
        self.model = model
        self.inputs = tuple(t.name for t in inputs_of(model))
        self.outputs = (DELTA.name,)

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        given = dict(zip(self.inputs, tensors))
        return self.model(given[HISTORY.name], given[ACTION.name], given.get(SURFACE.name))

    def example(self, batch: int = 2) -> tuple[torch.Tensor, ...]:
        """A car driving straight at 20 m/s, for tracing and export."""
        horizon = self.model.spec.horizon
        row = torch.zeros(len(cv.HISTORY))
        row[cv.HISTORY.index("vx")] = 20.0
        row[cv.HISTORY.index("dx_b")] = 20.0 * self.model.spec.dt
        made = {HISTORY.name: row.expand(batch, horizon, -1).contiguous(), ACTION.name: torch.zeros(batch, 2),
                SURFACE.name: torch.zeros(batch, dtype=torch.long)}
        return tuple(made[name] for name in self.inputs)


def windows_inputs(table, model: DynamicsModel, count: int, seed: int) -> tuple[dict[str, np.ndarray], int]:  # noqa: ANN001
    """Up to ``count`` windows of a dataset's samples (``table``, a pyarrow table of the dataset schema),
    drawn with ``seed``, as the step's feeds; and how many there were."""
    windows = Windows.build(Steps.from_table(table), model.spec.horizon)
    if not len(windows):
        return {}, 0
    rng = np.random.default_rng(seed)
    ends = np.sort(rng.choice(windows.ends, size=min(count, len(windows)), replace=False))
    history, action, surface, _ = windows.gather(ends)
    made = {HISTORY.name: history.astype(np.float32), ACTION.name: action.astype(np.float32),
            SURFACE.name: surface.astype(np.int64)}
    return {name: made[name] for name in (t.name for t in inputs_of(model))}, len(ends)
