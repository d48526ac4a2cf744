"""The real ``s2s`` entry point with a commit that takes a second, for the interrupt-timing tests.

    python -m tests.helpers.slow_commit s2s-arguments…

Prints ``committing`` when a commit begins, so a test can send a signal in the middle of it.
"""

import sys
import time

from s2s.cli.app import main
from s2s.core.registry.store import Registry

_commit = Registry._commit


def slow_commit(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN201
    print("committing", flush=True)
    time.sleep(1.0)
    return _commit(self, *args, **kwargs)


if __name__ == "__main__":
    Registry._commit = slow_commit
    sys.argv = ["s2s", *sys.argv[1:]]
    main()
