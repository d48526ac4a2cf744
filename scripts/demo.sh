#!/usr/bin/env bash
# The embedded demo (README command 1), against the registry in ${S2S_REGISTRY:-./registry}: the chain on a
# small config — collect → distill → train → deploy on Putnam with 7 ice patches → report — then the policy
# that chain trained driving the PyBullet car round Putnam on asphalt: the demo ends with that deployment's
# summary (the laps it completed), followed by one line for each run that lost control, if any did.
# The whole study at smoke scale (every table filled) is one more command: s2s reproduce --profile smoke.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }
POLICY=demo-ddm-re-c  # the chain's policy, by name

step "s2s --help"
s2s --help

step "s2s collect: ten simulated minutes on the mixed asphalt/ice layout, two simulators in parallel"
s2s collect --sim pybullet --surface mixed --duration 10m --workers 2 --seed 1
s2s registry show pybullet-mixed

step "s2s distill: DDM on that dataset's asphalt, then a surface-conditioned residual on it (about three minutes)"
s2s distill --model ddm --set epochs=20 --set max_minutes=1
s2s distill --model ddm-re-c --base dyn-ddm --set epochs=40 --set max_minutes=2   # the DDM kept fixed

step "s2s train: 450 k steps of PPO in the batched learned-dynamics env (asphalt label; 3–6 min on 2 cores)"
s2s scenes generate train --count 200 --seed 0 --name demo-scenes
# A step budget, not a time cap: on a busy machine a 3-minute cap trained a policy that never left the line.
s2s train --steps 450000 --scenes demo-scenes --set evaluate=false --set name=$POLICY

step "s2s deploy: that policy zero-shot on the PyBullet car round Putnam Park, with 7 ice patches"
s2s track show putnam --ice-patches 7
s2s deploy --policy $POLICY --track putnam --ice-patches 7 --runs 2

step "s2s report: every table of the paper from what the registry holds"
s2s report --table all

step "registry: what is stored, and whether it is intact"
s2s registry lineage $POLICY
s2s registry verify
s2s registry gc

step "transfer: the same policy round Putnam Park on asphalt (the race car's reference lap, 160 s)"
s2s deploy --policy $POLICY --track putnam --ice-patches 0 --runs 2
