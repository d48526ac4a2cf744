"""A policy bundle on disk: everything a deployment needs to run the policy, and nothing of training.

    policy.pt    state dict of the unwrapped :class:`ActorCritic` (weights + observation statistics)
    policy.json  {"format", "network": PolicySpec, "observation": ObservationSpec + layouts,
                  "action": conventions.ACTION, "dt", "dynamics": ref, "env": the training env's rules,
                  "steering": tracking.actuation.SteeringEnvelope (absent: full lock at every speed)}
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from s2s.core.artifacts import POLICY
from s2s.core import strict_json
from s2s.core import conventions as cv
from s2s.core.errors import S2SError
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.tracking.observation import ObservationSpec

FORMAT = "s2s.policy-bundle/1"


class PolicyError(S2SError):
    """A policy bundle that cannot be loaded."""


@dataclass(frozen=True)
class Policy:
    """A loaded bundle: the network (eval mode), its observation and its control period."""

    net: ActorCritic
    observation: ObservationSpec
    dt: float
    info: dict[str, Any]


def save_policy(folder: Path, net: ActorCritic, observation: ObservationSpec, dt: float,
                extra: dict[str, Any]) -> None:
    torch.save({k: v.detach().cpu() for k, v in net.state_dict().items()}, folder / POLICY.weights)
    spec = {"format": FORMAT, "network": net.spec.to_dict(), "observation": observation.to_dict(),
            "action": cv.ACTION.as_dict(), "dt": dt, **extra}
    (folder / POLICY.spec).write_text(strict_json.dumps(spec, sort_keys=True))


def load_policy(folder: Path, device: str | torch.device = "cpu", source: str = "") -> Policy:
    """The bundle in ``folder`` on ``device``; ``source`` (its ref) names it in errors."""
    try:
        spec = json.loads((folder / POLICY.spec).read_text())
        if spec.get("format") != FORMAT:
            raise ValueError(f"format {spec.get('format')!r}; this s2s reads {FORMAT}")
        observation = ObservationSpec.from_dict(spec["observation"])
        SteeringEnvelope.from_bundle(spec)  # refused here, not at the first step of a deployment
        net = ActorCritic(PolicySpec(**spec["network"]))
        net.load_state_dict(torch.load(folder / POLICY.weights, map_location="cpu", weights_only=True))
    except Exception as err:  # noqa: BLE001 — a damaged bundle fails in json, torch or the module
        reason = str(err).split(". ")[0][:160]  # torch's messages run to paragraphs
        raise PolicyError(f"policy {source or folder}: cannot be loaded ({type(err).__name__}: {reason})") from None
    return Policy(net.to(device).eval(), observation, float(spec["dt"]), spec)
