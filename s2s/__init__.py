"""s2s — Sim2Sim2Sim: distil a high-fidelity simulator's vehicle dynamics, train PPO in a batched
learned-dynamics environment, deploy zero-shot back into the high-fidelity simulator, report."""

__version__ = "0.1.0"
