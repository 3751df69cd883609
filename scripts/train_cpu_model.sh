#!/usr/bin/env bash
# Reproduce the shipped cpu model (control/weights/cpu) from nothing: the twin's data sets, the
# coarse and fine CNN_approach, CNN_avoid, then `control export`. Under an hour on a 2-core CPU
# with bfloat16 units (docs/training.md has the timings); elsewhere pass PRECISION=float32.
# Every step resumes: rerun the script after an interruption and it continues where it stopped.
#
#   bash scripts/train_cpu_model.sh [MODEL_DIR]     # default: control/weights/cpu
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-control/weights/cpu}
P=--precision=${PRECISION:-bfloat16}
bash scripts/setup.sh
export MUJOCO_GL=egl
T=.venv/bin/twin
C=.venv/bin/control
step() { printf '[%02d:%02d] %s\n' $((SECONDS / 60)) $((SECONDS % 60)) "$*"; "$@"; }
step $T dataset approach --set A --size 10000 --out data/A
step $T dataset approach --set B --size 10000 --out data/B
step $T dataset approach --set C --size 6000 --out data/C
step $T dataset approach --set fine --size 20000 --out data/fine
for seed in 1 2 3 4 5; do
  step $T dataset approach --set fine --size 20000 --seed $seed --out data/fine$((seed + 1))
done
step $T dataset avoid --size 10000 --out data/avoid
step $C train approach --data data/A --data data/B --data data/C --epochs 16 $P \
  --out runs/train/approach
# The fine network, warm-started from the coarse one: 4 epochs on the first 20,000 fine pairs,
# then 4 on all 120,000 with half of each batch read backwards (--swap).
step $C train approach --data data/fine --init runs/train/approach --epochs 4 --lr 3e-4 $P \
  --out runs/train/fine
FINE=(); for k in "" 2 3 4 5 6; do FINE+=(--data "data/fine$k"); done
step $C train approach "${FINE[@]}" --init runs/train/fine --epochs 4 --lr 1.5e-4 --swap $P \
  --out runs/train/fine120s
step $C train avoid --data data/avoid --epochs 10 $P --out runs/train/avoid
step $C export --approach runs/train/approach --fine runs/train/fine120s --avoid runs/train/avoid \
  --out "$MODEL"
printf '[%02d:%02d] model written: %s (its held-out table: bench/networks.py --model %s)\n' \
  $((SECONDS / 60)) $((SECONDS % 60)) "$MODEL" "$MODEL"
