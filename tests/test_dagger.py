"""`s2s dagger` at toy scale: a round end to end, resumed after a failure, with its lineage and its tables."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict

import pytest

from s2s.core import conventions as cv
from s2s.core.artifacts import DeploymentMeta, DynamicsMeta, RoundMeta
from s2s.core.errors import S2SError
from s2s.core.pipeline import stages as stage_table
from s2s.core.pipeline.dagger import DaggerConfig, plan, starting_point
from s2s.core.registry import Registry
from s2s.core.registry.refs import digest_ref
from s2s.core.report.build import MISSING, build
from s2s.core.report.tables import BY_KEY
from tests.conftest import Cli

TINY_TRAIN = ("--set", "env.worlds=16", "--set", "ppo.minibatch=1024", "--set", "policy.backbone=32",
              "--set", "evaluate=false", "--steps", "4096")
TINY_DISTILL = ("--set", "epochs=1", "--set", "windows_per_epoch=1024", "--set", "eval_windows=200",
                "--set", "d_model=16", "--set", "hidden=16", "--set", "layers=1", "--set", "horizon=4")
ROUND = ("dagger", "--policy", "p0", "--rounds", "1", "--duration", "10s", "--ice-patches", "1",
         "--set", "workers=1", "--set", "train_steps=4096", "--set", "distill_epochs=1", "--set", "runs=1",
         "--set", "eval_scenes=scenes-train")


@pytest.fixture(scope="module")
def start(tmp_path_factory) -> Registry:
    """Round 0: a short scripted dataset, a model on it and a policy trained in it (toy sizes)."""
    registry = Registry(tmp_path_factory.mktemp("dagger") / "registry")
    cli = Cli(registry.root)
    for args in (("collect", "--duration", "40s", "--set", "raw_log=false", "--set", "driver.supervisor.episode_s=4"),
                 ("distill", "--model", "ddm-re-c", *TINY_DISTILL, "--name", "d0"),
                 ("scenes", "generate", "--set", "count=8"),
                 ("train", "--dynamics", "d0", "--surface-schedule", "mixed", *TINY_TRAIN, "--name", "p0")):
        result = cli(*args)
        assert result.exit_code == 0, f"{args[0]}: {result.stderr}"
    yield registry
    registry.close()


def test_a_round_resumes_after_a_failure_and_records_its_lineage(start: Registry, monkeypatch) -> None:
    cli = Cli(start.root)

    def killed(*args, **kwargs):
        raise S2SError("the machine went down")

    monkeypatch.setitem(stage_table.STAGES, "train", dataclasses.replace(stage_table.STAGES["train"], run=killed))
    assert cli(*ROUND).exit_code != 0  # stopped at round 1's training
    monkeypatch.undo()
    result = cli("--json", *ROUND)
    assert result.exit_code == 0, result.stderr
    steps = {s["id"]: s for s in json.loads(result.stdout)["steps"]}
    assert [i for i, s in steps.items() if s["skipped"]] == [
        "dagger/r0/evaluate", "dagger/r0/deploy", "dagger/r1/collect", "dagger/r1/distill"]
    # Lineage: the round's data from p0, its model from d0 and that data, its policy from p0 and that model.
    get = lambda step: start.get(steps[step]["ref"])  # noqa: E731
    names = lambda version: sorted(start.resolve(p).name for p in version.parents)  # noqa: E731
    assert names(get("dagger/r1/collect")) == ["p0"]
    assert names(get("dagger/r1/distill")) == sorted(["d0", "p0-data-r1", "pybullet-mixed"])
    assert names(get("dagger/r1/train")) == sorted(["p0", "p0-dyn-r1", "scenes-train"])
    assert get("dagger/r1/deploy").metadata["dagger_round"] == 1
    assert get("dagger/r0/deploy").metadata["dagger_start"].startswith("p0")
    rounds = json.loads(result.stdout)["rounds"]
    assert [row["round"] for row in rounds] == [0, 1]
    assert rounds[1]["Policy data, before (m)"] is not None and rounds[1]["Dist. (%)"] is not None
    assert rounds[1]["policy"] == steps["dagger/r1/train"]["ref"] and rounds[0]["policy"].startswith("p0")


def test_the_rounds_fill_their_report_table(start: Registry) -> None:
    cli = Cli(start.root)
    assert cli(*ROUND).exit_code == 0  # done already by the test above, or now
    report = cli("report", "--table", "redistill-model", "--set", "figures=false")
    assert report.exit_code == 0, report.stderr
    filled = [line for line in report.stdout.splitlines() if line.startswith("| 1 ")]
    assert len(filled) == 1, report.stdout
    # Round 1's model on the driver's data and on the policy's, before and after (seconds of toy driving hold
    # no window wholly on ice, so the ice columns may stay empty).
    driver, _, before, after = [cell.strip() for cell in filled[0].strip("|").split("|")][1:5]
    assert MISSING not in (driver, before, after) and float(before) > 0 and float(after) > 0


def _putnam_deployment(registry: Registry, name: str, distance: float, **stamp) -> None:
    """A deployment's metadata as `s2s deploy` records it for a DDM + Re-C asphalt + ice policy on Putnam
    with 7 patches (files do not matter to the table)."""
    traits = {"family": "ddm-re-c", "surface_schedule": "mixed", "obs": "full", "oracle_label": False,
              "last_action": True, "train_seed": 0}
    meta = DeploymentMeta("pybullet", "policy", "putnam", 7, 1.0, "race-envelope", cv.ICE_MU)
    with registry.publish(name, "evaluation", metrics={"distance_pct": distance}) as out:
        (out.path / "deployment.json").write_text("{}")
        out.metadata.update(asdict(meta), policy=f"{name}-policy", **traits, **stamp)


def test_the_studys_table_skips_a_rounds_deployment_and_the_rounds_table_takes_it(registry: Registry) -> None:
    _putnam_deployment(registry, "study", 40.0)
    _putnam_deployment(registry, "round", 90.0, **asdict(RoundMeta(1, "p@sha256:00")))  # newer, same traits
    study = build(registry, BY_KEY["ice-patch"])
    row = next(i for i, cells in enumerate(study.cells) if cells[:2] == ["DDM + Re-C", "Asphalt + Ice"])
    assert [v.name for v in study.groups[row]] == ["study"]
    rounds = build(registry, BY_KEY["redistill-transfer"])
    taken = {tuple(cells[:2]): [v.name for v in group] for cells, group in zip(rounds.cells, rounds.groups)}
    assert taken[("1", "7 ice patches")] == ["round"] and taken[("0", "7 ice patches")] == []


def test_a_model_on_a_fixed_base_keeps_that_base_in_every_round(start: Registry) -> None:
    """A policy's model built on a fixed base (distill --base) is re-distilled on that base, pinned by digest;
    a model without one stays without."""
    cli = Cli(start.root)
    data = DynamicsMeta.of(start.get("d0")).dataset  # the round-0 data, whatever the tests before added
    for args in (("distill", "--model", "ddm", *TINY_DISTILL, "--dataset", data, "--name", "b0"),
                 ("distill", "--model", "ddm-re-c", *TINY_DISTILL, "--dataset", data, "--base", "b0", "--name", "d1"),
                 ("train", "--dynamics", "d1", "--surface-schedule", "mixed", *TINY_TRAIN, "--name", "p1")):
        result = cli(*args)
        assert result.exit_code == 0, f"{args}: {result.stderr}"
    b0 = start.get("b0")
    rounds = lambda policy: [s.settings for s in plan(DaggerConfig(policy=policy, rounds=2),  # noqa: E731
                                                      starting_point(start, policy)) if s.stage == "distill"]
    assert [r["base"] for r in rounds("p1")] == [digest_ref(b0.name, b0.digest)] * 2
    assert [r["base"] for r in rounds("p0")] == ["", ""]


def test_policy_weight_gives_the_policys_data_its_share_of_each_redistillation(start: Registry) -> None:
    first = starting_point(start, "p0")
    distills = lambda weight: [s.settings for s in plan(DaggerConfig(policy="p0", rounds=2, policy_weight=weight),  # noqa: E731
                                                      first) if s.stage == "distill"]
    one, two = distills(0.5)
    assert one["mix_weights"] == [0.5, 0.5] and two["mix_weights"] == [0.5, 0.25, 0.25]
    assert len(two["more_datasets"]) + 1 == len(two["mix_weights"])  # one weight per dataset, in order
    assert all("mix_weights" not in d for d in distills(0.0))  # by size, as before the option


def test_a_round_fine_tunes_its_model_on_rollouts(start: Registry) -> None:
    """Each round's distillation runs at the round's fine-tuning rate and on the round's rollout loss, whatever
    the starting model was trained with (its other settings are inherited)."""
    d0 = start.get("d0")
    cfg = DaggerConfig(policy="p0", rounds=2, distill_lr=2e-4, distill_rollout=4)
    distills = [s.settings for s in plan(cfg, starting_point(start, "p0")) if s.stage == "distill"]
    assert d0.config["lr"] == 1e-3 and d0.config["rollout_steps"] == 1
    assert [(d["lr"], d["rollout_steps"]) for d in distills] == [(2e-4, 4)] * 2
    assert all(d["hidden"] == d0.config["hidden"] for d in distills)

