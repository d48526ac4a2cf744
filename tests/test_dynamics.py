"""Dynamics models: interface, stability, windows, training that must beat a baseline, artifacts."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch

from s2s.core import conventions as cv
from s2s.core.artifacts import DynamicsMeta
from s2s.core.dynamics.base import ModelSpec
from s2s.core.dynamics.families import NAMES as FAMILIES
from s2s.core.dynamics.models import ModelError, load_model, make_model, save_model
from s2s.core.dynamics.windows import Steps, Windows, split_episodes
from s2s.core.errors import ConfigError
from s2s.core.registry import Registry
from s2s.core.registry.refs import digest_ref
from s2s.core.sim.vehicle import VehicleParams
from s2s.core.stages.collect import CollectConfig
from s2s.core.stages.collect import run as collect
from s2s.core.stages.distill import DistillConfig
from s2s.core.stages.distill import run as distill
from tests.conftest import run_s2s

B, H = 64, 12


def random_inputs(seed: int = 0, speed: float | None = None):
    g = torch.Generator().manual_seed(seed)
    history = torch.randn(B, H, len(cv.HISTORY), generator=g) * 0.1
    history[:, :, 6] = speed if speed is not None else torch.rand(B, H, generator=g) * 40
    action = torch.rand(B, 2, generator=g) * 2 - 1
    surface = torch.randint(0, 2, (B,), generator=g)
    return history, action, surface


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_maps_the_interface_shapes_and_has_gradients(family: str) -> None:
    model = make_model(ModelSpec(family))
    history, action, surface = random_inputs()
    out = model(history, action, surface if model.conditional else None)
    assert out.shape == (B, len(cv.DELTA)) and torch.isfinite(out).all()
    out.square().mean().backward()
    trainable = [p for p in model.parameters() if p.requires_grad]
    assert trainable and any(p.grad is not None and p.grad.abs().sum() > 0 for p in trainable)


def test_conditional_models_need_the_surface() -> None:
    model = make_model(ModelSpec("trans-c"))
    history, action, surface = random_inputs()
    with pytest.raises(ValueError, match="surface-conditioned"):
        model(history, action, None)
    assert not torch.equal(model(history, action, torch.zeros(B, dtype=torch.long)),
                           model(history, action, torch.ones(B, dtype=torch.long)))


@pytest.mark.parametrize("family", ["ddm", "ddm-re-c"])
@pytest.mark.parametrize("speed", [1.0, 5.0, 15.0, 40.0])
def test_physics_models_stay_finite_over_100_autoregressive_steps(family: str, speed: float) -> None:
    model = make_model(ModelSpec(family))
    g = torch.Generator().manual_seed(int(speed))
    history, _, _ = random_inputs(speed=speed)
    history[:, :, :6] = 0.0
    history[:, :, 7:9] = 0.0
    state = torch.zeros(B, 6, dtype=torch.float64)
    state[:, 3] = speed
    for surface_id in (cv.ASPHALT, cv.ICE):
        surface = torch.full((B,), surface_id)
        h, s = history.clone(), state.clone()
        with torch.no_grad():
            for _ in range(100):
                action = torch.rand(B, 2, generator=g) * 2 - 1
                delta = model(h, action, surface if model.conditional else None)
                assert torch.isfinite(delta).all()
                s = cv.apply_body_delta(s, delta.double())
                h = torch.cat([h[:, 1:], torch.cat([delta, s[:, 3:6].float(), action], -1).unsqueeze(1)], 1)
        assert torch.isfinite(s).all() and s[:, 4].abs().max() <= 40 and s[:, 5].abs().max() <= 6.5


def test_the_bicycle_turns_only_as_fast_as_its_road_wheel_moves() -> None:
    """A command that flips every step barely turns the bicycle; the same command held turns it (the car's
    wheel is rate limited, and a model without that taught PPO to chatter)."""
    model = make_model(ModelSpec("bicycle"))
    history = torch.zeros(2, H, len(cv.HISTORY))
    history[:, :, cv.HISTORY.index("vx")] = 5.0  # slow enough that no command reaches the grip limit
    history[:, :, cv.HISTORY.index("dx_b")] = 0.5
    history[0, :, cv.HISTORY.index("prev_delta")] = torch.tensor([0.8, -0.8]).repeat(H // 2)
    history[1, :, cv.HISTORY.index("prev_delta")] = 0.8
    with torch.no_grad():
        turn = model(history, torch.tensor([[0.0, 0.8], [0.0, 0.8]]))[:, cv.DELTA.index("dyaw_rate")]
    assert turn[1] > 0 and turn[0].abs() < 0.5 * turn[1]


def test_the_road_wheel_replay_follows_a_step_at_its_rate() -> None:
    from s2s.core.dynamics.physics import rate_limited_wheel

    held_then_released = torch.tensor([[0.0] * 11 + [1.0]])  # straight for 11 steps, then full lock
    assert float(rate_limited_wheel(held_then_released, torch.tensor([1.0]), 0.2)[0]) == pytest.approx(0.4, abs=0.03)
    steady = torch.full((1, 12), 0.5)
    assert float(rate_limited_wheel(steady, torch.tensor([0.5]), 0.2)[0]) == pytest.approx(0.5)


def synthetic_steps(lengths: list[int]) -> Steps:
    episode = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    n = len(episode)
    state = np.zeros((n, 6))
    state[:, 0] = np.arange(n) * 1.0
    state[:, 3] = 10.0
    return Steps(episode, state, np.zeros((n, 2)), np.zeros(n, dtype=np.int64), np.array(["asphalt"] * n, object))


def test_windows_never_cross_episodes_and_splits_are_by_episode() -> None:
    steps = synthetic_steps([30, 5, 40])
    windows = Windows.build(steps, horizon=12, rollout=10)
    for end in windows.ends:
        span = steps.episode[end - 11: end + 11]
        assert (span == span[0]).all()
    assert len(windows) == (30 - 12 - 10) + (40 - 12 - 10)
    assert len(Windows.build(steps, horizon=12).with_rollout(10)) == len(windows)
    train, val = split_episodes(steps, 0.34, seed=0)
    assert set(train).isdisjoint(val) and set(train) | set(val) == {0, 1, 2}
    history, action, surface, target = windows.gather(windows.ends[:3])
    assert history.shape == (3, 12, 11) and target.shape == (3, 6)
    np.testing.assert_allclose(target[:, 0], 1.0)  # the next step moves 1 m forward


def test_windows_do_not_bridge_missing_steps_or_care_about_row_order(tmp_path) -> None:
    import pyarrow as pa

    from s2s.core.data.dataset import COLUMNS, SCHEMA

    n = 60
    rows = {c.name: np.zeros(n) for c in COLUMNS}
    rows.update(episode=np.zeros(n, np.int32), step=np.arange(n, dtype=np.int32), surface=np.zeros(n, np.int8),
                layout=["asphalt"] * n, maneuver=["cruise"] * n, x=np.arange(n) * 1.0, vx=np.full(n, 10.0))
    keep = np.r_[0:30, 35:60]  # steps 30–34 were dropped
    table = pa.Table.from_pydict({k: np.asarray(v)[keep] for k, v in rows.items()}, schema=SCHEMA)
    shuffled = table.take(np.random.default_rng(0).permutation(table.num_rows))
    steps = Steps.from_table(shuffled)
    assert (np.diff(steps.state[:, 0]) > 0).all(), "rows must come back in (episode, step) order"
    windows = Windows.build(steps, horizon=12)
    for end in windows.ends:  # no window or target spans the gap
        assert steps.segment[end - 11] == steps.segment[end + 1]
    assert len(windows) == (30 - 12 - 1) + (25 - 12 - 1)


def test_saved_models_reload_bit_identical(tmp_path) -> None:
    for family in FAMILIES:
        model = make_model(ModelSpec(family, d_model=32, hidden=16)).eval()
        model.set_statistics(torch.randn(100, 11), torch.randn(100, 6))
        folder = tmp_path / family
        folder.mkdir()
        save_model(model, folder)
        again = load_model(folder)
        history, action, surface = random_inputs()
        with torch.no_grad():
            assert torch.equal(model(history, action, surface), again(history, action, surface))
    (tmp_path / "trans" / "model.pt").write_bytes(b"junk")
    with pytest.raises(ModelError, match="cannot be loaded"):
        load_model(tmp_path / "trans")


@pytest.fixture(scope="module")
def small_registry(tmp_path_factory) -> Registry:
    reg = Registry(tmp_path_factory.mktemp("dyn") / "registry")
    collect(CollectConfig(surfaces=("mixed",), duration="15m", workers=2, seed=2, raw_log=False), reg,
            show_progress=False)
    return reg


BRIEF = dict(epochs=15, batch_size=128, warmup_steps=50, eval_windows=1500, device="cpu")
# The physics-based families learn from a few thousand windows an epoch, and each window costs them most.
PHYSICS_BRIEF = dict(BRIEF, windows_per_epoch=3072)


@pytest.mark.parametrize("family", FAMILIES)
def test_briefly_trained_models_beat_constant_velocity(small_registry: Registry, family: str) -> None:
    brief = BRIEF if family.startswith("trans") else PHYSICS_BRIEF
    version = distill(DistillConfig(model=family, **brief), small_registry, show_progress=False)
    m = version.metrics
    assert m["ade10_m"] < m["cv_ade10_m"], f"{family}: ADE@10 {m['ade10_m']:.3f} ≥ baseline {m['cv_ade10_m']:.3f}"
    assert version.ref == f"dyn-{family}:v1" and version.parents[0].startswith("pybullet-mixed@sha256:")
    if family in ("trans-c", "ddm-re-c"):
        assert m["ice_eval_windows"] > 0 and "ice_ade10_m" in m
    spec = json.loads(version.path("model.json").read_text())
    assert spec["family"] == family and spec["horizon"] == 12 and spec["dt"] == pytest.approx(0.1)
    assert json.loads(version.path("training.json").read_text())["curve"]
    by_step = json.loads(version.path("open_loop.json").read_text())["asphalt"]
    assert len(by_step["model"]) == 10 and by_step["model"][-1] == pytest.approx(m["fde10_m"])
    assert sum(by_step["model"]) / 10 == pytest.approx(m["ade10_m"])
    if family in ("bicycle", "ddm"):  # symmetric by construction: no pull to either side at δ = 0
        assert m["drift_3s_m"] == pytest.approx(0.0, abs=1e-3)


BASE_BRIEF = dict(PHYSICS_BRIEF, epochs=1, windows_per_epoch=1024, max_minutes=0, dataset="pybullet-mixed")


def test_the_same_recipe_distils_the_same_weights(small_registry: Registry) -> None:
    """A rerun of a recipe gives the same model, bit for bit: what a step key promises. (Without a wall-clock
    limit, as the default and paper profiles distil; with one a busier machine may stop at another epoch.)"""
    recipe = dict(PHYSICS_BRIEF, epochs=2, windows_per_epoch=1024, max_minutes=0)
    first, second = (distill(DistillConfig(model="ddm-re-c", name=f"dyn-again-{k}", **recipe), small_registry,
                             show_progress=False) for k in range(2))
    assert first.path("model.pt").read_bytes() == second.path("model.pt").read_bytes()
    assert first.metrics["ade10_m"] == second.metrics["ade10_m"] and first.metrics["epochs"] == 2


def test_a_residual_built_on_a_trained_ddm_keeps_it_fixed(small_registry: Registry) -> None:
    """``base``: the DDM under the residual is the given model, weight for weight after training — and after
    a warm start on the same base — recorded as a parent and in the metadata, while the residual trains; a
    base that was itself warm-started serves as well."""
    run = lambda **cfg: distill(DistillConfig(**{**BASE_BRIEF, **cfg}), small_registry, show_progress=False)  # noqa: E731
    ddm = run(model="ddm", name="dyn-fixed-base")
    built = run(model="ddm-re-c", name="dyn-on-base", base=ddm.ref)
    again = run(model="ddm-re-c", name="dyn-on-base-again", base=ddm.ref, init=built.ref)
    fixed = load_model(ddm.root).state_dict()
    for version in (built, again):
        trained = load_model(version.root)
        assert all(torch.equal(v, trained.base.state_dict()[k]) for k, v in fixed.items())
        assert DynamicsMeta.of(version).base == digest_ref(ddm.name, ddm.digest)
        assert digest_ref(ddm.name, ddm.digest) in version.parents
    residual = load_model(built.root).out.weight
    assert residual.abs().sum() > 0 and not torch.equal(residual, load_model(again.root).out.weight)
    warm_base = run(model="ddm", name="dyn-warm-base", init=ddm.ref)  # a parent that sorts before its dataset
    assert DynamicsMeta.of(run(model="ddm-re-c", name="dyn-on-warm-base", base=warm_base.ref)).base


def test_a_base_that_does_not_fit_is_one_line(small_registry: Registry) -> None:
    """A base that is no ddm, has another width, learnt another car, or a warm start not built on the base
    (or built on one, without it): one line each, nothing published."""
    run = lambda **cfg: distill(DistillConfig(**{**BASE_BRIEF, **cfg}), small_registry, show_progress=False)  # noqa: E731
    ddm = run(model="ddm", name="dyn-base")
    on_base, loose = run(model="ddm-re-c", name="dyn-based", base=ddm.ref), run(model="ddm-re-c", name="dyn-loose")
    narrow = run(model="ddm", name="dyn-narrow-base", hidden=16)
    other_car = collect(CollectConfig(surfaces=("asphalt",), duration="6m", workers=1, seed=5, raw_log=False,
                                      name="other-car", vehicle=VehicleParams(max_drive_torque_nm=2500.0)),
                        small_registry, show_progress=False)
    foreign = run(model="ddm", name="dyn-foreign-base", dataset=other_car.ref, windows_per_epoch=256)
    for cfg, message in ((dict(base=on_base.ref), "the base must be a ddm"),
                         (dict(base=narrow.ref), f"its hidden is 16, this distillation's {DistillConfig().hidden}"),
                         (dict(base=foreign.ref), "recorded with different vehicles"),
                         (dict(base=ddm.ref, init=loose.ref), "is not built on it but on no fixed base"),
                         (dict(init=on_base.ref), "pass it as --base")):
        with pytest.raises(ConfigError, match=message):
            run(model="ddm-re-c", name="dyn-refused", **cfg)
    assert not small_registry.list(name="dyn-refused")


def test_a_mirror_image_flips_exactly_the_lateral_components() -> None:
    from s2s.core.dynamics.training import mirrored

    gen = torch.Generator().manual_seed(0)
    history, action, target = (torch.randn(4, 12, 11, generator=gen), torch.randn(4, 2, generator=gen),
                               torch.randn(4, 6, generator=gen))
    which = torch.tensor([True, False, True, False])
    h, a, d = mirrored(history, action, target, which)
    for layout, before, after in ((cv.HISTORY, history, h), (cv.ACTION, action, a), (cv.DELTA, target, d)):
        for k, name in enumerate(layout.names):
            sign = -1.0 if name in ("dy_b", "dyaw", "dvy", "dyaw_rate", "vy", "yaw_rate", "prev_delta", "delta") \
                else 1.0
            assert torch.equal(after[which][..., k], sign * before[which][..., k]), name
            assert torch.equal(after[~which][..., k], before[~which][..., k]), name
    assert all(torch.equal(x, y) for x, y in zip(mirrored(h, a, d, which), (history, action, target)))


def test_a_published_model_loads_without_its_dataset(small_registry: Registry, tmp_path) -> None:
    distill(DistillConfig(model="trans", name="dyn-loadable", **{**BRIEF, "epochs": 1}), small_registry,
            show_progress=False)
    shown = json.loads(run_s2s("--registry", str(small_registry.root), "registry", "show", "dyn-loadable",
                               "--json").stdout)
    for key in ("ssde_m", "ade10_m", "fde10_m"):
        assert key in shown["metrics"]
    small_registry.close()
    copy = Registry(shutil.copytree(small_registry.root, tmp_path / "registry"))  # the module's keeps its data
    copy.remove(copy.resolve("pybullet-mixed").ref, force=True)
    model = load_model(copy.get("dyn-loadable").root)
    history, action, _ = random_inputs()
    assert torch.isfinite(model(history, action)).all()


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_asking_for_cuda_without_it_is_a_one_line_error(cli, small_registry) -> None:
    result = cli("--registry", str(small_registry.root), "distill", "--device", "cuda")
    assert result.exit_code == 2 and "CUDA is not available" in result.stderr


@pytest.mark.parametrize("family", ["trans-c", "ddm-re-c"])
def test_models_run_on_cuda_when_there_is_one(family: str) -> None:
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device on this machine")
    model = make_model(ModelSpec(family)).cuda()
    history, action, surface = (t.cuda() for t in random_inputs())
    assert model(history, action, surface).device.type == "cuda"


@pytest.mark.parametrize("args, code, message", [
    (("distill", "--model", "mlp"), 2, "DistillConfig.model = 'mlp'"),
    (("distill", "--subset", "ice"), 2, "DistillConfig.subset = 'ice'"),
    (("distill", "--dataset", "nosuch"), 1, "no artifact named 'nosuch'"),
    (("distill", "--device", "tpu"), 2, "device 'tpu'"),
    (("distill", "--model", "trans-c", "--base", "dyn-ddm"), 2, "trans-c has no base under a residual"),
    (("distill",), 1, "holds no dataset"),
])
def test_bad_distill_input_is_one_line(cli, registry, args, code, message) -> None:
    result = cli(*args)
    assert result.exit_code == code and message in result.stderr and result.stderr.count("\n") == 1
    assert registry.list() == []


def test_training_respects_its_time_budget_and_keeps_the_best_epoch() -> None:
    from s2s.core.dynamics.training import FitSettings, fit

    steps = synthetic_steps([200, 200])
    windows = Windows.build(steps, horizon=12)
    model = make_model(ModelSpec("bicycle", hidden=8))
    settings = FitSettings(epochs=50, batch_size=64, lr=1e-3, weight_decay=0.0, warmup_steps=1, patience=50,
                           max_minutes=1e-9, windows_per_epoch=0, validation_windows=100, grad_clip=1.0, seed=0)
    result = fit(model, windows, windows, settings, torch.device("cpu"))
    assert result.stopped == "time" and result.epochs_run == 1 and result.best_epoch == 1


def test_training_without_a_time_budget_runs_its_epochs_however_slow(monkeypatch) -> None:
    """max_minutes = 0: the epochs alone decide, so a busy machine fits the same model as a quiet one."""
    from s2s.core.dynamics import training

    clock = iter(range(0, 10**9, 3600))  # every look at the clock is an hour later
    monkeypatch.setattr(training.time, "monotonic", lambda: float(next(clock)))
    windows = Windows.build(synthetic_steps([200, 200]), horizon=12)
    settings = training.FitSettings(epochs=3, batch_size=64, lr=1e-3, weight_decay=0.0, warmup_steps=1,
                                    patience=50, max_minutes=0, windows_per_epoch=0, validation_windows=100,
                                    grad_clip=1.0, seed=0)
    result = training.fit(make_model(ModelSpec("bicycle", hidden=8)), windows, windows, settings,
                          torch.device("cpu"))
    assert result.stopped == "epochs" and result.epochs_run == 3


def test_an_asphalt_model_on_a_rollout_loss_never_rolls_onto_ice(small_registry) -> None:
    """On the asphalt subset with ``rollout_steps = K`` a training window's history and all K steps after it
    are on asphalt: the K-step loss never scores a step on ice for a model that cannot feel it."""
    from s2s.core.artifacts import DATASET
    from s2s.core.data.dataset import read_parquet
    from s2s.core.dynamics.sources import combine

    version = distill(DistillConfig(**{**BASE_BRIEF, "model": "ddm", "name": "dyn-asphalt-rollout",
                                       "rollout_steps": 3}), small_registry, show_progress=False)
    data = small_registry.get(version.config["dataset"])
    sources = combine([read_parquet(data.path(DATASET.data), source=data.ref)], 0.2, 0)
    windows = Windows.build(sources.steps, 12).with_rollout(3)
    in_train = windows.in_episodes(sources.train_episodes)
    on_asphalt = windows.on_surface(cv.ASPHALT, rollout=3)
    assert version.metrics["train_windows"] == int((in_train & on_asphalt).sum())
    assert (in_train & windows.on_surface(cv.ASPHALT)).sum() > (in_train & on_asphalt).sum()  # ice follows some


class RepeatsItsLastDelta(torch.nn.Module):
    """A stand-in model that predicts the delta its history ended with, on unnormalised targets."""

    conditional = False

    def forward(self, history, action, surface):  # noqa: ANN001, ANN201
        return history[:, -1, :len(cv.DELTA)]

    def normalized_delta(self, delta):  # noqa: ANN001, ANN201
        return delta


def test_a_rollout_loss_feeds_the_model_its_own_predictions() -> None:
    """rollout = K: step k's prediction comes from a history holding the model's own steps 0 … k-1, not the
    log's — so a model that repeats its last delta is scored on that one delta against all K logged ones."""
    from s2s.core.dynamics.training import loss_on

    steps = synthetic_steps([60])
    steps.state[:, cv.X] = 0.05 * np.arange(60) ** 2  # accelerating: every logged delta differs
    steps.state[:, cv.VX] = 0.1 * np.arange(60)
    windows = Windows.build(steps, horizon=12).with_rollout(3)
    ends = windows.ends
    last = windows.history_rows[ends, :len(cv.DELTA)]  # [B, 6] the delta each window's history ended with
    own = np.mean([np.mean((last - windows.next_delta[ends + k]) ** 2) for k in range(3)])
    logged = np.mean([np.mean((windows.next_delta[ends + k - 1] - windows.next_delta[ends + k]) ** 2)
                      for k in range(3)])  # what a history kept on the log would score
    loss = float(loss_on(RepeatsItsLastDelta(), windows, ends, torch.device("cpu"), rollout=3))
    assert loss == pytest.approx(own, rel=1e-5) and abs(own - logged) > 0.1 * own


