"""Inputs from someone else — names, configs, JSON and TOML files, tracks, output paths — through the real
CLI: refused in one line naming the input, with exit code ≠ 0, before any work and with nothing written."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from tests.conftest import run_s2s

DEEP = 100_000


def one_line(result, *fragments: str) -> str:  # noqa: ANN001
    assert result.returncode != 0, result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert len(lines[0]) < 400, f"the line is {len(lines[0])} characters"
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def reg(tmp_path: Path) -> Path:
    """A registry with one small artifact, ``taken`` (a dataset)."""
    root = tmp_path / "registry"
    (tmp_path / "notes.txt").write_text("x")
    assert run_s2s("--registry", str(root), "registry", "add", str(tmp_path / "notes.txt"), "--kind", "dataset",
                   "--name", "taken").returncode == 0
    return root


def versions(root: Path) -> list[str]:
    return [v["ref"] for v in json.loads(run_s2s("--registry", str(root), "registry", "list", "--json").stdout)]


@pytest.mark.parametrize(("args", "named"), [
    (("distill", "--name", "../../x"), "../../x"),
    (("distill", "--name", "taken"), "is a dataset"),
    (("train", "--name", "taken"), "is a dataset"),
    (("collect", "--name", "bad name"), "bad name"),
    (("report", "--set", "name=taken"), "is a dataset"),
])
def test_names_are_checked_before_any_work(reg: Path, args: tuple[str, ...], named: str) -> None:
    start = time.monotonic()
    one_line(run_s2s("--registry", str(reg), *args), named)
    assert time.monotonic() - start < 60, "refused only after working"
    assert versions(reg) == ["taken:v1"] and not (reg / "runs").exists() or not any((reg / "runs").iterdir())


@pytest.mark.parametrize(("override", "named"), [
    ("lr=1e400", "must be a finite number"), ("lr=inf", "must be a finite number"),
    ("lr=nan", "must be a finite number"), ("epochs=" + "9" * DEEP, "epochs"),
    ("seed=18446744073709551616", "out of range"),
])
def test_non_finite_and_huge_config_values_are_refused(override: str, named: str) -> None:
    from s2s.core.config import load_config
    from s2s.core.errors import ConfigError
    from s2s.core.stages.distill import DistillConfig

    with pytest.raises(ConfigError, match=named) as err:
        load_config(DistillConfig, sets=[override])
    assert len(str(err.value)) < 400 and "\n" not in str(err.value)


def test_a_seed_too_large_for_the_generators_is_refused_by_the_cli(reg: Path) -> None:
    one_line(run_s2s("--registry", str(reg), "distill", "--seed", str(2**64), "--print-config"), "out of range")


@pytest.mark.parametrize("loader", ["track", "scene", "zaggy", "toml"])
def test_documents_nested_too_deeply_are_one_error(tmp_path: Path, loader: str) -> None:
    from s2s.core.config import read_toml
    from s2s.core.errors import S2SError
    from s2s.core.scenes.gpudrive import load_gpudrive_scene
    from s2s.core.track.io import load_track
    from s2s.core.track.zaggy import PolylineConversion, convert

    deep = tmp_path / ("deep.toml" if loader == "toml" else "deep.json")
    deep.write_text(("v = " if loader == "toml" else "") + "[" * DEEP + "]" * DEEP + "\n")
    load = {"track": lambda: load_track(str(deep)), "scene": lambda: load_gpudrive_scene(deep),
            "zaggy": lambda: convert(deep, PolylineConversion(name="z")), "toml": lambda: read_toml(deep)}[loader]
    with pytest.raises(S2SError, match="deep|depth") as err:
        load()
    assert "\n" not in str(err.value)


def test_a_deep_document_through_the_cli_is_one_line(reg: Path, tmp_path: Path) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * DEEP + "]" * DEEP + "\n")
    one_line(run_s2s("--registry", str(reg), "scenes", "import", str(deep)), str(deep))
    assert versions(reg) == ["taken:v1"]


def _track(tmp_path: Path, **changes: object) -> Path:
    doc = {"format": "s2s.track/1", "name": "t", "closed": True, "x_m": [0, 100, 100, 0], "y_m": [0, 0, 100, 100],
           "w_left_m": [5] * 4, "w_right_m": [5] * 4, **changes}
    path = tmp_path / "t.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(("changes", "named"), [
    ({"x_m": [0, 1e308, 1e308, 0]}, "coordinates beyond"),
    ({"x_m": [0, 100, 0, 100]}, "crosses itself"),
    ({"v_ref_mps": [1e9] * 4}, "v_ref must be in"),
    ({"w_left_m": [1e6] * 4}, "w_left must be in"),
])
def test_tracks_a_car_could_not_drive_are_refused(tmp_path: Path, changes: dict, named: str) -> None:
    from s2s.core.track.io import load_track
    from s2s.core.track.track import TrackError

    with pytest.raises(TrackError, match=named):
        load_track(str(_track(tmp_path, **changes)))


def test_track_show_out_is_checked_and_reported_as_written(tmp_path: Path) -> None:
    from s2s.cli.common import png_out
    from s2s.core.errors import S2SError

    with pytest.raises(S2SError, match="does not exist"):
        png_out(tmp_path / "no" / "such" / "x.png")
    (tmp_path / "dir").mkdir()
    with pytest.raises(S2SError, match="is a folder"):
        png_out(tmp_path / "dir")
    with pytest.raises(S2SError, match="PNG"):
        png_out(tmp_path / "x.jpg")
    shown = json.loads(run_s2s("track", "show", "dev-circuit", "--out", str(tmp_path / "drawing"), "--json").stdout)
    assert shown["png"] == str(tmp_path / "drawing.png") and (tmp_path / "drawing.png").stat().st_size > 1000


def test_report_out_onto_a_file_publishes_nothing(reg: Path, tmp_path: Path) -> None:
    existing = tmp_path / "results.md"
    existing.write_text("mine")
    one_line(run_s2s("--registry", str(reg), "report", "--out", str(existing)), str(existing))
    assert versions(reg) == ["taken:v1"] and existing.read_text() == "mine"


@pytest.mark.parametrize("command", [["collect"], ["scenes", "generate"], ["report"]])
def test_a_device_the_command_cannot_use_is_refused_not_ignored(reg: Path, command: list[str]) -> None:
    one_line(run_s2s("--registry", str(reg), "--device", "cuda", *command), "takes no --device")
    assert versions(reg) == ["taken:v1"]


@pytest.mark.parametrize("metadata, field", [
    ({}, "family"),
    ({"family": "ddm", "surface_schedule": "asphalt", "obs": "full", "oracle_label": "no", "last_action": True,
      "train_seed": 0, "dynamics": "dyn-ddm:v1"}, "oracle_label"),
    ({"family": "ddm", "surface_schedule": "asphalt", "obs": "full", "oracle_label": False, "last_action": True,
      "train_seed": True, "dynamics": "dyn-ddm:v1"}, "train_seed"),
])
def test_a_policy_whose_metadata_breaks_its_contract_is_refused_before_any_work(
        tmp_path: Path, metadata: dict, field: str) -> None:
    """A policy artifact from a foreign or older registry that lacks (or mistypes) what `s2s train` records
    is refused in one line naming it and the field, not deployed with empty report traits."""
    from s2s.core.registry import Registry

    root = tmp_path / "registry"
    with Registry(root).publish("odd-policy", "policy", metadata=metadata) as out:
        (out.path / "policy.json").write_text("{}")
    before = versions(root)
    result = run_s2s("--registry", str(root), "deploy", "--policy", "odd-policy", "--runs", "1")
    one_line(result, "odd-policy:v1", repr(field))
    assert versions(root) == before


def test_typed_metadata_round_trips_what_the_stages_write() -> None:
    from dataclasses import asdict
    from types import SimpleNamespace

    from s2s.core.artifacts import ArtifactError, DatasetMeta, DynamicsMeta

    meta = DynamicsMeta(family="ddm", conditional=False, horizon=12, dt=0.1, dataset="pybullet-asphalt:v1",
                        subset="asphalt")
    assert DynamicsMeta.of(SimpleNamespace(ref="dyn-ddm:v1", metadata=asdict(meta) | {"extra": [1]})) == meta
    with pytest.raises(ArtifactError, match="'dt'"):
        DynamicsMeta.of(SimpleNamespace(ref="dyn-ddm:v1", metadata=asdict(meta) | {"dt": float("nan")}))
    with pytest.raises(ArtifactError, match="'control_hz'"):
        DatasetMeta.of(SimpleNamespace(ref="d:v1", metadata={"schema": "s2s.dynamics-dataset/1", "control_hz": 10.5,
                                                             "physics_hz": 200}))
