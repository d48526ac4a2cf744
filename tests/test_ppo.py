"""PPO plumbing: the shared-trunk loss equals the two-pass loss; GAE and the clipped objective match
hand-worked values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import EnvSettings, LearnedDynamicsEnv
from s2s.core.rl.ppo import HIDDEN, PPOSettings, advantages, ppo_loss, torchrl_modules
from s2s.core.scenes.sets import generate_set
from tests.helpers.models import Kinematic


def _policy_in_env(scenes: int, worlds: int, agents: int) -> tuple[LearnedDynamicsEnv, ActorCritic, object]:
    """A fresh network as torchrl modules over a kinematic env of ``scenes`` mini-val scenes (seed 0)."""
    torch.manual_seed(0)
    bank = SceneBank.from_scenes(generate_set("mini-val", scenes), torch.device("cpu"))
    env = LearnedDynamicsEnv(Kinematic(), bank, EnvSettings(worlds=worlds, agents_per_world=agents))
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    return env, net, torchrl_modules(net, env)


def test_shared_trunk_loss_has_the_gradients_of_running_the_trunk_twice() -> None:
    env, net, modules = _policy_in_env(4, 4, 4)
    with torch.no_grad():
        data = env.rollout(8, modules.actor, break_when_any_done=False)
        advantages(modules.value, PPOSettings())(data)
    batch = data.reshape(-1).exclude(HIDDEN, ("next", HIDDEN))
    settings = PPOSettings()
    grads = []
    for loss_fn in (ppo_loss(modules, settings), ppo_loss(modules, settings.replace(share_trunk=False))):
        net.zero_grad()
        torch.manual_seed(1)  # the entropy estimate samples
        losses = loss_fn(batch.clone())
        (losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]).backward()
        grads.append(np.concatenate([p.grad.flatten().numpy() for p in net.parameters() if p.grad is not None]))
    assert grads[0].shape == grads[1].shape and np.abs(grads[0]).max() > 0
    np.testing.assert_allclose(grads[0], grads[1], rtol=1e-5, atol=1e-7)


def test_the_linear_schedule_takes_the_learning_rate_down_to_zero_over_the_budget() -> None:
    from s2s.core.rl.ppo import TrainingState, train_ppo

    torch.manual_seed(0)
    bank = SceneBank.from_scenes(generate_set("mini-val", 4), torch.device("cpu"))
    env = LearnedDynamicsEnv(Kinematic(), bank, EnvSettings(worlds=4, agents_per_world=4))
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    settings = PPOSettings(rollout_steps=8, minibatch=64, epochs=1, lr=1e-3, lr_schedule="linear")
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.lr)
    state = train_ppo(env, net, settings, 4 * env.rows * 8, TrainingState(), optimizer)
    lrs = [row["lr"] for row in state.curve]
    assert lrs == sorted(lrs, reverse=True) and lrs[0] == np.float64(1e-3) and 0 < lrs[-1] <= 0.25e-3 + 1e-12


def test_training_survives_a_model_that_returns_nan_and_counts_the_faults() -> None:
    from s2s.core.rl.ppo import TrainingState, train_ppo

    torch.manual_seed(0)
    bank = SceneBank.from_scenes(generate_set("mini-val", 4), torch.device("cpu"))
    env = LearnedDynamicsEnv(Kinematic(nan_rows=[0, 5]), bank, EnvSettings(worlds=4, agents_per_world=4))
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    settings = PPOSettings(rollout_steps=8, minibatch=64, epochs=1)
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.lr)
    state = train_ppo(env, net, settings, 4 * env.rows * 8, TrainingState(), optimizer)
    assert state.iteration == 4 and all(torch.isfinite(p).all() for p in net.parameters())
    assert sum(row.get("fault_rate", 0.0) for row in state.curve) > 0  # the broken rows are counted


def test_keep_best_remembers_the_weights_after_the_best_stretch_of_training_success() -> None:
    from s2s.core.rl.ppo import TrainingState, train_ppo

    torch.manual_seed(0)
    bank = SceneBank.from_scenes(generate_set("mini-val", 4), torch.device("cpu"))
    env = LearnedDynamicsEnv(Kinematic(), bank, EnvSettings(worlds=4, agents_per_world=4))
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    settings = PPOSettings(rollout_steps=16, minibatch=64, epochs=1, keep_window=2)
    state = train_ppo(env, net, settings, 6 * env.rows * 16, TrainingState(),
                      torch.optim.Adam(net.parameters(), lr=settings.lr))
    def pooled(rows: list[dict]) -> float:  # successes over the episodes that ended in the window
        ended = sum(r.get("episodes", 0) for r in rows)
        return sum(r["success_rate"] * r["episodes"] for r in rows if r.get("episodes")) / ended if ended else np.nan

    windows = {i + 1: pooled(state.curve[max(0, i - 1): i + 1]) for i in range(1, len(state.curve))}
    best = max((w, -i) for i, w in windows.items() if np.isfinite(w))
    assert state.best_iteration == -best[1] and state.best_success == pytest.approx(best[0])
    assert state.best_weights is not None and set(state.best_weights) == set(net.state_dict())


def test_training_success_is_pooled_over_episodes_when_they_end_in_bursts() -> None:
    """After a resume every world starts at once: 5 early failures must not outweigh 900 episodes."""
    from s2s.core.rl.ppo import over_episodes

    burst = [{"episodes": 5, "success_rate": 0.0}, {"episodes": 900, "success_rate": 0.8}, {"episodes": 0}]
    assert over_episodes(burst, "success_rate") == pytest.approx(0.8 * 900 / 905)
    assert over_episodes([{"episodes": 0}], "success_rate") is None


def test_gae_matches_a_hand_worked_five_step_rollout() -> None:
    """γ = 0.9, λ = 0.8; step 2 is truncated (bootstraps, no carry), step 4 terminated (no bootstrap)."""
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from s2s.core.rl.ppo import PPOSettings, advantages

    values = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]  # V(s_0) … V(s_5): the observation is its own value
    rewards = [1.0, 0.0, 2.0, 1.0, -1.0]
    truncated = [False, False, True, False, False]
    terminated = [False, False, False, False, True]
    col = lambda xs, dtype=torch.float32: torch.tensor(xs, dtype=dtype).reshape(1, 5, 1)  # noqa: E731
    data = TensorDict({
        "obs": col(values[:5]),
        "next": {"obs": col(values[1:]), "reward": col(rewards), "terminated": col(terminated, torch.bool),
                 "truncated": col(truncated, torch.bool),
                 "done": col([a or b for a, b in zip(truncated, terminated)], torch.bool)},
    }, batch_size=[1, 5])
    value = TensorDictModule(torch.nn.Identity(), in_keys=["obs"], out_keys=["state_value"])
    advantages(value, PPOSettings(gamma=0.9, lmbda=0.8))(data)
    # δ_t = r + γ (1 − term) V' − V:  1 + 1.8 − 1, 0 + 2.7 − 2, 2 + 3.6 − 3, 1 + 4.5 − 4, −1 + 0 − 5
    delta = [1.8, 0.7, 2.6, 1.5, -6.0]
    gl = 0.9 * 0.8
    a4 = delta[4]
    a3 = delta[3] + gl * a4
    a2 = delta[2]  # done (truncated): no carry from step 3
    a1 = delta[1] + gl * a2
    a0 = delta[0] + gl * a1
    expected = torch.tensor([a0, a1, a2, a3, a4]).reshape(1, 5, 1)
    assert torch.allclose(data["advantage"], expected, atol=1e-5)
    assert torch.allclose(data["value_target"], expected + col(values[:5]), atol=1e-5)


def test_the_clipped_objective_matches_hand_worked_values_on_two_samples() -> None:
    """Sample 0: ratio 1.5 with advantage +1 (clipped to 1.2); sample 1: ratio 0.5 with advantage −1
    (clipped to 0.8, so the pessimistic min keeps −0.8·Â). Advantages are normalised: ±1/√2."""
    env, _, modules = _policy_in_env(1, 1, 2)
    with torch.no_grad():
        data = env.rollout(1, modules.actor, break_when_any_done=False).reshape(-1)[:2]
        log_prob_now = modules.actor.get_dist(data.clone()).log_prob(data["action"])
    key = next(k for k in data.keys() if isinstance(k, str) and "log_prob" in k)
    ratios = torch.tensor([1.5, 0.5])
    data[key] = (log_prob_now - ratios.log()).reshape(data[key].shape)  # old log-prob: ratio = exp(new − old)
    data["advantage"] = torch.tensor([[1.0], [-1.0]])
    data["value_target"] = torch.zeros(2, 1)
    loss = ppo_loss(modules, PPOSettings(clip=0.2))(data.exclude(HIDDEN, ("next", HIDDEN)))
    normalised = torch.tensor([1.0, -1.0]) / torch.tensor([1.0, -1.0]).std()
    expected = -torch.stack([torch.minimum(r * a, r.clamp(0.8, 1.2) * a) for r, a in zip(ratios, normalised)]).mean()
    assert torch.allclose(loss["loss_objective"], expected, atol=1e-4), (loss["loss_objective"], expected)


def test_the_update_trains_off_onednn_and_every_other_pass_keeps_the_process_setting() -> None:
    """oneDNN keeps a compiled kernel per input shape; the update's last minibatch has a new shape every
    iteration, and those kernels pinned freed memory until a training process had grown by ~8 MB an
    iteration (docs/train.md, Memory). The gradient passes run on ATen's kernels; the collector's and
    GAE's passes (fixed shapes) keep whatever the process had."""
    from s2s.core.rl.ppo import TrainingState, train_ppo

    env, net, _ = _policy_in_env(4, 4, 4)
    seen: list[tuple[bool, bool]] = []
    net.project.register_forward_pre_hook(  # the waypoint branch, on every pass of the network
        lambda *_: seen.append((torch.is_grad_enabled(), torch.backends.mkldnn.enabled)))
    settings = PPOSettings(rollout_steps=8, minibatch=48, epochs=1)
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.lr)
    train_ppo(env, net, settings, 2 * env.rows * 8, TrainingState(), optimizer)
    training = [onednn for grad, onednn in seen if grad]
    others = [onednn for grad, onednn in seen if not grad]
    assert training and not any(training)
    assert others and all(onednn == torch.backends.mkldnn.enabled for onednn in others)


@pytest.mark.parametrize("before", [True, False])
def test_leaving_the_onednn_free_block_restores_the_setting_even_on_an_error(before: bool) -> None:
    from s2s.core.rl.ppo import _without_onednn

    torch.backends.mkldnn.enabled = before
    try:
        with pytest.raises(RuntimeError), _without_onednn():
            assert not torch.backends.mkldnn.enabled
            raise RuntimeError("a failing update")
        assert torch.backends.mkldnn.enabled == before
    finally:
        torch.backends.mkldnn.enabled = True
