"""``s2s dagger``: rounds of re-distillation on the policy's own states (DAgger-style), resumable.

    s2s dagger --policy policy-ddm-re-c-mixed-full --rounds 3
    s2s dagger --policy P --rounds 2 --plan          # list the steps and which are done

A model distilled from a driver's data is wrong where that driver never went, and a policy trained in it
drives exactly there. Round r (1 … K) aggregates data from the states the round r−1 policy visits in the
high-fidelity simulator and trains again on it:

    collect   the round r−1 policy drives ``duration`` on the collection arena (``s2s collect --policy``:
              generated road courses, never an evaluation track), on the starting dataset's car
    distill   the starting model's datasets plus every round's policy data so far, warm-started from round
              r−1's model with the same recipe and split; its metrics include the error on the policy data
              before the round (``init_more_*``) and after (``more_*``)
    train     round r−1's policy trained further in round r's model (its own training config otherwise)
    evaluate  closed loop in the learned env on mini-val (``eval_scenes``)
    deploy    on the held-out track (``dev-circuit`` by default) with ``ice_patches`` patches

Round 0 (the starting policy) is evaluated and deployed the same way, for comparison. Every step is an
artifact with lineage, stamped with its round and keyed like ``s2s reproduce``'s steps: the same command
resumes after a kill.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

from s2s.core.artifacts import DYNAMICS, DynamicsMeta, PolicyMeta, RoundMeta
from s2s.core.config import NO_TIME_LIMIT, Config, option
from s2s.core.errors import ConfigError, S2SError
from s2s.core.pipeline.plan import Step
from s2s.core.pipeline.reproduce import Outcome, Runner, run_steps
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import digest_ref
from s2s.core.runtime import check_device

# Fields of the starting artifacts' configs a round does not inherit: its own names, inputs and run settings.
_NOT_INHERITED = {"name", "init", "base", "dataset", "more_datasets", "mix_weights", "dynamics", "scenes",
                  "device", "threads", "evaluate", "steps", "max_minutes"}


@dataclass(frozen=True)
class DaggerConfig(Config):
    """Which policy to improve, for how many rounds, and how big each round is."""

    policy: str = option("", "The starting policy (round 0), a ref; empty = the newest policy.")
    rounds: int = option(2, "Rounds of collect → distill → train → evaluate → deploy.", ge=1, le=10)
    surfaces: tuple[str, ...] = option(("mixed",), "Layouts the policy drives each round (collect --surface).")
    duration: str = option("1h", "Driving per layout per round (collect --duration).")
    share: float = option(0.8, "Share of that time the policy drives (the scripted driver the rest).", gt=0, le=1)
    workers: int = option(2, "Collect worker processes.", ge=1, le=64)
    distill_epochs: int = option(10, "Epochs of each warm-started distillation (no time limit: a busy machine "
                                     "fits the same model; early stopping as the starting model's recipe).", ge=1)
    distill_lr: float = option(1e-4, "Peak learning rate of each warm-started distillation (a fine-tuning rate: "
                                     "the starting model's 1e-3 first knocks it off what it had learnt).", gt=0)
    distill_rollout: int = option(3, "Steps of the model's own rollout in each re-distillation loss (distill "
                                     "rollout_steps): a one-step loss let the rounds trade the policy's ice states "
                                     "for its asphalt ones.", ge=1, le=20)
    policy_weight: float = option(0.0, "Share of each re-distillation epoch drawn from the rounds' "
                                       "collections (all so far together, each equally, their scripted share "
                                       "included; distill mix_weights); 0 = each dataset by its size.",
                                  ge=0, lt=1)
    train_steps: int = option(600_000, "PPO env steps of each round's training (from the previous policy).",
                              ge=1)
    lr: float = option(3e-4, "PPO learning rate of each round's training (a fine-tuning rate).", gt=0)
    eval_scenes: str = option("mini-val", "Scenes of the closed-loop evaluation in the learned env (a named set "
                                          "or a scenes ref).")
    track: str = option("dev-circuit", "Held-out deployment track; an evaluation track only confirms.")
    ice_patches: int = option(7, "Ice patches on the deployment track.", ge=0, le=64)
    runs: int = option(3, "Deployment runs per round.", ge=1, le=1000)
    seed: int = option(0, "Seed of the collection arenas (round r drives seed + r) and the deployments.", ge=0)
    device: str = option("auto", "Where the learned models run: auto, cpu, cuda, cuda:N (deployments: cpu).")
    plan_only: bool = option(False, "List the steps and which are done; run nothing.")

    def validate(self) -> None:
        self.check_with(device=check_device)


@dataclass(frozen=True)
class Start:
    """Round 0: the policy, the model it was trained in, that model's datasets (the first one's held-out
    episodes are its metrics) and the training scenes."""

    policy: Version
    dynamics: Version
    datasets: list[Version]
    scenes: Version
    base: Version | None = None  # the fixed base the model was built on (distill --base), kept in every round


def run(cfg: DaggerConfig, registry: Registry, show_progress: bool = True, log=print) -> list[Outcome]:  # noqa: ANN001
    """Run (or list) every round's steps; one line per step."""
    start = starting_point(registry, cfg.policy)
    steps = plan(cfg, start)
    stamps = {step.id: asdict(RoundMeta(round_of(step), _pinned(start.policy))) for step in steps}  # also in each key
    return run_steps(steps, registry, Runner("dagger", cfg.device, cfg.plan_only, show_progress, stamps), log)


