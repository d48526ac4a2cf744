"""`s2s reproduce --jobs N`: steps side by side, each in a process of its own, as soon as their inputs exist."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from s2s.core.errors import S2SError
from s2s.core import heap
from s2s.core.pipeline.jobs import Pool, child_step, inputs_of, levels, run_child, share, threads_per_job
from s2s.core.pipeline.plan import Step, plan
from s2s.core.pipeline.stages import STAGES
from s2s.core.pipeline.reproduce import STEP_KEY, Runner, run_steps
from s2s.core.registry import Registry
from s2s.core.stages.collect import CollectConfig
from s2s.core.stages.deploy import DeployConfig
from s2s.core.stages.scenes import ScenesConfig
from s2s.core.stages.train import TrainConfig
from tests.conftest import REPO
from tests.helpers.models import publish_model
from tests.processes import STARTUP_S, started_in_the_background, wait_for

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
    assert share({"workers": 2, "runs": 10}, DeployConfig.RUN_ONLY, 2) == {"workers": 1, "runs": 10}
    assert share({"workers": 2}, CollectConfig.RUN_ONLY, 2) == {"workers": 2}  # collect's workers shape its data


def test_a_step_that_runs_alone_gets_the_whole_machine_and_every_step_the_heap_mode() -> None:
    deploy = Step("deploy/x", "deploy", {"track": "putnam", "workers": 2})
    train = Step("train/x", "train", {"dynamics": "dyn-bicycle", "scenes": "scenes-train"})
    deploy_config = DeployConfig(workers=2)
    alone = child_step(deploy, deploy_config, {}, Path("reg"), jobs=2, show_progress=False)
    beside = child_step(train, TrainConfig(dynamics="dyn-bicycle"), {}, Path("reg"), jobs=2, show_progress=False)
    assert alone.config["workers"] == 2 and alone.threads == threads_per_job(1)
    assert beside.threads == threads_per_job(2) and alone.heap == beside.heap == heap.mode()


def test_a_step_that_needs_the_machine_runs_alone() -> None:
    with Pool(2) as pool:
        assert not pool.busy(alone=True)
        pool.running[object()] = (Step("train/x", "train"), 0.0)  # type: ignore[index]
        assert pool.busy(alone=True) and not pool.busy(alone=False)
        pool.running[object()] = (Step("deploy/x", "deploy"), 0.0)  # type: ignore[index]
        assert pool.busy(alone=False)
        pool.running.clear()


# A quick step beside a long one (and a step that reads the long one), in a parent that takes SIGTERM as
# the CLI does. The PPO run writes a checkpoint every 10 iterations of 8 rows: seconds apart.
QUICK_AND_LONG = textwrap.dedent("""
    import sys
    from pathlib import Path
    from s2s.core.pipeline.plan import Step
    from s2s.core.pipeline.reproduce import Runner, run_steps
    from s2s.core.registry import Registry
    from s2s.core.registry.store import PUBLISHED
    from s2s.core.signals import terminate_as_interrupt
    if __name__ == "__main__":
        terminate_as_interrupt()
        steps = [Step("scenes/quick", "scenes", {"set": "train", "count": 4, "seed": 0}),
                 Step("train/long", "train", {"dynamics": "dyn-bicycle", "steps": 10**9, "env.worlds": 8,
                                              "ppo.minibatch": 256, "train_scenes": 8, "evaluate": False}),
                 Step("evaluate/long", "evaluate", {"policy": "@train/long", "scenes": "@scenes/quick"})]
        try:
            run_steps(steps, Registry(Path(sys.argv[1])), Runner("test", jobs=2, show_progress=False))
        except KeyboardInterrupt:
            print("published:", *PUBLISHED, file=sys.stderr)  # what the CLI names after an interrupt
            raise
""")


def test_sigterm_to_a_background_run_stops_it_after_a_step_beside_the_running_one_has_ended(tmp_path) -> None:
    """`kill PID` to a run started in the background (SIGINT ignored), once a step beside the running one
    has ended: the running PPO step stops at a checkpoint and the run exits with nothing left behind. With
    a process pool it hung for ever on the idle worker that replaced the ended step's."""
    root = tmp_path / "reg"
    publish_model(Registry(root), "bicycle")
    proc = subprocess.Popen([sys.executable, "-c", QUICK_AND_LONG, str(root)], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=started_in_the_background)
    try:
        checkpoint = wait_for(lambda: Registry(root).list("scenes") and
                              next((root / "runs").glob("train-*/checkpoint.pt"), None), STARTUP_S)  # in PPO
        written = checkpoint.stat().st_mtime_ns
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=120)
        # every process of the run's session — steps lead groups of their own, not sessions — must go (the
        # resource tracker leaves last, once no process holds its pipe)
        session_gone = _session_gone(proc.pid, timeout_s=30)
    finally:
        _kill_session(proc)
    assert proc.returncode != 0 and stderr.strip().splitlines()[-1] == "KeyboardInterrupt", stderr[-2000:]
    assert "Exception in thread" not in stderr, stderr[-2000:]
    assert session_gone, "processes of the run left behind"
    assert checkpoint.stat().st_mtime_ns > written, "the PPO step did not stop at a checkpoint of its own"
    assert Registry(root).list("policy") == []
    assert "published: scenes-train:v1" in stderr, "the step published in its own process went unnamed"


