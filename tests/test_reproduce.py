"""`s2s reproduce`: the whole matrix end to end at smoke scale, killed with SIGKILL and resumed; then every
table of `s2s report --table all` is filled."""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from s2s.core.pipeline.plan import PROFILES, plan
from s2s.core.pipeline.reproduce import STEP_KEY, ReproduceConfig, step_key
from s2s.core.registry import Registry
from s2s.core.report.build import MISSING
from s2s.core.report.tables import TABLES
from s2s.core.stages.collect import CollectConfig
from s2s.core.stages.deploy import DeployConfig
from tests.conftest import REPO, run_s2s

KILL_AFTER = 5  # published steps (the scene sets and both datasets); the kill lands in the first distill


def test_every_profile_plans_each_input_before_its_use() -> None:
    for profile in PROFILES:
        seen: set[str] = set()
        for step in plan(profile):
            inputs = {v[1:] for v in step.settings.values() if isinstance(v, str) and v.startswith("@")}
            assert inputs <= seen, f"{profile}: {step.id} uses {inputs - seen} before they are made"
            assert step.id not in seen, f"{profile}: {step.id} twice"
            seen.add(step.id)


def test_the_residual_family_is_distilled_on_the_profiles_own_base_model() -> None:
    for profile in PROFILES:
        distills = {s.settings["model"]: s.settings for s in plan(profile) if s.stage == "distill"}
        assert distills["ddm-re-c"]["base"] == "@distill/ddm", profile
        assert all("base" not in settings for model, settings in distills.items() if model != "ddm-re-c")


def test_seeds_train_every_policy_once_per_seed_and_keep_the_first_seeds_steps() -> None:
    one, three = plan("default", seed=4), plan("default", seed=4, seeds=3)
    assert [s.id for s in one] == [s.id for s in three if not s.id.endswith(("/seed5", "/seed6"))]
    trains = [s for s in three if s.stage == "train"]
    assert len(trains) == 3 * sum(s.stage == "train" for s in one)
    assert sorted({s.settings["seed"] for s in trains}) == [4, 5, 6]
    names = [s.settings.get("name", "") for s in trains if s.settings["seed"] != 4]
    assert all(n.startswith("policy-") and n.endswith(("-seed5", "-seed6")) for n in names) and len(set(names)) == 24
    deploys = [s for s in three if s.stage == "deploy" and "policy" in s.settings]
    assert {s.settings["policy"] for s in deploys} <= {f"@{s.id}" for s in trains}
    assert len(deploys) == 3 * sum(s.stage == "deploy" and "policy" in s.settings for s in one)
    assert sum(s.stage == "efficiency" for s in three) == sum(s.stage == "efficiency" for s in one)


def test_step_key_follows_what_a_step_makes_not_where_it_runs() -> None:
    base = DeployConfig(policy="p@sha256:" + "0" * 64, runs=2)
    assert step_key("deploy", base) == step_key("deploy", base.replace(device="cuda", threads=4))
    assert step_key("deploy", base) == step_key("deploy", base.replace(workers=2))  # same runs, side by side
    collect = CollectConfig(duration="1m")
    assert step_key("collect", collect) != step_key("collect", collect.replace(workers=2))  # slices seeded apart
    assert step_key("deploy", base) != step_key("deploy", base.replace(runs=3))
    assert step_key("deploy", base) != step_key("deploy", base.replace(policy="p@sha256:" + "1" * 64))


def test_an_option_added_later_leaves_the_keys_made_before_it_alone() -> None:
    """A study run before ``distill rollout_steps`` existed resumes after the upgrade: at its former value (1,
    what distill did before) the field is not in the step key; any other value keys the step."""
    from s2s.core.stages.distill import DistillConfig

    before = DistillConfig(model="ddm")
    assert "rollout_steps" not in before.key_dict() and "rollout_steps" in before.to_dict()
    assert {k: v for k, v in before.to_dict().items() if k != "rollout_steps"} == before.key_dict()
    assert step_key("distill", before) != step_key("distill", before.replace(rollout_steps=3))


def test_a_stage_revision_makes_its_steps_run_again(monkeypatch) -> None:
    """A model family whose structure changed cannot load its old weights: reproduce must distil again."""
    import dataclasses

    from s2s.core.pipeline.stages import STAGES
    from s2s.core.stages import distill
    from s2s.core.stages.distill import DistillConfig

    assert STAGES["distill"].revision == distill.REVISION  # the table carries the stage's own revision
    config = DistillConfig(model="bicycle", dataset="d@sha256:" + "0" * 64)
    before = step_key("distill", config)
    monkeypatch.setitem(STAGES, "distill", dataclasses.replace(STAGES["distill"], revision=distill.REVISION + 1))
    assert step_key("distill", config) != before


