"""The paper's experiment matrix as a list of stage steps, at three scales.

Every table of ``s2s report`` needs some artifacts (:mod:`s2s.core.report.tables`); :func:`plan` lists the
stage runs that make all of them, in an order where each step's inputs come from earlier steps:

    scenes      train, mini-val, turning
    collect     asphalt, mixed (PyBullet datasets)
    distill     bicycle, ddm, trans on asphalt; trans-c, ddm-re-c on mixed (ddm-re-c's residual on the ddm)
    train       bicycle / ddm / trans × full / speed on asphalt;
                trans-c, ddm-re-c × asphalt / mixed schedules; those two on mixed with the oracle label
    evaluate    mini-val for the full-observation asphalt policies; turning (ice from 3 s) for the
                conditional ones
    deploy      Putnam on asphalt for bicycle / ddm / trans × full / speed; Putnam with 7 ice patches for
                ddm (asphalt) and the conditional policies; the expert and the privileged expert on both
                (the ceilings, on the asphalt dataset's car)
    efficiency  learned env against PyBullet for bicycle / ddm / trans

With ``seeds`` > 1 every policy is trained once per seed (``seed``, ``seed + 1``, …; the extra runs are
named ``policy-…-seed<k>``) and each run is evaluated and deployed; the efficiency measurements use the
first seed's policies. The report shows mean ± std across seeds.

A step's settings are config fields (dotted for nested ones); a value ``"@<step id>"`` is the artifact
that step published, pinned by digest when the plan runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from s2s.core.config import NO_TIME_LIMIT
from s2s.core.dynamics.families import CONDITIONAL, FAMILIES, PLAIN
from s2s.core.policy.naming import PREFIX, policy_name
from s2s.core.transfer.expert import EXPERTS

PROFILES = ("smoke", "default", "paper")


@dataclass(frozen=True)
class Scale:
    """How big each stage runs in a profile (the matrix itself is the same in every profile)."""

    collect: dict[str, Any]
    distill: dict[str, Any]
    train: dict[str, Any]
    deploy: dict[str, Any]
    efficiency: dict[str, Any]
    train_scenes: int
    expert_runs: int = 10  # runs of each expert deployment (a lap of Putnam takes the expert ≈ 20 s of wall time)


SCALES = {
    # End to end in a few minutes on 2 cores (CI): every table filled, nothing learned to speak of.
    "smoke": Scale(collect={"duration": "2m", "workers": 2},
                   distill={"epochs": 1, "windows_per_epoch": 2048, "validation_windows": 1000, "eval_windows": 200,
                            "batch_size": 256, "warmup_steps": 10, "d_model": 16, "hidden": 32, "layers": 1},
                   train={"steps": 4096, "env.worlds": 16, "ppo.minibatch": 1024, "policy.backbone": 32},
                   deploy={"runs": 2, "log": False}, efficiency={"learned_steps": 16, "pybullet_steps": 200},
                   train_scenes=40, expert_runs=1),
    # Policies that drive, short of the paper's: 1–2 hours on 2 cores (PPO by steps, so the time varies).
    "default": Scale(collect={"duration": "1h", "workers": 2},
                     # An epoch budget, no time limit: a wall-clock one gave the slowest family 7 of its 40
                     # epochs beside another step (--jobs 2) and the seeded study one under-trained model.
                     distill={"epochs": 40, "max_minutes": NO_TIME_LIMIT},
                     # A step budget, not a time one: the same policies on a slow or a busy machine.
                     train={"steps": 1_200_000},
                     # Two cars side by side: a deployment is the same on any number of workers.
                     deploy={"runs": 10, "workers": 2}, efficiency={},
                     train_scenes=1000),
    # The paper's scale: 8 h of data, 20-epoch distillations (the paper's took 14 minutes), 19-minute PPO
    # runs (12 M-step budget; PPO keeps its time limit until the paper-scale run sets a step budget that fits).
    "paper": Scale(collect={"duration": "4h", "workers": 2},
                   distill={"epochs": 20, "max_minutes": NO_TIME_LIMIT},
                   train={"steps": 12_000_000, "max_minutes": 19.0},
                   deploy={"runs": 10, "workers": 2}, efficiency={"worlds": 1024},
                   train_scenes=1000),
}


@dataclass(frozen=True)
class Step:
    """One stage run: ``id`` names it in the plan and in progress lines; ``stage`` is the stage module."""

    id: str
    stage: str
    settings: dict[str, Any] = field(default_factory=dict)


def plan(profile: str, seed: int = 0, seeds: int = 1) -> list[Step]:
    """The steps of ``profile`` (one of :data:`PROFILES`) with ``seeds`` training seeds per policy, in an order
    that satisfies every ``@`` input."""
    scale = SCALES[profile]
    steps = [Step("scenes/train", "scenes", {"set": "train", "count": scale.train_scenes, "seed": seed}),
             Step("scenes/mini-val", "scenes", {"set": "mini-val"}),
             Step("scenes/turning", "scenes", {"set": "turning"})]
    for surface in ("asphalt", "mixed"):
        steps.append(Step(f"collect/{surface}", "collect", {"surfaces": [surface], "seed": seed, **scale.collect}))
    for family in (*PLAIN, *CONDITIONAL):
        data = "@collect/mixed" if family in CONDITIONAL else "@collect/asphalt"
        base = FAMILIES[family].base  # a residual family is built on the profile's model of its base
        steps.append(Step(f"distill/{family}", "distill", {"model": family, "dataset": data, "seed": seed,
                                                           **({"base": f"@distill/{base}"} if base else {}),
                                                           **scale.distill}))
    policies = [(f, "asphalt", obs, False) for f in PLAIN for obs in ("full", "speed")]
    policies += [(f, schedule, "full", False) for f in CONDITIONAL for schedule in ("asphalt", "mixed")]
    policies += [(f, "mixed", "full", True) for f in CONDITIONAL]
    runs = [seed + k for k in range(seeds)]
    for run in runs:
        for family, schedule, obs, oracle in policies:
            name = _policy(family, schedule, obs, oracle)
            steps.append(Step(_seeded(f"train/{name}", run, seed), "train", {
                "dynamics": f"@distill/{family}", "scenes": "@scenes/train", "surface_schedule": schedule, "obs": obs,
                "oracle_label": oracle, "evaluate": False, "seed": run, **scale.train,
                **({"name": f"policy-{name}-seed{run}"} if run != seed else {})}))
    evaluations = [(f, "asphalt", "mini-val") for f in PLAIN]
    evaluations += [(f, s, "turning") for f in CONDITIONAL for s in ("asphalt", "mixed")]
    deploys = [(f, "asphalt", obs, False, 0) for f in PLAIN for obs in ("full", "speed")]
    deploys += [("ddm", "asphalt", "full", False, 7)]
    deploys += [(f, s, "full", False, 7) for f in CONDITIONAL for s in ("asphalt", "mixed")]
    deploys += [(f, "mixed", "full", True, 7) for f in CONDITIONAL]
    for run in runs:
        for family, schedule, scenes in evaluations:
            steps.append(_after_train(f"evaluate/{scenes}", family, "evaluate", {"scenes": f"@scenes/{scenes}"},
                                      schedule, run=(run, seed)))
        for family, schedule, obs, oracle, patches in deploys:
            steps.append(_after_train(f"deploy/ice{patches}", family, "deploy", {
                "track": "putnam", "ice_patches": patches, "seed": seed, **scale.deploy}, schedule, obs, oracle,
                run=(run, seed)))
    for controller in EXPERTS:
        for patches in (0, 7):
            steps.append(Step(f"deploy/ice{patches}/{controller}", "deploy", {
                "controller": controller, "dataset": "@collect/asphalt", "track": "putnam", "ice_patches": patches,
                "seed": seed, **scale.deploy, "runs": scale.expert_runs}))
    for family in PLAIN:
        steps.append(_after_train("efficiency", family, "efficiency", {"seed": seed, **scale.efficiency}))
    return steps


def _after_train(prefix: str, family: str, stage: str, settings: dict[str, Any], schedule: str = "asphalt",
                 obs: str = "full", oracle: bool = False, run: tuple[int, int] | None = None) -> Step:
    """A step on a trained policy; ``run`` = (its training seed, the plan's first seed)."""
    name = _policy(family, schedule, obs, oracle)
    seeded = (lambda text: _seeded(text, *run)) if run else (lambda text: text)
    return Step(seeded(f"{prefix}/{name}"), stage, {"policy": "@" + seeded(f"train/{name}"), **settings})


def _seeded(step_id: str, run: int, first: int) -> str:
    """The first seed's step keeps its plain id (so a registry made with one seed resumes unchanged)."""
    return step_id if run == first else f"{step_id}/seed{run}"


def _policy(family: str, schedule: str, obs: str, oracle: bool) -> str:
    """The name ``s2s train`` gives this policy, ``policy-`` dropped (step ids and seeded names add to it)."""
    return policy_name(family, schedule, obs, oracle).removeprefix(PREFIX)
