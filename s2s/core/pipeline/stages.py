"""Every stage by name: its config class, its entry point and the kind of artifact it publishes.

The CLI and ``s2s reproduce`` dispatch from this one imported table, never from module or class names
written as strings: a renamed stage, config class or entry point fails when this module is imported, and
the architecture test sees each edge. Importing it loads every stage (torch included), so the CLI imports
it inside its commands, not at start-up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from s2s.core.config import Config
from s2s.core.registry import Registry, Version
from s2s.core.stages import (collect, deploy, distill, efficiency, evaluate, export, import_dataset, report, scenes,
                             train)


@dataclass(frozen=True)
class Stage:
    """``run(config, registry, show_progress=…, **run_kwargs)`` publishes one artifact of ``kind``.
    ``revision`` changes when the stage's artifacts change meaning (``s2s reproduce`` then redoes its
    steps); ``run_kwargs`` are what ``s2s reproduce`` passes (train resumes its checkpoint); ``alone``: under
    ``s2s reproduce --jobs`` it runs with nothing beside it — its timings are results (a deployment's latency,
    the efficiency table), it drives workers of its own that its result depends on (collect), or it reads
    everything (report); ``rebuilt``: it reads the newest of every other step's artifacts, so it runs after
    all of them and again on every rerun (report)."""

    config: type[Config]
    run: Callable[..., Version]
    kind: str
    revision: int | None = None
    run_kwargs: dict[str, Any] = field(default_factory=dict)
    alone: bool = False
    rebuilt: bool = False

    def __call__(self, cfg: Config, registry: Registry, show_progress: bool = True, **kwargs: Any) -> Version:
        return self.run(cfg, registry, show_progress=show_progress, **kwargs)


STAGES: dict[str, Stage] = {
    "scenes": Stage(scenes.ScenesConfig, scenes.run, "scenes"),
    "scenes-import": Stage(scenes.ImportConfig, scenes.run_import, "scenes"),
    "collect": Stage(collect.CollectConfig, collect.run, "dataset", alone=True),
    "dataset-import": Stage(import_dataset.ImportConfig, import_dataset.run, "dataset"),
    "distill": Stage(distill.DistillConfig, distill.run, "dynamics", revision=distill.REVISION),
    "train": Stage(train.TrainConfig, train.run, "policy", run_kwargs={"resume": True}),
    "evaluate": Stage(evaluate.EvaluateConfig, evaluate.run, "evaluation"),
    "deploy": Stage(deploy.DeployConfig, deploy.run, "evaluation", revision=deploy.REVISION, alone=True),
    "efficiency": Stage(efficiency.EfficiencyConfig, efficiency.run, "evaluation", alone=True),
    "export": Stage(export.ExportConfig, export.run, "export"),
    "report": Stage(report.ReportConfig, report.run, "report", alone=True, rebuilt=True),
}