def starting_point(registry: Registry, ref: str) -> Start:
    # Without a ref, the newest policy that is not itself a round's (so that a rerun resumes the same chain).
    policy = registry.input(ref, "policy", "policy; run `s2s train` first or pass --policy",
                            where=lambda v: v.metadata.get("dagger_round") is None)
    dynamics = registry.resolve(PolicyMeta.of(policy).dynamics, kind="dynamics")
    scenes = next((v for v in _parents(registry, policy) if v.kind == "scenes"), None)
    if scenes is None:
        raise ConfigError(f"policy {policy.ref}: its training scenes are not in this registry (no scenes parent)")
    return Start(policy, dynamics, _datasets_of(registry, dynamics), scenes, _base_of(registry, dynamics))


def plan(cfg: DaggerConfig, start: Start) -> list[Step]:
    """Round 0's evaluation and deployment, then each round's five steps, inputs as ``@<step id>``."""
    steps = _measure(0, _pinned(start.policy), cfg)
    for r in range(1, cfg.rounds + 1):
        previous_policy = "@dagger/r%d/train" % (r - 1) if r > 1 else _pinned(start.policy)
        previous_model = "@dagger/r%d/distill" % (r - 1) if r > 1 else _pinned(start.dynamics)
        steps.append(Step(f"dagger/r{r}/collect", "collect", _collect(cfg, start, r, previous_policy)))
        steps.append(Step(f"dagger/r{r}/distill", "distill", _distill(cfg, start, r, previous_model)))
        steps.append(Step(f"dagger/r{r}/train", "train", _train(cfg, start, r, previous_policy)))
        steps += _measure(r, f"@dagger/r{r}/train", cfg)
    return steps


def _measure(r: int, policy: str, cfg: DaggerConfig) -> list[Step]:
    """Round r's policy closed loop in its learned env and on the held-out track."""
    return [Step(f"dagger/r{r}/evaluate", "evaluate", {"policy": policy, "scenes": cfg.eval_scenes}),
            Step(f"dagger/r{r}/deploy", "deploy", {"policy": policy, "track": cfg.track,
                                                   "ice_patches": cfg.ice_patches, "runs": cfg.runs,
                                                   "seed": cfg.seed})]


def _collect(cfg: DaggerConfig, start: Start, r: int, policy: str) -> dict[str, Any]:
    car = {key: start.datasets[0].config[key] for key in ("vehicle", "rates", "surface_types")
           if key in start.datasets[0].config}
    return {**_dotted(car), "surfaces": list(cfg.surfaces), "duration": cfg.duration, "workers": cfg.workers,
            "seed": cfg.seed + r, "policy": policy, "policy_driver.share": cfg.share, "raw_log": False,
            "name": f"{start.policy.name}-data-r{r}"}


