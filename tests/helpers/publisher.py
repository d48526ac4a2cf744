"""A separate process that publishes versions, for the kill and concurrency tests.

    python -m tests.helpers.publisher ROOT NAME TAG COUNT   (COUNT 0 = until killed)

Each version holds a 1 MiB random blob and small files whose text names (TAG, i), so a test can check that
every version it sees is whole and unmixed. Prints ``ready`` once the first publish has begun.
"""

import os
import sys

from s2s.core.registry import Registry


def main() -> None:
    root, name, tag, count = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    reg = Registry(root)
    i = 0
    while count == 0 or i < count:
        with reg.publish(name, "dataset", config={"tag": tag, "i": i}) as out:
            if i == 0:
                print("ready", flush=True)
            (out.path / "blob.bin").write_bytes(os.urandom(1 << 20))
            for k in range(4):
                (out.path / f"part{k}.txt").write_text(f"{tag}-{i}-{k}")
        i += 1


if __name__ == "__main__":
    main()
