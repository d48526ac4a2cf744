"""``s2s reproduce``: the whole study — every stage run the tables need, then the report — resumable.

    s2s reproduce --profile smoke        # minutes: the matrix end to end at toy scale (CI runs it)
    s2s reproduce --profile default      # about an hour on 2 cores
    s2s reproduce --profile paper        # the paper's scale
    s2s reproduce --profile default --plan   # list the steps and which are already done
    s2s reproduce --profile default --jobs 2  # independent steps side by side (pipeline.jobs)
    s2s reproduce --profile default --executor ray --ray-address auto   # as Ray tasks (pipeline.ray_pool)

Each step (:mod:`s2s.core.pipeline.plan`) is keyed by its stage and resolved config, in which every input
is pinned by digest; the key is stamped on the artifact the step publishes, in the same transaction. A
step whose key is already in the registry is skipped, so after a kill (even ``kill -9``) the same command
resumes at the first unfinished step; a PPO run resumes from its last checkpoint. The report is rebuilt
at the end every time (it reads the newest artifacts, which may be newer than this run's).

This layer sits above the stages (cli → pipeline → stages → concepts): it calls them as the CLI does, and
they still meet only through registry artifacts.
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from s2s.core import heap
from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.parallel import EXECUTORS, LOCAL, RAY, check_executor
from s2s.core.pipeline.jobs import STEP_KEY, Pool, Slots, child_step, dependencies, levels, published_for
from s2s.core.pipeline.plan import PROFILES, Step, plan
from s2s.core.pipeline.stages import STAGES, Stage
from s2s.core.registry import Registry, Version
from s2s.core.registry.manifest import canonical_json
from s2s.core.registry.refs import digest_ref
from s2s.core.registry.store import PUBLISHED
from s2s.core.runtime import check_device
from s2s.core.signals import held_interrupts


MAX_LOCAL_JOBS = 64  # processes on one machine; a Ray cluster may take more


@dataclass(frozen=True)
class ReproduceConfig(Config):
    """Which scale, with which seed, on which device."""

    profile: str = option("default", "smoke (minutes, CI), default (about an hour on 2 cores) or paper (the "
                                     "paper's scale).", choices=PROFILES)
    seed: int = option(0, "Seed of every step (scenes, driving, initialisation, PPO, start perturbations).", ge=0)
    seeds: int = option(1, "Training seeds per policy: each policy is trained with seed, seed + 1, …, and each "
                           "run evaluated and deployed; the report shows mean ± std across seeds.", ge=1, le=20)
    device: str = option("auto", "Where the learned models run: auto, cpu, cuda, cuda:N (deployments: cpu).")
    plan_only: bool = option(False, "List the steps and which are done; run nothing.")
    jobs: int = option(1, "Steps run side by side, each in a process of its own with a share of the machine, "
                          "as soon as the steps they read are done (collect, deploy, efficiency and the report "
                          "run alone); the same artifacts and step keys as one at a time (local: at most "
                          f"{MAX_LOCAL_JOBS}).", ge=1, le=1024)
    executor: str = option(LOCAL, "What runs the steps: local (this machine; side by side with jobs > 1) or ray "
                                  "(each step a Ray task, jobs at once; the ray extra).", choices=EXECUTORS)
    ray_address: str = option("", "With executor = ray: the cluster (auto, HOST:PORT); empty = start a local Ray "
                                  "instance for the run.")

    @property
    def side_by_side(self) -> bool:
        """Whether steps may run at once (their times then overlap)."""
        return runs_side_by_side(self.jobs, self.executor)

    def validate(self) -> None:
        self.check_with(device=check_device)
        if self.jobs > MAX_LOCAL_JOBS and self.executor == LOCAL:
            raise ConfigError(f"jobs = {self.jobs}: the local executor runs at most {MAX_LOCAL_JOBS} steps at once")
        check_executor(self.executor, self.ray_address)


def runs_side_by_side(jobs: int, executor: str) -> bool:
    """Whether steps run at once: more than one job, or as Ray tasks (a pool however many jobs)."""
    return jobs > 1 or executor == RAY


@dataclass(frozen=True)
class Outcome:
    """What happened to one step."""

    step: Step
    version: Version | None  # None: not run (``plan_only``)
    skipped: bool
    seconds: float


Log = Callable[[str], None]


def run(cfg: ReproduceConfig, registry: Registry, show_progress: bool = True, log: Log = print) -> list[Outcome]:
    """Run (or, with ``plan_only``, list) every step of the profile, then the report; one line per step."""
    steps = plan(cfg.profile, cfg.seed, cfg.seeds) + [Step("report", "report", {"table": "all"})]
    runner = Runner(cfg.profile, cfg.device, cfg.plan_only, show_progress, jobs=cfg.jobs, executor=cfg.executor,
                    ray_address=cfg.ray_address)
    outcomes = run_steps(steps, registry, runner, log)
    if cfg.plan_only:
        graph = levels(steps)
        log(f"graph: {len(steps)} steps in {len(graph)} levels — the critical path is {len(graph)} steps "
            f"({' → '.join(level[0].stage for level in graph)}); at most {max(len(level) for level in graph)} "
            f"could run at once (" + ", ".join(f"{len(level)}" for level in graph) + " by level)")
    return outcomes


@dataclass(frozen=True)
class Runner:
    """How a list of steps runs: the label its artifacts carry, the device, and whether only to list them."""

    label: str  # stamped as ``reproduce_profile`` (a profile, or ``dagger``)
    device: str = "auto"
    plan_only: bool = False
    show_progress: bool = True
    stamps: dict[str, dict[str, Any]] = field(default_factory=dict)  # step id → extra metadata to stamp
    jobs: int = 1  # steps side by side (pipeline.jobs)
    executor: str = LOCAL  # core.parallel.EXECUTORS
    ray_address: str = ""  # with the ray executor: the cluster (empty: a local instance)

    def pool(self) -> Slots:
        """What runs the steps side by side."""
        if self.executor == RAY:
            from s2s.core.pipeline.ray_pool import RayPool  # Ray is an optional extra

            return RayPool(self.jobs, self.ray_address)
        return Pool(self.jobs)

    def stamps_of(self, step: Step, key: str) -> dict[str, Any]:
        """What ``step``'s artifact is stamped with: its key, this runner's label, any extra stamps."""
        return {STEP_KEY: key, "reproduce_profile": self.label, **self.stamps.get(step.id, {})}


def run_steps(steps: list[Step], registry: Registry, runner: Runner, log: Log = print) -> list[Outcome]:
    """Run the steps, skipping those whose key is already published (a rerun resumes): in order, or side by
    side (:func:`_side_by_side`) with ``runner.jobs`` > 1 or as Ray tasks."""
    for step in steps:  # every step's config checked before the first one runs, inputs as placeholders
        _config(step, STAGES[step.stage], {}, runner.device)
    if runs_side_by_side(runner.jobs, runner.executor) and not runner.plan_only:
        return _side_by_side(steps, registry, runner, log)
    made: dict[str, Version] = {}
    outcomes = []
    for i, step in enumerate(steps, 1):
        config, key, done = _prepared(step, registry, runner, made)
        counter = f"[{i}/{len(steps)}] {step.id}"
        if done is not None or runner.plan_only:
            log(f"{counter}: " + (f"done ({done.ref})" if done else "to run"))
            if done is not None:
                made[step.id] = done
            outcomes.append(Outcome(step, done, done is not None, 0.0))
            continue
        log(f"{counter}: running")
        began = time.perf_counter()
        stage = STAGES[step.stage]
        with registry.stamped(stage.kind, **runner.stamps_of(step, key)):
            version = stage(config, registry, show_progress=runner.show_progress, **stage.run_kwargs)
        heap.release()  # the next stage need not find this one's peak still resident (core.heap)
        made[step.id] = version
        outcomes.append(Outcome(step, version, False, time.perf_counter() - began))
        log(f"{counter}: published {version.ref} in {outcomes[-1].seconds:.0f} s")
    return outcomes


def _prepared(step: Step, registry: Registry, runner: Runner,
              made: dict[str, Version]) -> tuple[Config, str, Version | None]:
    """``step``'s resolved config, its key, and the version a run before published for it (or None)."""
    stage = STAGES[step.stage]
    config = _config(step, stage, made, runner.device)
    key = step_key(step.stage, config, runner.stamps.get(step.id))
    # The report is always rebuilt: it reads the newest artifacts, which may be newer than this run's.
    done = None if stage.rebuilt else published_for(registry, stage.kind, key)
    return config, key, done


