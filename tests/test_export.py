"""``s2s export``: a policy's control step in ONNX and TorchScript, run by their own runtimes, driving the car."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from s2s.core.dynamics.families import CONDITIONAL, PLAIN
from s2s.core.track.io import save_track
from s2s.core.tracking.observation import ObservationSpec
from tests.helpers.models import publish_model, publish_policy
from tests.test_track import oval

# Every family, both observation kinds, and the oracle label where a family takes one.
CASES = [(family, kind, False) for family in PLAIN for kind in ("full", "speed")]
CASES += [(family, "full", True) for family in CONDITIONAL]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A lively policy per case, each deployed for one run round the oval (its recorded observations)."""
    from s2s.core.registry import Registry

    root = tmp_path_factory.mktemp("export")
    reg = Registry(root / "registry")
    save_track(oval(), root / "oval.json")
    policies = {}
    for family, kind, oracle in CASES:
        name = f"p-{family}-{kind}{'-oracle' if oracle else ''}"
        policy = publish_policy(reg, publish_model(reg, family, name=f"dyn-{name}"), name,
                                ObservationSpec(kind, oracle_label=oracle), lively=True)
        _cli(reg, "deploy", "--policy", policy.ref, "--track", str(root / "oval.json"), "--runs", "1",
             "--name", f"deploy-{name}", "--set", "log=false")
        policies[(family, kind, oracle)] = policy
    return reg, root, policies