def test_a_step_whose_process_is_killed_fails_its_dependents_and_the_run_says_which(tmp_path) -> None:
    root = tmp_path / "reg"
    publish_model(Registry(root), "bicycle")
    proc = subprocess.Popen([sys.executable, "-c", QUICK_AND_LONG, str(root)], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        # once the quick step's process has gone, the one step left running is the long one
        wait_for(lambda: Registry(root).list("scenes") and any((root / "runs").glob("train-*"))
                 and len(_step_leaders(proc.pid)) == 1, STARTUP_S)
        os.kill(_step_leaders(proc.pid)[0], signal.SIGKILL)  # as the kernel's OOM killer would: one process
        out, err = proc.communicate(timeout=120)
    finally:
        _kill_session(proc)
    assert proc.returncode != 0, err[-2000:]
    assert "the process of step train/long ended without an answer (killed by signal 9" in err, err[-2000:]
    assert "evaluate/long: not run (train/long failed)" in out and "published scenes-train:v1" in out
    assert Registry(root).list("policy") == [] and Registry(root).list("evaluation") == []


def _step_leaders(parent: int) -> list[int]:
    """The steps' processes under ``parent`` (each step leads a process group of its own)."""
    children = subprocess.run(["pgrep", "-P", str(parent)], capture_output=True, text=True).stdout.split()
    return [int(pid) for pid in children if _group_of(int(pid)) == int(pid)]


def _group_of(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:  # it ended meanwhile
        return None


def _session_gone(session: int, timeout_s: float) -> bool:
    try:
        return wait_for(lambda: subprocess.run(["pgrep", "-s", str(session)], capture_output=True).returncode == 1,
                        timeout_s)
    except AssertionError:
        return False


def _kill_session(proc: subprocess.Popen) -> None:
    """Whatever of a test's run is left, steps in groups of their own included (a failed test must not
    leave a PPO run going)."""
    proc.kill()
    subprocess.run(["pkill", "-KILL", "-s", str(proc.pid)], check=False)
    proc.communicate()


def test_a_retried_step_returns_what_its_dead_attempt_published_instead_of_running_again(tmp_path,
                                                                                         monkeypatch) -> None:
    registry = Registry(tmp_path / "reg")
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # in this process: keep the suite's threads
    runs = []
    scenes = STAGES["scenes"]
    monkeypatch.setitem(STAGES, "scenes", dataclasses.replace(scenes, run=lambda *a, **k: runs.append(1)
                                                              or scenes.run(*a, **k)))
    step = Step("scenes/a", "scenes", {"set": "train", "count": 4, "seed": 0})
    task = dataclasses.replace(child_step(step, ScenesConfig(set="train", count=4, seed=0),
                                          {STEP_KEY: "k1", "reproduce_profile": "test"}, registry.root, jobs=1,
                                          show_progress=False), own_group=False)
    first = run_child(task)
    second = run_child(task)  # as a Ray retry of an attempt that died after publishing would
    assert first == second and len(registry.list()) == 1 and len(runs) == 1
    run_child(dataclasses.replace(task, rerun=True))  # the report's steps are rebuilt every time
    assert len(runs) == 2


def test_the_plan_is_a_graph_whose_levels_give_its_critical_path_and_width() -> None:
    steps = plan("default", seeds=3)
    graph = levels(steps + [Step("report", "report", {"table": "all"})])
    assert [{step.stage for step in level} for level in graph] == [
        {"scenes", "collect"}, {"distill", "deploy"}, {"distill", "train"},  # the experts deploy at once
        {"train", "evaluate", "deploy", "efficiency"}, {"evaluate", "deploy"}, {"report"}]
    # ddm-re-c waits for the ddm it is built on, its 3 policies × 3 seeds for it; every other policy trains
    # as soon as its own model is made
    assert [s.id for s in graph[2] if s.stage == "distill"] == ["distill/ddm-re-c"]
    assert sum(s.stage == "train" for s in graph[2]) == 27 and sum(s.stage == "train" for s in graph[3]) == 9
    assert sum(map(len, graph)) == len(steps) + 1


def test_a_ray_address_where_nothing_answers_is_one_line_at_once() -> None:
    import socket

    from s2s.core.errors import ConfigError
    from s2s.core.cluster import _answers

    with socket.socket() as free:  # a port nothing listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    with pytest.raises(ConfigError, match=f"ray_address = '127.0.0.1:{port}': no Ray cluster answers there"):
        _answers(f"127.0.0.1:{port}")
    _answers("auto")  # Ray's to resolve


def test_an_interrupted_run_names_what_a_step_published_before_it_could_answer(tmp_path) -> None:
    """Found by step key: a version published by a step that never answered is named; one that was there
    before the step started (the report's earlier build, say) is not, nor a step that published nothing."""
    from s2s.core.pipeline.reproduce import _published_by

    registry = Registry(tmp_path / "reg")
    with registry.stamped("dynamics", **{STEP_KEY: "cut-short"}):
        published = publish_model(registry, "bicycle")
    with registry.stamped("dynamics", **{STEP_KEY: "built-before"}):
        earlier = publish_model(registry, "ddm")
    submitted = {"a": ("dynamics", "cut-short", None), "b": ("dynamics", "built-before", earlier.digest),
                 "c": ("dynamics", "never-published", None)}
    assert _published_by(registry, submitted) == [published.ref]
