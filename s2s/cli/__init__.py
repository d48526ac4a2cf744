"""The ``s2s`` command line: parses arguments and calls a stage or a registry operation, nothing more."""
