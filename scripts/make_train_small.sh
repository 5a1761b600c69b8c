#!/usr/bin/env bash
# The small LEAP training set committed under data/train_small (scenes, validated grasps, job manifests), and
# the views, graspness and IBS labels that are regenerated from it (not committed: tens of MB).
# Usage: scripts/make_train_small.sh [OUT]   (default data/train_small; resumable: rerun after an interruption)
# The committed scenes were made by generate job version 1 (the seed rule before cadgrasp.seeds), so the
# generate step runs only for a new folder: a fresh OUT gets today's scenes (and therefore other grasps).
set -euo pipefail
OUT=${1:-data/train_small}
if [ ! -f "$OUT/generate-dense.manifest.json" ]; then
  cadgrasp scenes generate "$OUT" --density dense --objects random_urdfs --split train --count 8 --seed 0
fi
cadgrasp synth "$OUT" --hand leap --grasps-per-object 8 --seed 0 --batch 32 --max-rounds 2 --no-graspness
# derived labels (deterministic, resumable): OUT/views (8 per scene), OUT/graspness, OUT/ibs (visibility of every view)
cadgrasp data prepare "$OUT" --views 8
