"""`s2s reproduce --executor ray`: the steps as tasks of a real local Ray instance (the ``local_ray`` fixture)."""

from __future__ import annotations

import json

import pytest

from s2s.core.artifacts import DYNAMICS, POLICY
from s2s.core.errors import S2SError
from s2s.core.pipeline.plan import Step
from s2s.core.pipeline.reproduce import Runner, run_steps
from s2s.core.registry import Registry
from tests.test_reproduce_jobs import SCENES, _published

ray = pytest.importorskip("ray")


def test_ray_tasks_publish_what_the_local_executor_publishes(tmp_path, local_ray) -> None:
    local, remote = Registry(tmp_path / "local"), Registry(tmp_path / "ray")
    run_steps(SCENES, local, Runner("test"), log=lambda _: None)
    lines: list[str] = []
    outcomes = run_steps(SCENES, remote, Runner("test", jobs=2, executor="ray"), log=lines.append)
    assert _published(local) == _published(remote) and not any(o.skipped for o in outcomes)
    again = run_steps(SCENES, remote, Runner("test", executor="ray"), log=lambda _: None)
    assert all(o.skipped for o in again) and len(remote.list()) == 2


def test_under_ray_a_failed_step_fails_only_its_dependents(tmp_path, local_ray) -> None:
    registry = Registry(tmp_path / "reg")
    steps = [Step("scenes/bad", "scenes-import", {"paths": [str(tmp_path / "no-such-scenario.json")]}),
             Step("train/on-bad", "train", {"dynamics": "dyn-bicycle", "scenes": "@scenes/bad", "steps": 10}),
             *SCENES]
    lines: list[str] = []
    with pytest.raises(S2SError, match="no-such-scenario") as raised:
        run_steps(steps, registry, Runner("test", jobs=2, executor="ray"), log=lines.append)
    # the step's own error, one line, not Ray's wrapper with the remote traceback in its text
    assert not isinstance(raised.value, ray.exceptions.RayError) and "\n" not in str(raised.value)
    assert sorted(v.name for v in registry.list()) == ["scenes-b", "scenes-train"]
    assert any("train/on-bad: not run (scenes/bad failed)" in line for line in lines)



# The study's chain at its smallest: every stage a step reads from the one before, in a plan of its own.
CHAIN = [
    Step("scenes/train", "scenes", {"set": "train", "count": 6, "seed": 0}),
    Step("collect/asphalt", "collect", {"surfaces": ["asphalt"], "duration": "30s", "workers": 2, "raw_log": False}),
    Step("distill/bicycle", "distill", {"model": "bicycle", "dataset": "@collect/asphalt", "epochs": 1,
                                        "windows_per_epoch": 256, "validation_windows": 64, "eval_windows": 32,
                                        "batch_size": 64, "warmup_steps": 2}),
    Step("train/bicycle", "train", {"dynamics": "@distill/bicycle", "scenes": "@scenes/train", "evaluate": False,
                                    "steps": 1024, "env.worlds": 8, "ppo.minibatch": 256, "policy.backbone": 16}),
    Step("evaluate/bicycle", "evaluate", {"policy": "@train/bicycle", "scenes": "@scenes/train"}),
]


def test_the_chain_of_stages_under_ray_publishes_what_the_local_executor_publishes(tmp_path, local_ray) -> None:
    local, remote = Registry(tmp_path / "local"), Registry(tmp_path / "ray")
    run_steps(CHAIN, local, Runner("test", jobs=2), log=lambda _: None)
    run_steps(CHAIN, remote, Runner("test", jobs=2, executor="ray"), log=lambda _: None)
    assert _content(remote) == _content(local) and len(_content(remote)) == len(CHAIN)


CURVES = {DYNAMICS.training, POLICY.training}  # training curves: they carry wall times


def _content(registry: Registry) -> dict[str, tuple]:
    """Each version's files by hash and its metrics, less what times the run: the training curves' wall
    times (so a distilled model's or a policy's digest is never repeated) and its speeds."""
    return {v.name: (sorted((f.path, f.sha256) for f in v.files if f.path not in CURVES),
                     [_untimed(json.loads(v.path(f.path).read_text())) for f in v.files if f.path in CURVES],
                     _untimed(v.metrics))
            for v in registry.list()}


# What a run's own pace sets: wall times of the curves' rows and of the run, and speeds.
TIMINGS = {"wall_s", "collect_s", "update_s", "sps", "agent_sps", "train_minutes", "sim_seconds_per_second"}


def _untimed(obj):
    if isinstance(obj, dict):
        return {k: _untimed(v) for k, v in obj.items() if k not in TIMINGS}
    return [_untimed(v) for v in obj] if isinstance(obj, list) else obj
