"""The stage commands. Each parses its own options and runs its stage from the table in ``s2s.core.pipeline.stages``."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Annotated, Any, Optional

import typer

from s2s.cli.common import StageOptions, console, emit, print_config, resolve_config, stage_command, stage_state
from s2s.core.dynamics.families import NAMES as FAMILY_NAMES, RESIDUAL
from s2s.core.parallel import LOCAL
from s2s.core.report.tables import BY_KEY as TABLE_KEYS
from s2s.core.registry import Version

def run_stage(ctx: typer.Context, stage_key: str, flags: dict[str, Any], describe: Callable[[Version], str], *,
              run_kwargs: dict[str, Any] | None = None,
              then: Callable[[Any, Any, Version], tuple[dict, str]] | None = None,
              options: StageOptions = StageOptions()) -> None:
    """What every built stage command does once its options are parsed: resolve the config of the stage
    ``STAGES[stage_key]``, print it or run the stage, and report the published artifact.
    ``then(state, cfg, version)`` runs a follow-up stage and returns its summary and line. The stage table
    (and with it torch) is imported only here, so the CLI starts fast."""
    from s2s.core.pipeline.stages import STAGES

    stage = STAGES[stage_key]
    s = stage_state(ctx, options)
    cfg = resolve_config(s, stage.config, flags)
    if s.print_config:
        return print_config(s, cfg)
    version = stage(cfg, s.registry(), show_progress=not s.json, **(run_kwargs or {}))
    summary, lines = version.summary() | {"metrics": version.metrics}, [describe(version)]
    if then is not None:
        extra, line = then(s, cfg, version)
        summary, lines = summary | extra, [*lines, line]
    emit(s, summary, lambda: [console().print(line, soft_wrap=True, markup=False) for line in lines])


@stage_command(device=False)
def collect(
    ctx: typer.Context,
    sim: Annotated[Optional[str], typer.Option("--sim", help="High-fidelity simulator: pybullet.")] = None,
    surface: Annotated[Optional[list[str]], typer.Option(
        "--surface", help="Layout: asphalt, ice or mixed (repeat for several, each driven for --duration).")] = None,
    duration: Annotated[Optional[str], typer.Option("--duration", help="Per layout: 90s, 10m, 4h.")] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", help="Processes, one simulator each.")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Dataset name (default pybullet-<layouts>).")] = None,
    policy: Annotated[Optional[str], typer.Option(
        "--policy", help="Policy ref: it drives part of the time on generated roads (re-distillation data).")] = None,
    executor: Annotated[str, typer.Option(
        "--executor", help="local (worker processes here) or ray (each worker a Ray task; pip install "
                           "'s2s[ray]'). The same data either way.")] = LOCAL,
    ray_address: Annotated[str, typer.Option(
        "--ray-address", help="With --executor ray: auto or HOST:PORT (default: a local Ray instance).")] = "",
    options: StageOptions = StageOptions(),
) -> None:
    """Drive the high-fidelity car and record a dynamics dataset."""
    run_stage(ctx, "collect",
               {"sim": sim, "surfaces": tuple(surface) if surface else None, "duration": duration,
                "workers": workers, "name": name, "policy": policy},
               lambda v: f"published {v.ref}: {v.metrics['samples']} samples, {v.metrics['episodes']} episodes",
               run_kwargs={"executor": executor, "ray_address": ray_address}, options=options)


@stage_command()
def distill(
    ctx: typer.Context,
    model: Annotated[Optional[str], typer.Option(
        "--model", help=f"Model family: {', '.join(FAMILY_NAMES)}.")] = None,
    dataset: Annotated[Optional[list[str]], typer.Option(
        "--dataset", help="Dataset ref (default: the newest); repeat to train on several, metrics on the "
                          "first.")] = None,
    subset: Annotated[Optional[str], typer.Option("--subset", help="asphalt, all or auto.")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Artifact name (default dyn-<model>).")] = None,
    init: Annotated[Optional[str], typer.Option("--init", help="Dynamics ref to start from (warm start).")] = None,
    base: Annotated[Optional[str], typer.Option(
        "--base", help=f"{', '.join(RESIDUAL)}: a trained model of its base family to build the residual on, "
                       "kept fixed.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Train a learned dynamics model on a dataset and evaluate it open loop."""
    first, more = (dataset[0], tuple(dataset[1:])) if dataset else (None, None)
    run_stage(ctx, "distill", {"model": model, "dataset": first, "more_datasets": more or None, "subset": subset,
                               "name": name, "init": init, "base": base},
               lambda v: (f"published {v.ref}: SSDE {v.metrics['ssde_m']:.3f} m, ADE@10 {v.metrics['ade10_m']:.3f} m,"
                          f" FDE@10 {v.metrics['fde10_m']:.3f} m (constant velocity: {v.metrics['cv_ade10_m']:.3f} "
                          f"/ {v.metrics['cv_fde10_m']:.3f} m)"), options=options)