@torch.no_grad()
def test_a_rollout_loss_scores_each_step_as_the_env_would_roll_it() -> None:
    """A conditional model, mirrored and plain windows that cross onto ice: the K-step loss is the mean of
    the steps' losses, each step fed the logged action and surface of its own time and a history that the
    model's previous predictions extended (done here by hand)."""
    from s2s.core.dynamics.training import loss_on

    torch.manual_seed(0)
    model = make_model(ModelSpec("ddm-re-c", hidden=8)).eval()
    n, rng = 80, np.random.default_rng(0)
    steps = synthetic_steps([n])
    steps.action[:] = rng.uniform(-1, 1, (n, 2))
    steps.surface[40:] = cv.ICE
    steps.state[:, cv.VY], steps.state[:, cv.YAW_RATE] = rng.normal(0, 0.3, n), rng.normal(0, 0.2, n)
    windows = Windows.build(steps, horizon=12).with_rollout(3)
    ends = windows.ends[20:44]  # some roll onto ice
    mirror = torch.arange(len(ends)) % 2 == 0
    flip = lambda x, layout: np.where(mirror.numpy().reshape(-1, *[1] * (x.ndim - 1)),  # noqa: E731
                                      x * np.asarray(cv.mirror_signs(layout)), x)
    history = flip(windows.gather(ends)[0], cv.HISTORY)
    losses = []
    for k in range(3):
        action, target = flip(steps.action[ends + k], cv.ACTION), flip(windows.next_delta[ends + k], cv.DELTA)
        as_t = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
        pred = model(as_t(history), as_t(action), torch.as_tensor(steps.surface[ends + k]))
        losses.append(float(torch.mean((model.normalized_delta(pred) - model.normalized_delta(as_t(target))) ** 2)))
        velocity = history[:, -1, cv.HISTORY_VELOCITY] + pred[:, cv.BODY_VELOCITY].numpy()
        row = np.concatenate([pred.numpy(), velocity, action], axis=1)
        history = np.concatenate([history[:, 1:], row[:, None]], axis=1)
    loss = float(loss_on(model, windows, ends, torch.device("cpu"), mirror, rollout=3))
    assert loss == pytest.approx(np.mean(losses), rel=1e-4)


