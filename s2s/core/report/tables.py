"""The paper's tables, declared: for each row, which stored artifact fills it, and the command that makes it.

A row is a set of metadata values an artifact must have (its *selector*); the newest artifact of the
table's kind that matches fills the row. Columns name metrics. Nothing here reads the registry: that is
:mod:`s2s.core.report.build`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from s2s.core import conventions as cv
from s2s.core.artifacts import (DeploymentMeta, DynamicsMeta, EfficiencyMeta, EvaluationMeta, PolicyMeta, RoundMeta,
                                metadata_fields)
from s2s.core.dynamics.families import CONDITIONAL, FAMILIES, PLAIN
from s2s.core.policy.naming import policy_name
from s2s.core.transfer.backends import PYBULLET
from s2s.core.transfer.reference import PROJECTION

LABELS = {name: family.label for name, family in FAMILIES.items()}
SCHEDULES = {"asphalt": "Asphalt", "mixed": "Asphalt + Ice"}


@dataclass(frozen=True)
class Column:
    header: str
    metric: str
    digits: int = 2
    scale: float = 1.0  # shown value = metric × scale (Steer D1 is shown ×10²)
    spread: bool = False  # "mean ± std" from ``<metric>_std``


@dataclass(frozen=True)
class Row:
    labels: tuple[str, ...]  # the row's leading cells (model, training env, …)
    select: dict[str, object]  # metadata an artifact must carry
    fill: str  # the command that publishes it


@dataclass(frozen=True)
class Table:
    key: str
    title: str
    kind: str  # registry kind of the artifacts it reads
    row_headers: tuple[str, ...]
    columns: tuple[Column, ...]
    rows: tuple[Row, ...]
    base: dict[str, object] = field(default_factory=dict)  # selector shared by every row
    made_by: str = "reproduce"  # the command whose artifacts fill it: reproduce (the study) or dagger


def _train(family: str, schedule: str = "asphalt", obs: str = "full", oracle: bool = False) -> str:
    flags = [f"--dynamics dyn-{family}"] + ([f"--surface-schedule {schedule}"] if schedule != "asphalt" else []) \
        + ([f"--obs {obs}"] if obs != "full" else []) + (["--oracle-label"] if oracle else [])
    return "s2s train " + " ".join(flags)


def _traits(family: str, schedule: str = "asphalt", obs: str = "full", oracle: bool = False) -> dict:
    return {"family": family, "surface_schedule": schedule, "obs": obs, "oracle_label": oracle}


def _deploy(family: str, patches: int, schedule: str = "asphalt", obs: str = "full", oracle: bool = False) -> str:
    policy = policy_name(family, schedule, obs, oracle)
    return f"s2s deploy --policy {policy} --track putnam --ice-patches {patches} --runs 10"


EXPERT_LABELS = {"expert": "Expert", "expert-privileged": "Expert, privileged"}


def _expert_rows(patches: int, second: str) -> tuple[Row, ...]:
    """The non-learned ceilings (docs/deploy.md): what a classical controller attains on the same protocol;
    ``second`` fills the table's second label column."""
    return tuple(Row((label, second), {"controller": controller},
                     f"s2s deploy --controller {controller} --track putnam --ice-patches {patches} --runs 10")
                 for controller, label in EXPERT_LABELS.items())


# The paper's tables read the study's own artifacts, not those of a re-distillation round (s2s dagger), whose
# policies share their traits: a selected None means "not recorded".
STUDY = {"dagger_round": None}
# Every Putnam table reads deployments on the same protocol: the race-envelope reference lap at full speed, the
# waypoints from the car's projection. The policy run by torch (its bundle), as the paper's latencies were
# measured; exports have their own bench.
PUTNAM_PROTOCOL = {"backend": PYBULLET, "track": "putnam", "speed_scale": 1.0, "reference": "race-envelope",
                   "runtime": "torch", "waypoints": PROJECTION}
PUTNAM = {**PUTNAM_PROTOCOL, **STUDY}
# ... and the ice-patch tables those on the simulator's ice (deployments before 2026-12-17 drove μ 0.15).
PUTNAM_ICE = {**PUTNAM, "ice_patches": 7, "ice_mu": cv.ICE_MU}


