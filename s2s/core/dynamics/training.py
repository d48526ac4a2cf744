"""Fit a dynamics model: MSE on normalised targets, AdamW with warm-up and cosine decay, early stopping on
the validation loss, an optional wall-clock budget, seeded shuffling. Keeps the best validation state.

With ``rollout`` K > 1 the loss is that of K-step open-loop rollouts: from each window the model predicts a
step, its prediction enters its own history (as when it drives the env), and the loss averages the K steps'
errors against the log. A one-step loss sees every step from the logged history only, and can fall while the
rollouts that a policy trains in drift further: re-distilled on a policy's ice states, the one-step loss fell
and the 10-step error on those states rose by 75 % (docs/dagger.md).

With ``mirror``, each training window is replaced by its left–right mirror image with probability ½
(conventions.MIRRORED: lateral displacement, yaw, lateral velocity, yaw rate and steering change sign). The
car is symmetric, so the mirrored window is as true as the recorded one; a data-driven model that never sees
it can learn a drift to one side at zero steering (the Transformer, trained on one hour, drifted 2–3 m in
3 s at 20–28 m/s), and a policy trained in it drives off-centre to one side on the real car (docs/distill.md).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.config import NO_TIME_LIMIT
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.windows import Windows


@dataclass(frozen=True)
class FitSettings:
    epochs: int
    batch_size: int
    lr: float
    weight_decay: float
    warmup_steps: int
    patience: int
    max_minutes: float  # config.NO_TIME_LIMIT: none
    windows_per_epoch: int  # 0 = all training windows every epoch
    validation_windows: int  # cap on windows scored per validation pass
    grad_clip: float
    seed: int
    mirror: bool = True  # train on random left–right mirror images too (module doc)
    rollout: int = 1  # steps of the model's own rollout in each loss (module doc); windows need as many after them


@dataclass
class FitResult:
    epochs_run: int = 0
    best_epoch: int = 0
    best_val_loss: float = math.inf
    stopped: str = "epochs"  # "epochs", "early-stopping", "time"
    wall_s: float = 0.0
    curve: list[dict[str, float]] = field(default_factory=list)


def batch_tensors(windows: Windows, ends: np.ndarray, device: torch.device,
                  rollout: int = 1) -> tuple[torch.Tensor, ...]:
    """``history [B, H, 11]`` at the windows' ends t, and for the ``rollout`` K steps t … t+K-1 the logged
    ``action [B, K, 2]``, ``surface [B, K]`` and target delta ``[B, K, 6]``."""
    history = windows.gather(ends)[0]
    ahead = ends[:, None] + np.arange(rollout)  # [B, K]
    to = lambda a, dtype=torch.float32: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
    return (to(history), to(windows.steps.action[ahead]), to(windows.steps.surface[ahead], torch.long),
            to(windows.next_delta[ahead]))


def loss_on(model: DynamicsModel, windows: Windows, ends: np.ndarray, device: torch.device,
            mirror: torch.Tensor | None = None, rollout: int = 1) -> torch.Tensor:
    """MSE on normalised targets over ``rollout`` steps of the model's own rollout from the windows ending at
    ``ends`` (1: the next step only); ``mirror [B]`` (bool) marks the windows to score as their mirror images."""
    history, action, surface, target = batch_tensors(windows, ends, device, rollout)
    if mirror is not None:
        history, action, target = mirrored(history, action, target, mirror)
    total = torch.zeros((), device=device)
    for k in range(rollout):
        pred = model(history, action[:, k], surface[:, k] if model.conditional else None)
        total = total + torch.mean((model.normalized_delta(pred) - model.normalized_delta(target[:, k])) ** 2)
        velocity = history[:, -1, cv.HISTORY_VELOCITY] + pred[:, cv.BODY_VELOCITY]
        history = cv.push_history(history, pred, velocity, action[:, k])
    return total / rollout


def mirrored(history: torch.Tensor, action: torch.Tensor, target: torch.Tensor,
             which: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``history [B, H, 11]`` (HISTORY), ``action [B, …, 2]`` (ACTION) and ``target [B, …, 6]`` (DELTA) with the
    rows where ``which [B]`` is true replaced by their mirror images (body frame, SI units)."""
    def flip(x: torch.Tensor, layout: cv.Layout) -> torch.Tensor:
        signs = torch.as_tensor(cv.mirror_signs(layout), dtype=x.dtype, device=x.device)
        return torch.where(which.view(-1, *([1] * (x.dim() - 1))), x * signs, x)
    return flip(history, cv.HISTORY), flip(action, cv.ACTION), flip(target, cv.DELTA)


