"""The tracking policy as a plain torch module, and its bundle on disk (no RL library needed to run it)."""