_CLOSED_LOOP = (Column("CTE (m)", "cte_m"), Column("ADE (m)", "ade_m"), Column("FDE (m)", "fde_m"),
                Column("PTE (m)", "pte_m"), Column("HE (rad)", "he_rad"), Column("STE (m/s)", "ste_mps"))

TABLES: tuple[Table, ...] = (
    Table("dynamics", "Open-loop trajectory prediction errors of the dynamics models on the asphalt validation "
          "set.", "dynamics", ("Model",),
          (Column("SSDE (m)", "ssde_m", 3), Column("ADE@10 (m)", "ade10_m", 3), Column("FDE@10 (m)", "fde10_m", 3)),
          tuple(Row((LABELS[f],), {"family": f}, f"s2s distill --model {f}") for f in PLAIN),
          {"subset": "asphalt", **STUDY}),
    Table("closed-loop", "Closed-loop policy performance in the learned env on mini-val under nominal asphalt, "
          "policies trained and evaluated in the same dynamics backend, full-state observations.", "evaluation",
          ("Model",),
          (*_CLOSED_LOOP, Column("Success (%)", "success_pct"), Column("Collision (%)", "collision_pct"),
           Column("Off-road (%)", "off_road_pct")),
          tuple(Row((LABELS[f],), _traits(f), _train(f)) for f in PLAIN),
          {"backend": "learned", "set": "mini-val", "surface": "asphalt", **STUDY}),
    Table("ice-turning", "Closed-loop policy performance on the turning scenes under ice from t = 3 s, by "
          "training environment.", "evaluation", ("Model", "Training Env"),
          (*_CLOSED_LOOP, Column("Success (%)", "success_pct")),
          tuple(Row((LABELS[f], SCHEDULES[s]), _traits(f, s),
                    f"{_train(f, s)}; s2s evaluate --policy {policy_name(f, s)} --scenes turning")
                for f in CONDITIONAL for s in ("asphalt", "mixed")),
          {"backend": "learned", "set": "turning", "surface": "ice-from-3s", **STUDY}),
    Table("tracking", "Tracking, steering smoothness and inference latency (the bundle in torch, one thread) on "
          "Putnam Park under nominal asphalt, by observation; mean ± std over runs (over training seeds where "
          "several were trained).", "evaluation", ("Model", "Obs"),
          (Column("CTE (m)", "cte_m", spread=True), Column("PTE (m)", "pte_m", spread=True),
           Column("HE (rad)", "he_rad", 3, spread=True), Column("STE (m/s)", "ste_mps", spread=True),
           Column("Steer D1 (1e-2)", "steer_d1", 2, 100.0, True), Column("Inference (ms)", "latency_ms", spread=True),
           Column("Laps", "laps_completed", 0)),
          tuple(Row((LABELS[f], o.capitalize()), _traits(f, obs=o), f"{_train(f, obs=o)}; {_deploy(f, 0, obs=o)}")
                for f in PLAIN for o in ("speed", "full")) + _expert_rows(0, "Track"),
          {**PUTNAM, "ice_patches": 0}),
    Table("ice-patch", "Tracking stability and distance travelled on Putnam Park with 7 ice patches; mean ± std "
          "over runs (over training seeds where several were trained).", "evaluation", ("Model", "Training Env"),
          (Column("HE (rad)", "he_rad", 3, spread=True), Column("Dist. (%)", "distance_pct", 1, spread=True)),
          tuple(Row((LABELS[f], SCHEDULES[s]), _traits(f, s), f"{_train(f, s)}; {_deploy(f, 7, s)}")
                for f, s in (("ddm", "asphalt"), ("ddm-re-c", "asphalt"), ("ddm-re-c", "mixed"),
                             ("trans-c", "asphalt"), ("trans-c", "mixed"))) + _expert_rows(7, "Not trained"),
          PUTNAM_ICE),
    Table("label-ablation", "Ground-truth surface labels in the observation, under the Putnam ice patches "
          "(policies trained on asphalt + ice).", "evaluation", ("Model", "Label"),
          (Column("HE (rad)", "he_rad", 3, spread=True), Column("Dist. (%)", "distance_pct", 1, spread=True),
           Column("Steer D1 (1e-2)", "steer_d1", 2, 100.0, True)),
          tuple(Row((LABELS[f], "Yes" if oracle else "No"), _traits(f, "mixed", oracle=oracle),
                    f"{_train(f, 'mixed', oracle=oracle)}; {_deploy(f, 7, 'mixed', oracle=oracle)}")
                for f in ("ddm-re-c", "trans-c") for oracle in (True, False)),
          PUTNAM_ICE),
    Table("redistill-model", "Re-distillation rounds (s2s dagger): open-loop error of each round's model on "
          "the driver's held-out data and on the held-out states the policies drove into, before and after the "
          "round.", "dynamics", ("Round",),
          (Column("ADE@10 driver (m)", "ade10_m", 3), Column("ADE@10 driver, ice (m)", "ice_ade10_m", 3),
           Column("Policy data, before (m)", "init_more_ade10_m", 3),
           Column("Policy data, after (m)", "more_ade10_m", 3),
           Column("Policy data ice, before (m)", "init_more_ice_ade10_m", 3),
           Column("Policy data ice, after (m)", "more_ice_ade10_m", 3)),
          tuple(Row((str(r),), {"dagger_round": r}, f"s2s dagger --rounds {max(r, 1)}") for r in range(1, 4)),
          made_by="dagger"),
    Table("redistill-transfer", "Re-distillation rounds (s2s dagger): each round's policy on Putnam Park, on "
          "asphalt and with 7 ice patches (a confirmation: the rounds are chosen on the development track); round 0 "
          "is the starting policy; mean ± std over runs.", "evaluation", ("Round", "Track"),
          (Column("CTE (m)", "cte_m", spread=True), Column("HE (rad)", "he_rad", 3, spread=True),
           Column("Dist. (%)", "distance_pct", 1, spread=True), Column("Laps", "laps_completed", 0)),
          tuple(Row((str(r), "Asphalt" if patches == 0 else "7 ice patches"),
                    {"dagger_round": r, "ice_patches": patches, **({"ice_mu": cv.ICE_MU} if patches else {})},
                    f"s2s dagger --rounds {max(r, 1)} --track putnam --ice-patches {patches}")
                for r in range(0, 4) for patches in (0, 7)),
          PUTNAM_PROTOCOL, made_by="dagger"),
    Table("efficiency", "Throughput of the learned env against the PyBullet env on the same task, measured side "
          "by side on one machine (env steps per second; 150 M steps is the paper's training budget).",
          "evaluation", ("Model",),
          (Column("Learned env SPS", "learned_sps", 0), Column("PPO SPS", "ppo_sps", 0),
           Column("PyBullet SPS", "pybullet_sps", 0), Column("Rollout ×", "speedup", 0),
           Column("PPO ×", "ppo_speedup", 0), Column("150 M steps, PPO (h)", "hours_150m_ppo", 1),
           Column("150 M steps, PyBullet (h)", "hours_150m_pybullet", 0)),
          tuple(Row((LABELS[f],), _traits(f), f"{_train(f)}; s2s efficiency --policy {policy_name(f)}")
                for f in PLAIN),
          {"measure": "efficiency", **STUDY}),
)

# What a row may select on: the metadata contracts of the artifacts its table reads (s2s.core.artifacts).
SELECTABLE = {
    "dynamics": metadata_fields(DynamicsMeta, RoundMeta),
    "evaluation": metadata_fields(EvaluationMeta, DeploymentMeta, EfficiencyMeta, PolicyMeta, RoundMeta),
}


def _check_selectors() -> None:
    """A table row that selects on a field no contract defines would stay empty for ever: refuse it at import."""
    for table in TABLES:
        keys = set(table.base) | {key for row in table.rows for key in row.select}
        unknown = keys - SELECTABLE[table.kind]
        if unknown:
            raise ImportError(f"report table {table.key!r} selects on {sorted(unknown)}, which no artifact records")


_check_selectors()
BY_KEY = {table.key: table for table in TABLES}