def test_stamped_metadata_lands_with_the_version(registry: Registry) -> None:
    with registry.stamped("dataset", **{STEP_KEY: "abc"}):
        with registry.publish("d", "dataset") as out:
            (out.path / "x").write_text("x")
        with registry.publish("r", "report") as out:
            (out.path / "x").write_text("x")
    with registry.publish("d", "dataset") as out:
        (out.path / "x").write_text("y")
    assert [v.metadata.get(STEP_KEY) for v in registry.list("dataset")] == ["abc", None]
    assert STEP_KEY not in registry.resolve("r").metadata


def test_a_bad_profile_is_refused_in_one_line(tmp_path: Path) -> None:
    result = run_s2s("--registry", str(tmp_path / "reg"), "reproduce", "--profile", "huge")
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert "profile" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "reg").exists() or not Registry(tmp_path / "reg").list()


def test_plan_lists_without_running(tmp_path: Path) -> None:
    result = run_s2s("--registry", str(tmp_path / "reg"), "reproduce", "--profile", "smoke", "--plan")
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("[")]
    assert len(lines) == len(plan("smoke")) + 1 and all(line.endswith("to run") for line in lines)
    assert not Registry(tmp_path / "reg").list()
    assert ReproduceConfig().profile == "default"


# The bound for the smoke profile on the whole 2-core machine (6.5 minutes there in the demo); a pytest-xdist
# worker runs it on its share of the cores, so it gets the bound times the number of workers.
SMOKE_BUDGET_S = 600 * int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))


@pytest.mark.timeout(3 * SMOKE_BUDGET_S)
def test_smoke_profile_survives_kill_9_and_fills_every_table(tmp_path: Path) -> None:
    registry = tmp_path / "reg"
    command = [sys.executable, "-m", "s2s", "--registry", str(registry), "reproduce", "--profile", "smoke"]
    first = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                             env={**os.environ, "COLUMNS": "200"})
    published = 0
    assert first.stdout is not None
    for line in first.stdout:
        published += ": published " in line
        if published == KILL_AFTER:
            first.send_signal(signal.SIGKILL)
            break
    first.wait(timeout=60)
    assert first.returncode == -signal.SIGKILL, "the first run ended before it could be killed"

    second = run_s2s("--registry", str(registry), "reproduce", "--profile", "smoke", env={"COLUMNS": "200"},
                     timeout=SMOKE_BUDGET_S)
    assert second.returncode == 0, second.stderr[-2000:]
    steps = [line for line in second.stdout.splitlines() if line.startswith("[")]
    assert sum(": done (" in line for line in steps) == KILL_AFTER, "the finished steps were not all skipped"
    # Nothing was made twice: one version per artifact name (the killed distill published nothing).
    versions = collections.Counter(v.name for v in Registry(registry).list())
    assert {name: n for name, n in versions.items() if n > 1} == {}

    report = run_s2s("--registry", str(registry), "report", "--table", "all", env={"COLUMNS": "300"})
    assert report.returncode == 0, report.stderr
    for table in TABLES:
        assert f"### {table.key}:" in report.stdout
    rows = [line for line in report.stdout.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) == sum(len(t.rows) + 1 for t in TABLES)  # every row, plus a header per table
    # Every cell of the study's tables is filled; the re-distillation tables are `s2s dagger`'s to fill.
    rounds = sum(len(t.rows) for t in TABLES if t.made_by == "dagger")
    assert len([row for row in rows if MISSING in row]) == rounds, "a table of the study has an empty cell"


@pytest.mark.parametrize("profile", PROFILES)
def test_profiles_build_valid_configs(profile: str, tmp_path: Path) -> None:
    """Every step's settings are fields its stage accepts, at every scale (checked without running)."""
    result = run_s2s("--registry", str(tmp_path / "reg"), "reproduce", "--profile", profile, "--plan")
    assert result.returncode == 0, result.stderr
    steps = [line for line in result.stdout.splitlines() if line.startswith("[")]
    total = len(plan(profile)) + 1  # and the report
    assert len(steps) == total and all(line.endswith(": to run") for line in steps), result.stdout[-500:]
    assert steps[-1].startswith(f"[{total}/{total}] report")
    assert not (tmp_path / "reg").exists() or not list((tmp_path / "reg" / "manifests").glob("*"))
