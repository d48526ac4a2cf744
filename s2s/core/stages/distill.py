"""``s2s distill``: fit a learned dynamics model to a dataset and evaluate it open loop.

    s2s distill --model trans-c                      # newest dataset, all surfaces
    s2s distill --model ddm --dataset pybullet-asphalt-mixed:v1
    s2s distill --model ddm-re-c --dataset pybullet-mixed --dataset pybullet-mixed-p-rec --init dyn-ddm-re-c

Published artifact (kind ``dynamics``, default name ``dyn-<model>``)::

    model.pt        state dict of the unwrapped module (weights + normalisation buffers)
    model.json      the spec that rebuilds it: family, sizes, H, dt, vehicle constants, layouts
    training.json   the loss curve and why training stopped
    open_loop.json  mean position error after each of the 10 rollout steps, model and constant velocity

Metrics: ``ssde_m``, ``ade10_m``, ``fde10_m`` on held-out asphalt validation windows of the first dataset, the
same for the constant-velocity baseline (``cv_*``), and per surface (``asphalt``/``ice``) for conditional
models; with more datasets (``--dataset`` repeated), the same on their held-out windows as ``more_*``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from s2s.core.artifacts import DATASET, DYNAMICS, DatasetMeta, DynamicsMeta
from s2s.core import conventions as cv
from s2s.core import strict_json
from s2s.core.config import Config, option
from s2s.core.data.dataset import read_parquet
from s2s.core.dynamics.base import DynamicsModel, ModelSpec, VehicleConstants
from s2s.core.dynamics.evaluation import held_out_errors, model_predictor, straight_line_drift
from s2s.core.dynamics.families import FAMILIES, NAMES, RESIDUAL
from s2s.core.dynamics.models import load_model, make_model, save_model
from s2s.core.dynamics.sources import combine
from s2s.core.dynamics.training import FitSettings, fit
from s2s.core.dynamics.windows import Windows
from s2s.core.errors import ConfigError, S2SError
from s2s.core.progress import Progress
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import digest_ref
from s2s.core.runtime import check_device, resolve_device, seed_everything

# Bumped when a family's structure changes (2: the bicycle's road-wheel actuator): `s2s reproduce` distils
# again instead of reusing a model the code can no longer load.
REVISION = 2


@dataclass(frozen=True)
class DistillConfig(Config):
    """Which model to fit, on what, and how hard."""

    model: str = option("trans", f"Model family: {', '.join(NAMES)}.", choices=NAMES)
    dataset: str = option("", "Dataset ref; empty means the newest dataset in the registry. The model's "
                              "metrics are measured on its held-out episodes.")
    more_datasets: tuple[str, ...] = option((), "More dataset refs to train on beside `dataset` (e.g. a "
                                                "policy's own states, `s2s collect --policy`), each split by "
                                                "episode on its own; same car and control rate.")
    mix_weights: tuple[float, ...] = option((), "Share of each epoch's training windows drawn from each dataset, "
                                                "in the order given (`dataset` first), e.g. [1, 3]: a quarter "
                                                "from the first; epochs are then drawn with replacement. Empty: "
                                                "every window once per epoch (each dataset by its size).")
    base: str = option("", f"{', '.join(RESIDUAL)} only: a trained model of its base family "
                           f"({', '.join(sorted({FAMILIES[n].base for n in RESIDUAL}))}; ref) to build the residual "
                           "on, kept fixed, so the residual learns only what that model leaves (DyTR's formulation). "
                           "Empty: base and residual are trained together from scratch.")
    init: str = option("", "Dynamics ref to start from (a warm start): the same model — family, horizon, dt, "
                           "sizes and car; its normalisation is kept.")
    subset: str = option("auto", "Training windows: asphalt (all steps on asphalt), all, or auto (asphalt for "
                                 "bicycle/ddm/trans, all for the conditional models, as in the paper).",
                         choices=("auto", "asphalt", "all"))
    name: str = option("", "Artifact name; empty means dyn-<model>.")
    horizon: int = option(12, "History length H in control steps (1.2 s at 10 Hz).", ge=1, le=100)
    validation_fraction: float = option(0.2, "Share of episodes held out for validation.", gt=0, lt=1)
    epochs: int = option(20, "Most training epochs.", ge=1)
    patience: int = option(4, "Stop after this many epochs without a better validation loss.", ge=1)
    batch_size: int = option(512, "Windows per optimisation step.", ge=1)
    lr: float = option(1e-3, "Peak AdamW learning rate.", gt=0)
    weight_decay: float = option(1e-4, "AdamW weight decay.", ge=0)
    warmup_steps: int = option(200, "Linear warm-up steps before the cosine decay.", ge=0)
    grad_clip: float = option(1.0, "Gradient-norm clip.", gt=0)
    max_minutes: float = option(14.0, "Wall-clock budget for training; the best epoch so far is kept (0 = no "
                                      "time limit: the epochs alone decide, so a busy machine fits the same "
                                      "model).", ge=0)
    windows_per_epoch: int = option(0, "Training windows drawn per epoch (0 = all).", ge=0)
    validation_windows: int = option(20_000, "Most validation windows scored per epoch.", ge=1)
    eval_windows: int = option(4_000, "Most windows in each open-loop evaluation.", ge=1)
    d_model: int = option(64, "Transformer width.", ge=8)
    layers: int = option(2, "Transformer layers.", ge=1)
    heads: int = option(4, "Attention heads.", ge=1)
    hidden: int = option(64, "MLP / GRU width of the physics models.", ge=4)
    mirror: bool = option(True, "Also train on left–right mirror images of the windows (the car is symmetric), "
                                "so the model cannot learn a drift to one side.")
    rollout_steps: int = option(1, "Steps of the model's own open-loop rollout in each training and validation "
                                   "loss (1 = the next step from the logged history); only windows with as many "
                                   "logged steps after them train. A re-distillation round uses 3 (s2s dagger).",
                                ge=1, le=20, former=1)
    seed: int = option(0, "Seed of the split, the initialisation and the shuffling.", ge=0)
    device: str = option("auto", "auto, cpu, cuda, cuda:N.")
    threads: int = option(0, "torch CPU threads (0 = torch's default).", ge=0)

    def validate(self) -> None:
        self.check_with(device=check_device)
        if self.d_model % self.heads:
            raise ConfigError(f"DistillConfig.heads = {self.heads}: must divide d_model ({self.d_model})")
        datasets = 1 + len(self.more_datasets)
        if self.mix_weights and len(self.mix_weights) != datasets:
            raise ConfigError(f"DistillConfig.mix_weights = {list(self.mix_weights)}: {len(self.mix_weights)} "
                              f"weights for {datasets} datasets (one per --dataset, in order)")
        if self.base and not FAMILIES[self.model].base:
            raise ConfigError(f"DistillConfig.base: {self.model} has no base under a residual; only "
                              f"{', '.join(RESIDUAL)}")
        if any(not w > 0 for w in self.mix_weights) or not math.isfinite(sum(self.mix_weights)):
            raise ConfigError(f"DistillConfig.mix_weights = {list(self.mix_weights)}: every weight must be > 0 "
                              "and their sum finite")

    @property
    def artifact_name(self) -> str:
        return self.name or f"dyn-{self.model}"

    @property
    def training_subset(self) -> str:
        if self.subset != "auto":
            return self.subset
        return "all" if FAMILIES[self.model].conditional else "asphalt"


def run(cfg: DistillConfig, registry: Registry, show_progress: bool = True) -> Version:
    registry.check_publishable(cfg.artifact_name, "dynamics")
    seed_everything(cfg.seed)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    # 1. The datasets, as windows split by episode (each source on its own).
    init = registry.get(cfg.init, kind="dynamics") if cfg.init else None
    base = registry.get(cfg.base, kind="dynamics") if cfg.base else None
    dataset = registry.input(cfg.dataset, "dataset", "dataset; run `s2s collect` first or pass --dataset")
    datasets = [dataset, *(registry.get(ref, kind="dataset") for ref in cfg.more_datasets)]
    dt = _common_control_period(datasets)
    sources = combine([read_parquet(d.path(DATASET.data), source=d.ref) for d in datasets],
                      cfg.validation_fraction, cfg.seed)
    windows = Windows.build(sources.steps, cfg.horizon)  # every transition, up to the last step of each episode
    train_eps, val_eps = sources.train_episodes, sources.val_episodes
    # A K-step loss needs K logged steps after each window (1 holds for every window already), on the subset.
    usable = windows.with_rollout(cfg.rollout_steps)
    subset = _subset_mask(usable, cfg.training_subset, cfg.rollout_steps)
    train = usable.subset(usable.in_episodes(train_eps) & subset)
    val = usable.subset(usable.in_episodes(val_eps) & subset)
    if len(train) == 0 or len(val) == 0:
        raise S2SError(f"dataset {dataset.ref}: too little data for {cfg.model} on the {cfg.training_subset} "
                       f"subset ({len(train)} training and {len(val)} validation windows of H={cfg.horizon})")
    # 2. The model — fresh, with its normalisation from the training split, or the warm start — and the fit.
    spec = ModelSpec(cfg.model, cfg.horizon, dt, cfg.d_model, cfg.layers, cfg.heads, cfg.hidden,
                     _vehicle_constants(dataset))
    model = _warm_start(init, spec) if init else _fresh_model(spec, windows, train)
    if base:
        _fixed_base(model, base, dataset, init, registry)
    elif init and DynamicsMeta.of(init).base:
        raise ConfigError(f"init = {init.ref}: built on the fixed base {DynamicsMeta.of(init).base}; pass it as "
                          "--base to keep it fixed")
    model.to(device)
    source = sources.source_of(train.steps.episode[train.ends])  # [len(train)] each window's dataset index
    counts = np.bincount(source, minlength=len(datasets))  # [datasets] training windows of each
    draw_p = _mix_draw(source, counts, datasets, cfg) if cfg.mix_weights else None
    progress = Progress(f"distill {cfg.model}", cfg.epochs, "epochs", enabled=show_progress)
    with progress.running():
        result = fit(model, train, val, _fit_settings(cfg), device, on_epoch=lambda r: progress.advance(1),
                     draw_p=draw_p)
    if not math.isfinite(result.best_val_loss):
        raise S2SError(f"distill {cfg.model} on {dataset.ref}: the validation loss was never finite in "
                       f"{result.epochs_run} epochs (learning rate {cfg.lr:g}); nothing was published")
    # 3. Open-loop evaluation on held-out asphalt windows, beside the constant-velocity baseline.
    metrics, by_step = _evaluate(model, windows, sources.val[0], cfg, dt, device)
    if len(datasets) > 1:
        more_val = np.concatenate(sources.val[1:])
        more, by_step["more_datasets"] = _evaluate(model, windows, more_val, cfg, dt, device, drift=False)
        metrics.update({f"more_{k}": v for k, v in more.items()})
        if init:  # the same windows before this round: what the added data taught
            before, _ = _evaluate(load_model(init.root, device), windows, more_val, cfg, dt, device, drift=False)
            metrics.update({f"init_more_{k}": v for k, v in before.items() if "cv_" not in k})
    metrics.update(best_val_loss=result.best_val_loss, epochs=result.epochs_run, train_windows=len(train),
                   train_minutes=round(result.wall_s / 60, 2))
    # 4. Publish weights, spec and curve.
    with registry.publish(cfg.artifact_name, "dynamics", config=cfg.to_dict(),
                          parents=[*datasets, *([init] if init else []), *([base] if base else [])],
                          metrics=metrics) as out:
        save_model(model.cpu(), out.path)
        (out.path / DYNAMICS.training).write_text(strict_json.dumps({
            "curve": result.curve, "stopped": result.stopped, "best_epoch": result.best_epoch,
            "subset": cfg.training_subset, "train_episodes": len(train_eps), "val_episodes": len(val_eps),
            "datasets": [{"ref": d.ref, "digest": d.digest, "first_episode": first, "train_episodes": len(tr),
                          "val_episodes": len(va), "train_windows": int(n), "draw_share": share}
                         for d, first, tr, va, n, share in zip(datasets, sources.first_episode, sources.train,
                                                               sources.val, counts,
                                                               _draw_shares(source, counts, draw_p))],
            "init": init.ref if init else None,
        }))
        (out.path / DYNAMICS.open_loop).write_text(strict_json.dumps(by_step))
        out.metadata.update(asdict(DynamicsMeta(family=cfg.model, conditional=model.conditional,
                                                horizon=cfg.horizon, dt=dt, dataset=dataset.ref,
                                                subset=cfg.training_subset,
                                                base=digest_ref(base.name, base.digest) if base else "")))
    assert out.version is not None
    return out.version


def _mix_draw(source: np.ndarray, counts: np.ndarray, datasets: list[Version], cfg: DistillConfig) -> np.ndarray:
    """``[len(train)]`` probability of drawing each training window, from ``source [len(train)]`` (each
    window's dataset index) and ``counts [datasets]``: dataset k's windows share ``mix_weights[k]`` of the
    total, equally among them."""
    for d, count in zip(datasets, counts):
        if count == 0:
            raise S2SError(f"dataset {d.ref}: no training windows on the {cfg.training_subset} subset to draw "
                           "its mix weight from")
    weights = np.asarray(cfg.mix_weights) / sum(cfg.mix_weights)  # [datasets], summing to 1
    p = weights[source] / counts[source]
    return p / p.sum()


def _draw_shares(source: np.ndarray, counts: np.ndarray, draw_p: np.ndarray | None) -> list[float]:
    """``[datasets]`` the expected share of an epoch drawn from each dataset: its windows' share unless
    ``draw_p [len(train)]`` says otherwise."""
    mass = counts if draw_p is None else np.bincount(source, weights=draw_p, minlength=len(counts))
    return [round(float(m / mass.sum()), 4) for m in mass]


def _common_control_period(datasets: list[Version]) -> float:
    """The datasets' control period (s); refused when one is given twice, or they differ in rate, car or
    tyre-road coefficients (one model learns one car)."""
    first = datasets[0]
    for k, other in enumerate(datasets[1:], 1):
        if other.digest in {d.digest for d in datasets[:k]}:
            raise ConfigError(f"dataset {other.ref}: given twice; its episodes would be on both sides of the split")
        _same_car(first, other)
    return 1.0 / DatasetMeta.of(first).control_hz


def _same_car(first: Version, other: Version, pair: str = "") -> None:
    """Refuse two datasets recorded at different rates, or with different cars or tyre-road coefficients;
    ``pair`` names them in the message (default: ``datasets A and B``)."""
    pair = pair or f"datasets {first.ref} and {other.ref}"
    rates = DatasetMeta.of(first).control_hz, DatasetMeta.of(other).control_hz
    if rates[0] != rates[1]:
        raise ConfigError(f"{pair}: recorded at {rates[0]} and {rates[1]} Hz; one model learns one control rate")
    for key, what in (("vehicle", "vehicles"), ("surface_types", "tyre-road coefficients")):
        ours, theirs = first.config.get(key), other.config.get(key)
        if ours != theirs:
            raise ConfigError(f"{pair}: recorded with different {what} ({_shown(ours)} against {_shown(theirs)}); "
                              "one model learns one car")


def _shown(value: object) -> str:
    """A config value in a one-line message, cut short (someone else's dataset may hold anything)."""
    text = strict_json.dumps(value, sort_keys=True) if value is not None else "none"
    return text if len(text) <= 80 else text[:77] + "..."


def _fresh_model(spec: ModelSpec, windows: Windows, train: Windows) -> DynamicsModel:
    """A new model whose normalisation statistics come from the training windows' rows and targets."""
    model = make_model(spec)
    rows = windows.history_rows[np.unique((train.ends[:, None] - np.arange(spec.horizon)).ravel())]
    model.set_statistics(torch.as_tensor(rows, dtype=torch.float32),
                         torch.as_tensor(windows.next_delta[train.ends], dtype=torch.float32))
    return model


def _warm_start(init: Version, spec: ModelSpec) -> DynamicsModel:
    """The ``init`` model to train further — its weights and normalisation (the weights are fitted to it) —
    refused unless it is the model ``spec`` describes."""
    model = load_model(init.root)
    theirs, ours = model.spec.to_dict(), spec.to_dict()
    for label in ours:  # family, H, dt, sizes and the car: the weights fit only the model they were made for
        if ours[label] != theirs[label]:
            detail = "" if label == "vehicle" else f" ({theirs[label]!r}; this distillation's {ours[label]!r})"
            raise ConfigError(f"init = {init.ref}: its {label} is not this distillation's{detail}")
    return model.train()


def _fixed_base(model: DynamicsModel, base: Version, dataset: Version, init: Version | None,
                registry: Registry) -> None:
    """Make ``base`` (a trained model of the family under ``model``'s residual) that residual's base and keep
    it out of training. It must have learnt the car of ``dataset`` at the same rate, history and width; with a
    warm start the starting model ``init`` must be built on it already."""
    fitted = load_model(base.root)
    family = FAMILIES[model.spec.family].base
    if fitted.spec.family != family:
        raise ConfigError(f"base = {base.ref}: a {fitted.spec.family} model; the base must be a {family}")
    its_data = _a_dataset_of(base, registry)
    _same_car(dataset, its_data, f"base = {base.ref}: this distillation's dataset {dataset.ref} and its {its_data.ref}")
    for label in ("horizon", "dt", "hidden"):
        theirs, ours = getattr(fitted.spec, label), getattr(model.spec, label)
        if theirs != ours:
            raise ConfigError(f"base = {base.ref}: its {label} is {theirs!r}, this distillation's {ours!r}")
    if init is None:
        model.base.load_state_dict(fitted.state_dict())
    elif (recorded := DynamicsMeta.of(init).base) != digest_ref(base.name, base.digest):
        raise ConfigError(f"base = {base.ref}: the starting model {init.ref} (init) is not built on it but on "
                          f"{recorded or 'no fixed base'}")
    model.base.requires_grad_(False)


def _a_dataset_of(dynamics: Version, registry: Registry) -> Version:
    """One of the datasets a dynamics artifact was distilled on (they share one car), among its parents; one
    line if none is in the registry."""
    for ref in dynamics.parents:
        try:
            parent = registry.resolve(ref)
        except S2SError:
            continue
        if parent.kind == "dataset":
            return parent
    raise ConfigError(f"dynamics {dynamics.ref}: no dataset it was distilled on is in this registry, so the car "
                      "it learnt cannot be checked")


def _subset_mask(windows: Windows, subset: str, rollout: int) -> np.ndarray:
    """The windows of ``subset``: on ``asphalt``, those whose history and ``rollout`` steps after are all."""
    return windows.on_surface(cv.ASPHALT, rollout) if subset == "asphalt" else np.ones(len(windows), dtype=bool)


def _vehicle_constants(dataset: Version) -> VehicleConstants:
    car = dataset.config.get("vehicle", {})
    defaults = VehicleConstants()
    return VehicleConstants(mass_kg=car.get("mass_kg", defaults.mass_kg),
                            cg_to_front_m=car.get("cg_to_front_m", defaults.cg_to_front_m),
                            wheelbase_m=car.get("wheelbase_m", defaults.wheelbase_m),
                            max_steer_rad=car.get("max_steer_rad", defaults.max_steer_rad))


def _fit_settings(cfg: DistillConfig) -> FitSettings:
    return FitSettings(cfg.epochs, cfg.batch_size, cfg.lr, cfg.weight_decay, cfg.warmup_steps, cfg.patience,
                       cfg.max_minutes, cfg.windows_per_epoch, cfg.validation_windows, cfg.grad_clip, cfg.seed,
                       cfg.mirror, cfg.rollout_steps)


def _evaluate(model: DynamicsModel, windows: Windows, val_eps: np.ndarray, cfg: DistillConfig, dt: float,
              device: torch.device, drift: bool = True) -> tuple[dict[str, float], dict[str, dict[str, list[float]]]]:
    """Open-loop metrics on the held-out episodes ``val_eps`` (:func:`held_out_errors`), and the straight-line
    drift unless ``drift`` is False."""
    # The validation episodes also chose the best epoch, so these numbers lean slightly optimistic.
    metrics, by_step = held_out_errors(model, windows, val_eps, dt, cfg.eval_windows, cfg.seed, device)
    if drift:
        metrics["drift_3s_m"] = straight_line_drift(model_predictor(model), cfg.horizon, dt, device=device)
    return metrics, by_step
