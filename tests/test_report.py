"""``s2s report``: the paper's tables from stored artifacts, gaps marked with the command that fills them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from s2s.cli.app import app
from s2s.core import conventions as cv
from s2s.core.registry import Registry
from s2s.core.report.tables import TABLES
from tests.helpers.models import publish_model, publish_policy

DEPLOY_META = {"backend": "pybullet", "track": "putnam", "speed_scale": 1.0, "reference": "race-envelope",
               "runtime": "torch", "family": "bicycle", "obs": "full", "surface_schedule": "asphalt",
               "oracle_label": False}


def _report(reg: Registry, *args: str):
    return CliRunner().invoke(app, ["--registry", str(reg.root), "report", *args])


def _evaluation(reg: Registry, name: str, metadata: dict, metrics: dict, config: dict | None = None):
    with reg.publish(name, "evaluation", config=config or {"test": True}, metrics=metrics,
                     metadata=metadata) as out:
        (out.path / "evaluation.json").write_text("{}")
    return out.version


def test_an_empty_registry_reports_every_table_with_the_commands_that_fill_it(registry: Registry) -> None:
    result = _report(registry, "--table", "all")
    assert result.exit_code == 0, result.output
    for table in TABLES:
        assert f"### {table.key}:" in result.stdout
        for row in table.rows:
            assert row.fill in result.stdout
    assert "s2s distill --model bicycle" in result.stdout and "—" in result.stdout
    version = registry.get("report")
    assert version.kind == "report" and version.parents == () and version.metrics["missing_rows"] == sum(
        len(t.rows) for t in TABLES)


def test_cells_come_from_the_newest_matching_artifact_with_their_spread(registry: Registry) -> None:
    _evaluation(registry, "deploy-a", {**DEPLOY_META, "ice_patches": 0}, {"cte_m": 0.5, "cte_m_std": 0.1})
    newest = _evaluation(registry, "deploy-b", {**DEPLOY_META, "ice_patches": 0},
                         {"cte_m": 0.091, "cte_m_std": 0.012, "steer_d1": 0.0179, "steer_d1_std": 0.0021,
                          "laps_completed": 10})
    _evaluation(registry, "deploy-ice", {**DEPLOY_META, "ice_patches": 7}, {"cte_m": 9.0})  # another table
    _evaluation(registry, "deploy-onnx", {**DEPLOY_META, "ice_patches": 0, "runtime": "onnx"},
                {"cte_m": 9.0})  # an export drove: not the bundle's latency
    before_runtime = {k: v for k, v in DEPLOY_META.items() if k != "runtime"} | {"ice_patches": 0, "obs": "speed"}
    _evaluation(registry, "deploy-old", before_runtime, {"cte_m": 0.7})  # recorded before runtime: torch
    result = _report(registry, "--table", "tracking", "--set", "figures=false")
    assert result.exit_code == 0, result.output
    row = next(line for line in result.stdout.splitlines() if line.startswith("| Bicycle | Full |"))
    assert "0.09 ± 0.01" in row and "1.79 ± 0.21" in row and "| 10 |" in row and "9.00" not in row
    assert "| 0.70 |" in next(line for line in result.stdout.splitlines() if line.startswith("| Bicycle | Speed |"))
    assert f"`{newest.ref}`" in result.stdout
    report = registry.get("report")
    assert [p.split("@")[0] for p in report.parents] == ["deploy-b", "deploy-old"]


@pytest.mark.parametrize(("fmt", "marker"), [("latex", r"\begin{tabular}"), ("csv", "Model,SSDE (m)")])
def test_tables_come_in_latex_and_csv(registry: Registry, tmp_path: Path, fmt: str, marker: str) -> None:
    result = _report(registry, "--table", "dynamics", "--format", fmt, "--out", str(tmp_path / "out"))
    assert result.exit_code == 0, result.output
    extension = {"latex": "tex", "csv": "csv"}[fmt]
    assert marker in (tmp_path / "out" / "tables" / f"dynamics.{extension}").read_text()
    assert (tmp_path / "out" / "report.md").exists()


def test_deployments_on_putnam_are_drawn(registry: Registry) -> None:
    policy = publish_policy(registry, publish_model(registry, "bicycle"))
    deployed = CliRunner().invoke(app, ["--registry", str(registry.root), "deploy", "--policy", policy.ref,
                                        "--track", "putnam", "--ice-patches", "7", "--runs", "1", "--set", "log=false"])
    assert deployed.exit_code == 0, deployed.output
    result = _report(registry, "--json")
    assert result.exit_code == 0, result.output
    version = registry.get(json.loads(result.stdout)["ref"])
    files = {f.path for f in version.files}
    assert {"figures/putnam-paths.png", "figures/distance-travelled.png"} <= files
    assert any(p.startswith("deploy-policy-test-putnam-ice7@") for p in version.parents)


def test_an_unknown_table_is_one_line(registry: Registry) -> None:
    result = _report(registry, "--table", "nope")
    assert result.exit_code == 2 and "--table 'nope'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and registry.list() == []


def test_the_paper_values_cover_every_row_in_each_tables_layout() -> None:
    from s2s.core.report.paper import PAPER
    from s2s.core.report.tables import TABLES

    study = [t for t in TABLES if t.made_by == "reproduce"]  # re-distillation is the paper's future work
    assert set(PAPER) == {t.key for t in study}
    for table in study:
        values = PAPER[table.key][1]
        assert set(values) == {row.labels for row in table.rows}, table.key
        assert all(len(cells) == len(table.columns) for cells in values.values()), table.key


def test_report_paper_prints_the_published_values_under_each_table(cli) -> None:
    result = cli("report", "--table", "closed-loop", "--paper", "--set", "figures=false")
    assert result.exit_code == 0, result.stderr
    assert "Paper (`tab:closed_loop_results_full_state`" in result.stdout
    assert "| DDM | 0.30 | 1.27 | 1.96 | 1.65 | 0.03 | 0.42 | 92.07 | 0.54 | 1.65 |" in result.stdout


def test_efficiency_measures_both_backends_side_by_side(registry) -> None:
    import json as _json

    from s2s.core.scenes.artifact import generated_set
    from s2s.core.stages import efficiency
    from tests.helpers.models import publish_model, publish_policy

    generated_set(registry, "train", 8, 0)
    policy = publish_policy(registry, publish_model(registry, "bicycle"))
    version = efficiency.run(efficiency.EfficiencyConfig(policy=policy.ref, worlds=16, learned_steps=4,
                                                         pybullet_steps=20), registry, show_progress=False)
    m = version.metrics
    assert m["learned_sps"] > m["pybullet_sps"] > 0 and m["learned_rows"] == 64
    assert abs(m["speedup"] - m["learned_sps"] / m["pybullet_sps"]) < 1e-9
    assert version.metadata["measure"] == "efficiency" and version.metadata["family"] == "bicycle"
    summary = _json.loads(version.path("efficiency.json").read_text())
    assert summary["pybullet"]["steps"] >= 20 and summary["machine"]["cpus"] >= 1


def test_a_row_over_several_training_seeds_shows_the_mean_and_the_spread_across_seeds(registry: Registry) -> None:
    meta = {**DEPLOY_META, "ice_patches": 0}
    _evaluation(registry, "deploy-s0-old", {**meta, "train_seed": 0}, {"cte_m": 9.0, "laps_completed": 0})
    for seed, cte, laps in ((0, 0.10, 10), (1, 0.20, 6), (2, 0.30, 8)):  # the newest run of each seed counts
        _evaluation(registry, f"deploy-s{seed}", {**meta, "train_seed": seed},
                    {"cte_m": cte, "cte_m_std": 0.01, "laps_completed": laps})
    result = _report(registry, "--table", "tracking", "--set", "figures=false")
    assert result.exit_code == 0, result.output
    row = next(line for line in result.stdout.splitlines() if line.startswith("| Bicycle | Full |"))
    assert "| 0.20 ± 0.10 |" in row and "| 8 ± 2 |" in row and "9.00" not in row
    assert "Over several training seeds (mean ± std across seeds): Bicycle / Full (3)." in result.stdout
    csv_out = _report(registry, "--table", "tracking", "--format", "csv", "--set", "figures=false").stdout
    assert ",3,deploy-s2:v1 deploy-s1:v1 deploy-s0:v1" in csv_out


def test_only_seeds_measured_the_same_way_are_averaged(registry: Registry) -> None:
    meta = {**DEPLOY_META, "ice_patches": 0}
    _evaluation(registry, "other-runs", {**meta, "train_seed": 1}, {"cte_m": 5.0}, {"runs": 3})  # not the same
    _evaluation(registry, "no-seed", {**meta, "train_seed": None}, {"cte_m": 7.0})  # an older policy
    _evaluation(registry, "newest", {**meta, "train_seed": 0}, {"cte_m": 0.25}, {"runs": 10})
    result = _report(registry, "--table", "tracking", "--set", "figures=false")
    row = next(line for line in result.stdout.splitlines() if line.startswith("| Bicycle | Full |"))
    assert "| 0.25 |" in row and "Over several training seeds" not in result.stdout


def test_ice_rows_read_deployments_on_the_protocols_ice_and_expert_rows_expert_ones_only(registry: Registry) -> None:
    putnam = {**{key: DEPLOY_META[key] for key in ("backend", "track", "speed_scale", "reference", "runtime")},
              "ice_patches": 7, "ice_mu": cv.ICE_MU}
    _evaluation(registry, "deploy-expert", {**putnam, "controller": "expert"}, {"distance_pct": 28.0, "he_rad": 0.01})
    _evaluation(registry, "deploy-policy", {**DEPLOY_META, **putnam, "family": "ddm", "controller": "policy"},
                {"distance_pct": 55.0, "he_rad": 0.2})
    _evaluation(registry, "deploy-old", {**putnam, "controller": "expert-privileged", "reference": "grip-limit"},
                {"distance_pct": 99.0})
    old_ice = {key: value for key, value in putnam.items() if key != "ice_mu"}  # before ice_mu: μ 0.15
    _evaluation(registry, "deploy-harsh-ice", {**DEPLOY_META, **old_ice, "family": "ddm-re-c", "controller": "policy"},
                {"distance_pct": 77.0})
    result = _report(registry, "--table", "ice-patch", "--set", "figures=false")
    rows = {line.split("|")[1].strip(): line for line in result.stdout.splitlines() if line.startswith("| ")}
    assert "28.0" in rows["Expert"] and "55.0" not in rows["Expert"]
    assert "99.0" not in result.stdout and "55.0" in rows["DDM"] and "77.0" not in result.stdout
    assert rows["Expert, privileged"] == "| Expert, privileged | Not trained | — | — |"  # the grip-limit run: not read


def test_a_table_row_selecting_on_a_field_no_artifact_records_fails_at_import(monkeypatch) -> None:
    import dataclasses

    from s2s.core.report import tables

    first = tables.TABLES[0]
    typo = dataclasses.replace(first, rows=(dataclasses.replace(first.rows[0], select={"famliy": "ddm"}),))
    monkeypatch.setattr(tables, "TABLES", (typo, *tables.TABLES[1:]))
    with pytest.raises(ImportError, match="famliy"):
        tables._check_selectors()
