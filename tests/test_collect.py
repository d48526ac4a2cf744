"""`s2s collect` end to end: the dataset artifact, its Parquet, its MCAP logs, and repeatability."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import signal
import sys
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from s2s.core.data.dataset import COLUMNS, DataError, read_parquet, validate_table
from s2s.core.data.mcap_log import TOPICS, LogError, log_summary, read_log
from s2s.core.errors import ConfigError
from s2s.core.registry import Registry
from s2s.core.stages.collect import CollectConfig, run
from tests.conftest import run_s2s

ACCEPTANCE = ("collect", "--sim", "pybullet", "--surface", "mixed", "--duration", "10m", "--seed", "1")


@pytest.fixture(scope="module")
def collected(tmp_path_factory) -> tuple[Path, dict]:
    """The acceptance command, run once through the real entry point."""
    root = tmp_path_factory.mktemp("collect") / "registry"
    result = run_s2s("--registry", str(root), *ACCEPTANCE, "--json")
    assert result.returncode == 0, result.stderr
    return root, json.loads(result.stdout)


def version_of(collected):
    root, published = collected
    return Registry(root).get(published["ref"], kind="dataset")


def test_ten_minutes_make_6000_rows_of_both_surfaces_without_nan(collected) -> None:
    v = version_of(collected)
    table = read_parquet(v.path("data.parquet"))  # validates the schema, nulls and finiteness
    assert abs(table.num_rows - 6000) <= 60
    assert set(table.column("surface").to_pylist()) == {0, 1}
    for column in ("x", "y", "yaw", "vx", "vy", "yaw_rate", "tau", "delta", "mu"):
        assert np.isfinite(table.column(column).to_numpy()).all()
    assert table.column_names == [c.name for c in COLUMNS]


def test_rows_are_10_hz_steps_within_episodes(collected) -> None:
    table = read_parquet(version_of(collected).path("data.parquet"))
    episode, step, t = (table.column(c).to_numpy() for c in ("episode", "step", "t"))
    same = episode[1:] == episode[:-1]
    assert (step[1:][same] == step[:-1][same] + 1).all()
    np.testing.assert_allclose(t[1:][same] - t[:-1][same], 0.1, atol=1e-9)
    assert (np.diff(episode) >= 0).all()


def test_duckdb_reads_the_parquet_unchanged(collected) -> None:
    path = version_of(collected).path("data.parquet")
    rows, surfaces, max_speed = duckdb.sql(
        f"select count(*), count(distinct surface), max(vx) from read_parquet('{path}')").fetchall()[0]
    table = pq.read_table(path)
    assert rows == table.num_rows and surfaces == 2
    assert max_speed == pytest.approx(float(np.max(table.column("vx").to_numpy())))


def test_mcap_logs_validate_their_crcs_and_hold_the_documented_topics(collected) -> None:
    v = version_of(collected)
    logs = [f.path for f in v.files if f.path.endswith(".mcap")]
    assert logs == ["raw/mixed-0.mcap"]
    summary = log_summary(v.path(logs[0]))
    assert set(summary["topics"]) == set(TOPICS)
    assert summary["topics"]["/vehicle/state"] == pytest.approx(600 * 200, rel=0.01)
    assert summary["topics"]["/vehicle/pose"] == summary["topics"]["/vehicle/state"] // 4
    first = next(read_log(v.path(logs[0]), topics=["/vehicle/state"]))
    assert set(first[2]["wheels"]) == {"fz", "fx", "fy", "slip_ratio", "slip_angle", "omega", "mu", "surface"}


def test_summary_reports_hours_and_coverage_per_surface(collected) -> None:
    summary = json.loads(version_of(collected).path("summary.json").read_text())
    assert summary["samples"] == read_parquet(version_of(collected).path("data.parquet")).num_rows
    assert sum(summary["hours"].values()) == pytest.approx(1 / 6, rel=0.01)
    for surface in ("asphalt", "ice"):
        assert set(summary["coverage"][surface]) == {"vx", "tau", "delta", "ay"}
        assert sum(summary["coverage"][surface]["vx"]["counts"]) > 0


def test_the_same_command_twice_gives_the_identical_dataset(collected) -> None:
    root, published = collected
    again = run_s2s("--registry", str(root), *ACCEPTANCE, "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["digest"] == published["digest"], "not repeatable"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_workers_split_the_work_and_stay_repeatable(registry: Registry) -> None:
    cfg = CollectConfig(surfaces=("asphalt", "mixed"), duration="40s", workers=2, seed=3, raw_log=False)
    a = run(cfg, registry, show_progress=False)
    b = run(cfg.replace(name="again"), registry, show_progress=False)
    assert sha(a.path("data.parquet")) == sha(b.path("data.parquet"))
    table = read_parquet(a.path("data.parquet"))
    assert table.num_rows == 800
    assert sorted(set(table.column("layout").to_pylist())) == ["asphalt", "mixed"]
    assert set(table.filter(pa.compute.equal(table.column("layout"), "asphalt")).column("surface").to_pylist()) == {0}


def test_a_failing_collect_publishes_nothing(registry: Registry, monkeypatch) -> None:
    from s2s.core.stages import collect

    def broken(job):
        raise RuntimeError("simulator died")

    monkeypatch.setattr(collect, "_record", broken)
    with pytest.raises(RuntimeError):
        run(CollectConfig(duration="5s"), registry, show_progress=False)
    assert registry.list() == []


@pytest.mark.parametrize("args, message", [
    (("--surface", "snow"), "CollectConfig.surfaces = ['snow']"),
    (("--duration", "1x"), "CollectConfig.duration = '1x'"),
    (("--sim", "carla"), "CollectConfig.sim = 'carla': must be one of 'pybullet'"),
    (("--set", "vehicle.mass_kg=-3"), "CollectConfig.vehicle.mass_kg = -3.0: must be > 100"),
    (("--workers", "0"), "CollectConfig.workers = 0: must be >= 1"),
])
def test_bad_collect_options_are_one_line_errors(cli, registry, args, message) -> None:
    result = cli("collect", *args)
    assert result.exit_code == 2 and result.stderr.count("\n") == 1 and message in result.stderr
    assert registry.list() == []


def test_a_bad_executor_or_a_missing_ray_is_one_line(registry: Registry, monkeypatch) -> None:
    cfg = CollectConfig(duration="5s")
    with pytest.raises(ConfigError, match="ray_address = 'auto' is used only with executor = ray"):
        run(cfg, registry, show_progress=False, ray_address="auto")
    with pytest.raises(ConfigError, match="executor = 'dask': expected one of local, ray"):
        run(cfg, registry, show_progress=False, executor="dask")
    monkeypatch.setitem(sys.modules, "ray", None)  # as where the ray extra is not installed
    with pytest.raises(ConfigError, match=r"executor = ray needs Ray: pip install 's2s\[ray\]'"):
        run(cfg, registry, show_progress=False, executor="ray")
    assert registry.list() == []


def test_print_config_is_a_loadable_config(cli, tmp_path: Path) -> None:
    text = cli("collect", "--surface", "asphalt", "--duration", "4h", "--print-config").stdout
    (tmp_path / "c.toml").write_text(text)
    again = cli("collect", "--config", str(tmp_path / "c.toml"), "--print-config").stdout
    assert again == text and 'duration = "4h"' in text


def test_dataset_loader_refuses_broken_tables(tmp_path: Path, collected) -> None:
    good = pq.read_table(version_of(collected).path("data.parquet"))
    with pytest.raises(DataError, match="missing columns vx"):
        validate_table(good.drop(["vx"]), "t")
    nan = good.set_column(good.column_names.index("vy"), "vy",
                          pa.array(np.where(np.arange(good.num_rows) == 5, np.nan, good.column("vy").to_numpy())))
    with pytest.raises(DataError, match="column vy has 1 NaN or infinite values \\(first at row 5\\)"):
        validate_table(nan, "t")
    with pytest.raises(DataError, match="column step is string"):
        validate_table(good.set_column(1, "step", pa.array(["x"] * good.num_rows)), "t")
    index, surface = good.column_names.index("surface"), good.column("surface")
    for bad_id in (2, -1):  # a model embeds two surfaces
        unknown = good.set_column(index, good.schema.field(index), pa.array(np.full(good.num_rows, bad_id),
                                                                            surface.type))
        with pytest.raises(DataError, match="column surface holds ids outside 0–1"):
            validate_table(unknown, "t")
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataError, match="is not a readable Parquet file"):
        read_parquet(tmp_path / "junk.parquet")


def test_a_corrupted_log_is_refused(tmp_path: Path, collected) -> None:
    from mcap.reader import make_reader

    path = version_of(collected).path("raw/mixed-0.mcap")
    with open(path, "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # inside a chunk's compressed records
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(LogError, match="bad.mcap: unreadable or corrupted"):
        list(read_log(tmp_path / "bad.mcap"))


@pytest.mark.parametrize("signals", [(signal.SIGINT,), (signal.SIGTERM,), (signal.SIGINT, signal.SIGTERM)])
def test_an_interrupt_during_a_log_write_finishes_the_log_at_a_whole_control_step(tmp_path: Path, monkeypatch,
                                                                                  signals) -> None:
    """Ctrl-C (SIGINT; Ray's cancel arrives as one), `kill PID` (SIGTERM), or both at once arriving inside a
    write to the raw log: the recording stops at the end of that control step, and the log is finished,
    every step whole."""
    from s2s.core.data import mcap_log
    from s2s.core.data.recording import RecordingSpec, RecordingTask, record
    from s2s.core.signals import terminate_as_interrupt

    cfg = CollectConfig(duration="1m")
    spec = RecordingSpec(cfg.seed, cfg.vehicle, cfg.rates, cfg.surface_types, cfg.mixed, cfg.driver, cfg.viz_hz)
    substeps, steps, log = cfg.rates.physics_hz // cfg.rates.control_hz, 600, tmp_path / "asphalt-0.mcap"
    writes, write_state = itertools.count(), mcap_log.RawLogWriter.write_state

    def interrupted(self, *args) -> None:
        if next(writes) == 2 * substeps + 5:  # in the middle of the third control step
            for signum in signals:
                os.kill(os.getpid(), signum)
        write_state(self, *args)

    monkeypatch.setattr(mcap_log.RawLogWriter, "write_state", interrupted)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)  # as the CLI has them (an in-process CLI test
    terminate_as_interrupt()  # before this one may have left them ignored)
    try:
        with pytest.raises(KeyboardInterrupt):
            record(RecordingTask("asphalt", 0, steps, str(log)), spec)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert log_summary(log)["topics"]["/vehicle/state"] == 3 * substeps


def test_an_unfinished_log_is_recovered_up_to_its_last_complete_chunk(cli, tmp_path: Path) -> None:
    from s2s.core.data.mcap_log import RawLogWriter

    writer = RawLogWriter(tmp_path / "run.mcap", {"layout": "mixed"})
    for i in range(3000):
        writer.write("/episode", i * 1000, {"episode": i, "event": "start", "layout": "mixed", "reason": ""})
        if i == 1999:
            writer.flush()  # as the recorder does at episode ends
    writer.abandon()  # a killed writer: no summary, no footer, still .partial
    assert not (tmp_path / "run.mcap").exists()
    with pytest.raises(LogError):
        log_summary(tmp_path / "run.mcap.partial")
    result = cli("logs", "recover", str(tmp_path / "run.mcap.partial"), "--json")
    assert result.exit_code == 0, result.stderr
    recovered = json.loads(result.stdout)
    assert recovered["messages"] >= 2000
    assert log_summary(Path(recovered["path"]))["topics"]["/episode"] == recovered["messages"]
    bad = cli("logs", "recover", str(tmp_path / "nope.mcap"))
    assert bad.exit_code == 1 and "not found" in bad.stderr
