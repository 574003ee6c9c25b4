#!/usr/bin/env bash
# Regenerates the baseline result files from a default build (`myrmb build-dataset`, seed 0).
# Deep methods (lpips, dists, clipiqa+) need their weight files: see `myrmb weights status`.
set -euo pipefail
DATASET=$(realpath "${1:-myrmb.h5}")
cd "$(dirname "$0")"
methods=(psnr ssim gmsd vif fsim haarpsi)
for m in lpips dists clipiqa+; do
    if python -c "from myrmb_data.iqa.registry import get_method, MethodOptions as O
from myrmb_data.iqa.weights import locate
[locate(k) for k in get_method('$m').weights(O())]" 2>/dev/null; then
        methods+=("$m")
    else
        echo "skipping $m: its weights are not installed (myrmb weights status)" >&2
    fi
done
for m in "${methods[@]}"; do
    myrmb eval-iqa --method "$m" --dataset "$DATASET" --task both --split test --bootstrap 1000 --out "$m.json" --force
done
myrmb report ./*.json --out table.md --force
