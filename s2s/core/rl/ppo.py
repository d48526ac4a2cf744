"""PPO over the learned-dynamics env with torchrl's pieces: a collector, GAE and ClipPPOLoss.

One iteration collects ``rollout_steps`` steps of every env row, computes advantages over the whole
``[N, T]`` batch, keeps the rows that drove a vehicle (``active``), and runs ``epochs`` passes of shuffled
minibatches. The observation statistics inside the policy are updated after each update, so the next
rollout and the next update see the same normalisation.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from s2s.core.config import Config, option
from s2s.core.policy.network import ActorCritic
from s2s.core.rl.env import OUTCOMES, LearnedDynamicsEnv

OBS_KEYS = ["ego", "waypoints"]
HIDDEN = "hidden"


@dataclass(frozen=True)
class PPOSettings(Config):
    """PPO hyper-parameters."""

    rollout_steps: int = option(32, "Steps of every env row per iteration (batch = rows × this).", ge=1)
    epochs: int = option(4, "Passes over each batch.", ge=1)
    minibatch: int = option(4096, "Samples per gradient step.", ge=1)
    lr: float = option(1e-3, "Adam learning rate (the start value of any schedule).", gt=0)
    lr_schedule: str = option("linear", "adaptive: rsl_rl's KL rule (see desired_kl); linear: down to 0 at the end "
                                          "of the step or time budget, whichever comes first; constant.",
                              choices=("adaptive", "linear", "constant"))
    desired_kl: float = option(0.01, "Adaptive schedule: ×1/1.5 when a minibatch's approximate KL exceeds twice "
                                     "this, ×1.5 when it is under half.", gt=0)
    gamma: float = option(0.99, "Discount.", gt=0, le=1)
    lmbda: float = option(0.95, "GAE λ.", ge=0, le=1)
    clip: float = option(0.2, "PPO ratio clip ε.", gt=0)
    entropy_coeff: float = option(1e-3, "Entropy bonus weight.", ge=0)
    critic_coeff: float = option(0.5, "Value loss weight.", ge=0)
    max_grad_norm: float = option(0.5, "Gradient-norm clip.", gt=0)
    checkpoint_every: int = option(10, "Write a resumable checkpoint every this many iterations.", ge=1)
    keep: str = option("best", "Weights the bundle gets: best — those after the iteration that ends the best "
                               "keep_window-iteration stretch of training success (late PPO iterations can lose "
                               "success as the policy's std collapses); last — the final ones.",
                       choices=("best", "last"))
    keep_window: int = option(10, "Iterations whose ended episodes are pooled when judging the training success "
                                  "rate for keep = best.", ge=1)
    share_trunk: bool = option(True, "Run the shared trunk once per minibatch for both losses (same gradients "
                                     "as running it for each; false only to measure the difference).")


@dataclass
class TrainingState:
    """What a checkpoint restores: weights, optimiser, counters, the curve and the random streams."""

    iteration: int = 0
    frames: int = 0
    agent_steps: int = 0
    wall_s: float = 0.0
    curve: list[dict] = field(default_factory=list)
    best_success: float = -1.0  # the best keep_window training success (pooled over episodes) so far …
    best_iteration: int = 0  # … the iteration that ended that stretch …
    best_weights: dict | None = None  # … and the network's state dict after it


class _Trunk(nn.Module):
    def __init__(self, net: ActorCritic):
        super().__init__()
        self.net = net

    def forward(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        return self.net.features(ego, waypoints)


class _ActorHead(_Trunk):
    def forward(self, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale, _ = self.net.heads(hidden)
        return loc, scale


class _ValueHead(_Trunk):
    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        return self.net.critic(hidden)


@dataclass(frozen=True)
class PolicyModules:
    """``net`` as torchrl modules. ``actor`` writes the shared trunk's output (``hidden``) on its way to the
    TanhNormal over [-1, 1]²; ``value`` is the whole critic (GAE); ``value_head`` reads ``hidden`` — in
    ClipPPOLoss the actor runs first on the same tensordict, so the trunk runs once per minibatch for
    both losses, with the same gradients as running it twice."""

    actor: ProbabilisticActor
    value: TensorDictSequential
    value_head: ValueOperator


def torchrl_modules(net: ActorCritic, env: LearnedDynamicsEnv) -> PolicyModules:
    trunk = TensorDictModule(_Trunk(net), in_keys=OBS_KEYS, out_keys=[HIDDEN])
    actor = ProbabilisticActor(
        TensorDictSequential(trunk, TensorDictModule(_ActorHead(net), in_keys=[HIDDEN], out_keys=["loc", "scale"])),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True)
    value_head = ValueOperator(_ValueHead(net), in_keys=[HIDDEN])
    return PolicyModules(actor, TensorDictSequential(trunk, value_head), value_head)


def train_ppo(env: LearnedDynamicsEnv, net: ActorCritic, settings: PPOSettings, total_steps: int,
              state: TrainingState, optimizer: torch.optim.Optimizer,
              save_checkpoint: Callable[[TrainingState], None] | None = None,
              on_iteration: Callable[[dict], None] | None = None, max_seconds: float = 0.0,
              stop: Callable[[], bool] | None = None) -> TrainingState:
    """Run PPO until ``state.frames`` reaches ``total_steps`` (or, if ``max_seconds`` > 0, its training time
    reaches that); returns the final state. ``stop()`` is asked after each iteration: when it says yes, the
    checkpoint is written and training returns early (iterations are never cut in half).

    ``frames`` counts env rows stepped (what a collector counts); ``agent_steps`` only the rows that drove
    a vehicle, the honest count of experience.
    """
    modules = torchrl_modules(net, env)
    batch = env.rows * settings.rollout_steps
    remaining = max(total_steps - state.frames, 0)
    if remaining == 0:
        return state
    collector = Collector(env, modules.actor, frames_per_batch=batch, total_frames=-(-remaining // batch) * batch,
                          device=env.device, track_traj_ids=False, auto_register_policy_transforms=False)
    gae = advantages(modules.value, settings)
    loss_fn = ppo_loss(modules, settings)
    try:
        started = time.monotonic()
        for data in collector:
            collect_s = time.monotonic() - started
            if settings.lr_schedule == "linear":
                _set_learning_rate(optimizer, settings.lr * (1.0 - _budget_used(state, total_steps, max_seconds)))
            row = _update(data, gae, loss_fn, net, optimizer, settings)
            state.iteration += 1
            state.frames += data.numel()
            state.agent_steps += row["agent_steps"]
            iteration_s = time.monotonic() - started
            state.wall_s += iteration_s
            row.update(_episode_stats(env.pop_finished()), iteration=state.iteration, frames=state.frames,
                       sps=data.numel() / iteration_s, collect_s=collect_s, update_s=iteration_s - collect_s,
                       wall_s=state.wall_s)
            state.curve.append(row)
            _track_best(state, net, settings.keep_window)
            if on_iteration:
                on_iteration(row)
            stopping = stop is not None and stop()
            if save_checkpoint and (stopping or state.iteration % settings.checkpoint_every == 0):
                save_checkpoint(state)
            if stopping or (max_seconds and state.wall_s >= max_seconds):
                break
            collector.update_policy_weights_()
            started = time.monotonic()
    finally:
        collector.shutdown()
    return state


def advantages(value: TensorDictModule, settings: PPOSettings) -> GAE:
    """GAE over a rollout ``[N, T]``: δ_t = r_t + γ·(1 − terminated_t)·V(s_{t+1}) − V(s_t), accumulated
    backwards with γλ and cut at every ``done`` — a truncated step still bootstraps from V(s_{t+1}), a
    terminated one does not.

    V(s_{t+1}) comes from a second pass over ``("next", …)``, not torchrl's single-pass ``shifted=True``:
    that path fits one truncation per row and window and marks the samples it displaces in a
    ``shifted_valid`` mask that ClipPPOLoss ignores — here every row whose scene ended inside the window
    lost its last sample (advantage 0; ``test_gae_matches_a_hand_worked_five_step_rollout``)."""
    # deactivate_vmap: the two passes run one after the other; vmap has no batching rule for the
    # waypoint encoder's attention on CPU and falls back to a slow per-sample loop.
    return GAE(gamma=settings.gamma, lmbda=settings.lmbda, value_network=value, shifted=False, deactivate_vmap=True)


def ppo_loss(modules: PolicyModules, settings: PPOSettings) -> ClipPPOLoss:
    critic = modules.value_head if settings.share_trunk else modules.value
    return ClipPPOLoss(modules.actor, critic, clip_epsilon=settings.clip,
                       entropy_coeff=settings.entropy_coeff, critic_coeff=settings.critic_coeff,
                       normalize_advantage=True, functional=False)


def _update(data, gae: GAE, loss_fn: ClipPPOLoss, net: ActorCritic, optimizer: torch.optim.Optimizer,  # noqa: ANN001
            settings: PPOSettings) -> dict:
    with torch.no_grad():
        gae(data)
    flat = data.reshape(-1)
    # Parked and padding rows drove nothing. The trunk output stored at collection time is stale: drop it,
    # so the loss can only use the one its own actor pass computes.
    flat = flat[flat["active"].squeeze(-1)].exclude(HIDDEN, ("next", HIDDEN))
    with _without_onednn():
        row = _minibatch_steps(flat, loss_fn, net, optimizer, settings)
    net.update_normalization(flat["ego"], flat["waypoints"])
    row["lr"] = optimizer.param_groups[0]["lr"]
    row["agent_steps"] = int(flat.shape[0])
    row["mean_reward"] = float(flat["next", "reward"].mean()) if flat.shape[0] else 0.0
    return row


def _minibatch_steps(flat, loss_fn: ClipPPOLoss, net: ActorCritic, optimizer: torch.optim.Optimizer,  # noqa: ANN001
                     settings: PPOSettings) -> dict[str, float]:
    """``epochs`` passes of shuffled minibatches over the active samples ``flat``; returns the losses and
    entropy averaged over the gradient steps."""
    totals = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0, "entropy": 0.0}
    batches = 0
    for _ in range(settings.epochs):
        for idx in torch.randperm(flat.shape[0], device=flat.device).split(settings.minibatch):
            losses = loss_fn(flat[idx])
            loss = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), settings.max_grad_norm)
            optimizer.step()
            if settings.lr_schedule == "adaptive":
                _adapt_learning_rate(optimizer, float(losses["kl_approx"]), settings.desired_kl)
            for k in totals:
                totals[k] += float(losses[k].detach())
            batches += 1
    return {k: v / max(batches, 1) for k, v in totals.items()}


@contextmanager
def _without_onednn() -> Iterator[None]:
    """CPU ops run on ATen's own kernels, not oneDNN's, while the update trains. oneDNN compiles and keeps
    a kernel for every input shape it meets, and the update's last minibatch has a new shape every
    iteration (the count of active samples varies): those small, long-lived allocations pinned freed
    tensor memory in the heap, and a training process grew without bound (docs/train.md, Memory).
    Set directly rather than through ``torch.backends.mkldnn.flags``, which also resets oneDNN's
    precision settings."""
    enabled = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = enabled


def _budget_used(state: TrainingState, total_steps: int, max_seconds: float) -> float:
    """Share of the training budget already spent (steps, or time when that runs out first), in [0, 1)."""
    used = state.frames / max(total_steps, 1)
    if max_seconds:
        used = max(used, state.wall_s / max_seconds)
    return min(used, 0.999)


def _set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


def _adapt_learning_rate(optimizer: torch.optim.Optimizer, kl: float, desired: float) -> None:
    """rsl_rl's KL-adaptive step size: keeps each update near the desired policy change."""
    for group in optimizer.param_groups:
        if kl > 2.0 * desired:
            group["lr"] = max(group["lr"] / 1.5, 1e-5)
        elif 0.0 < kl < 0.5 * desired:
            group["lr"] = min(group["lr"] * 1.5, 1e-2)


