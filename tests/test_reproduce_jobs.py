"""`s2s reproduce --jobs N`: steps side by side, each in a process of its own, as soon as their inputs exist."""

from __future__ import annotations

import pytest

from s2s.core.errors import S2SError
from s2s.core.pipeline.jobs import Pool, inputs_of, share
from s2s.core.pipeline.plan import Step, plan
from s2s.core.pipeline.reproduce import STEP_KEY, Runner, run_steps
from s2s.core.registry import Registry

SCENES = [Step("scenes/a", "scenes", {"set": "train", "count": 6, "seed": 0}),
          Step("scenes/b", "scenes", {"set": "train", "count": 6, "seed": 1, "name": "scenes-b"})]


def _published(registry: Registry) -> dict[str, tuple[str, tuple]]:
    """Each published version's step key and its files' hashes, by name."""
    return {v.name: (v.metadata[STEP_KEY], tuple(sorted((f.path, f.sha256) for f in v.files)))
            for v in registry.list()}


def test_side_by_side_publishes_what_one_at_a_time_publishes_and_resumes_the_same(tmp_path) -> None:
    one, two = Registry(tmp_path / "one"), Registry(tmp_path / "two")
    run_steps(SCENES, one, Runner("test"), log=lambda _: None)
    lines: list[str] = []
    outcomes = run_steps(SCENES, two, Runner("test", jobs=2), log=lines.append)
    assert _published(one) == _published(two) and len(_published(two)) == 2
    assert [o.step.id for o in outcomes] == ["scenes/a", "scenes/b"] and not any(o.skipped for o in outcomes)
    assert sum("running" in line for line in lines) == 2
    again = run_steps(SCENES, one, Runner("test", jobs=2), log=lambda _: None)  # a rerun skips every step
    assert all(o.skipped for o in again) and len(one.list()) == 2


def test_a_failed_step_fails_its_dependents_and_the_others_still_run(tmp_path) -> None:
    registry = Registry(tmp_path / "reg")
    steps = [Step("scenes/bad", "scenes-import", {"paths": [str(tmp_path / "no-such-scenario.json")]}),
             Step("train/on-bad", "train", {"dynamics": "dyn-bicycle", "scenes": "@scenes/bad", "steps": 10}),
             *SCENES]
    lines: list[str] = []
    with pytest.raises(S2SError, match="no-such-scenario"):
        run_steps(steps, registry, Runner("test", jobs=2), log=lines.append)
    assert sorted(v.name for v in registry.list()) == ["scenes-b", "scenes-train"]
    assert any("train/on-bad: not run (scenes/bad failed)" in line for line in lines)
    assert any("scenes/bad: failed" in line for line in lines)


def test_steps_wait_for_their_inputs_and_the_machine_is_shared() -> None:
    steps = {step.id: step for step in plan("smoke")}
    assert inputs_of(steps["distill/trans-c"]) == {"collect/mixed"}
    assert inputs_of(steps["train/trans-asphalt-full"]) == {"distill/trans", "scenes/train"}
    assert share({"workers": 2, "runs": 10}, ("device", "threads", "workers"), 2) == {"workers": 1, "runs": 10}
    assert share({"workers": 2}, ("device", "threads"), 2) == {"workers": 2}  # collect's workers shape its data


def test_a_step_that_needs_the_machine_runs_alone() -> None:
    with Pool(2) as pool:
        assert not pool.busy(alone=True)
        pool.running[object()] = (Step("train/x", "train"), 0.0)  # type: ignore[index]
        assert pool.busy(alone=True) and not pool.busy(alone=False)
        pool.running[object()] = (Step("deploy/x", "deploy"), 0.0)  # type: ignore[index]
        assert pool.busy(alone=False)
        pool.running.clear()
