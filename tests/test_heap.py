"""The heap mode: ``retain`` keeps large freed blocks in the process (no kernel round trip per tensor),
``system`` leaves glibc's defaults, and a bad mode is one line naming the option."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest

from s2s.core import heap
from s2s.core.errors import ConfigError
from tests.conftest import run_s2s

# A fresh process sets the mode, fills and frees a 64 MiB block, and prints how much of it went back to the
# kernel on free, and how much more after heap.release().
PROBE = """
import sys
from pathlib import Path
import numpy as np
from s2s.core import heap

def resident_mib():
    return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 2**20

print(heap.configure(sys.argv[1]))
block = np.ones(64 * 2**20 // 8)
before_free = resident_mib()
del block
after_free = resident_mib()
heap.release()
print(before_free - after_free, after_free - resident_mib())
"""

glibc_only = pytest.mark.skipif(platform.libc_ver()[0] != "glibc" or not Path("/proc/self/statm").exists(),
                                reason="the heap knobs are glibc's; the probe reads Linux's /proc")


def _freed_mib(mode: str) -> tuple[bool, float, float]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    changed, freed, released = out.split()
    return changed == "True", float(freed), float(released)


@glibc_only
def test_retain_keeps_a_freed_large_block_resident_until_released() -> None:
    changed, freed, released = _freed_mib(heap.RETAIN)
    assert changed and freed < 8, f"{freed:.0f} MiB went back to the kernel on free"
    assert released > 56, f"only {released:.0f} MiB went back on release"


@glibc_only
def test_system_hands_a_freed_large_block_back_to_the_kernel() -> None:
    changed, freed, _ = _freed_mib(heap.SYSTEM)
    assert not changed and freed > 56, f"only {freed:.0f} MiB went back"


def test_an_unknown_mode_is_a_config_error_naming_the_option() -> None:
    with pytest.raises(ConfigError, match="--heap"):
        heap.configure("huge")


def test_the_cli_refuses_a_bad_heap_mode_from_the_environment_in_one_line(tmp_path: Path) -> None:
    result = run_s2s("--registry", str(tmp_path / "r"), "registry", "list", env={heap.ENV_VAR: "huge"})
    lines = result.stderr.strip().splitlines()
    assert result.returncode == ConfigError.exit_code and len(lines) == 1
    assert "S2S_HEAP" in lines[0] and "'huge'" in lines[0]
