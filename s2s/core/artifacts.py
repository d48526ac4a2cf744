"""What the stages hand each other, one place per artifact kind: its registry kind, the files it holds and
the metadata it carries, typed and checked on read.

The stage that writes an artifact and every reader of it (later stages, the report, the reproduce plan)
import the same names from here, so a renamed file or field fails at import or with one line naming the
artifact, never as a silently empty table row. Formats that live inside a file (``s2s.policy-bundle/1``,
``s2s.scene-set/1``, ``s2s.track/1``, ``s2s.dynamics-dataset/1``) are owned by the module that reads and
writes that file and checked there on load.

Torch-free and registry-free: it only names things, so the CLI, the report and the plan may import it.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, asdict, dataclass, fields
from collections.abc import Mapping
from typing import Any, Protocol, TypeVar

from s2s.core.errors import S2SError


class ArtifactError(S2SError):
    """An artifact that does not carry what its kind promises (a foreign, damaged or too-old registry)."""


# --- files -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DatasetFiles:
    data: str = "data.parquet"  # 10 Hz samples (docs/formats.md)
    schema: str = "schema.json"
    summary: str = "summary.json"
    surfaces: str = "surfaces.json"
    raw: str = "raw"  # folder of the 200 Hz MCAP logs


@dataclass(frozen=True)
class DynamicsFiles:
    weights: str = "model.pt"
    spec: str = "model.json"
    training: str = "training.json"  # the loss curve
    open_loop: str = "open_loop.json"  # displacement error by horizon, model and baseline


@dataclass(frozen=True)
class PolicyFiles:
    weights: str = "policy.pt"
    spec: str = "policy.json"
    training: str = "training.json"  # one row per PPO iteration


@dataclass(frozen=True)
class EvaluationFiles:
    episodes: str = "episodes.parquet"
    summary: str = "evaluation.json"


@dataclass(frozen=True)
class DeploymentFiles:
    summary: str = "deployment.json"
    runs: str = "runs.parquet"
    trace: str = "trace.parquet"
    track: str = "track.json"
    log: str = "deploy.mcap"
    figure: str = "paths.png"
    diagnostics: str = "diagnostics.json"
    loss_figure: str = "loss.png"


@dataclass(frozen=True)
class EfficiencyFiles:
    summary: str = "efficiency.json"


@dataclass(frozen=True)
class ExportFiles:
    onnx: str = "model.onnx"
    torchscript: str = "model.torchscript.pt"
    spec: str = "spec.json"  # inputs, outputs, units, frames, the car, the check (docs/export.md)
    readme: str = "README.md"  # how to drive with it, without s2s

    def model(self, fmt: str) -> str:
        """The model file of export format ``fmt`` (``onnx`` or ``torchscript``)."""
        return getattr(self, fmt)


DATASET, DYNAMICS, POLICY = DatasetFiles(), DynamicsFiles(), PolicyFiles()
EVALUATION, DEPLOYMENT, EFFICIENCY, EXPORT = EvaluationFiles(), DeploymentFiles(), EfficiencyFiles(), ExportFiles()


# --- metadata ----------------------------------------------------------------------------------------
class Stored(Protocol):
    """A published version, as the registry hands it out."""

    ref: str
    metadata: Mapping[str, Any]


_TYPES = {"str": str, "bool": bool, "int": int, "float": (int, float)}
M = TypeVar("M", bound="Metadata")


class Metadata:
    """Base of the metadata contracts: ``of(version)`` reads one from a version, checked."""

    @classmethod
    def of(cls: type[M], version: Stored) -> M:
        return _checked(cls, version)


def _checked(cls: type, version: Stored) -> Any:
    """``cls`` built from the version's metadata: every field present with its declared type (a field with
    a default may be absent: artifacts from before it existed, or published by hand), or one line naming
    the version and the field."""
    values = {}
    for f in fields(cls):
        value = version.metadata.get(f.name)
        if value is None and f.default is not MISSING:
            continue
        kind = str(f.type).removesuffix(" | None")
        if value is None:
            raise ArtifactError(f"{version.ref}: its metadata lacks {f.name!r} ({kind}); it was not written by "
                                f"this s2s's stages (make it again with them)")
        if not isinstance(value, _TYPES[kind]) or (kind != "bool" and isinstance(value, bool)) \
                or (isinstance(value, float) and not math.isfinite(value)):
            shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."  # someone else's value
            raise ArtifactError(f"{version.ref}: metadata {f.name!r} is {shown}, not a {kind}")
        values[f.name] = value
    return cls(**values)


@dataclass(frozen=True)
class DatasetMeta(Metadata):
    """What ``s2s collect`` records of a dataset: the schema of its samples (``data.dataset``) and the
    control and physics rates (Hz) it was recorded at. The state and action layouts ride along as tables. A
    dataset published by hand (``s2s registry add``, docs/datasets.md) carries none of it: 10 Hz control is
    then assumed, as that page says, and its samples are checked against the schema when read."""

    schema: str = ""
    control_hz: int = 10
    physics_hz: int = 200


@dataclass(frozen=True)
class DynamicsMeta(Metadata):
    """What ``s2s distill`` records of a model: its family (``dynamics.families``), whether it takes the
    surface label, its history length (steps) and step (s), the dataset it was distilled from, and the fixed
    base under its residual, if any (``s2s dagger`` keeps it in every round)."""

    family: str
    conditional: bool
    horizon: int
    dt: float
    dataset: str = ""  # the ref it was distilled from
    subset: str = ""  # which of its samples: "asphalt" or "all"
    base: str = ""  # the fixed base under its residual (distill --base), a digest ref; "" = none


@dataclass(frozen=True)
class PolicyMeta(Metadata):
    """What ``s2s train`` records of a policy; the report's rows select on these, and every evaluation of
    the policy carries them (``traits``). ``train_seed`` tells runs of one recipe apart (policies trained
    before it was recorded have none, and the report treats them as one seed); policies trained before
    ``last_action`` existed did not see their previous command."""

    family: str
    surface_schedule: str
    obs: str
    oracle_label: bool
    dynamics: str
    last_action: bool = False
    train_seed: int | None = None

    def traits(self) -> dict[str, Any]:
        """The fields an evaluation of this policy copies (all but the dynamics ref)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "dynamics"}


