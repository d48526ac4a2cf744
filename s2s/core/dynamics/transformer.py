"""The sequence families: a transformer over history tokens (AnyCar-style), its surface-conditioned
variant, and a DDM with a surface-conditioned transformer residual (DyTR-style)."""

from __future__ import annotations

import torch
from torch import nn

from s2s.core import conventions as cv
from s2s.core.attention import encoder_layer, last_token_layer
from s2s.core.dynamics.base import DynamicsModel, ModelSpec
from s2s.core.dynamics.physics import DeepDynamics


class HistoryEncoder(nn.Module):
    """History tokens plus one query token, through a transformer encoder; returns the query's output.

    Each history row becomes a token (Linear + learned position); the query token is built by the caller
    (from the current action, or the base prediction and action). A surface embedding, when given, is added
    to every token — the conditioning of the ``-c`` families. The layers run written out
    (:mod:`s2s.core.attention`), the last one for the query token alone.
    """

    def __init__(self, spec: ModelSpec, query_features: int, conditional: bool):
        super().__init__()
        d = spec.d_model
        self.tokens = nn.Linear(len(cv.HISTORY), d)
        self.query = nn.Linear(query_features, d)
        self.position = nn.Parameter(torch.zeros(spec.horizon + 1, d))
        nn.init.normal_(self.position, std=0.02)
        self.surface = nn.Embedding(len(cv.SURFACES), d) if conditional else None
        layer = nn.TransformerEncoderLayer(d, spec.heads, dim_feedforward=4 * d, dropout=0.0, batch_first=True,
                                           norm_first=True)
        # Holds the layers (and their state-dict names); they run through core.attention, not its forward.
        self.encoder = nn.TransformerEncoder(layer, spec.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)

    def forward(self, history_z: torch.Tensor, query_in: torch.Tensor, surface: torch.Tensor | None) -> torch.Tensor:
        """``history_z [B, H, 11]`` normalised, ``query_in [B, Q]`` → ``[B, d_model]``."""
        x = torch.cat([self.tokens(history_z), self.query(query_in).unsqueeze(1)], dim=1) + self.position
        if self.surface is not None:
            if surface is None:
                raise ValueError("this model is surface-conditioned: pass surface [B] (0 asphalt, 1 ice)")
            x = x + self.surface(surface.long()).unsqueeze(1)
        for layer in self.encoder.layers[:-1]:
            x = encoder_layer(layer, x)
        return self.norm(last_token_layer(self.encoder.layers[-1], x))


class TransformerDynamics(DynamicsModel):
    """``trans`` (and ``trans-c`` when conditional): predicts the normalised delta from the query token."""

    def __init__(self, spec: ModelSpec, conditional: bool = False):
        super().__init__(spec)
        self.conditional = conditional
        self.body = HistoryEncoder(spec, query_features=len(cv.ACTION), conditional=conditional)
        self.out = nn.Linear(spec.d_model, len(cv.DELTA))

    def forward(self, history, action, surface=None):
        z = self.out(self.body(self.normalized_history(history), action, surface))
        return self.denormalized_delta(z)


class ResidualDynamics(DynamicsModel):
    """``ddm-re-c``: the DDM's prediction plus a transformer residual conditioned on history and surface.

    The residual's query is the base prediction (normalised) and the action, as in DyTR; its output head
    starts at zero, so training starts from the physics model.
    """

    conditional = True
    BASE = DeepDynamics  # the module of its base family (families: Family.base; models checks they agree)

    def __init__(self, spec: ModelSpec):
        super().__init__(spec)
        self.base = self.BASE(spec)
        self.body = HistoryEncoder(spec, query_features=len(cv.DELTA) + len(cv.ACTION), conditional=True)
        self.out = nn.Linear(spec.d_model, len(cv.DELTA))
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def set_statistics(self, history_rows: torch.Tensor, deltas: torch.Tensor) -> None:
        super().set_statistics(history_rows, deltas)
        self.base.set_statistics(history_rows, deltas)

    def forward(self, history, action, surface=None):
        base = self.base(history, action)
        query = torch.cat([self.normalized_delta(base), action], dim=-1)
        residual = self.out(self.body(self.normalized_history(history), query, surface))
        return base + residual * self.delta_std
