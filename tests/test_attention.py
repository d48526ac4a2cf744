"""The written-out encoder layers compute what ``nn.TransformerEncoderLayer`` computes: the same outputs
and the same weight gradients, for the policy's and the dynamics models' layer shapes."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from s2s.core.attention import encoder_layer, last_token_layer
from s2s.core.policy.network import ActorCritic, PolicySpec

# (d_model, heads, feed-forward, activation): the policy's waypoint encoder, the dynamics models' layers
SHAPES = [(32, 2, 64, "gelu"), (64, 4, 256, "relu")]


def _layer(d: int, heads: int, ff: int, activation: str, **overrides) -> nn.TransformerEncoderLayer:
    settings = dict(dropout=0.0, activation=activation, batch_first=True, norm_first=True) | overrides
    return nn.TransformerEncoderLayer(d, heads, ff, **settings)


def _gradients(module: nn.Module, output: torch.Tensor) -> list[torch.Tensor]:
    module.zero_grad()
    output.square().sum().backward()
    return [p.grad.clone() for p in module.parameters()]


@pytest.mark.parametrize("shape", SHAPES)
def test_encoder_layer_trains_as_the_module(shape: tuple) -> None:
    torch.manual_seed(0)
    layer = _layer(*shape).train()
    x = torch.randn(48, 10, shape[0])
    expected = layer(x)
    want = _gradients(layer, expected)
    got = encoder_layer(layer, x)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    for g, w in zip(_gradients(layer, got), want):
        torch.testing.assert_close(g, w, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("shape", SHAPES)
def test_last_token_layer_is_the_modules_last_token(shape: tuple) -> None:
    torch.manual_seed(1)
    layer = _layer(*shape).eval()
    x = torch.randn(48, 13, shape[0])
    with torch.no_grad():  # the module's fused inference path
        torch.testing.assert_close(last_token_layer(layer, x), layer(x)[:, -1], atol=1e-5, rtol=1e-5)


def test_the_policy_routes_waypoints_as_torchs_encoder_does() -> None:
    torch.manual_seed(2)
    net = ActorCritic(PolicySpec(ego_dim=7))
    ego, waypoints = torch.randn(64, 7), torch.randn(64, 10, 4)
    tokens = net.project(net.waypoint_norm(waypoints)) + net.positions
    route = net.encoder(tokens).mean(dim=1)
    expected = net.backbone(torch.cat([net.ego(net.ego_norm(ego)), route], dim=-1))
    torch.testing.assert_close(net.features(ego, waypoints), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("overrides", [dict(dropout=0.1), dict(norm_first=False), dict(batch_first=False),
                                       dict(bias=False)])
def test_a_layer_it_would_compute_differently_is_refused(overrides: dict) -> None:
    layer = _layer(32, 2, 64, "gelu", **overrides)
    with pytest.raises(ValueError, match="attention"):
        encoder_layer(layer, torch.randn(2, 10, 32))
