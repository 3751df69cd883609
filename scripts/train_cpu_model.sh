#!/usr/bin/env bash
# Reproduce the shipped cpu model (control/weights/cpu) on a 2-core machine, about 2.5 hours.
# Every step resumes: rerun the script after an interruption and it continues where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=egl
T=.venv/bin/twin
C=.venv/bin/control
$T dataset approach --set A --size 10000 --out data/A
$T dataset approach --set B --size 10000 --out data/B
$T dataset approach --set C --size 6000 --out data/C
$T dataset approach --set fine --size 20000 --out data/fine
$T dataset approach --set fine --size 20000 --seed 1 --out data/fine2
$T dataset approach --set fine --size 20000 --seed 2 --out data/fine3
$T dataset approach --set fine --size 20000 --seed 3 --out data/fine4
$T dataset approach --set fine --size 20000 --seed 4 --out data/fine5
$T dataset approach --set fine --size 20000 --seed 5 --out data/fine6
$T dataset avoid --size 10000 --out data/avoid
$C train approach --data data/A --data data/B --data data/C --epochs 20 --out runs/train/approach
# The fine network: 12 epochs on the first 20,000 fine pairs, 5 on 80,000, then 5 on all
# 120,000; half of each batch read backwards (--swap) in the last two.
$C train approach --data data/fine --init runs/train/approach --epochs 12 --lr 3e-4 \
   --out runs/train/fine
$C train approach --data data/fine --data data/fine2 --data data/fine3 --data data/fine4 \
   --init runs/train/fine --epochs 5 --lr 2e-4 --swap --out runs/train/fine80s
$C train approach --data data/fine --data data/fine2 --data data/fine3 --data data/fine4 \
   --data data/fine5 --data data/fine6 --init runs/train/fine80s --epochs 5 --lr 1e-4 --swap \
   --out runs/train/fine120s
$C train avoid --data data/avoid --epochs 20 --out runs/train/avoid
$C export --approach runs/train/approach --fine runs/train/fine120s --avoid runs/train/avoid \
   --out control/weights/cpu
echo "shipped model updated: control/weights/cpu (update MODEL_CARD.md from bench/networks.py)"
