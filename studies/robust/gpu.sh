#!/usr/bin/env bash
# The robust controller's tuning race at GPU size on one H100/H200, float32 at full matrix
# precision, resumable (each tuner resumes from its checkpoint, each report is skipped once written):
#   BUDGET=600 bash studies/robust/gpu.sh OUT
# The set-up the CPU study found (run.sh full127 / full13): the torque-weighted allocation with
# the freeze law, people inside the training ranges, the steady attitude weighted ten times
# (--attitude-weight 100), the gradient through the whole 5 s horizon (no truncation window),
# the CVaR of the worst quarter, the same objective for every tuner.  Four tuners at once on
# the card, BUDGET s of search each (wall time less compiling):
#   cmaes_13, cmaes_127   CMA-ES at 13 (--tie) and 127 numbers (--schedule 5 --no-tie), 16 candidates
#                         x 64 people a generation, on the fastest backend for values (auto: Warp)
#   gradient_127          the gradient at 127 numbers, 1024 people a step (the same 1024 x 5 s)
#   hybrid                CMA-ES at 13 numbers for BUDGET/2, then the gradient at 127 from its set
# all validated on 1024 people; then each set on 4096 held-out people inside the ranges (seed 77)
# and 1024 past them with a tick of delay (seed 78), and its held-out loss (heldout_loss.py).
# The sizes are settings, so that the same script runs CPU-sized (e.g. BUDGET=5 VAL_N=2 BATCH=2 CMAES_BATCH=2
# POPSIZE=3 HELD_OUT=2 PAST=2 bash studies/robust/gpu.sh out/gpu_smoke).
set -eu
OUT=${1:?OUT}
BUDGET=${BUDGET:-600}
VAL_N=${VAL_N:-1024} BATCH=${BATCH:-1024} CMAES_BATCH=${CMAES_BATCH:-64} POPSIZE=${POPSIZE:-16}
HELD_OUT=${HELD_OUT:-4096} PAST=${PAST:-1024}
HALF=$(( BUDGET / 2 ))
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
common=(--f32 --init table_i --allocation torque_weighted --law freeze --objective cvar --alpha 0.25
        --attitude-weight 100 --horizon 5 --val-n "$VAL_N" --quiet)
cmaes=(--method cmaes --backend auto --popsize "$POPSIZE" --batch "$CMAES_BATCH" --steps 400 --val-every 20)
gradient=(--batch "$BATCH" --steps 60 --warmup 1 --val-every 5 --backend jax)
tuner() {  # tuner NAME BUDGET [flags]: start or resume one run into OUT/NAME
  local out=$OUT/$1 budget=$2; shift 2
  if [ -f "$out/checkpoint.npz" ]; then cx tune "${common[@]}" "$@" --time-budget "$budget" --resume "$out"
  else cx tune "${common[@]}" "$@" --time-budget "$budget" --out "$out"; fi
}
mkdir -p "$OUT"
tuner cmaes_13 "$BUDGET" "${cmaes[@]}" --tie > "$OUT/cmaes_13.log" 2>&1 &
tuner cmaes_127 "$BUDGET" "${cmaes[@]}" --schedule 5 --no-tie > "$OUT/cmaes_127.log" 2>&1 &
tuner gradient_127 "$BUDGET" "${gradient[@]}" --schedule 5 --no-tie > "$OUT/gradient_127.log" 2>&1 &
( tuner hybrid_coarse "$HALF" "${cmaes[@]}" --tie \
  && tuner hybrid "$HALF" "${gradient[@]}" --init "$OUT/hybrid_coarse/gains.json" --schedule 5 --no-tie ) \
  > "$OUT/hybrid.log" 2>&1 &
wait
for run in cmaes_13 cmaes_127 gradient_127 hybrid; do
  g=$OUT/$run/gains.json
  [ -f "$g" ] || continue
  [ -f "$OUT/$run/heldout/montecarlo.json" ] || cx montecarlo --n "$HELD_OUT" --seed 77 --gains "$g" --f32 --quiet \
    --out "$OUT/$run/heldout"
  [ -f "$OUT/$run/beyond/montecarlo.json" ] || cx montecarlo --n "$PAST" --seed 78 --ranges beyond --delay-ticks 1 \
    --gains "$g" --f32 --quiet --out "$OUT/$run/beyond"
done
runs=(); for run in cmaes_13 cmaes_127 gradient_127 hybrid; do [ -f "$OUT/$run/gains.json" ] && runs+=("$OUT/$run"); done
[ -f "$OUT/heldout_loss.md" ] || python3 studies/robust/heldout_loss.py --n "$HELD_OUT" "${runs[@]}" > "$OUT/heldout_loss.md"
python3 studies/robust/race.py "$OUT"
