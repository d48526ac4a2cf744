"""``s2s import dataset``: a drive of the PyBullet car, exported as a foreign log, imported back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from s2s.core.data.dataset import read_parquet
from s2s.core.data.mcap_log import read_log
from s2s.core.registry import Registry
from s2s.core.sim import VehicleParams
from s2s.core.stages.collect import CollectConfig, run as collect
from tests.conftest import Cli

FIRST = 19  # the 20th physics state of an episode: t = 0.1 s
RATIO = 14.0  # the foreign car's steering ratio (hand wheel : road wheel)
BRAKE_FULL_KPA = 6000.0
MAPPING = f"""
[columns]
time = "stamp"
x = "pos_e"
y = "pos_n"
yaw = "hdg"
vx = "v_fwd"
vy = "v_left"
yaw_rate = "gyro_z"
throttle = "pedal"
brake = "brake_p"
steering = "hand_wheel"

[commands]
throttle_full = 100.0
brake_full = {BRAKE_FULL_KPA}
steering = "steering-wheel"
steering_ratio = {RATIO}
"""
TINY_DISTILL = ("--model", "ddm", "--set", "epochs=2", "--set", "hidden=16", "--set", "horizon=4",
                "--set", "eval_windows=400")


@pytest.fixture(scope="module")
def native(tmp_path_factory) -> tuple[Registry, object, Path]:
    """A 60 s collect on asphalt, and its physics log exported at 25 Hz as another tool's CSV: renamed
    columns, degrees, km/h, pedal % and brake pressure, a hand-wheel angle, epoch time, 4 s between the
    episodes (the log was stopped at each reset), and a 1.5 s hole in the middle of one episode."""
    root = tmp_path_factory.mktemp("import")
    registry = Registry(root / "registry")
    version = collect(CollectConfig(surfaces=("asphalt",), duration="60s", seed=3, workers=1), registry,
                      show_progress=False)
    log = version.path("raw/asphalt-0.mcap")
    states = [m for topic, _, m in read_log(log, ["/vehicle/state"])]
    steer_full = VehicleParams().max_steer_rad
    rows, offset, last_episode = ["# stamp(s),pos_e(ft),pos_n(ft),hdg(deg),v_fwd(km/h),v_left(km/h),"
                                  "gyro_z(deg/s),pedal(%),brake_p(kPa),hand_wheel(deg),driver"], 1.7e9, None
    for k, m in enumerate(states):
        if m["episode"] != last_episode:  # each episode's clock starts at 0: the log's keeps running
            offset = offset if last_episode is None else offset + states[k - 1]["t"] + 4.0
            first, last_episode = k, m["episode"]
        # From the end of the first control step (the log holds no reset state), so that the samples lie on
        # the dataset's 0.1 s grid every 0.2 s: the imported row j is then the native row j + 1.
        if k - first < FIRST or (k - first - FIRST) % 8 or (m["episode"] == 1 and 10.0 < m["t"] < 11.5):
            continue
        tau, delta = m["tau"], m["delta"]
        rows.append(f"{offset + m['t']:.4f},{m['x'] / 0.3048:.6f},{m['y'] / 0.3048:.6f},{math.degrees(m['yaw']):.6f},"
                    f"{m['vx'] * 3.6:.6f},{m['vy'] * 3.6:.6f},{math.degrees(m['yaw_rate']):.6f},"
                    f"{max(tau, 0) * 100:.6f},{max(-tau, 0) * BRAKE_FULL_KPA:.6f},"
                    f"{math.degrees(delta * steer_full * RATIO):.6f},human")
    export = root / "drive.csv"
    export.write_text("\n".join(rows) + "\n")
    (root / "map.toml").write_text(MAPPING)
    yield registry, version, root
    registry.close()


def _import(registry: Registry, root: Path, *extra: str):
    return Cli(registry.root)("--json", "import", "dataset", str(root / "drive.csv"), "--mapping",
                              str(root / "map.toml"), *extra)


def test_the_imported_log_matches_the_native_dataset(native) -> None:
    registry, version, root = native
    result = _import(registry, root, "--name", "imported-drive")
    assert result.exit_code == 0, result.output
    imported = read_parquet(registry.get("imported-drive").path("data.parquet"))
    ours = read_parquet(version.path("data.parquet"))
    assert set(imported.column("maneuver").to_pylist()) == {"imported"}
    native_episodes = len(set(ours.column("episode").to_pylist()))
    # The hole splits one episode in two; a piece shorter than 3 s is dropped.
    assert len(set(imported.column("episode").to_pylist())) in (native_episodes, native_episodes + 1)
    # Row by row, where the imported episode starts with a native one: same state, same commands.
    for episode in sorted(set(ours.column("episode").to_pylist()))[:1]:
        a = ours.filter(pc.equal(ours.column("episode"), episode))
        b = imported.filter(pc.equal(imported.column("episode"), episode))
        n = min(a.num_rows - 1, b.num_rows)
        assert n > 50
        native_rows = lambda column: a.column(column).to_numpy()[1:n + 1]  # noqa: E731
        # Every other row lies on a log sample: exact there. Between samples it is interpolated, which errs
        # where the motion turns abruptly (full throttle to full brake); the 95th percentile bounds that.
        for column, on_sample, typical in (("x", 1e-3, 0.01), ("y", 1e-3, 0.01), ("vx", 1e-3, 0.05),
                                           ("vy", 1e-3, 0.05), ("yaw_rate", 1e-3, 0.02)):
            gap = np.abs(native_rows(column) - b.column(column).to_numpy()[:n])
            assert gap[::2].max() < on_sample and np.percentile(gap, 95) < typical, f"{column}: {gap.max()}"
        for column in ("tau", "delta"):  # the commands held over each step: read at mid-step, exact
            assert np.abs(native_rows(column) - b.column(column).to_numpy()[:n]).max() < 1e-4, column
        assert np.allclose(b.column("t").to_numpy()[:n], native_rows("t") - 0.1)
        yaw_gap = np.angle(np.exp(1j * (native_rows("yaw") - b.column("yaw").to_numpy()[:n])))
        assert np.abs(yaw_gap).max() < 1e-3
        accel = np.abs(native_rows("ax") - b.column("ax").to_numpy()[:n])
        assert np.median(accel) < 0.2  # a finite difference of 25 Hz samples against the physics' own mean
    summary = json.loads(registry.get("imported-drive").path("summary.json").read_text())
    assert summary["sources"][0]["sha256"] and summary["sources"][0]["path"].endswith("drive.csv")
    assert registry.get("imported-drive").metadata["sources"][0]["sha256"] == summary["sources"][0]["sha256"]


def test_distilling_the_imported_dataset_beats_constant_velocity(native) -> None:
    registry, _, root = native
    assert _import(registry, root, "--name", "for-distill").exit_code == 0
    result = Cli(registry.root)("--json", "distill", *TINY_DISTILL, "--dataset", "for-distill")
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout)["metrics"]
    assert metrics["ade10_m"] < metrics["cv_ade10_m"]


@pytest.mark.parametrize("mapping, message", [
    ('[columns]\nthrottle = "gas"\n', "columns.throttle = 'gas': no such numeric column"),
    ('[commands]\nsteering = "tiller"\n', "steering"),
    ('[columns]\nx = "hdg"\ny = "pos_n"\ntime = "stamp"\nthrottle = "pedal"\nsteering = "hand_wheel"\n',
     "unit 'deg' is not a length unit"),
])
def test_a_mapping_that_does_not_fit_the_log_is_one_line_and_nothing_is_published(native, tmp_path: Path,
                                                                                  mapping: str, message: str) -> None:
    registry, _, root = native
    bad = tmp_path / "bad.toml"
    bad.write_text(mapping)
    before = {v.ref for v in registry.list()}
    result = Cli(registry.root)("import", "dataset", str(root / "drive.csv"), "--mapping", str(bad),
                                "--name", "bad-import")
    assert result.exit_code != 0 and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert {v.ref for v in registry.list()} == before
