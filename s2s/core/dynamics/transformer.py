"""The sequence families: a transformer over history tokens (AnyCar-style), its surface-conditioned
variant, and a DDM with a surface-conditioned transformer residual (DyTR-style)."""

from __future__ import annotations

import torch
from torch import nn

from s2s.core import conventions as cv
from s2s.core.dynamics.base import DynamicsModel, ModelSpec
from s2s.core.dynamics.physics import DeepDynamics


class HistoryEncoder(nn.Module):
    """History tokens plus one query token, through a transformer encoder; returns the query's output.

    Each history row becomes a token (Linear + learned position); the query token is built by the caller
    (from the current action, or the base prediction and action). A surface embedding, when given, is added
    to every token — the conditioning of the ``-c`` families.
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
            x = layer(x)
        return self.norm(_query_only(self.encoder.layers[-1], x))


def _query_only(layer: nn.TransformerEncoderLayer, x: torch.Tensor) -> torch.Tensor:
    """The last (pre-norm) layer for the query token alone, ``[B, T, d]`` → ``[B, d]``.

    Its attention still reads every token, but nothing downstream needs the other tokens' outputs, so their
    projections and feed-forward pass are skipped: the same result with about H times less work in that
    layer (the env calls the model once per step for thousands of cars).
    """
    h = layer.norm1(x)
    y = x[:, -1] + layer.dropout1(_last_token_attention(layer.self_attn, h))
    return y + layer.dropout2(layer.linear2(layer.dropout(layer.activation(layer.linear1(layer.norm2(y))))))


def _last_token_attention(attn: nn.MultiheadAttention, h: torch.Tensor) -> torch.Tensor:
    """``attn(h[:, -1:], h, h)`` for ``h [B, T, d]``, as ``[B, d]``: the last token's query over every token.

    Written out with ``attn``'s own weights (no dropout: the encoders here have none) because torch's
    attention kernels spend most of their time reordering ``[B, T, heads, d / heads]`` tensors and launching
    a kernel sized for long sequences, for one query over a dozen keys; here the scores are a product and a
    sum over each head's features, in place in the key tensor's layout.
    """
    batch, tokens, d = h.shape
    heads = attn.num_heads
    width = d // heads
    weight, bias = attn.in_proj_weight, attn.in_proj_bias
    query = nn.functional.linear(h[:, -1], weight[:d], bias[:d]) * width**-0.5  # [B, d]
    key, value = nn.functional.linear(h, weight[d:], bias[d:]).view(batch, tokens, 2, heads, width).unbind(2)
    scores = (key * query.view(batch, 1, heads, width)).sum(-1)  # [B, T, heads]
    mixed = (scores.softmax(dim=1).unsqueeze(-1) * value).sum(1)  # [B, heads, width]
    return attn.out_proj(mixed.reshape(batch, d))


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

    def __init__(self, spec: ModelSpec):
        super().__init__(spec)
        self.base = DeepDynamics(spec)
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
