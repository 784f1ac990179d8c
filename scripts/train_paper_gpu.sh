#!/usr/bin/env bash
# Train the `paper` dSLATE config (Table 5: SLATE, vocabulary 4096, width 192, batch 32) on
# block-rearrange on one GPU for MINUTES of training wall-clock, in the layout of the CPU runs
# (config.json, checkpoint.pt, model.pt, metrics.csv, train.log under OUT).
#
#   bash scripts/train_paper_gpu.sh [MINUTES=10] [OUT=out/train-block-rearrange-paper-gpu]
#
# Sized for a short run: the paper's 30k-step warm-up (lr and dVAE temperature) would never end
# in 10 minutes, so WARMUP (default 2000 steps) replaces it; everything else is Table 5. Held-out
# metrics every EVAL_INTERVAL steps (default 500) give the FG-ARI curve against minutes. Rerun the
# same command to resume. Generates the datasets first when they are missing (about 1 minute).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
minutes="${1:-10}"
out="${2:-out/train-block-rearrange-paper-gpu}"
warmup="${WARMUP:-2000}"
interval="${EVAL_INTERVAL:-500}"
bash scripts/setup_venv.sh >/dev/null
ha=.venv/bin/ha
[ -f data/block-rearrange-4/meta.json ] || $ha data generate --env block-rearrange --episodes 5000 --objects 4 \
    --out data/block-rearrange-4
[ -f data/block-rearrange-4-val/meta.json ] || $ha data generate --env block-rearrange --episodes 200 --objects 4 \
    --seed 1 --out data/block-rearrange-4-val
[ -f data/block-rearrange-7-val/meta.json ] || $ha data generate --env block-rearrange --episodes 200 --objects 7 \
    --seed 1 --out data/block-rearrange-7-val
.venv/bin/python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else \
'train_paper_gpu: no CUDA device here (torch ' + torch.__version__ + '); this script is for a GPU host')"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
exec $ha train --env block-rearrange --data data/block-rearrange-4 --config paper --out "$out" \
    --minutes "$minutes" --device cuda --precision auto --warmup-steps "$warmup" --model "dvae.tau_steps=$warmup" \
    --eval-interval "$interval" --threads 4 --no-progress