def _side_by_side(steps: list[Step], registry: Registry, runner: Runner, log: Log) -> list[Outcome]:
    """Each step in a process of its own, up to ``runner.jobs`` at once, as soon as its inputs are made (the
    report after every other step); a failed step's dependents are not run, the first failure is raised.
    What its steps publish (in their own processes) joins this process's :data:`PUBLISHED`, as a command run
    in one process fills it: an interrupted run names it."""
    submitted: dict[str, tuple[str, str, str | None]] = {}  # step id → kind, key, digest of its newest before
    try:
        return _schedule(steps, registry, runner, log, submitted)
    except KeyboardInterrupt:
        # A second Ctrl-C while the registry is read waits for the names; a registry that cannot be read then
        # leaves them out: the interrupt is the news.
        with held_interrupts(), contextlib.suppress(Exception):
            PUBLISHED.extend(ref for ref in _published_by(registry, submitted) if ref not in PUBLISHED)
        raise


def _published_by(registry: Registry, submitted: dict[str, tuple[str, str, str | None]]) -> list[str]:
    """Refs of the versions the ``submitted`` steps that never answered published, found by their keys: a step
    may have published and been stopped before it could answer."""
    refs = []
    for kind, key, before in submitted.values():
        newest = published_for(registry, kind, key)
        if newest is not None and newest.digest != before:
            refs.append(newest.ref)
    return refs


