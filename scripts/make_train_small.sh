#!/usr/bin/env bash
# The small LEAP training set committed under data/train_small (scenes, validated grasps, manifests), and
# the views, graspness and IBS labels that are regenerated from it (not committed: tens of MB).
# Usage: scripts/make_train_small.sh [OUT]   (default data/train_small; resumable: rerun after an interruption)
set -euo pipefail
OUT=${1:-data/train_small}
cadgrasp scenes generate --density dense --objects random_urdfs --split train --count 8 --seed 0 --out "$OUT"
cadgrasp synth "$OUT" --hand leap --grasps-per-object 8 --seed 0 --batch 32 --max-rounds 2 --no-graspness
# derived labels (deterministic; each step is resumable):
cadgrasp scenes render "$OUT" --views 8                      # DIR/views/<scene>/view_XXXX.npz
cadgrasp synth "$OUT" --hand leap --grasps-per-object 8 --seed 0 --batch 32 --max-rounds 2   # grasps done: graspness only
cadgrasp ibs "$OUT" --views all                              # DIR/ibs/<scene>.npz
