"""``s2s train``: PPO inside the batched learned-dynamics env, then a closed-loop evaluation on mini-val.

    s2s train                                        # newest dynamics model, newest train scenes
    s2s train --dynamics dyn-trans-c --surface-schedule mixed --oracle-label --steps 20000000
    s2s train --resume                               # continue the killed run with the same config

Published artifact (kind ``policy``, default name ``policy-<family>-<schedule>-<obs>[-oracle]``)::

    policy.pt       state dict of the unwrapped ActorCritic (weights + observation normalisation)
    policy.json     network sizes, observation layout, action layout, dt, dynamics ref, env rules
    training.json   the training curve: one row per PPO iteration (SPS, return, outcome rates, losses)

Metrics: steps, agent steps, wall time, SPS, the last iterations' success rate, and which iteration's weights
the bundle holds (``ppo.keep``: by default those after the best stretch of training success). The CLI then runs
``s2s evaluate`` on mini-val, an ``evaluation`` artifact whose parent is the policy (stages meet only
through artifacts).
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass

import torch

from s2s.core.artifacts import POLICY, DynamicsMeta, PolicyMeta
from s2s.core import strict_json
from s2s.core.config import NO_TIME_LIMIT, Config, option
from s2s.core.dynamics.families import CONDITIONAL
from s2s.core.dynamics.models import load_model
from s2s.core.errors import ConfigError, Interrupted
from s2s.core.policy.bundle import load_policy, save_policy
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.progress import Progress
from s2s.core.registry import Registry, Version
from s2s.core.registry.manifest import canonical_json
from s2s.core.registry.refs import check_name
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import EnvSettings, LearnedDynamicsEnv
from s2s.core.rl.ppo import PPOSettings, TrainingState, load_training, over_episodes, save_training, train_ppo
from s2s.core.rl.surface import SurfaceSchedule
from s2s.core.runtime import check_device, resolve_device, seed_everything
from s2s.core.scenes.artifact import load_scene_artifact, scene_set
from s2s.core.signals import deferred_stop
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.tracking.observation import OBSERVATIONS, ObservationSpec
from s2s.core.policy.naming import policy_name

CHECKPOINT_FILE = "checkpoint.pt"
CURVE_TAIL = 5  # iterations averaged for the final success rate in the metrics


@dataclass(frozen=True)
class PolicySizes(Config):
    """Widths of the actor–critic (paper §Policy Architecture)."""

    d_model: int = option(32, "Waypoint-encoder width.", ge=4)
    heads: int = option(2, "Attention heads in the waypoint encoder.", ge=1)
    layers: int = option(1, "Transformer encoder layers.", ge=1)
    ego_hidden: int = option(64, "Ego MLP width.", ge=4)
    backbone: int = option(128, "Shared backbone width.", ge=4)


@dataclass(frozen=True)
class TrainConfig(Config):
    """What to train, in which env, for how long."""

    dynamics: str = option("", "Dynamics model ref; empty = the newest (surface-conditional for mixed).")
    scenes: str = option("", "Training scenes ref; empty = the newest train set, generated if none exists.")
    train_scenes: int = option(1000, "Scenes generated when no train set exists yet.", ge=1)
    surface_schedule: str = option("asphalt", "Surface during training: asphalt, or mixed (random asphalt ↔ "
                                              "ice switches; needs a conditional model).",
                                   choices=("asphalt", "mixed"))
    obs: str = option("full", "Ego observation: full (vx, vy, yaw rate) or speed.", choices=OBSERVATIONS)
    oracle_label: bool = option(False, "Give the policy the true surface label.")
    last_action: bool = option(True, "Give the policy its previous command (τ, δ): the rate-limited "
                                     "steering's state, which the learned dynamics see too.")
    waypoints: int = option(10, "Reference waypoints K in the observation.", ge=1)
    steps: int = option(6_000_000, "Env row-steps to train for (a collector's frames).", ge=1)
    max_minutes: float = option(NO_TIME_LIMIT, "Also stop once PPO has run this long (0 = no time limit).",
                                ge=0)
    ice_start: float = option(0.3, "Mixed schedule: chance an episode starts on ice.", ge=0, le=1)
    mean_asphalt_s: float = option(4.0, "Mixed schedule: mean stay on asphalt, s.", gt=0)
    mean_ice_s: float = option(3.0, "Mixed schedule: mean stay on ice, s.", gt=0)
    evaluate: bool = option(True, "`s2s train` then evaluates the policy on mini-val (`s2s evaluate`).")
    name: str = option("", "Policy name; empty = policy-<family>-<schedule>-<obs>[-oracle].")
    init: str = option("", "Start from this policy's weights and observation statistics (a ref) instead of a "
                           "fresh network: a fine-tuning or curriculum stage. Its observation and network "
                           "sizes must be this run's; it becomes a parent.")
    env: EnvSettings = option(default_factory=EnvSettings, doc="Env size and rules.")
    ppo: PPOSettings = option(default_factory=PPOSettings, doc="PPO hyper-parameters.")
    policy: PolicySizes = option(default_factory=PolicySizes, doc="Network sizes.")
    seed: int = option(0, "Seed of the env, the initialisation and PPO's sampling.", ge=0)
    device: str = option("auto", "auto, cpu, cuda, cuda:N.")
    threads: int = option(0, "torch CPU threads (0 = torch's default).", ge=0)

    def validate(self) -> None:
        self.check_with(device=check_device, name=lambda v: v and check_name(v))
        if self.policy.d_model % self.policy.heads:
            raise ConfigError(f"TrainConfig.policy.heads = {self.policy.heads}: must divide d_model "
                              f"({self.policy.d_model})")

    @property
    def observation(self) -> ObservationSpec:
        return ObservationSpec(self.obs, self.waypoints, self.oracle_label, self.last_action)

    @property
    def schedule(self) -> SurfaceSchedule:
        return SurfaceSchedule(self.surface_schedule, self.ice_start, self.mean_asphalt_s, self.mean_ice_s)


def run(cfg: TrainConfig, registry: Registry, show_progress: bool = True, resume: bool = False) -> Version:
    seed_everything(cfg.seed)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    # 1. Inputs: the dynamics model and the training scenes.
    if cfg.name:
        registry.check_publishable(cfg.name, "policy")  # before even looking for the inputs
    dynamics = _dynamics(registry, cfg)
    name = registry.check_publishable(_policy_name(cfg, dynamics), "policy")
    model = load_model(dynamics.root, device)
    scenes = registry.get(cfg.scenes, kind="scenes") if cfg.scenes else \
        scene_set(registry, "train", cfg.train_scenes, cfg.seed)
    bank = SceneBank.from_scenes(load_scene_artifact(scenes), device)
    # 2. The env, the network and — with --resume — the last checkpoint of this very run.
    env = LearnedDynamicsEnv(model, bank, cfg.env, cfg.observation, cfg.schedule, device=device, seed=cfg.seed)
    net = ActorCritic(PolicySpec(cfg.observation.ego_dim, cfg.waypoints, d_model=cfg.policy.d_model,
                                 heads=cfg.policy.heads, layers=cfg.policy.layers,
                                 ego_hidden=cfg.policy.ego_hidden, backbone=cfg.policy.backbone)).to(device)
    init = _warm_start(registry, cfg, net)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.ppo.lr)
    run_key = _run_key(cfg, dynamics, scenes, init)
    checkpoint = registry.run_file(run_key, CHECKPOINT_FILE)
    state = TrainingState()
    if resume and checkpoint.is_file():
        state = load_training(checkpoint, net, optimizer, env)
        print(f"train: resuming from the checkpoint at iteration {state.iteration} ({state.frames:,} steps)",
              file=sys.stderr, flush=True)
    # 3. PPO.
    progress = Progress(f"train {model.spec.family}", cfg.steps, "steps", enabled=show_progress, done=state.frames)
    try:
        with deferred_stop() as stop, progress.running():  # SIGINT / SIGTERM: finish the iteration, checkpoint
            state = train_ppo(env, net, cfg.ppo, cfg.steps, state, optimizer,
                              save_checkpoint=lambda s: save_training(checkpoint, net, optimizer, s, env),
                              on_iteration=lambda row: progress.advance(row["frames"] - progress.done, _note(row)),
                              max_seconds=60 * cfg.max_minutes, stop=lambda: stop.requested)
    except BaseException:
        if not checkpoint.exists():  # nothing to resume from: leave no empty run folder behind
            registry.finish_run(run_key)
        raise
    if stop.requested:
        raise Interrupted(f"train stopped by {stop.signal_name} at iteration {state.iteration} ({state.frames:,} "
                          f"of {cfg.steps:,} steps); checkpoint written: run the same command with --resume")
    # 4. The bundle (the CLI then evaluates it on mini-val, see `evaluate`).
    kept = _keep(cfg, net, state)
    parents = [dynamics, scenes, *([init] if init else [])]
    version = _publish(registry, name, cfg, net.cpu(), state, dynamics, parents, bank.dt, kept, env.envelope)
    registry.finish_run(run_key)
    return version


def _dynamics(registry: Registry, cfg: TrainConfig) -> Version:
    mixed = cfg.surface_schedule == "mixed"
    need = f"surface-conditional dynamics model ({', '.join(CONDITIONAL)})" if mixed else "dynamics model"
    version = registry.input(cfg.dynamics, "dynamics", f"{need}; run `s2s distill` first or pass --dynamics",
                             where=lambda v: v.metadata.get("conditional") or not mixed)
    meta = DynamicsMeta.of(version)
    if mixed and not meta.conditional:
        raise ConfigError(f"--surface-schedule mixed needs a {need}; {version.ref} is {meta.family}, which "
                          f"ignores the label")
    return version


def _warm_start(registry: Registry, cfg: TrainConfig, net: ActorCritic) -> Version | None:
    """With ``cfg.init``, load that policy's weights into ``net`` (refused unless it is the same network over
    the same observation) and return its version."""
    if not cfg.init:
        return None
    version = registry.get(cfg.init, kind="policy")
    start = load_policy(version.root, "cpu", version.ref)
    if start.net.spec != net.spec or start.observation != cfg.observation:
        raise ConfigError(f"--set init={cfg.init}: {version.ref} has network {start.net.spec.to_dict()} over "
                          f"observation {start.observation.to_dict()}; this run needs {net.spec.to_dict()} over "
                          f"{cfg.observation.to_dict()}")
    net.load_state_dict(start.net.state_dict())
    return version


def _run_key(cfg: TrainConfig, dynamics: Version, scenes: Version, init: Version | None) -> str:
    """Same config and inputs → same key, so ``--resume`` finds the checkpoint of the run it continues."""
    import hashlib

    identity = {"config": cfg.replace(device="auto", threads=0).to_dict(), "dynamics": dynamics.digest,
                "scenes": scenes.digest, **({"init": init.digest} if init else {})}
    return "train-" + hashlib.sha256(canonical_json(identity)).hexdigest()[:16]


def _note(row: dict) -> str:
    if not row.get("episodes"):
        return ""
    return f"return {row['return']:+.3f}  success {100 * row['success_rate']:.1f}%"


def _keep(cfg: TrainConfig, net: ActorCritic, state: TrainingState) -> dict:
    """Load the weights ``cfg.ppo.keep`` asks for into ``net``; metrics saying which they are."""
    if cfg.ppo.keep == "best" and state.best_weights is not None:
        net.load_state_dict(state.best_weights)
        return {"kept_iteration": state.best_iteration, "kept_success_rate": state.best_success}
    return {"kept_iteration": state.iteration, "kept_success_rate": None}


def _policy_name(cfg: TrainConfig, dynamics: Version) -> str:
    return cfg.name or policy_name(DynamicsMeta.of(dynamics).family, cfg.surface_schedule, cfg.obs,
                                   cfg.oracle_label, cfg.last_action)


def _publish(registry: Registry, name: str, cfg: TrainConfig, net: ActorCritic, state: TrainingState,
             dynamics: Version, parents: list[Version], dt: float, kept: dict, envelope: SteeringEnvelope) -> Version:
    family = DynamicsMeta.of(dynamics).family
    tail = state.curve[-CURVE_TAIL:]
    metrics = {"steps": state.frames, "agent_steps": state.agent_steps, "iterations": state.iteration,
               "train_minutes": round(state.wall_s / 60, 2), "sps": state.frames / max(state.wall_s, 1e-9),
               "agent_sps": state.agent_steps / max(state.wall_s, 1e-9),
               "final_success_rate": over_episodes(tail, "success_rate") or 0.0,
               "final_return": over_episodes(tail, "return") or 0.0, **kept}
    with registry.publish(name, "policy", config=cfg.to_dict(), parents=parents, metrics=metrics) as out:
        save_policy(out.path, net, cfg.observation, dt, {
            "dynamics": dynamics.ref, "family": family, "surface_schedule": cfg.surface_schedule,
            "env": cfg.env.to_dict(), "steering": envelope.to_dict()})
        (out.path / POLICY.training).write_text(strict_json.dumps({"curve": state.curve}))
        out.metadata.update(asdict(PolicyMeta(
            family=family, surface_schedule=cfg.surface_schedule, obs=cfg.obs, oracle_label=cfg.oracle_label,
            last_action=cfg.last_action, train_seed=cfg.seed, dynamics=dynamics.ref)))
    assert out.version is not None
    return out.version
