"""Registry throughput: publishes per second and MB/s for small and large versions.

    python bench/registry_publish.py [--count 50] [--size-mb 16]

Prints one JSON line per case. Uses a fresh temporary registry; needs nothing but s2s.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from s2s.core.registry import Registry


def bench(reg: Registry, name: str, count: int, size: int) -> dict:
    payloads = [os.urandom(size) for _ in range(count)]
    start = time.perf_counter()
    for i, payload in enumerate(payloads):
        with reg.publish(name, "dataset", config={"i": i}) as out:
            (out.path / "data.bin").write_bytes(payload)
    publish_s = time.perf_counter() - start
    start = time.perf_counter()
    for i in range(count):
        Registry(reg.root).get(f"{name}:v{i + 1}")
    read_s = time.perf_counter() - start
    return {"case": name, "versions": count, "bytes_each": size, "publish_per_s": round(count / publish_s, 1),
            "publish_mb_per_s": round(count * size / publish_s / 1e6, 1),
            "verified_read_mb_per_s": round(count * size / read_s / 1e6, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--count", type=int, default=50)
    parser.add_argument("--size-mb", type=float, default=16)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        reg = Registry(Path(tmp) / "registry")
        print(json.dumps(bench(reg, "small", args.count, 1024)))
        print(json.dumps(bench(reg, "large", max(1, args.count // 10), int(args.size_mb * 1e6))))


if __name__ == "__main__":
    main()
