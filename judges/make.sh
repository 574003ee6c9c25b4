#!/usr/bin/env bash
# How the shipped judges were made, with the toolkit's own commands: each judge trained once
# (`myrmb train-reference-policy`, 2 threads, kernels pinned to AVX2: the toolkit's defaults), then stored
# with its large tensors in fp16 (`myrmb freeze-judge`). A new panel is a new version of this package.
# Usage: judges/make.sh WORKDIR  (the fp32 checkpoints stay in WORKDIR; about 45 min on 2 cores)
set -euo pipefail
work=$(realpath "${1:?give a folder for the fp32 checkpoints}")
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$work"
for seed in 0 1 2; do
    for task in high low; do
        [ -f "$work/$task-$seed.pt" ] || myrmb train-reference-policy --task "$task" --seed "$seed" --out "$work/$task-$seed.pt"
        myrmb freeze-judge "$work/$task-$seed.pt" --out "$here/myrmb_judges/$task-$seed.pt" --force
    done
done
python "$here/manifest.py"
