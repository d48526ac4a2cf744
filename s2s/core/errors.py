"""The project's error types.

Every error a *user* can cause (a bad ref, a malformed file, a bad config value) is an :class:`S2SError`:
the CLI prints its message as one line on stderr and exits with its ``exit_code``, without a traceback.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

# Exit codes shared by every command (documented in docs/cli.md).
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTEGRITY = 3
EXIT_INTERRUPTED = 130  # as a shell reports a process stopped by SIGINT


class S2SError(Exception):
    """A failure the user can act on; ``str(err)`` is a one-line message naming the input at fault."""

    exit_code = EXIT_FAILURE

    def __init__(self, message: str):
        # One line, always: a message is read in a terminal next to other output, and parsed by scripts.
        super().__init__(" ".join(str(message).split()))


class ConfigError(S2SError):
    """A config value, config file or ``--set`` override is invalid."""

    exit_code = EXIT_USAGE


class RefError(S2SError):
    """A registry ref that is malformed, does not resolve, or resolves to the wrong kind."""


class RegistryError(S2SError):
    """The registry cannot do what was asked (unreadable folder, refused removal, bad name, …)."""


class IntegrityError(S2SError):
    """Stored bytes do not match their recorded digest: a corrupted or missing file."""

    exit_code = EXIT_INTEGRITY


class Interrupted(S2SError):
    """A run stopped by SIGINT / SIGTERM after finishing what it could (a checkpoint, a log file)."""

    exit_code = EXIT_INTERRUPTED
