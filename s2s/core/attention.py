"""Pre-norm transformer encoder layers over short token sequences, written out with the layer's own weights.

The dynamics models attend over 13 tokens and the policy over 10, for thousands of rows at once. torch's
``nn.TransformerEncoderLayer`` routes that through ``nn.MultiheadAttention``, which reorders its packed
projection into sequence-first ``[3, T, B, d]`` tensors (and in the backward pass fills a zeroed copy of
that tensor for each of q, k and v) and calls an attention kernel sized for long sequences. Here the
projection stays batch-first and the heads are views of it; per row the arithmetic is the same, so the
result equals the module's within float rounding (tests/test_attention.py), the state dict is the module's,
and one policy layer's forward and backward ran 1.5× faster (docs/train.md, "Throughput").

Both functions take an ``nn.TransformerEncoderLayer`` built with ``norm_first=True``, ``batch_first=True`` and
dropout 0, as every layer in s2s is; anything else is refused rather than computed differently.
"""

from __future__ import annotations

import torch
from torch import nn


def encoder_layer(layer: nn.TransformerEncoderLayer, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` for ``x [B, T, d]`` → ``[B, T, d]`` (every token attends to every token)."""
    _check(layer)
    batch, tokens, d = x.shape
    query, key, value = _heads(layer.self_attn, layer.norm1(x)).unbind(0)  # each [B, heads, T, width]
    scores = query @ key.transpose(-1, -2) * query.shape[-1] ** -0.5  # [B, heads, T, T]
    mixed = (scores.softmax(dim=-1) @ value).transpose(1, 2).reshape(batch, tokens, d)
    y = x + layer.self_attn.out_proj(mixed)
    return y + _feed_forward(layer, y)


def last_token_layer(layer: nn.TransformerEncoderLayer, x: torch.Tensor) -> torch.Tensor:
    """The last token's output of ``layer(x)`` alone, ``x [B, T, d]`` → ``[B, d]``.

    Its attention still reads every token, but nothing downstream needs the other tokens' outputs, so their
    queries and feed-forward pass are skipped: the same result with about T times less work in that layer
    (the env calls the dynamics model once per step for thousands of cars)."""
    _check(layer)
    batch, tokens, d = x.shape
    attn = layer.self_attn
    width = d // attn.num_heads
    h = layer.norm1(x)
    weight, bias = attn.in_proj_weight, attn.in_proj_bias
    query = nn.functional.linear(h[:, -1], weight[:d], bias[:d]) * width**-0.5  # [B, d]
    key, value = nn.functional.linear(h, weight[d:], bias[d:]).view(batch, tokens, 2, attn.num_heads, width).unbind(2)
    # One query: each head's scores are a product and a sum over its features, in the key's own layout.
    scores = (key * query.view(batch, 1, attn.num_heads, width)).sum(-1)  # [B, T, heads]
    mixed = (scores.softmax(dim=1).unsqueeze(-1) * value).sum(1)  # [B, heads, width]
    y = x[:, -1] + attn.out_proj(mixed.reshape(batch, d))
    return y + _feed_forward(layer, y)


def _heads(attn: nn.MultiheadAttention, h: torch.Tensor) -> torch.Tensor:
    """The packed q, k, v projection of ``h [B, T, d]`` as a view ``[3, B, heads, T, d / heads]``."""
    batch, tokens, d = h.shape
    packed = nn.functional.linear(h, attn.in_proj_weight, attn.in_proj_bias)
    return packed.view(batch, tokens, 3, attn.num_heads, d // attn.num_heads).permute(2, 0, 3, 1, 4)


def _feed_forward(layer: nn.TransformerEncoderLayer, y: torch.Tensor) -> torch.Tensor:
    """The layer's pre-norm feed-forward branch, ``[..., d]`` → ``[..., d]`` (the residual is the caller's)."""
    return layer.linear2(layer.activation(layer.linear1(layer.norm2(y))))


def _check(layer: nn.TransformerEncoderLayer) -> None:
    attn = layer.self_attn
    if not (layer.norm_first and attn.batch_first and attn._qkv_same_embed_dim and attn.in_proj_bias is not None):
        raise ValueError("attention: expected a pre-norm, batch-first layer with a packed, biased projection")
    if layer.dropout.p or layer.dropout1.p or layer.dropout2.p or attn.dropout:
        raise ValueError("attention: the written-out layer has no dropout; build the layer with dropout=0.0")