def _distill(cfg: DaggerConfig, start: Start, r: int, init: str) -> dict[str, Any]:
    first, *more = start.datasets
    return {**_inherited(start.dynamics), "dataset": _pinned(first),
            "more_datasets": [*map(_pinned, more), *(f"@dagger/r{k}/collect" for k in range(1, r + 1))],
            "init": init, "base": _pinned(start.base) if start.base else "",
            "epochs": cfg.distill_epochs, "max_minutes": NO_TIME_LIMIT, "lr": cfg.distill_lr,
            "rollout_steps": cfg.distill_rollout,
            **_mix_weights(cfg.policy_weight, len(start.datasets), r), "name": f"{start.policy.name}-dyn-r{r}"}


def _mix_weights(policy_weight: float, driver_datasets: int, rounds: int) -> dict[str, list[float]]:
    """Round ``rounds``' distill mix weights: the starting datasets share ``1 - policy_weight``, the rounds'
    collections (the policy's driving and its scripted share alike) ``policy_weight``, each equally; none
    (each dataset by its size) when ``policy_weight`` is 0."""
    if not policy_weight:
        return {}
    return {"mix_weights": [(1 - policy_weight) / driver_datasets] * driver_datasets
            + [policy_weight / rounds] * rounds}


def _train(cfg: DaggerConfig, start: Start, r: int, init: str) -> dict[str, Any]:
    return {**_inherited(start.policy), "dynamics": f"@dagger/r{r}/distill", "scenes": _pinned(start.scenes),
            "init": init, "steps": cfg.train_steps, "ppo.lr": cfg.lr, "evaluate": False,
            "name": f"{start.policy.name}-r{r}"}


def _inherited(version: Version) -> dict[str, Any]:
    """The recipe of a starting artifact, as dotted step settings, without what each round sets itself."""
    return _dotted({k: v for k, v in version.config.items() if k not in _NOT_INHERITED})


def _dotted(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out |= _dotted(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def _datasets_of(registry: Registry, dynamics: Version) -> list[Version]:
    """The datasets a model was distilled on, the one its metrics are measured on first."""
    parents = [v for v in _parents(registry, dynamics) if v.kind == "dataset"]
    listed = _listed_datasets(dynamics)
    found = []
    for entry in listed:
        match = [v for v in parents if v.digest == entry.get("digest") or v.ref == entry["ref"]]
        if not match:
            raise ConfigError(f"dynamics {dynamics.ref}: its dataset {entry['ref']} is not among its parents in "
                              "this registry; re-distillation needs the data it was distilled from")
        found.append(match[0])
    return found


def _base_of(registry: Registry, dynamics: Version) -> Version | None:
    """The fixed base ``dynamics`` was built on, among its parents; None if it has none."""
    recorded = DynamicsMeta.of(dynamics).base
    if not recorded:
        return None
    match = [v for v in _parents(registry, dynamics) if digest_ref(v.name, v.digest) == recorded]
    if not match:
        raise ConfigError(f"dynamics {dynamics.ref}: its base {recorded} is not among its parents in this "
                          "registry; re-distillation keeps the base it was built on")
    return match[0]


def _listed_datasets(dynamics: Version) -> list[dict[str, str]]:
    """``training.json``'s ``datasets`` entries (``{ref, digest}``), or the one dataset of an older model;
    a malformed file (someone else's registry) is one line."""
    try:
        training = json.loads(dynamics.path(DYNAMICS.training).read_text())
        listed = training.get("datasets") or [{"ref": DynamicsMeta.of(dynamics).dataset}]
        if not all(isinstance(e, dict) and isinstance(e.get("ref"), str) for e in listed):
            raise ValueError("an entry of 'datasets' without a ref")
    except (OSError, ValueError, AttributeError) as err:
        raise ConfigError(f"dynamics {dynamics.ref}: {DYNAMICS.training} cannot be read ({err})") from None
    return listed


def _parents(registry: Registry, version: Version) -> list[Version]:
    """The parents of ``version`` still in the registry."""
    found = []
    for ref in version.parents:
        try:
            found.append(registry.resolve(ref))
        except S2SError:
            continue  # removed since: whoever needs it says so
    return found


def _pinned(version: Version) -> str:
    return digest_ref(version.name, version.digest)


def round_of(step: Step) -> int:
    """The round a step of :func:`plan` belongs to."""
    return int(step.id.split("/")[1].removeprefix("r"))