def _cli(reg, *args: str) -> dict:  # noqa: ANN001
    from typer.testing import CliRunner

    from s2s.cli.app import app

    result = CliRunner().invoke(app, ["--registry", str(reg.root), "--json", *args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}{'-oracle' if c[2] else ''}")
@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_an_export_reproduces_the_bundle_on_recorded_observations(study, case, fmt: str) -> None:
    reg, _, policies = study
    policy = policies[case]
    summary = _cli(reg, "export", "--policy", policy.ref, "--format", fmt, "--set", "observations=2000")
    version = reg.get(summary["ref"], kind="export")
    spec = json.loads(version.path("spec.json").read_text())
    assert version.metadata["max_error"] <= 1e-5 and spec["check"]["observations"] == 2000
    assert spec["check"]["checked_on"].startswith("deploy-p-") and spec["check"]["recorded"] > 10
    assert spec["check"]["recorded"] + spec["check"]["sampled"] == 2000
    assert spec["check"]["recorded_commands_max_abs_error"] < 1e-3  # the rebuilt inputs are the deployment's
    names = [t["name"] for t in spec["inputs"]]
    assert ("surface" in names) == case[2] and names[0] == "state" and names[-1] == "reference"
    assert [p.split("@")[0] for p in version.parents] == [policy.name]


def test_the_onnx_model_is_read_by_onnx_itself_and_runs_any_batch(study) -> None:
    import onnx
    import onnxruntime

    reg, _, policies = study
    summary = _cli(reg, "export", "--policy", policies[("trans", "full", False)].ref, "--gaussian")
    version = reg.get(summary["ref"])
    model = onnx.load(str(version.path("model.onnx")))
    onnx.checker.check_model(model, full_check=True)
    assert [o.name for o in model.graph.output] == ["action", "loc", "scale"]
    session = onnxruntime.InferenceSession(str(version.path("model.onnx")), providers=["CPUExecutionProvider"])
    for batch in (1, 64):
        feeds = {i.name: np.zeros([batch if d == "B" or not isinstance(d, int) else d for d in i.shape], np.float32)
                 for i in session.get_inputs()}
        action, loc, scale = session.run(None, feeds)
        assert action.shape == (batch, 2) and np.all(np.abs(action) <= 1) and np.all(scale > 0)
    readme = version.path("README.md").read_text()
    assert "onnxruntime" in readme and "last_action" in readme and "0.1 s" in readme


def test_deploy_drives_the_same_laps_with_the_onnx_runtime(study) -> None:
    reg, root, policies = study
    policy = policies[("ddm", "full", False)]
    _cli(reg, "export", "--policy", policy.ref, "--set", "observations=500")
    runs = {runtime: _cli(reg, "deploy", "--policy", policy.ref, "--track", str(root / "oval.json"), "--runs", "2",
                          "--runtime", runtime, "--set", "log=false", "--name", f"rt-{runtime}",
                          *(["--set", "workers=2"] if runtime == "onnx" else []))  # the export loads in each worker
            for runtime in ("torch", "onnx")}
    torch_run, onnx_run = (reg.get(runs[r]["ref"]) for r in ("torch", "onnx"))
    assert onnx_run.metadata["runtime"] == "onnx" and torch_run.metadata["runtime"] == "torch"
    assert onnx_run.metadata["export"].startswith(f"export-{policy.name}-onnx")
    for metric in ("laps_completed", "distance_pct", "cte_m"):
        assert onnx_run.metrics[metric] == pytest.approx(torch_run.metrics[metric], abs=1e-3)
    actions = [pq.read_table(v.path("trace.parquet"), columns=["delta"]).column(0).to_numpy()
               for v in (torch_run, onnx_run)]
    assert len(actions[0]) == len(actions[1]) and np.abs(actions[0] - actions[1]).max() < 1e-3


def test_an_export_above_its_tolerance_is_refused_and_nothing_is_published(study) -> None:
    from s2s.cli.app import app
    from typer.testing import CliRunner

    reg, _, policies = study
    before = len(reg.list(kind="export"))
    result = CliRunner().invoke(app, ["--registry", str(reg.root), "export", "--policy",
                                      policies[("bicycle", "full", False)].ref, "--set", "tolerance=1e-12",
                                      "--set", "observations=200", "--name", "too-strict"])
    assert result.exit_code != 0 and "tolerance" in result.output and len(result.output.strip().splitlines()) == 1
    assert len(reg.list(kind="export")) == before


def _broken_deployment(reg, policy, name: str) -> None:  # noqa: ANN001
    """A deployment of ``policy`` (as its metadata claims) whose trace lacks the columns a check needs."""
    import pyarrow as pa

    with reg.publish(name, "evaluation", config={"test": True},
                     metadata={"policy": policy.ref, "backend": "pybullet"}) as out:
        pq.write_table(pa.table({"run": [0, 0], "x": [0.0, float("nan")]}), out.path / "trace.parquet")


@pytest.mark.parametrize(("args", "message"), [
    (["deploy", "--policy", "p-unexported", "--set", "runtime=torchscript"], "s2s export --policy"),
    (["export", "--policy", "nope"], "nope"),
    (["export", "--policy", "p-trans-speed", "--check-on", "deploy-p-ddm-full"], "not a deployment of"),
    (["export", "--format", "tflite"], "tflite"),
    (["export", "--policy", "p-trans-speed", "--check-on", "deploy-broken"], "cannot rebuild its observations"),
    (["export", "--dynamics", "dyn-p-ddm-full"], "the dataset it was distilled from is gone"),
    (["export", "--dynamics", "dyn-p-ddm-full", "--gaussian"], "leave out policy and gaussian"),
])
def test_bad_export_input_is_one_line(study, args: list[str], message: str) -> None:
    from s2s.cli.app import app
    from typer.testing import CliRunner

    reg, root, policies = study
    if "deploy-broken" in args and not reg.list(kind="evaluation", name="deploy-broken"):
        _broken_deployment(reg, policies[("trans", "speed", False)], "deploy-broken")
    if args[0] == "deploy":
        if not reg.list(kind="policy", name="p-unexported"):
            publish_policy(reg, publish_model(reg, "bicycle", name="dyn-unexported"), "p-unexported")
        args = [*args, "--track", str(root / "oval.json"), "--runs", "1"]
    result = CliRunner().invoke(app, ["--registry", str(reg.root), *args])
    assert result.exit_code != 0 and message in result.output
    assert len(result.output.strip().splitlines()) == 1, result.output


@pytest.fixture(scope="module")
def distilled(study):
    """A short mixed-surface dataset and an untrained model of every family said to be distilled from it."""
    reg, _, _ = study
    dataset = reg.get(_cli(reg, "collect", "--surface", "mixed", "--duration", "40s", "--set", "raw_log=false",
                           "--name", "d-mixed")["ref"])
    return reg, {family: publish_model(reg, family, f"dyn-{family}-of-d", parents=(dataset,), lively=True)
                 for family in (*PLAIN, *CONDITIONAL)}


@pytest.mark.parametrize("family", [*PLAIN, *CONDITIONAL])
def test_a_dynamics_model_exports_and_reproduces_its_deltas_on_its_datasets_windows(distilled, family: str) -> None:
    reg, models = distilled
    for fmt in ("onnx", "torchscript"):
        summary = _cli(reg, "export", "--dynamics", models[family].ref, "--format", fmt, "--set", "observations=300")
        version = reg.get(summary["ref"], kind="export")
        spec = json.loads(version.path("spec.json").read_text())
        assert version.metadata["exported"] == "dynamics" and version.metadata["max_error"] <= 1e-5
        assert spec["check"]["checked_on"].startswith("d-mixed") and spec["check"]["recorded"] == 300
        assert [t["name"] for t in spec["inputs"]] == ["history", "action", *(["surface"] if family in CONDITIONAL
                                                                               else [])]
        assert spec["inputs"][0]["shape"] == ["B", 12, 11] and spec["outputs"][0]["name"] == "delta"
    if family in CONDITIONAL:  # the label reaches the exported graph: ice changes the prediction
        import onnxruntime

        from s2s.core import conventions as cv

        onnx_export = reg.get(f"export-{models[family].name}-onnx", kind="export")
        session = onnxruntime.InferenceSession(str(onnx_export.path("model.onnx")), providers=["CPUExecutionProvider"])
        history = np.zeros((2, 12, len(cv.HISTORY)), np.float32)
        history[..., cv.HISTORY.index("vx")] = 20.0
        delta = session.run(None, {"history": history, "action": np.full((2, 2), 0.3, np.float32),
                                   "surface": np.array([cv.ASPHALT, cv.ICE], np.int64)})[0]
        assert not np.allclose(delta[0], delta[1], atol=1e-4)
