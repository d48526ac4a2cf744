#!/usr/bin/env bash
# The embedded demo (README command 1). It runs every part of the chain that exists so far, on a small
# default config, against the registry in ${S2S_REGISTRY:-./registry}; it grows with each stage.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }

step "s2s --help"
s2s --help

step "stages"
for stage in collect distill train deploy report; do
    if out=$(s2s "$stage" 2>&1); then echo "$stage: ran"; else echo "$stage: ${out##*error: }"; fi
done

step "registry: publish the conventions document, derive a second artifact from it, trace the lineage"
s2s registry add docs/conventions.md --kind report --name demo-conventions
s2s registry add README.md --kind report --name demo-readme --parent demo-conventions
s2s registry alias demo-conventions:v1 demo
s2s registry list
s2s registry lineage demo-readme
s2s registry verify
s2s registry gc
