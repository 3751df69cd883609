#!/usr/bin/env bash
# The cpu model from nothing: the twin's data sets, the coarse and fine CNN_approach, CNN_avoid,
# then `control export`. Two schedules on the same data (docs/training.md has their timings and
# held-out errors): the default one-hour one (50 min on a 2-core Xeon with bfloat16 units, about
# 2.2 h on a 2-core AMD EPYC without them), and RECIPE=shipped, the longer schedule
# control/weights/cpu was trained with. The steps run in bfloat16 where the CPU has bfloat16
# units (AVX512-BF16 or AMX), else in float32 (PRECISION=auto; set PRECISION=float32 or
# bfloat16 to choose). Every step resumes: rerun the script after an interruption and it
# continues where it stopped.
#
#   bash scripts/train_cpu_model.sh [MODEL_DIR]     # default: control/weights/cpu
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-control/weights/cpu}
P=--precision=${PRECISION:-auto}
case "${RECIPE:=hour}" in hour | shipped) ;; *) echo "error: RECIPE=$RECIPE: hour or shipped" >&2; exit 2 ;; esac
R=runs/train/$RECIPE  # each schedule its own runs: a resume never mixes them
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
FINE=(); for k in "" 2 3 4 5 6; do FINE+=(--data "data/fine$k"); done
if [ "$RECIPE" = shipped ]; then
  # 20 coarse epochs; the fine network 12 epochs on 20,000 pairs, 5 on 80,000 and 5 on
  # 120,000 with --swap; CNN_avoid 20 epochs.
  step $C train approach --data data/A --data data/B --data data/C --epochs 20 $P \
    --out $R/approach
  step $C train approach --data data/fine --init $R/approach --epochs 12 --lr 3e-4 $P \
    --out $R/fine
  step $C train approach "${FINE[@]:0:8}" --init $R/fine --epochs 5 --lr 2e-4 --swap $P \
    --out $R/fine80s
  step $C train approach "${FINE[@]}" --init $R/fine80s --epochs 5 --lr 1e-4 --swap $P \
    --out $R/fine120s
  step $C train avoid --data data/avoid --epochs 20 $P --out $R/avoid
else
  # 16 coarse epochs; the fine network 4 epochs on the first 20,000 fine pairs, then 8 on all
  # 120,000 with half of each batch read backwards (--swap); CNN_avoid 10 epochs.
  step $C train approach --data data/A --data data/B --data data/C --epochs 16 $P \
    --out $R/approach
  step $C train approach --data data/fine --init $R/approach --epochs 4 --lr 3e-4 $P \
    --out $R/fine
  step $C train approach "${FINE[@]}" --init $R/fine --epochs 8 --lr 1.5e-4 --swap $P \
    --out $R/fine120s
  step $C train avoid --data data/avoid --epochs 10 $P --out $R/avoid
fi
step $C export --approach $R/approach --fine $R/fine120s --avoid $R/avoid \
  --out "$MODEL"
printf '[%02d:%02d] model written: %s (its held-out table: bench/networks.py --model %s)\n' \
  $((SECONDS / 60)) $((SECONDS % 60)) "$MODEL" "$MODEL"
