"""The report's figures, from stored artifacts only: open-loop error against horizon, training curves,
Putnam paths with the ice patches, and distance travelled per policy. Each returns the artifacts it drew
(empty when there was nothing to draw, and then writes nothing)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from s2s.core import conventions as cv
from s2s.core.artifacts import DEPLOYMENT, DYNAMICS, POLICY, recorded
from s2s.core.registry import Registry, Version
from s2s.core.report.tables import EXPERT_LABELS, LABELS, PUTNAM, SCHEDULES
from s2s.core.track.io import load_track

DPI = 110


def _figure(width: float = 8.0, height: float = 5.0):  # noqa: ANN202
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def _newest_each(registry: Registry, kind: str, where: Callable[[Version], bool],
                 key: Callable[[Version], tuple]) -> list[Version]:
    """The newest version for each distinct ``key`` among the study's versions ``where`` accepts (never a
    re-distillation round's: the figures are the paper's), sorted by key."""
    chosen: dict[tuple, Version] = {}
    for version in sorted(registry.list(kind=kind), key=lambda v: v.created):
        if where(version) and version.metadata.get("dagger_round") is None:
            chosen[key(version)] = version
    return [chosen[k] for k in sorted(chosen, key=str)]


def _policy_label(v: Version) -> str:
    """A legend entry: the policy's traits (and its training seed), or the expert's name."""
    m = v.metadata
    if m.get("controller") in EXPERT_LABELS:
        return EXPERT_LABELS[m["controller"]]
    label = f"{LABELS.get(m.get('family'), m.get('family'))}, {SCHEDULES.get(m.get('surface_schedule'), '?')}, " \
            f"{m.get('obs')}"
    label += ", label" if m.get("oracle_label") else ""
    return label + (f", seed {m['train_seed']}" if m.get("train_seed") else "")


def open_loop_by_horizon(registry: Registry, out: Path) -> list[Version]:
    models = _newest_each(registry, "dynamics", lambda v: _has(v, DYNAMICS.open_loop),
                          lambda v: (v.metadata.get("family"),))
    if not models:
        return []
    fig, ax = _figure()
    baseline = None
    for version in models:
        curves = json.loads(version.path(DYNAMICS.open_loop).read_text())["asphalt"]
        steps = np.arange(1, len(curves["model"]) + 1)
        ax.plot(steps, curves["model"], marker="o", ms=3, label=LABELS.get(version.metadata["family"], version.name))
        baseline = curves["constant_velocity"]
    ax.plot(np.arange(1, len(baseline) + 1), baseline, "k--", label="constant velocity")
    ax.set(xlabel="horizon (steps of 0.1 s)", ylabel="mean position error (m)", yscale="log",
           title="Open-loop error against horizon (asphalt validation windows)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    return models


def training_curves(registry: Registry, out: Path) -> list[Version]:
    policies = _newest_each(registry, "policy", lambda v: _has(v, POLICY.training),
                            lambda v: (v.name,))
    if not policies:
        return []
    fig, ax = _figure()
    for version in policies:
        curve = json.loads(version.path(POLICY.training).read_text())["curve"]
        frames = [row["frames"] for row in curve if "success_rate" in row]
        success = [100 * row["success_rate"] for row in curve if "success_rate" in row]
        ax.plot(np.array(frames) / 1e6, success, lw=1.0, label=_policy_label(version))
    ax.set(xlabel="env steps (millions)", ylabel="training success (%)", ylim=(0, 100),
           title="PPO training curves in the learned env")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    return policies


def _has(version: Version, *files: str) -> bool:
    return set(files) <= {f.path for f in version.files}


def _deployments(registry: Registry, patches: int, *files: str) -> list[Version]:
    """The newest deployment on the tables' Putnam protocol with ``patches`` ice patches of each policy and
    each expert (holding ``files``)."""
    wanted = {**PUTNAM, "ice_patches": patches, **({"ice_mu": cv.ICE_MU} if patches else {})}  # as the tables
    return _newest_each(registry, "evaluation",
                        lambda v: all(recorded(v, k) == value for k, value in wanted.items()) and _has(v, *files),
                        lambda v: (v.metadata.get("controller") or "policy",
                                   (v.metadata.get("policy") or "").split(":")[0]))


def putnam_paths(registry: Registry, out: Path, patches: int = 7) -> list[Version]:
    """Each deployed policy's first run on Putnam with ``patches`` ice patches, over the track and patches."""
    versions = _deployments(registry, patches, DEPLOYMENT.track, DEPLOYMENT.trace, DEPLOYMENT.summary)
    if not versions:
        return []
    track = load_track(versions[0].path(DEPLOYMENT.track))
    sites = json.loads(versions[0].path(DEPLOYMENT.summary).read_text())["ice_sites"]
    fig, ax = _figure(11, 8)
    close = (lambda a: np.vstack([a, a[:1]])) if track.closed else (lambda a: a)
    for side in (+1, -1):
        edge = close(track.edge(side))
        ax.plot(edge[:, 0], edge[:, 1], color="0.4", lw=0.8)
    for site in sites:
        s = np.linspace(site["s0"], site["s1"], 20)
        xy = track.position(s)
        ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=7, alpha=0.5, solid_capstyle="butt")
    for version in versions:
        trace = pq.read_table(version.path(DEPLOYMENT.trace), columns=["run", "x", "y"]).to_pydict()
        first = np.array(trace["run"]) == 0
        x, y = np.array(trace["x"])[first], np.array(trace["y"])[first]
        ax.plot(x, y, lw=1.0, label=f"{_policy_label(version)}: {version.metrics.get('distance_pct', 0):.0f} %")
        ax.plot(x[-1:], y[-1:], "x", color="red", ms=8)
    ax.set_aspect("equal")
    ax.set(xlabel="east (m)", ylabel="north (m)", title=f"Putnam Park, {patches} ice patches: run 0 of each policy")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    return versions


def distance_travelled(registry: Registry, out: Path, patches: int = 7) -> list[Version]:
    versions = _deployments(registry, patches)
    if not versions:
        return []
    fig, ax = _figure(8, 0.5 + 0.45 * len(versions))
    means = [v.metrics.get("distance_pct", 0.0) for v in versions]
    spreads = [v.metrics.get("distance_pct_std", 0.0) for v in versions]
    ax.barh(range(len(versions)), means, xerr=spreads, color="tab:blue", alpha=0.7)
    ax.set_yticks(range(len(versions)), [_policy_label(v) for v in versions], fontsize=8)
    ax.set(xlabel="distance travelled before loss of control (% of the lap)", xlim=(0, 105),
           title=f"Putnam Park, {patches} ice patches: mean ± std over runs")
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    return versions


FIGURES = {"open-loop-horizon.png": open_loop_by_horizon, "training-curves.png": training_curves,
           "putnam-paths.png": putnam_paths, "distance-travelled.png": distance_travelled}