@dataclass(frozen=True)
class EvaluationMeta(Metadata):
    """What ``s2s evaluate`` records of a closed-loop evaluation in the learned env (beside the policy's
    traits): the policy and scene set it ran, the set's name (none for an imported set) and the surface
    schedule."""

    backend: str  # "learned"
    policy: str
    scenes: str
    surface: str
    set: str | None = None


@dataclass(frozen=True)
class DeploymentMeta(Metadata):
    """What ``s2s deploy`` records of a deployment on the high-fidelity car (beside the policy's traits and
    ref, or the expert's dataset): who drove, where, under how many ice patches, on which reference lap."""

    backend: str  # what the car was (transfer.backends): "pybullet", or "learned" — a dynamics model stepped it
    controller: str  # "policy" or an expert
    track: str
    ice_patches: int
    speed_scale: float
    reference: str
    ice_mu: float  # friction on the patches (recorded since 2026-12-17; earlier deployments drove μ 0.15)
    runtime: str = "torch"  # what ran the policy: torch, or an exported model (recorded since 2026-12-17)
    # where the waypoints started (transfer.reference.WAYPOINT_CLOCKS; recorded since 2026-12-17: earlier
    # deployments followed the car's projection, PROJECTION there — not imported: contracts import nothing)
    waypoints: str = "projection"
    learned_model: str | None = None  # with backend = learned: the dynamics model that stepped the car


@dataclass(frozen=True)
class ExportMeta(Metadata):
    """What ``s2s export`` records of an exported model: its format, what it was exported from, and the
    largest difference from the original's own outputs on the inputs it was checked on."""

    format: str  # onnx or torchscript
    source: str  # the ref of what was exported
    checked_on: str  # what the check's inputs were taken from: a deployment (policy) or a dataset (dynamics) …
    recorded: int  # … how many were taken from it …
    sampled: int  # … and how many drawn (no such artifact: checked_on is "sampled")
    max_error: float  # the largest |exported − original| / max(1, |original|) (export.check.scaled_error)
    exported: str = "policy"  # what: a policy's control step, or "dynamics" (recorded since it could be)


@dataclass(frozen=True)
class EfficiencyMeta(Metadata):
    """What ``s2s efficiency`` records of a throughput measurement (beside the policy's traits)."""

    measure: str  # "efficiency"
    backend: str  # "learned+pybullet"
    policy: str
    device: str


@dataclass(frozen=True)
class RoundMeta(Metadata):
    """What ``s2s dagger`` stamps on every artifact of a re-distillation round (beside the stage's own
    contract): the round (0 = the starting policy) and the starting policy's ref."""

    dagger_round: int
    dagger_start: str

    @classmethod
    def carried(cls, version: Stored) -> dict[str, Any]:
        """The round fields of ``version`` (checked) when it belongs to a round, else nothing."""
        return asdict(cls.of(version)) if version.metadata.get("dagger_round") is not None else {}


# What a field missing from an older artifact stands for, where its contract says (read by the report).
ABSENT_MEANS = {"runtime": DeploymentMeta.runtime, "waypoints": DeploymentMeta.waypoints}


def policy_traits(version: Stored) -> dict[str, Any]:
    """What an evaluation, a deployment or a measurement of a policy copies from it: its traits, and its
    round when it was made by ``s2s dagger`` (so the study's tables never read it)."""
    return PolicyMeta.of(version).traits() | RoundMeta.carried(version)


def recorded(version: Stored, key: str) -> Any:
    """``version``'s metadata ``key``; where it is absent, the default its contract declares for artifacts
    from before the field existed (a deployment without ``runtime`` ran the bundle in torch), else None."""
    if key in version.metadata:
        return version.metadata[key]
    return ABSENT_MEANS.get(key)


def metadata_fields(*classes: type) -> frozenset[str]:
    """The metadata fields the given contracts define (what a reader may select on)."""
    return frozenset(f.name for cls in classes for f in fields(cls))