def test_a_rollout_distillation_trains_only_on_windows_with_its_steps_after_them(small_registry) -> None:
    """``rollout_steps = K`` drops each episode's last K - 1 windows (nothing to score them against; the
    collection has no gaps) and keeps the setting in the artifact's config."""
    run = lambda k: distill(DistillConfig(**{**BASE_BRIEF, "model": "ddm", "name": f"dyn-rollout-{k}",  # noqa: E731
                                             "subset": "all", "rollout_steps": k}), small_registry,
                            show_progress=False)
    one, three = run(1), run(3)
    episodes = json.loads(three.path("training.json").read_text())["train_episodes"]
    assert three.metrics["train_windows"] == one.metrics["train_windows"] - 2 * episodes
    assert three.config["rollout_steps"] == 3 and math.isfinite(three.metrics["best_val_loss"])


@pytest.mark.parametrize("conditional", [False, True])
def test_query_only_last_layer_equals_the_full_encoder(conditional: bool) -> None:
    from s2s.core.dynamics.transformer import HistoryEncoder

    torch.manual_seed(0)
    enc = HistoryEncoder(ModelSpec("trans"), 3, conditional).eval()
    history, query = torch.randn(64, 12, 11), torch.randn(64, 3)
    surface = torch.randint(0, 2, (64,)) if conditional else None
    x = torch.cat([enc.tokens(history), enc.query(query).unsqueeze(1)], 1) + enc.position
    if conditional:
        x = x + enc.surface(surface).unsqueeze(1)
    with torch.no_grad():
        torch.testing.assert_close(enc(history, query, surface), enc.norm(enc.encoder(x)[:, -1]),
                                   atol=1e-5, rtol=1e-5)


def test_query_only_last_layer_trains_as_the_full_encoder() -> None:
    """Distillation runs the written-out last-token attention with gradients: the same loss and weight
    gradients as the full encoder's last token."""
    from s2s.core.dynamics.transformer import HistoryEncoder

    torch.manual_seed(1)
    enc = HistoryEncoder(ModelSpec("trans"), 3, conditional=True).train()
    history, query, surface = torch.randn(32, 12, 11), torch.randn(32, 3), torch.randint(0, 2, (32,))

    def grads(output: torch.Tensor) -> list[torch.Tensor]:
        enc.zero_grad()
        output.square().sum().backward()
        return [p.grad.clone() for p in enc.parameters()]

    x = torch.cat([enc.tokens(history), enc.query(query).unsqueeze(1)], 1) + enc.position
    full = enc.norm(enc.encoder(x + enc.surface(surface).unsqueeze(1))[:, -1])
    expected = grads(full)
    fast = enc(history, query, surface)
    torch.testing.assert_close(fast, full, atol=1e-5, rtol=1e-5)
    for got, want in zip(grads(fast), expected):
        torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