@stage_command()
def train(
    ctx: typer.Context,
    dynamics: Annotated[Optional[str], typer.Option("--dynamics", help="Dynamics ref (default: the newest).")] = None,
    surface_schedule: Annotated[Optional[str], typer.Option(
        "--surface-schedule", help="asphalt, or mixed (random asphalt/ice; conditional models).")] = None,
    obs: Annotated[Optional[str], typer.Option("--obs", help="full (vx, vy, yaw rate) or speed.")] = None,
    oracle_label: Annotated[Optional[bool], typer.Option(
        "--oracle-label", help="Give the policy the true surface label.")] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Env steps to train for.")] = None,
    scenes: Annotated[Optional[str], typer.Option("--scenes", help="Training scenes ref (default: newest).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Policy name.")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue this run from its last checkpoint.")] = False,
    options: StageOptions = StageOptions(),
) -> None:
    """Train a PPO tracking policy inside the batched learned-dynamics env."""
    run_stage(ctx, "train",
              {"dynamics": dynamics, "surface_schedule": surface_schedule, "obs": obs, "oracle_label": oracle_label,
               "steps": steps, "scenes": scenes, "name": name},
              _describe_policy,
              run_kwargs={"resume": resume}, then=_evaluate_trained, options=options)


def _describe_policy(v: Version) -> str:
    m = v.metrics
    kept = "" if m.get("kept_success_rate") is None else \
        f"; kept the weights after iteration {m['kept_iteration']} ({100 * m['kept_success_rate']:.1f}% success)"
    return (f"published {v.ref}: {m['steps']:,} steps in {m['train_minutes']} min ({m['sps']:,.0f} SPS), success "
            f"{100 * m['final_success_rate']:.1f}% in the last iterations{kept}")


def _evaluate_trained(s, cfg, policy: Version) -> tuple[dict, str]:  # noqa: ANN001
    """After `s2s train`: `s2s evaluate` on mini-val (unless `--set evaluate=false`)."""
    if not cfg.evaluate:
        return {}, "evaluation skipped (evaluate = false)"
    from s2s.core.pipeline.stages import STAGES

    stage = STAGES["evaluate"]
    version = stage(stage.config(policy=policy.ref, scenes="mini-val", seed=cfg.seed, device=cfg.device),
                    s.registry(), show_progress=not s.json)
    return {"evaluation": version.summary() | {"metrics": version.metrics}}, describe_evaluation(version)


@stage_command()
def evaluate(
    ctx: typer.Context,
    policy: Annotated[Optional[str], typer.Option("--policy", help="Policy ref (default: the newest).")] = None,
    scenes: Annotated[Optional[str], typer.Option("--scenes", help="mini-val, turning, or a scenes ref.")] = None,
    surface: Annotated[Optional[str], typer.Option(
        "--surface", help="asphalt, ice, mixed or ice-from-<t>s (default: the set's).")] = None,
    dynamics: Annotated[Optional[str], typer.Option(
        "--dynamics", help="Dynamics ref (default: the policy's own).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Evaluation name.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Evaluate a policy closed loop in the learned env on a fixed scene set."""
    run_stage(ctx, "evaluate",
              {"policy": policy, "scenes": scenes, "surface": surface, "dynamics": dynamics, "name": name},
              describe_evaluation, options=options)


def describe_evaluation(v: Version) -> str:
    m = v.metrics
    return (f"published {v.ref}: success {m['success_pct']:.1f}%, collision {m['collision_pct']:.1f}%, off-road "
            f"{m['off_road_pct']:.1f}%, CTE {m['cte_m']:.2f} m, PTE {m['pte_m']:.2f} m, HE {m['he_rad']:.3f} rad, "
            f"STE {m['ste_mps']:.2f} m/s over {m['episodes']} vehicles in {m['scenes']} scenes")


@stage_command()
def deploy(
    ctx: typer.Context,
    policy: Annotated[Optional[str], typer.Option("--policy", help="Policy ref (default: the newest).")] = None,
    controller: Annotated[Optional[str], typer.Option(
        "--controller", help="policy, or a non-learned ceiling: expert, expert-privileged.")] = None,
    track: Annotated[Optional[str], typer.Option(
        "--track", help="putnam, or a track file (.json, .csv).")] = None,
    ice_patches: Annotated[Optional[int], typer.Option(
        "--ice-patches", help="Ice patches on the lap (0: none).")] = None,
    runs: Annotated[Optional[int], typer.Option("--runs", help="Runs from seeded start perturbations.")] = None,
    speed_scale: Annotated[Optional[float], typer.Option(
        "--speed-scale", help="Multiplies the reference speed profile.")] = None,
    reference: Annotated[Optional[str], typer.Option(
        "--reference", help="Computed reference lap: race-envelope, grip-limit, custom.")] = None,
    runtime: Annotated[Optional[str], typer.Option(
        "--runtime", help="torch (the bundle), or its export: onnx, torchscript (s2s export).")] = None,
    sim: Annotated[Optional[str], typer.Option(
        "--sim", help="pybullet (the high-fidelity car), or learned: a dynamics model steps it.")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Evaluation name.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Run a policy zero-shot in the high-fidelity simulator on a track (or an expert, as the ceiling)."""
    run_stage(ctx, "deploy",
              {"policy": policy, "controller": controller, "track": track, "ice_patches": ice_patches, "runs": runs,
               "speed_scale": speed_scale, "reference": reference, "runtime": runtime, "sim": sim, "name": name},
              describe_deployment, options=options)


def describe_deployment(v: Version) -> str:
    """The summary line, then one line per run that lost control (where, at what speed and grip)."""
    m = v.metrics
    summary = (f"published {v.ref}: {m['laps_completed']}/{m['runs']} laps, distance {m['distance_pct']:.1f}%, "
               f"CTE {m['cte_m']:.2f} ± {m['cte_m_std']:.2f} m, PTE {m['pte_m']:.2f} m, HE {m['he_rad']:.3f} rad, "
               f"STE {m['ste_mps']:.2f} m/s, Steer D1 {m['steer_d1']:.3f}, latency {m['latency_ms']:.2f} ms")
    return "\n".join([summary, *(f"  {line}" for line in v.metadata.get("losses", []))])


@stage_command(device=False)
def export(
    ctx: typer.Context,
    policy: Annotated[Optional[str], typer.Option("--policy", help="Policy ref (default: the newest).")] = None,
    dynamics: Annotated[Optional[str], typer.Option(
        "--dynamics", help="Export this dynamics model instead (one step of the learned env).")] = None,
    fmt: Annotated[Optional[str], typer.Option("--format", help="onnx or torchscript.")] = None,
    gaussian: Annotated[Optional[bool], typer.Option(
        "--gaussian", help="Also output the pre-tanh Gaussian's loc and scale.")] = None,
    check_on: Annotated[Optional[str], typer.Option(
        "--check-on", help="Deployment whose observations check it (default: the policy's newest).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Artifact name.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Export a policy's control step (or a dynamics model) to ONNX or TorchScript, checked against it."""
    run_stage(ctx, "export", {"policy": policy, "dynamics": dynamics, "format": fmt, "gaussian": gaussian,
                              "check_on": check_on, "name": name},
              lambda v: (f"published {v.ref}: {v.metadata['format']}, largest difference from the original "
                         f"{v.metrics['max_error']:.1e} on {v.metadata['recorded']} inputs from "
                         f"{v.metadata['checked_on']}" + (f" and {v.metadata['sampled']} sampled" if
                                                          v.metadata['sampled'] else "") + f" ({v.root})"),
              options=options)


@stage_command(seed=False, device=False)
def report(
    ctx: typer.Context,
    table: Annotated[Optional[str], typer.Option(
        "--table", help=f"all, or one of: {', '.join(TABLE_KEYS)}.")] = None,
    fmt: Annotated[Optional[str], typer.Option("--format", help="md, csv or latex.")] = None,
    out: Annotated[Optional[str], typer.Option("--out", help="Also copy tables and figures into this folder.")] = None,
    paper: Annotated[Optional[bool], typer.Option(
        "--paper", help="Print the paper's published values under each table (Markdown).")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Build the paper's tables and figures from stored results."""
    from s2s.core.stages.report import printed

    run_stage(ctx, "report", {"table": table, "format": fmt, "out": out, "paper": paper},
              lambda v: printed(v) + f"\npublished {v.ref}: {v.metrics['tables']} tables, {v.metrics['missing_rows']} "
                                     f"rows still to fill, {v.metrics['figures']} figures ({v.root})",
              options=options)


@stage_command()
def efficiency(
    ctx: typer.Context,
    policy: Annotated[Optional[str], typer.Option("--policy", help="Policy ref (default: the newest).")] = None,
    worlds: Annotated[Optional[int], typer.Option("--worlds", help="Learned env worlds stepped as one batch.")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Artifact name.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Measure the learned env against the PyBullet env on the same task, side by side."""
    run_stage(ctx, "efficiency", {"policy": policy, "worlds": worlds, "name": name},
              lambda v: (f"published {v.ref}: learned env {v.metrics['learned_sps']:,.0f} SPS "
                         f"({v.metrics['learned_rows']} rows), PyBullet {v.metrics['pybullet_sps']:,.0f} SPS "
                         f"(×{v.metrics['speedup']:,.0f}), PPO {v.metrics['ppo_sps']:,.0f} SPS"),
              options=options)


@stage_command()
def reproduce(
    ctx: typer.Context,
    profile: Annotated[Optional[str], typer.Option("--profile", help="smoke, default or paper.")] = None,
    plan_only: Annotated[Optional[bool], typer.Option(
        "--plan", help="List the steps and which are done; run nothing.")] = None,
    seeds: Annotated[Optional[int], typer.Option(
        "--seeds", help="Training seeds per policy (the report: mean ± std across them).")] = None,
    jobs: Annotated[Optional[int], typer.Option(
        "--jobs", help="Steps side by side, each with a share of the machine (default 1).")] = None,
    executor: Annotated[Optional[str], typer.Option(
        "--executor", help="local (this machine) or ray (each step a Ray task; pip install 's2s[ray]').")] = None,
    ray_address: Annotated[Optional[str], typer.Option(
        "--ray-address", help="With --executor ray: auto or HOST:PORT (default: a local Ray instance).")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Run the whole study (every step the tables need, then the report); rerun to resume."""
    from s2s.core.pipeline import reproduce as pipeline
    from s2s.core.stages.report import printed

    s = stage_state(ctx, options=options)
    cfg = resolve_config(s, pipeline.ReproduceConfig, {"profile": profile, "plan_only": plan_only, "seeds": seeds,
                                                        "jobs": jobs, "executor": executor,
                                                        "ray_address": ray_address})
    if s.print_config:
        return print_config(s, cfg)
    out = console()
    began = time.perf_counter()
    outcomes = pipeline.run(cfg, s.registry(), show_progress=not s.json, log=_step_log(s))
    wall = time.perf_counter() - began
    ran = [o for o in outcomes if o.version is not None and not o.skipped]
    summary = {"profile": cfg.profile, "steps": _steps(outcomes), "wall_s": wall}
    report = outcomes[-1].version if ran and outcomes[-1].step.stage == "report" else None
    side_by_side = f", {wall / 60:.1f} min of wall time" if cfg.side_by_side else ""  # step times overlap
    emit(s, summary, lambda: out.print(
        (printed(report) + "\n" if report else "") + f"reproduce --profile {cfg.profile}: {len(ran)} steps run, "
        f"{sum(o.skipped for o in outcomes)} already done, {sum(o.seconds for o in ran) / 60:.1f} min of step time"
        + side_by_side, soft_wrap=True, markup=False))


@stage_command()
def dagger(
    ctx: typer.Context,
    policy: Annotated[Optional[str], typer.Option("--policy", help="Starting policy (default: the newest).")] = None,
    rounds: Annotated[Optional[int], typer.Option("--rounds", help="Rounds of collect → distill → train.")] = None,
    duration: Annotated[Optional[str], typer.Option(
        "--duration", help="Driving per layout per round (the policy drives `share` of it): 30m, 1h.")] = None,
    track: Annotated[Optional[str], typer.Option("--track", help="Held-out deployment track.")] = None,
    ice_patches: Annotated[Optional[int], typer.Option("--ice-patches", help="Ice patches on it.")] = None,
    plan_only: Annotated[Optional[bool], typer.Option(
        "--plan", help="List the steps and which are done; run nothing.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Re-distil on the policy's own states and train again, round after round (DAgger); rerun to resume."""
    from s2s.core.pipeline import dagger as pipeline
    from s2s.core.pipeline.rounds import render, rounds_table

    s = stage_state(ctx, options=options)
    cfg = resolve_config(s, pipeline.DaggerConfig, {"policy": policy, "rounds": rounds, "duration": duration,
                                                    "track": track, "ice_patches": ice_patches,
                                                    "plan_only": plan_only})
    if s.print_config:
        return print_config(s, cfg)
    outcomes = pipeline.run(cfg, s.registry(), show_progress=not s.json, log=_step_log(s))
    rows = rounds_table(outcomes)
    emit(s, {"steps": _steps(outcomes), "rounds": rows},
         lambda: console().print("\n".join(render(rows)), soft_wrap=True, markup=False) if rows else None)


def _step_log(s: Any) -> Callable[[str], None]:
    """Where a plan's one line per step goes: the console, or nowhere under --json."""
    return (lambda line: None) if s.json else (lambda line: console().print(line, soft_wrap=True, markup=False))


def _steps(outcomes: list) -> list[dict[str, Any]]:
    """The JSON summary of a plan's steps: id, the artifact's ref, whether it was already done, seconds."""
    return [{"id": o.step.id, "ref": o.version.ref if o.version else None, "skipped": o.skipped,
             "seconds": round(o.seconds, 1)} for o in outcomes]


def register(app: typer.Typer) -> None:
    app.command("collect")(collect)
    app.command("distill")(distill)
    app.command("train")(train)
    app.command("evaluate")(evaluate)
    app.command("deploy")(deploy)
    app.command("export")(export)
    app.command("report")(report)
    app.command("efficiency")(efficiency)
    app.command("reproduce")(reproduce)
    app.command("dagger")(dagger)