def over_episodes(rows: list[dict], key: str) -> float | None:
    """The mean of ``key`` over the episodes that ended in ``rows`` (each row's value weighted by its
    ``episodes``), None when none ended. Weighted, because episodes end in bursts when the worlds run in step
    (after a resume, every world starts at once): an iteration where 5 early failures ended must not count
    as much as one where 900 episodes did."""
    episodes = sum(row.get("episodes", 0) for row in rows)
    return sum(row[key] * row["episodes"] for row in rows if row.get("episodes")) / episodes if episodes else None


def _track_best(state: TrainingState, net: ActorCritic, window: int) -> None:
    """Remember the weights after the best ``window``-iteration stretch of training success (once the run
    has that many iterations: earlier means are too noisy to judge)."""
    score = over_episodes(state.curve[-window:], "success_rate")
    if len(state.curve) < window or score is None:
        return
    if score > state.best_success:
        state.best_success, state.best_iteration = score, state.iteration
        state.best_weights = {k: v.detach().clone() for k, v in net.state_dict().items()}


def _episode_stats(episodes: dict[str, torch.Tensor]) -> dict:
    if not episodes:
        return {"episodes": 0}
    stats = {"episodes": int(episodes["success"].numel()), "return": float(episodes["reward"].mean()),
             "cross_track_m": float(episodes["cross_track"].mean())}
    stats.update({f"{k}_rate": float(episodes[k].mean()) for k in OUTCOMES})
    return stats


def save_training(path: Path, net: ActorCritic, optimizer: torch.optim.Optimizer, state: TrainingState,
                  env: LearnedDynamicsEnv) -> None:
    """Write a checkpoint atomically (a kill mid-write leaves the previous one intact)."""
    tmp = path.with_suffix(".partial")
    tmp.unlink(missing_ok=True)  # whatever is there (a link someone planted included) is not written through
    torch.save({"net": net.state_dict(), "optimizer": optimizer.state_dict(), "state": state.__dict__,
                "env_generator": env.generator.get_state(), "torch_rng": torch.get_rng_state()}, tmp)
    tmp.replace(path)


def load_training(path: Path, net: ActorCritic, optimizer: torch.optim.Optimizer,
                  env: LearnedDynamicsEnv) -> TrainingState:
    """Resume from a checkpoint; it lives in a registry that may be someone else's, so it is read as
    tensors and plain containers only (``weights_only``: no pickled code runs)."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    net.load_state_dict(data["net"])
    optimizer.load_state_dict(data["optimizer"])
    env.generator.set_state(data["env_generator"])
    torch.set_rng_state(data["torch_rng"])
    return TrainingState(**data["state"])
