"""The export formats: how each writes a step module and how its own runtime loads it back.

A step module is a :class:`~s2s.core.policy.step.PolicyStep` or an
:class:`~s2s.core.export.dynamics.DynamicsStep`: ``forward(*inputs)``, with ``inputs`` and ``outputs`` (the
tensors' names, in order) and ``example(batch)`` (inputs to trace with; the batch dimension stays dynamic).

A loaded model (:class:`Loaded`) is a runtime (``policy.step.Runtime``): ``feeds {input name: [B, …]}`` → its
first output (a policy's ``action [B, 2]``), the same call as the eager step, so the deploy loop drives with
any of them.

    onnx         torch.onnx (the torch.export-based exporter), opset :data:`OPSET`; run by onnxruntime's
                 CPU execution provider (>= 1.20)
    torchscript  torch.jit.trace; run by ``torch.jit.load`` (or libtorch in C++)
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from s2s.core.errors import S2SError
from s2s.core.policy.step import Runtime

OPSET = 18  # every onnxruntime since 1.14 runs it; 1.20 is what the docs promise
ONNXRUNTIME = "onnxruntime>=1.20"


class ExportError(S2SError):
    """A model that cannot be exported, or an exported model its runtime cannot load."""


@dataclass(frozen=True)
class Format:
    """One export format: ``write(step, path)``; :class:`Loaded` runs the file."""

    write: Callable[[nn.Module, Path], None]
    runtime: str  # what runs it, as a user installs it


def _quietly() -> contextlib.ExitStack:
    """The exporters' progress prints, log lines and deprecation warnings kept off the user's terminal (and
    off ``--json`` output)."""
    stack = contextlib.ExitStack()
    stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
    stack.enter_context(warnings.catch_warnings())
    warnings.simplefilter("ignore")
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    stack.callback(log.setLevel, level)
    return stack


def write_onnx(step: nn.Module, path: Path) -> None:
    batch = torch.export.Dim("batch")
    with _quietly(), torch.no_grad():
        torch.onnx.export(step.eval(), step.example(2), str(path), input_names=list(step.inputs),
                          output_names=list(step.outputs), opset_version=OPSET, dynamo=True, verbose=False,
                          external_data=False, dynamic_shapes=(tuple({0: batch} for _ in step.inputs),))


def _open_onnx(path: Path, inputs: tuple[str, ...], first: str, threads: int) -> Runtime:
    try:
        import onnxruntime
    except ImportError:
        raise ExportError("onnxruntime is not installed: pip install 's2s[export]'") from None
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    try:
        session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as err:  # noqa: BLE001 — onnxruntime raises its own exception types for a bad file
        raise ExportError(f"{path.name}: onnxruntime cannot load it ({str(err)[:160]})") from None
    names, outputs = [i.name for i in session.get_inputs()], [o.name for o in session.get_outputs()]
    if names != list(inputs) or outputs[0] != first:
        raise ExportError(f"{path.name}: takes {names} and gives {outputs}; this model needs {list(inputs)} → "
                          f"{first} first (an export of another model?)")
    return lambda feeds: session.run([first], {name: feeds[name] for name in inputs})[0]


def write_torchscript(step: nn.Module, path: Path) -> None:
    with _quietly(), torch.no_grad():
        torch.jit.trace(step.eval(), step.example(2)).save(str(path))


def _open_torchscript(path: Path, inputs: tuple[str, ...], first: str, threads: int) -> Runtime:
    torch.set_num_threads(threads)  # torch's threads are per process: the deploy loop's setting too
    try:
        with _quietly():
            module = torch.jit.load(str(path), map_location="cpu")
    except Exception as err:  # noqa: BLE001 — torch.jit raises RuntimeError and friends for a bad file
        raise ExportError(f"{path.name}: torch.jit.load cannot load it ({str(err)[:160]})") from None

    @torch.no_grad()
    def run(feeds: dict[str, np.ndarray]) -> np.ndarray:
        out = module(*(torch.from_numpy(feeds[name]) for name in inputs))
        return (out[0] if isinstance(out, tuple) else out).numpy()
    return run


_OPENERS = {"onnx": _open_onnx, "torchscript": _open_torchscript}
FORMATS = {"onnx": Format(write_onnx, ONNXRUNTIME),
           "torchscript": Format(write_torchscript, f"torch=={torch.__version__.split('+')[0]}")}


class Loaded:
    """An exported model loaded by its runtime: ``feeds`` → its output ``first`` (a policy's ``action``). It
    pickles as its file, so a deployment's worker processes load their own copy."""

    def __init__(self, fmt: str, path: Path, inputs: tuple[str, ...], first: str, threads: int = 1):
        self.name, self.path, self.inputs, self.first, self.threads = fmt, Path(path), tuple(inputs), first, threads
        self._run = _OPENERS[fmt](self.path, self.inputs, self.first, self.threads)

    def __call__(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        return self._run(feeds)

    def __reduce__(self) -> tuple:
        return Loaded, (self.name, self.path, self.inputs, self.first, self.threads)
