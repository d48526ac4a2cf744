"""Small dynamics models for env and train tests: exact and cheap, or published like a distilled one."""

from __future__ import annotations

from dataclasses import asdict

import torch

from s2s.core.artifacts import DynamicsMeta, PolicyMeta
from s2s.core.dynamics.base import DynamicsModel, ModelSpec, current_velocity, delta_from_motion
from s2s.core.dynamics.models import make_model, save_model
from s2s.core.policy.bundle import save_policy
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.tracking.observation import ObservationSpec
from s2s.core.registry import Registry, Version


class Kinematic(DynamicsModel):
    """A point car: τ accelerates at 4 m/s² per unit, δ turns at ``speed·δ/4`` rad/s; no slip.

    ``nan_rows`` makes those rows return NaN (a broken model), to test fault handling.
    """

    conditional = True  # accepts σ; on ice (1) the same command turns half as much

    def __init__(self, nan_rows: list[int] | None = None):
        super().__init__(ModelSpec("bicycle"))
        self.nan_rows = nan_rows or []

    def forward(self, history, action, surface=None):
        vx, _, _ = current_velocity(history)
        grip = 1.0 if surface is None else 1.0 - 0.5 * surface.float()
        v1 = (vx + 4.0 * action[:, 0] * self.spec.dt).clamp_min(0.0)
        w = 0.5 * (vx + v1) * action[:, 1] / 4.0 * grip
        dyaw = w * self.spec.dt
        dist = 0.5 * (vx + v1) * self.spec.dt
        dx, dy = dist * torch.cos(dyaw / 2), dist * torch.sin(dyaw / 2)
        delta = delta_from_motion(dx, dy, dyaw, v1, torch.zeros_like(v1), w, history)
        if self.nan_rows:
            delta[self.nan_rows] = float("nan")
        return delta


def publish_model(registry: Registry, family: str = "bicycle", name: str | None = None,
                  parents: tuple[Version, ...] = (), lively: bool = False) -> Version:
    """An untrained model of ``family`` with unit statistics, published as kind ``dynamics`` (``parents``: the
    dataset it stands for having been distilled from). ``lively``: every weight perturbed, so that no part
    (a zero-initialised head, a residual, the surface embedding) is silent, for export checks."""
    torch.manual_seed(0)
    model = make_model(ModelSpec(family, hidden=16, d_model=16, heads=2, layers=1))
    if lively:
        with torch.no_grad():
            for parameter in model.parameters():
                parameter.add_(0.2 * torch.randn_like(parameter))
    conditional = model.conditional
    with registry.publish(name or f"dyn-{family}", "dynamics", config={"model": family, "test": True},
                          parents=list(parents)) as out:
        save_model(model, out.path)
        out.metadata.update(asdict(DynamicsMeta(family=family, conditional=conditional, horizon=12, dt=0.1)))
    return out.version


def publish_policy(registry: Registry, dynamics: Version, name: str = "policy-test",
                   observation: ObservationSpec = ObservationSpec(), lively: bool = False) -> Version:
    """An untrained policy bundle on ``dynamics``, published as kind ``policy``. ``lively``: weights and
    observation statistics drawn so that actions span [-1, 1], under a steering envelope (for checks that
    an untrained policy's near-zero actions would pass trivially)."""
    torch.manual_seed(0)
    net = ActorCritic(PolicySpec(observation.ego_dim))
    extra = {}
    if lively:
        with torch.no_grad():
            net.actor.weight.normal_(0.0, 0.5)
            net.ego_norm.mean.normal_(0.0, 2.0)
            net.ego_norm.var.uniform_(0.5, 20.0)
            net.waypoint_norm.var.uniform_(1.0, 30.0)
        extra = {"steering": SteeringEnvelope(lateral_g=0.5).to_dict()}
    family, schedule = dynamics.metadata.get("family", "bicycle"), "asphalt"
    with registry.publish(name, "policy", config={"test": True}, parents=[dynamics]) as out:
        save_policy(out.path, net, observation, 0.1, {"dynamics": dynamics.ref, "family": family,
                                                      "surface_schedule": schedule, **extra})
        out.metadata.update(asdict(PolicyMeta(family=family, surface_schedule=schedule, obs=observation.kind,
                                              oracle_label=observation.oracle_label, dynamics=dynamics.ref,
                                              last_action=observation.last_action, train_seed=0)))
    return out.version
