"""``s2s scenes``, ``s2s train`` and ``s2s evaluate`` end to end on tiny configs, and kill-and-resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from s2s.core.policy.bundle import PolicyError, load_policy, save_policy
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.registry import Registry
from s2s.core.tracking.observation import ObservationSpec
from tests.helpers.models import publish_model

TINY = ["--set", "env.worlds=4", "--set", "ppo.rollout_steps=8", "--set", "ppo.minibatch=128",
        "--set", "train_scenes=8"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Registry:
    """A registry with an untrained bicycle model, 8 train scenes, a briefly trained policy and its
    mini-val evaluation — all made through the CLI."""
    from typer.testing import CliRunner

    from s2s.cli.app import app

    reg = Registry(tmp_path_factory.mktemp("train") / "registry")
    publish_model(reg, "bicycle")
    runner = CliRunner()
    result = runner.invoke(app, ["--registry", str(reg.root), "train", "--steps", "512", *TINY],
                           catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return reg


def test_train_publishes_a_complete_policy_bundle(trained: Registry) -> None:
    policy = trained.get("policy-bicycle-asphalt-full", kind="policy")
    assert {f.path for f in policy.files} == {"policy.pt", "policy.json", "training.json"}
    spec = json.loads(policy.path("policy.json").read_text())
    assert spec["observation"]["ego"]["names"] == ["vx", "vy", "yaw_rate", "length", "width", "last_tau",
                                                   "last_delta"]
    assert spec["observation"]["waypoints"] == 10 and spec["dt"] == pytest.approx(0.1)
    assert spec["dynamics"].startswith("dyn-bicycle") and spec["action"]["names"] == ["tau", "delta"]
    curve = json.loads(policy.path("training.json").read_text())["curve"]
    assert [row["iteration"] for row in curve] == list(range(1, len(curve) + 1))
    assert policy.metrics["steps"] == 512 and policy.metrics["sps"] > 0
    assert {p.split("@")[0] for p in policy.parents} == {"dyn-bicycle", "scenes-train"}


def test_a_run_started_from_a_policy_continues_its_weights_and_lists_it_as_a_parent(trained: Registry, cli) -> None:
    cli.registry_path = trained.root
    start = trained.get("policy-bicycle-asphalt-full")
    result = cli("train", "--steps", "256", *TINY, "--set", f"init={start.ref}", "--name", "fine-tuned",
                 "--set", "evaluate=false", "--set", "ppo.lr=1e-9")
    assert result.exit_code == 0, result.output
    tuned = trained.get("fine-tuned")
    assert any(p.startswith(f"{start.name}@sha256:{start.digest}") for p in tuned.parents)
    before, after = (load_policy(v.root).net.state_dict() for v in (start, tuned))
    weights = [k for k in before if "norm" not in k]
    assert all(torch.allclose(before[k], after[k], atol=1e-5) for k in weights), "a fresh network, not the init"
    refused = cli("train", "--steps", "256", *TINY, "--set", f"init={start.ref}", "--obs", "speed")
    assert refused.exit_code != 0 and "needs" in refused.output


def test_the_bundle_runs_without_training_code_and_carries_its_normalisation(trained: Registry) -> None:
    policy = load_policy(trained.get("policy-bicycle-asphalt-full").root)
    assert float(policy.net.ego_norm.count) > 0  # statistics from the rollouts travel with the weights
    ego, waypoints = torch.randn(5, 7), torch.randn(5, 10, 4)
    action = policy.net.act(ego, waypoints)
    assert action.shape == (5, 2) and action.abs().max() <= 1 and torch.equal(action, policy.net.act(ego, waypoints))


def test_a_bundle_from_before_the_last_action_loads_and_a_forged_layout_does_not(tmp_path: Path) -> None:
    observation = ObservationSpec(last_action=False)  # bundles before the previous command joined the observation
    save_policy(tmp_path, ActorCritic(PolicySpec(observation.ego_dim)), observation, 0.1, {})
    spec = json.loads((tmp_path / "policy.json").read_text())
    del spec["observation"]["last_action"]
    (tmp_path / "policy.json").write_text(json.dumps(spec))
    assert load_policy(tmp_path).observation == observation

    spec["observation"]["ego"]["names"][-1] = "height"
    (tmp_path / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(PolicyError, match="cannot be loaded.*ego layout"):
        load_policy(tmp_path)


@pytest.mark.parametrize("fmt", ["s2s.policy-bundle/2", None])
def test_a_bundle_of_an_unknown_format_is_refused_in_one_line(tmp_path: Path, fmt: str | None) -> None:
    observation = ObservationSpec()
    save_policy(tmp_path, ActorCritic(PolicySpec(observation.ego_dim)), observation, 0.1, {})
    spec = json.loads((tmp_path / "policy.json").read_text())
    spec["format"] = fmt
    (tmp_path / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(PolicyError, match=r"cannot be loaded .*format .*this s2s reads s2s.policy-bundle/1"):
        load_policy(tmp_path)


@pytest.mark.parametrize("steering", [{"lateral_g": -1.0}, {"max_steer_rad": 1e9, "lateral_g": 2.0}, {"gain": 2.0}])
def test_a_forged_steering_envelope_is_refused_when_the_bundle_loads(tmp_path: Path, steering: dict) -> None:
    observation = ObservationSpec()
    save_policy(tmp_path, ActorCritic(PolicySpec(observation.ego_dim)), observation, 0.1, {"steering": steering})
    with pytest.raises(PolicyError, match="^policy .*cannot be loaded.*SteeringEnvelope") as err:
        load_policy(tmp_path)
    assert "\n" not in str(err.value)


def test_training_ends_with_a_mini_val_evaluation(trained: Registry) -> None:
    ev = trained.get("eval-policy-bicycle-asphalt-full-mini-val", kind="evaluation")
    m = ev.metrics
    for key in ("cte_m", "ade_m", "fde_m", "pte_m", "he_rad", "ste_mps", "success_pct", "collision_pct",
                "off_road_pct"):
        assert key in m and m[key] == m[key]  # present and not NaN
    assert m["scenes"] == 150 and m["episodes"] >= 150
    assert ev.metadata["surface"] == "asphalt"
    assert ev.metadata["train_seed"] == trained.get("policy-bicycle-asphalt-full").metadata["train_seed"] == 0
    assert {p.split("@")[0] for p in ev.parents} == {"policy-bicycle-asphalt-full", "dyn-bicycle", "scenes-mini-val"}


def test_episodes_parquet_has_the_documented_columns_and_types_for_an_outside_reader(trained: Registry) -> None:
    import duckdb

    from s2s.core.artifacts import EVALUATION

    ev = trained.get("eval-policy-bicycle-asphalt-full-mini-val", kind="evaluation")
    path = ev.path(EVALUATION.episodes)
    types = {row[0]: row[1] for row in duckdb.sql(f"DESCRIBE SELECT * FROM '{path}'").fetchall()}
    assert types == {"scene": "INTEGER", "agent": "INTEGER", "scene_name": "VARCHAR",
                     **dict.fromkeys(("success", "collision", "off_road", "diverged", "fault", "timeout"), "BOOLEAN"),
                     **dict.fromkeys(("cte_m", "pte_m", "he_rad", "ste_mps", "fde_m"), "FLOAT"),
                     "steps": "INTEGER", "episode_return": "FLOAT"}
    rows, mean_cte, outcomes = duckdb.sql(
        f"SELECT count(*), avg(cte_m), sum(success::INT + collision::INT + off_road::INT + diverged::INT + "
        f"timeout::INT) FROM '{path}'").fetchall()[0]
    assert rows == ev.metrics["episodes"] and outcomes == rows  # every episode ended one way
    assert mean_cte == pytest.approx(ev.metrics["cte_m"], rel=1e-5)


def test_evaluate_on_turning_scenes_defaults_to_ice_from_three_seconds(trained: Registry, cli) -> None:
    cli.registry_path = trained.root
    result = cli("evaluate", "--scenes", "turning", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    ev = trained.get(out["ref"])
    assert ev.metadata["surface"] == "ice-from-3s" and ev.metrics["scenes"] == 200
    assert ev.metrics["episodes"] == 200  # one controlled vehicle per turning scene


@pytest.mark.parametrize(("args", "message"), [
    (["--surface-schedule", "mixed", "--dynamics", "dyn-bicycle"], "needs a surface-conditional dynamics model"),
    (["--surface-schedule", "mixed"], "holds no surface-conditional dynamics model"),
    (["--dynamics", "no-such-model"], "no-such-model"),
    (["--obs", "pixels"], "obs"),
    (["--set", "env.box_scale=2"], "box_scale"),
])
def test_bad_train_input_is_one_line_and_publishes_nothing(trained: Registry, cli, args: list[str],
                                                           message: str) -> None:
    cli.registry_path = trained.root
    before = len(trained.list())
    result = cli("train", "--steps", "64", *TINY, *args)
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr
    assert len(trained.list()) == before


def test_a_killed_training_run_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    reg = Registry(tmp_path / "registry")
    publish_model(reg, "bicycle")
    args = [sys.executable, "-m", "s2s", "--registry", str(reg.root), "train", "--steps", "6144", *TINY,
            "--set", "ppo.checkpoint_every=1", "--set", "evaluate=false"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list((reg.root / "runs").glob("*/checkpoint.pt")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert reg.newest("policy") is None  # nothing published by the killed run
    done = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "resuming from the checkpoint at iteration" in done.stderr
    policy = reg.get("policy-bicycle-asphalt-full")
    curve = json.loads(policy.path("training.json").read_text())["curve"]
    assert policy.metrics["steps"] == 6144 and curve[-1]["frames"] == 6144
    assert [row["iteration"] for row in curve] == list(range(1, len(curve) + 1))
    assert not list((reg.root / "runs").glob("*/checkpoint.pt"))  # a published run leaves no checkpoint