def _schedule(steps: list[Step], registry: Registry, runner: Runner, log: Log,
              submitted: dict[str, tuple[str, str, str | None]]) -> list[Outcome]:
    """:func:`_side_by_side`'s loop; each step it starts is entered in ``submitted``, and leaves it once it
    answers with what it published."""
    counter = {step.id: f"[{i}/{len(steps)}] {step.id}" for i, step in enumerate(steps, 1)}
    needs = dependencies(steps)
    made: dict[str, Version] = {}
    outcomes: dict[str, Outcome] = {}
    failed: dict[str, BaseException | None] = {}  # None: not run because an input failed
    pending = list(steps)
    with runner.pool() as pool:
        while pending or pool.running:
            before = len(pending)
            for step in list(pending):
                blocked = needs[step.id] & failed.keys()
                if blocked:
                    pending.remove(step)
                    failed[step.id] = None
                    log(f"{counter[step.id]}: not run ({sorted(blocked)[0]} failed)")
                    continue
                if not needs[step.id] <= made.keys():
                    continue
                config, key, done = _prepared(step, registry, runner, made)
                if done is not None:
                    pending.remove(step)
                    made[step.id] = done
                    outcomes[step.id] = Outcome(step, done, True, 0.0)
                    log(f"{counter[step.id]}: done ({done.ref})")
                    continue
                alone = STAGES[step.stage].alone
                if pool.busy(alone):
                    if alone:
                        break  # it is next: nothing after it starts until the machine is its own
                    continue
                pending.remove(step)
                kind = STAGES[step.stage].kind  # a rebuilt step (the report) may have a version with its key
                earlier = published_for(registry, kind, key)
                submitted[step.id] = (kind, key, earlier.digest if earlier else None)
                pool.submit(step, child_step(step, config, runner.stamps_of(step, key), registry.root, runner.jobs,
                                             runner.show_progress))
                log(f"{counter[step.id]}: running")
            if not pool.running:
                if len(pending) == before:  # nothing ran, nothing can: an input no step of the plan makes
                    raise ConfigError(f"reproduce: steps {', '.join(s.id for s in pending)} read steps not in the plan")
                continue  # steps were just found done or not runnable: look again
            for step, seconds, future in pool.finished():
                try:
                    version = registry.resolve(future.result())
                except Exception as err:  # noqa: BLE001 — any failure of the step: its dependents are not run
                    failed[step.id] = err
                    log(f"{counter[step.id]}: failed ({type(err).__name__}: {err})")
                    continue
                made[step.id] = version
                outcomes[step.id] = Outcome(step, version, False, seconds)
                PUBLISHED.append(version.ref)
                del submitted[step.id]
                log(f"{counter[step.id]}: published {version.ref} in {seconds:.0f} s")
    first = next((err for err in failed.values() if err is not None), None)
    if first is not None:
        raise first
    return [outcomes[step.id] for step in steps]


def step_key(stage: str, config: Config, stamps: dict[str, Any] | None = None) -> str:
    """Same stage, same resolved config (inputs pinned by digest) → same key; where it runs is left out. A
    stage whose artifacts changed meaning declares a ``REVISION``: its older steps are then done again. A
    runner's ``stamps`` (a re-distillation round's) key too, so no other plan's step is taken for it. A field
    added later is left out at the value that does what the stage did without it (``former``)."""
    what = {k: v for k, v in config.key_dict().items() if k not in type(config).RUN_ONLY}
    keyed: dict[str, Any] = {"stage": stage, "config": what, **({"stamps": stamps} if stamps else {})}
    revision = STAGES[stage].revision
    if revision is not None:
        keyed["revision"] = revision
    return hashlib.sha256(canonical_json(keyed)).hexdigest()[:24]


def _config(step: Step, stage: Stage, made: dict[str, Version], device: str) -> Config:
    """The step's stage config, with ``@step`` inputs (alone or in a list) replaced by the digest ref of what
    that step made (a placeholder while listing a plan whose inputs do not exist yet)."""
    config_class = stage.config
    nested: dict[str, Any] = {}
    for dotted, value in step.settings.items():
        value = [_input(v, made) for v in value] if isinstance(value, (list, tuple)) else _input(value, made)
        *parents, leaf = dotted.split(".")
        cursor = nested
        for part in parents:
            cursor = cursor.setdefault(part, {})
        cursor[leaf] = value
    device_field = config_class.__dataclass_fields__.get("device")
    if device_field is not None and device_field.default == "auto":  # deployments stay on their CPU thread
        nested.setdefault("device", device)
    return config_class.from_dict(nested, source=f"reproduce step {step.id}")


def _input(value: Any, made: dict[str, Version]) -> Any:
    """``value``, or for ``"@<step id>"`` the digest ref of what that step made."""
    if not (isinstance(value, str) and value.startswith("@")):
        return value
    source = made.get(value[1:])
    return digest_ref(source.name, source.digest) if source else f"{value[1:].replace('/', '-')}:pending"
