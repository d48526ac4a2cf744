#!/usr/bin/env bash
# The embedded demo (README command 1), against the registry in ${S2S_REGISTRY:-./registry}: the five-command
# chain on a small config (collect → distill → train → deploy on Putnam → report), then the whole study at
# smoke scale (`s2s reproduce --profile smoke`), which ends by printing every table of the report.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }

step "s2s --help"
s2s --help

step "s2s collect: six simulated minutes on the mixed asphalt/ice layout, two simulators in parallel"
s2s collect --sim pybullet --surface mixed --duration 6m --workers 2 --seed 1
s2s registry show pybullet-mixed

step "s2s distill: DDM + surface-conditioned residual, briefly trained on that dataset"
s2s distill --model ddm-re-c --set epochs=8 --set batch_size=128 --set warmup_steps=50

step "s2s train: a short PPO run in the batched learned-dynamics env, then its mini-val evaluation"
s2s train --steps 65536 --set train_scenes=200 --set env.worlds=64

step "s2s evaluate: the same policy on the turning scenes, ice from t = 3 s"
s2s evaluate --scenes turning
s2s scenes show scenes-turning

step "s2s deploy: that policy zero-shot on the PyBullet car round Putnam Park, with 7 ice patches"
s2s track show putnam --ice-patches 7
s2s deploy --track putnam --ice-patches 7 --runs 2

step "s2s report: every table of the paper from what the registry holds (— marks what is still to run)"
s2s report --table all

step "registry: what is stored, and whether it is intact"
s2s registry lineage dyn-ddm-re-c
s2s registry verify
s2s registry gc

step "s2s reproduce: every step the paper's tables need, at smoke scale, then the report (rerun: all skipped)"
s2s reproduce --profile smoke
