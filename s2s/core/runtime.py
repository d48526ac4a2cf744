"""Seeds and devices: the two run-time choices every stage takes from ``--seed`` and ``--device``."""

from __future__ import annotations

import random
import re

import numpy as np

from s2s.core.errors import ConfigError

DEVICE_RE = re.compile(r"^(auto|cpu|cuda(:[0-9]+)?|mps)$")


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch so a run with the same seed repeats."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def check_device(name: str) -> str:
    """Validate a device string without importing torch (for config validation)."""
    if not DEVICE_RE.match(name):
        raise ConfigError(f"device {name!r}: expected auto, cpu, cuda, cuda:N or mps")
    return name


def resolve_device(name: str):  # -> torch.device
    """``auto`` picks CUDA when available; asking for CUDA where there is none is an error, not a fallback."""
    import torch

    check_device(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r}: CUDA is not available on this machine (torch {torch.__version__})")
    if name == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("device 'mps': not available on this machine")
    return torch.device(name)
