"""The command line as a user meets it: help, JSON output, one-line errors and exit codes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.conftest import run_s2s
from tests.test_registry import flip_byte

STAGES = ("collect", "distill", "train", "deploy", "report", "registry")


def test_help_lists_every_stage() -> None:
    result = run_s2s("--help")
    assert result.returncode == 0
    for stage in STAGES:
        assert stage in result.stdout


def test_empty_registry_lists_as_an_empty_json_array(tmp_path: Path) -> None:
    empty = tmp_path / "EMPTY"
    result = run_s2s("--registry", str(empty), "registry", "list", "--json")
    assert result.returncode == 0 and json.loads(result.stdout) == []
    assert not empty.exists(), "reading must not create a registry"


def test_unknown_ref_is_one_line_on_stderr_without_traceback(tmp_path: Path) -> None:
    result = run_s2s("--registry", str(tmp_path / "r"), "registry", "show", "nosuch:v9")
    assert result.returncode != 0
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "nosuch:v9" in lines[0] and "Traceback" not in result.stderr


def test_add_then_show_json_has_the_documented_keys(cli, tmp_path: Path) -> None:
    source = tmp_path / "notes.txt"
    source.write_text("hello")
    added = json.loads(cli("registry", "add", str(source), "--kind", "dataset", "--name", "notes", "--json").stdout)
    assert added["ref"] == "notes:v1"
    shown = json.loads(cli("registry", "show", "notes", "--json").stdout)
    for key in ("ref", "name", "kind", "version", "digest", "created", "parents", "config", "metrics", "files", "root"):
        assert key in shown
    assert shown["files"] == [{"path": "notes.txt", "size": 5, "sha256": shown["files"][0]["sha256"]}]
    assert Path(shown["root"]).is_absolute()
    assert (Path(shown["root"]) / "notes.txt").read_text() == "hello"


def test_json_flag_works_before_the_command_too(cli, tmp_path: Path) -> None:
    result = cli("--json", "registry", "list")
    assert json.loads(result.stdout) == []


def test_registry_path_comes_from_the_environment(tmp_path: Path) -> None:
    source = tmp_path / "a.txt"
    source.write_text("a")
    env = {"S2S_REGISTRY": str(tmp_path / "from-env")}
    assert run_s2s("registry", "add", str(source), "--kind", "report", "--name", "a", env=env).returncode == 0
    assert (tmp_path / "from-env" / "registry.db").exists()


def test_alias_lineage_and_rm_through_the_cli(cli, tmp_path: Path) -> None:
    (tmp_path / "d.txt").write_text("d")
    (tmp_path / "p.txt").write_text("p")
    cli("registry", "add", str(tmp_path / "d.txt"), "--kind", "dataset", "--name", "data")
    cli("registry", "add", str(tmp_path / "p.txt"), "--kind", "policy", "--name", "pol", "--parent", "data:v1")
    assert cli("registry", "alias", "pol:v1", "best").exit_code == 0
    assert json.loads(cli("registry", "show", "pol:best", "--json").stdout)["aliases"] == ["best"]
    tree = cli("registry", "lineage", "data")
    assert "pol:v1" in tree.stdout and "used by" in tree.stdout
    refused = cli("registry", "rm", "data")
    assert refused.exit_code == 1 and "data:v1 is a parent of pol:v1" in refused.stderr
    assert cli("registry", "rm", "data", "--force").exit_code == 0
    kinds = json.loads(cli("registry", "list", "--kind", "policy", "--json").stdout)
    assert [v["ref"] for v in kinds] == ["pol:v1"]


def test_verify_exits_3_on_a_corrupted_file(cli, registry, tmp_path: Path) -> None:
    (tmp_path / "d.txt").write_text("data")
    cli("registry", "add", str(tmp_path / "d.txt"), "--kind", "dataset", "--name", "data")
    assert cli("registry", "verify").exit_code == 0
    flip_byte(registry.layout.blob(registry.resolve("data").files[0].sha256))
    result = cli("registry", "verify", "--json")
    assert result.exit_code == 3
    assert json.loads(result.stdout)["problems"] == ["data:v1: file 'd.txt' is corrupted (sha256 mismatch)"]


def test_gc_is_a_dry_run_unless_yes(cli, tmp_path: Path) -> None:
    for text in ("one", "two"):
        (tmp_path / "d.txt").write_text(text)
        cli("registry", "add", str(tmp_path / "d.txt"), "--kind", "dataset", "--name", "data")
    dry = cli("registry", "gc")
    assert "would remove version data:v1" in dry.stdout and "--yes" in dry.stdout
    assert len(json.loads(cli("registry", "list", "--json").stdout)) == 2
    assert json.loads(cli("registry", "gc", "--yes", "--json").stdout)["versions"] == ["data:v1"]
    assert [v["ref"] for v in json.loads(cli("registry", "list", "--json").stdout)] == ["data:v2"]


def test_reindex_through_the_cli(cli, registry, tmp_path: Path) -> None:
    (tmp_path / "d.txt").write_text("d")
    cli("registry", "add", str(tmp_path / "d.txt"), "--kind", "dataset", "--name", "data")
    registry.close()
    os.remove(registry.layout.db)
    assert json.loads(cli("registry", "reindex", "--json").stdout)["versions"] == 1
    assert [v["ref"] for v in json.loads(cli("registry", "list", "--json").stdout)] == ["data:v1"]


@pytest.mark.parametrize("argv, message", [
    (("registry", "add", "missing.txt", "--kind", "dataset", "--name", "x"), "missing.txt: no such file or folder"),
    (("registry", "add", __file__, "--kind", "weird", "--name", "x"), "kind 'weird' is unknown"),
    (("registry", "show", "bad ref!"), "'bad ref!' is not a valid artifact name"),
    (("registry", "alias", "nosuch", "latest"), "alias 'latest' is invalid"),
])
def test_user_errors_are_one_line(cli, argv, message) -> None:
    result = cli(*argv)
    assert result.exit_code != 0
    assert len(result.stderr.strip().splitlines()) == 1 and message in result.stderr


def test_version_flag() -> None:
    result = run_s2s("--version")
    assert result.returncode == 0 and result.stdout.startswith("s2s ")
