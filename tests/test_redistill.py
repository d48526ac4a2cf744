"""Re-distillation's pieces: `s2s collect --policy` (the policy's own states) and `s2s distill` on several
datasets from a warm start."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from s2s.core.data.dataset import SCHEMA, read_parquet
from s2s.core.driving.policy_driver import PolicyDriverConfig
from s2s.core.driving.session import DriverConfig
from s2s.core.driving.supervisor import SupervisorConfig
from s2s.core.dynamics.sources import combine
from s2s.core.dynamics import training
from s2s.core.dynamics.training import epoch_order, fit
from s2s.core.dynamics.windows import Steps, split_episodes
from s2s.core.registry import Registry
from s2s.core.stages import distill as distill_stage
from s2s.core.stages.collect import CollectConfig, run as collect
from tests.conftest import Cli
from tests.helpers.models import publish_model, publish_policy

TINY_DISTILL = ("--model", "ddm", "--set", "epochs=1", "--set", "hidden=16", "--set", "horizon=4",
                "--set", "eval_windows=200")


@pytest.fixture(scope="module")
def policy_data(tmp_path_factory) -> tuple[Registry, object, object]:
    """An untrained policy drives 3/4 of 40 s on the mixed layout; the same collect without it beside."""
    registry = Registry(tmp_path_factory.mktemp("redistill") / "registry")
    policy = publish_policy(registry, publish_model(registry, "ddm"))
    # Short scripted episodes, so that 10 s of them still split into training and validation episodes.
    base = CollectConfig(duration="40s", seed=2, raw_log=False,
                         driver=DriverConfig(supervisor=SupervisorConfig(episode_s=2.0)))
    with_policy = collect(base.replace(policy=policy.ref, policy_driver=PolicyDriverConfig(share=0.75)), registry,
                          show_progress=False)
    scripted = collect(base, registry, show_progress=False)
    yield registry, with_policy, scripted
    registry.close()


def _rows(version, maneuver: str | None = None) -> pa.Table:
    table = read_parquet(version.path("data.parquet"))
    if maneuver is None:
        return table
    return table.filter(pc.equal(table.column("maneuver"), maneuver))


def test_the_policy_drives_its_share_and_is_the_datasets_parent(policy_data) -> None:
    registry, with_policy, _ = policy_data
    assert with_policy.name == "pybullet-mixed-policy-test"
    assert _rows(with_policy).num_rows == 400 and _rows(with_policy, "policy").num_rows == 300
    assert [registry.resolve(p).name for p in with_policy.parents] == ["policy-test"]
    summary = json.loads(with_policy.path("summary.json").read_text())
    assert [(t["driver"], t["steps"]) for t in summary["tasks"]] == [("script", 100), ("policy", 300)]
    # An untrained policy loses control: its episodes end early and each starts a new road.
    policy_rows = _rows(with_policy, "policy")
    assert len(set(policy_rows.column("episode").to_pylist())) > 1
    assert float(pc.max(policy_rows.column("vx")).as_py()) > 10.0  # it starts at the road's speed


def test_the_scripted_share_of_a_policy_collect_is_not_a_copy_of_the_plain_collect(policy_data) -> None:
    """Same seed, same layout: were the scripted rows the plain dataset's, distilling both would put the same
    episodes on both sides of the split."""
    _, with_policy, scripted = policy_data
    ours = _rows(with_policy).filter(pc.not_equal(_rows(with_policy).column("maneuver"), "policy"))
    theirs = _rows(scripted).slice(0, ours.num_rows)
    assert ours.num_rows == 100
    assert not np.allclose(ours.column("x").to_numpy(), theirs.column("x").to_numpy())


def test_a_policy_at_another_control_rate_is_refused(policy_data) -> None:
    registry, _, _ = policy_data
    result = Cli(registry.root)("collect", "--policy", "policy-test", "--duration", "5s",
                 "--set", "rates.control_hz=20")
    assert result.exit_code != 0 and result.stderr.count("\n") == 1
    assert "policy policy-test" in result.stderr and "20 Hz" in result.stderr


def _table(episodes: list[int], layout: str = "mixed") -> pa.Table:
    """Ten rows per episode in the dataset schema (values are irrelevant to the split)."""
    n = 10 * len(episodes)
    columns = {f.name: pa.array(np.zeros(n), f.type) for f in SCHEMA if pa.types.is_floating(f.type)}
    columns |= {"episode": pa.array(np.repeat(episodes, 10), pa.int32()),
                "step": pa.array(np.tile(np.arange(10), len(episodes)), pa.int32()),
                "surface": pa.array(np.zeros(n), pa.int8()), "layout": pa.array([layout] * n),
                "maneuver": pa.array(["cruise"] * n)}
    return pa.table({f.name: columns[f.name] for f in SCHEMA}, schema=SCHEMA)


def test_each_source_is_split_as_if_alone_and_episodes_stay_apart() -> None:
    first, second = _table(list(range(20))), _table(list(range(3, 13)))
    sources = combine([first, second], 0.2, seed=5)
    alone_train, alone_val = split_episodes(Steps.from_table(first), 0.2, seed=5)
    assert np.array_equal(sources.val[0], alone_val) and np.array_equal(sources.train[0], alone_train)
    second_train, second_val = split_episodes(Steps.from_table(second), 0.2, seed=5)
    assert np.array_equal(sources.val[1], second_val - 3 + 20)  # shifted to start after the first's 0…19
    assert sources.first_episode == [0, 20] and len(np.unique(sources.steps.episode)) == 30
    assert not set(sources.train_episodes) & set(sources.val_episodes)


def test_distill_on_two_datasets_from_a_warm_start(policy_data) -> None:
    registry, with_policy, scripted = policy_data
    cli = Cli(registry.root)
    assert cli("distill", *TINY_DISTILL, "--dataset", scripted.ref, "--name", "dyn-a").exit_code == 0
    result = cli("--json", "distill", *TINY_DISTILL, "--dataset", scripted.ref, "--dataset", with_policy.ref,
                 "--init", "dyn-a", "--name", "dyn-b")
    assert result.exit_code == 0, result.stderr
    version = registry.get("dyn-b", kind="dynamics")
    assert sorted(registry.resolve(p).name for p in version.parents) == sorted(
        ["dyn-a", scripted.name, with_policy.name])
    training = json.loads(version.path("training.json").read_text())
    assert [d["ref"] for d in training["datasets"]] == [scripted.ref, with_policy.ref]
    assert training["init"].startswith("dyn-a")
    assert np.isfinite(version.metrics["more_ade10_m"]) and version.metrics["more_eval_windows"] > 0
    assert np.isfinite(version.metrics["init_more_ade10_m"])  # the warm start, scored on the same windows
    assert "more_datasets" in json.loads(version.path("open_loop.json").read_text())


def test_a_dataset_given_twice_is_refused(policy_data) -> None:
    registry, _, scripted = policy_data
    result = Cli(registry.root)("distill", *TINY_DISTILL, "--dataset", scripted.ref, "--dataset", scripted.ref)
    assert result.exit_code != 0 and result.stderr.count("\n") == 1 and "given twice" in result.stderr


@pytest.mark.parametrize("change, message", [
    (("--set", "horizon=6"), "its horizon is not this distillation's (4; this distillation's 6)"),
    (("--model", "trans"), "its family is not this distillation's ('ddm'; this distillation's 'trans')"),
    (("--set", "hidden=32"), "its hidden is not this distillation's (16; this distillation's 32)"),
])
def test_a_warm_start_that_does_not_fit_is_one_line(policy_data, change, message) -> None:
    registry, _, scripted = policy_data
    cli = Cli(registry.root)
    if "dyn-w" not in {v.name for v in registry.list()}:
        assert cli("distill", *TINY_DISTILL, "--dataset", scripted.ref, "--name", "dyn-w").exit_code == 0
    result = cli("distill", *TINY_DISTILL, *change, "--dataset", scripted.ref, "--init", "dyn-w",
                 "--name", "dyn-x")
    assert result.exit_code != 0 and result.stderr.count("\n") == 1 and message in result.stderr


def test_mix_weights_set_each_datasets_share_of_an_epoch(policy_data, monkeypatch) -> None:
    registry, with_policy, scripted = policy_data
    cli, trained_on, drawn, shares = Cli(registry.root), {}, {}, {}

    def recording_fit(model, train, *args, **kwargs):
        trained_on[name] = train
        return fit(model, train, *args, **kwargs)

    def recording_order(*args, **kwargs):
        drawn.setdefault(name, []).append(order := epoch_order(*args, **kwargs))
        return order
    monkeypatch.setattr(distill_stage, "fit", recording_fit)
    monkeypatch.setattr(training, "epoch_order", recording_order)
    for name, weights in (("dyn-sized", ()), ("dyn-mixed", ("--set", "mix_weights=[1, 3]"))):
        result = cli("distill", *TINY_DISTILL, "--set", "epochs=3", "--dataset", scripted.ref, "--dataset",
                     with_policy.ref, *weights, "--name", name)
        assert result.exit_code == 0, result.stderr
        datasets = json.loads(registry.get(name, kind="dynamics").path("training.json").read_text())["datasets"]
        shares[name] = [d["draw_share"] for d in datasets]
    windows = [d["train_windows"] for d in datasets]
    assert shares["dyn-mixed"] == [0.25, 0.75]
    assert shares["dyn-sized"] == pytest.approx([w / sum(windows) for w in windows], abs=1e-4)
    for name, policy_share in (("dyn-sized", windows[1] / sum(windows)), ("dyn-mixed", 0.75)):
        episodes = trained_on[name].steps.episode[np.concatenate(drawn[name])]  # every epoch's draws
        assert np.mean(episodes >= datasets[1]["first_episode"]) == pytest.approx(policy_share, abs=0.03)
    assert abs(windows[1] / sum(windows) - 0.75) > 0.1  # the weights changed what was drawn


def test_an_epoch_drawn_by_mix_weights_follows_them() -> None:
    ends = np.arange(400)
    draw = np.where(ends < 100, 0.25 / 100, 0.75 / 300)  # the first 100 windows: a quarter of the draws
    order = epoch_order(np.random.default_rng(0), ends, 20_000, draw)
    assert len(order) == 20_000 and np.mean(order < 100) == pytest.approx(0.25, abs=0.01)
    shuffled = epoch_order(np.random.default_rng(0), ends, 400)
    assert np.array_equal(np.sort(shuffled), ends)  # without weights: every window once


@pytest.mark.parametrize("weights, message", [
    ("[1]", "1 weights for 2 datasets"),
    ("[1, 0]", "every weight must be > 0"),
    ("[1e308, 1e308]", "their sum finite"),
])
def test_mix_weights_that_do_not_fit_are_one_line(policy_data, weights, message) -> None:
    registry, with_policy, scripted = policy_data
    result = Cli(registry.root)("distill", *TINY_DISTILL, "--dataset", scripted.ref, "--dataset", with_policy.ref,
                                "--set", f"mix_weights={weights}")
    assert result.exit_code != 0 and result.stderr.count("\n") == 1 and message in result.stderr