@torch.no_grad()
def validation_loss(model: DynamicsModel, windows: Windows, ends: np.ndarray, batch: int,
                    device: torch.device, rollout: int = 1) -> float:
    model.eval()
    total = 0.0
    for i in range(0, len(ends), batch):
        chunk = ends[i:i + batch]
        total += float(loss_on(model, windows, chunk, device, rollout=rollout)) * len(chunk)
    model.train()
    return total / max(len(ends), 1)


def fit(model: DynamicsModel, train: Windows, val: Windows, s: FitSettings, device: torch.device,
        on_epoch=lambda result: None, draw_p: np.ndarray | None = None) -> FitResult:
    """Train ``model`` on ``train``, keeping the epoch with the best loss on ``val``. ``draw_p [len(train)]``:
    the probability of drawing each training window, epochs then drawn with replacement (a mix of sources);
    None: every window once per epoch, shuffled."""
    if draw_p is not None and len(draw_p) != len(train):
        raise ValueError(f"draw_p has {len(draw_p)} probabilities for {len(train)} training windows")
    for windows in (train, val):
        if len(windows.with_rollout(s.rollout)) != len(windows):
            raise ValueError(f"rollout = {s.rollout}: some windows have fewer logged steps after them")
    rng = np.random.default_rng(s.seed)  # epoch shuffles
    flips = torch.Generator().manual_seed(s.seed)  # which training windows are mirrored
    val_rng = np.random.default_rng([s.seed, 1])  # the validation subsample, independent of the shuffles
    per_epoch = len(train) if s.windows_per_epoch <= 0 else min(s.windows_per_epoch, len(train))
    steps_per_epoch = max(1, math.ceil(per_epoch / s.batch_size))
    total_steps = steps_per_epoch * s.epochs
    optim = torch.optim.AdamW(model.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(optim, lambda k: _lr_factor(k, s.warmup_steps, total_steps))
    val_ends = val.ends if len(val) <= s.validation_windows else np.sort(
        val_rng.choice(val.ends, s.validation_windows, replace=False))
    result, best_state, start = FitResult(), copy.deepcopy(model.state_dict()), time.monotonic()
    model.train()
    for epoch in range(1, s.epochs + 1):
        epoch_start = time.monotonic()
        order = epoch_order(rng, train.ends, per_epoch, draw_p)
        train_loss = 0.0
        for i in range(0, per_epoch, s.batch_size):
            batch = order[i:i + s.batch_size]
            mirror = (torch.rand(len(batch), generator=flips) < 0.5).to(device) if s.mirror else None
            loss = loss_on(model, train, batch, device, mirror, s.rollout)
            optim.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), s.grad_clip)
            optim.step()
            schedule.step()
            train_loss += float(loss.detach()) * len(batch)
        val_loss = validation_loss(model, val, val_ends, 4 * s.batch_size, device, s.rollout)
        result.epochs_run = epoch
        result.curve.append({"epoch": epoch, "train_loss": train_loss / per_epoch, "val_loss": val_loss,
                             "lr": schedule.get_last_lr()[0], "wall_s": round(time.monotonic() - start, 2)})
        if val_loss < result.best_val_loss:
            result.best_val_loss, result.best_epoch = val_loss, epoch
            best_state = copy.deepcopy(model.state_dict())
        on_epoch(result)
        if epoch - result.best_epoch >= s.patience:
            result.stopped = "early-stopping"
            break
        # Stop before an epoch that would not finish inside the budget (epochs take about equally long).
        projected = time.monotonic() - start + (time.monotonic() - epoch_start)
        if s.max_minutes != NO_TIME_LIMIT and projected > 60 * s.max_minutes:
            result.stopped = "time"
            break
    model.load_state_dict(best_state)
    model.eval()
    result.wall_s = time.monotonic() - start
    return result


def epoch_order(rng: np.random.Generator, ends: np.ndarray, per_epoch: int,
                draw_p: np.ndarray | None = None) -> np.ndarray:
    """``[per_epoch]`` window ends of one epoch: a shuffled prefix of ``ends [W]``, or drawn with replacement
    with probabilities ``draw_p [W]``."""
    if draw_p is None:
        return rng.permutation(ends)[:per_epoch]
    return rng.choice(ends, per_epoch, replace=True, p=draw_p)


def _lr_factor(step: int, warmup: int, total: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress))
