"""``s2s evaluate``: closed-loop tracking of a policy inside the learned env on a fixed scene set.

    s2s evaluate --policy policy-bicycle-asphalt-full --scenes mini-val
    s2s evaluate --scenes turning                    # ice from t = 3 s on, the set's default
    s2s evaluate --scenes turning --surface asphalt  # the same scenes without ice

Published artifact (kind ``evaluation``, default name ``eval-<policy>-<scenes>``)::

    episodes.parquet   one row per vehicle episode: scene, agent, outcome flags, mean errors, steps
    evaluation.json    the summary below and what was evaluated

Metrics (paper §Metrics): ``cte_m``, ``ade_m``, ``fde_m``, ``pte_m``, ``he_rad``, ``ste_mps``, and
``success_pct`` / ``collision_pct`` / ``off_road_pct`` (+ diverged, fault, timeout): the share of a scene's
controlled vehicles, averaged over scenes. PTE, HE and STE compare s_{t+1} with the first waypoint given
at t (one-step delay). The waypoints are the log's next steps, so ADE (time-aligned displacement from the
log, averaged over the episode) equals PTE here; FDE is the displacement at the episode's last step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from s2s.core import strict_json
from s2s.core.artifacts import EVALUATION, EvaluationMeta, policy_traits
from s2s.core.config import Config, option
from s2s.core.dynamics.models import load_model
from s2s.core.errors import S2SError
from s2s.core.policy.bundle import load_policy
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import check_name
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import OUTCOMES, EnvSettings
from s2s.core.rl.evaluate import evaluate_in_env
from s2s.core.rl.surface import MODES, SurfaceSchedule
from s2s.core.runtime import check_device, resolve_device, seed_everything
from s2s.core.scenes.artifact import load_scene_artifact, scene_set
from s2s.core.scenes.sets import SETS

# episodes.parquet column ← the env's per-episode record: mean errors over the episode's steps (docs/train.md)
ERROR_COLUMNS = {"cte_m": "cross_track", "pte_m": "position", "he_rad": "heading", "ste_mps": "speed",
                 "fde_m": "final_displacement"}
METRIC_COLUMNS = {"cte_m": "cte_m", "pte_m": "pte_m", "ade_m": "pte_m", "fde_m": "fde_m", "he_rad": "he_rad",
                  "ste_mps": "ste_mps"}  # metric ← the column it averages (ADE equals PTE here)


@dataclass(frozen=True)
class EvaluateConfig(Config):
    """Which policy, on which scenes, under which surface."""

    policy: str = option("", "Policy ref; empty = the newest policy.")
    scenes: str = option("mini-val", "A named set (mini-val, turning, train) or a scenes ref.")
    surface: str = option("", f"Surface schedule: {MODES}; empty = the set's default (turning: ice from 3 s).")
    dynamics: str = option("", "Dynamics model ref; empty = the one the policy was trained in.")
    name: str = option("", "Evaluation name; empty = eval-<policy>-<scenes>.")
    seed: int = option(0, "Seed of any random surface schedule.", ge=0)
    device: str = option("auto", "auto, cpu, cuda, cuda:N.")

    def validate(self) -> None:
        self.check_with(device=check_device, name=lambda v: v and check_name(v),
                        surface=lambda v: v and SurfaceSchedule(v))


def run(cfg: EvaluateConfig, registry: Registry, show_progress: bool = True) -> Version:
    seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    policy_version = registry.input(cfg.policy, "policy", "policy; run `s2s train` first or pass --policy")
    traits = policy_traits(policy_version)
    policy = load_policy(policy_version.root, device, policy_version.ref)
    dynamics = registry.get(cfg.dynamics or policy.info["dynamics"], kind="dynamics")
    scenes = scene_set(registry, cfg.scenes) if cfg.scenes in SETS else registry.get(cfg.scenes, kind="scenes")
    ice_from = scenes.metadata.get("ice_from_s")
    surface = cfg.surface or (f"ice-from-{ice_from:g}s" if ice_from is not None else "asphalt")
    name = registry.check_publishable(
        cfg.name or f"eval-{policy_version.name}-{scenes.name.removeprefix('scenes-')}", "evaluation")
    bank = SceneBank.from_scenes(load_scene_artifact(scenes), device)
    settings = EnvSettings.of_policy(policy.info, source=f"policy {policy_version.ref}")
    episodes = evaluate_in_env(policy.net, load_model(dynamics.root, device), bank, settings, policy.observation,
                               SurfaceSchedule(surface), device)
    if not episodes:
        raise S2SError(f"scenes {scenes.ref}: no vehicle to control")
    table = _episode_table(episodes, bank.names)
    metrics = summarize(table)
    with registry.publish(name, "evaluation", config=cfg.to_dict(), parents=[policy_version, dynamics, scenes],
                          metrics=metrics) as out:
        pq.write_table(table, out.path / EVALUATION.episodes, compression="zstd")
        (out.path / EVALUATION.summary).write_text(strict_json.dumps({
            "policy": policy_version.ref, "dynamics": dynamics.ref, "scenes": scenes.ref, "surface": surface,
            "metrics": metrics}))
        out.metadata.update(asdict(EvaluationMeta(backend="learned", policy=policy_version.ref, scenes=scenes.ref,
                                                  surface=surface, set=scenes.metadata.get("set"))), **traits)
    assert out.version is not None
    return out.version


def summarize(table: pa.Table) -> dict[str, float]:
    """Paper metrics from the per-episode table: errors averaged over vehicles, rates over scenes."""
    cols = {k: np.asarray(table.column(k)) for k in table.column_names if k != "scene_name"}
    metrics = {key: float(cols[col].mean()) for key, col in METRIC_COLUMNS.items()}
    scenes = cols["scene"].astype(int)
    for outcome in OUTCOMES:
        per_scene = np.bincount(scenes, weights=cols[outcome]) / np.maximum(np.bincount(scenes), 1)
        metrics[f"{outcome}_pct"] = float(100 * per_scene[np.unique(scenes)].mean())
    metrics.update(episodes=int(len(scenes)), scenes=int(len(np.unique(scenes))))
    return metrics


def _episode_table(episodes: dict[str, torch.Tensor], names: list[str]) -> pa.Table:
    cols = {k: v.detach().cpu().numpy() for k, v in episodes.items()}
    order = np.lexsort((cols["agent"], cols["scene"]))
    table = {"scene": cols["scene"][order].astype(np.int32), "agent": cols["agent"][order].astype(np.int32),
             "scene_name": [names[int(i)] for i in cols["scene"][order]]}
    table.update({k: cols[k][order].astype(bool) for k in OUTCOMES})
    table.update({column: cols[record][order].astype(np.float32) for column, record in ERROR_COLUMNS.items()})
    table.update(steps=cols["steps"][order].round().astype(np.int32),
                 episode_return=cols["reward"][order].astype(np.float32))
    return pa.table(table)

