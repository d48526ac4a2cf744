"""Actor–critic of the paper's §Policy Architecture.

    ego [N, E] ──norm── MLP ───────────────────────────────┐
    waypoints [N, K, 4] ──norm── Linear + learned positions ── Transformer encoder ── mean pool ──┤
                                                          concat ── backbone ── actor: loc, log σ (per state)
                                                                              └─ critic: value
Observation normalisation (running mean / variance) is part of the module, so a saved bundle carries it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from s2s.core.attention import encoder_layer

LOG_STD_RANGE = (-5.0, 0.5)  # bounded pre-tanh scale: TanhNormal misbehaves when it saturates
INITIAL_LOG_STD = -1.0  # σ ≈ 0.37 before tanh: exploratory without slamming the limits


@dataclass(frozen=True)
class PolicySpec:
    """Sizes that rebuild a policy."""

    ego_dim: int
    waypoints: int = 10
    waypoint_dim: int = 4
    d_model: int = 32
    heads: int = 2
    layers: int = 1
    ego_hidden: int = 64
    backbone: int = 128

    def to_dict(self) -> dict:
        return asdict(self)


class RunningNorm(nn.Module):
    """Per-feature running mean and variance over everything seen by :meth:`update` (parallel Welford).
    ``forward`` standardises and clips to ±10; the statistics are buffers, saved with the weights."""

    def __init__(self, features: int, clip: float = 10.0):
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("var", torch.ones(features))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(self.mean.dtype)
        n = x.shape[0]
        if n == 0:
            return
        mean, var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = mean - self.mean
        self.mean += delta * (n / total).to(self.mean.dtype)
        m2 = self.var * self.count.to(self.var.dtype) + var * n + delta**2 * (self.count * n / total).to(self.var.dtype)
        self.var.copy_(m2 / total.to(self.var.dtype))
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / (self.var + 1e-8).sqrt()).clamp(-self.clip, self.clip)


class ActorCritic(nn.Module):
    """``forward(ego [N, E], waypoints [N, K, 4]) → (loc [N, 2], scale [N, 2], value [N, 1])``.

    ``loc`` and ``scale`` parameterise the pre-tanh Gaussian of the action (conventions.ACTION after tanh).
    """

    def __init__(self, spec: PolicySpec):
        super().__init__()
        self.spec = spec
        self.ego_norm, self.waypoint_norm = RunningNorm(spec.ego_dim), RunningNorm(spec.waypoint_dim)
        self.ego = nn.Sequential(nn.Linear(spec.ego_dim, spec.ego_hidden), nn.ELU(),
                                 nn.Linear(spec.ego_hidden, spec.ego_hidden), nn.ELU())
        self.project = nn.Linear(spec.waypoint_dim, spec.d_model)
        self.positions = nn.Parameter(torch.randn(spec.waypoints, spec.d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(spec.d_model, spec.heads, 2 * spec.d_model, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        # Holds the layers (and their state-dict names); they run through core.attention, not its forward.
        self.encoder = nn.TransformerEncoder(layer, spec.layers, enable_nested_tensor=False)
        self.backbone = nn.Sequential(nn.Linear(spec.ego_hidden + spec.d_model, spec.backbone), nn.ELU())
        self.actor = nn.Linear(spec.backbone, 4)
        self.critic = nn.Linear(spec.backbone, 1)
        nn.init.orthogonal_(self.actor.weight, 0.01)  # near-zero initial actions: start by coasting straight
        nn.init.zeros_(self.actor.bias)
        self.actor.bias.data[2:] = INITIAL_LOG_STD
        nn.init.orthogonal_(self.critic.weight, 1.0)

    def features(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        """The shared backbone representation ``[..., backbone]`` (any leading batch dimensions)."""
        lead = ego.shape[:-1]
        tokens = self.project(self.waypoint_norm(waypoints.reshape(-1, *waypoints.shape[-2:]))) + self.positions
        for layer in self.encoder.layers:
            tokens = encoder_layer(layer, tokens)
        route = tokens.mean(dim=1)
        ego = self.ego(self.ego_norm(ego.reshape(-1, ego.shape[-1])))
        return self.backbone(torch.cat([ego, route], dim=-1)).reshape(*lead, -1)

    def heads(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        loc, log_std = self.actor(features).chunk(2, dim=-1)
        return loc, log_std.clamp(*LOG_STD_RANGE).exp(), self.critic(features)

    def forward(self, ego: torch.Tensor, waypoints: torch.Tensor):
        return self.heads(self.features(ego, waypoints))

    @torch.no_grad()
    def act(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        """Deterministic action ``[N, 2]`` in [-1, 1]: tanh of the Gaussian's mean (deployment)."""
        loc, _, _ = self(ego, waypoints)
        return torch.tanh(loc)

    def update_normalization(self, ego: torch.Tensor, waypoints: torch.Tensor) -> None:
        self.ego_norm.update(ego)
        self.waypoint_norm.update(waypoints)
