#!/usr/bin/env bash
# The robust controller's tuning at GPU size (one H100/H200, float32), resumable:
#   bash studies/robust/gpu.sh OUT
# The CPU set-up of run.sh (torque-weighted allocation, freeze law, half the people past the
# training ranges, one tick of delay, CVaR of the worst quarter, 127 numbers) with 1024 people
# a gradient step and 16 candidates x 64 people a CMA-ES generation (the same 1024 x 5 s
# scenario-seconds), 1024 validation people, BUDGET s of search each (default 420), then
# each tuned set on the 4096 held-out people (seed 77) and 1024 past the ranges (seed 78).
set -eu
OUT=${1:?OUT}
BUDGET=${BUDGET:-420}
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
common=(--f32 --init robust --objective cvar --alpha 0.25 --beyond-share 0.5 --delay-ticks 1 --horizon 5
        --schedule 5 --no-tie --val-n 1024 --time-budget "$BUDGET" --quiet)
tuner() {  # tuner NAME [flags]
  local out=$OUT/$1; shift
  if [ -f "$out/checkpoint.npz" ]; then cx tune "${common[@]}" "$@" --resume "$out"; else cx tune "${common[@]}" "$@" --out "$out"; fi
}
mkdir -p "$OUT"
tuner gradient --batch 1024 --person-clip 10 --steps 40 --warmup 1 --val-every 5 > "$OUT/gradient.log" 2>&1 &
tuner cmaes --method cmaes --popsize 16 --batch 64 --steps 400 --val-every 20 > "$OUT/cmaes.log" 2>&1 &
wait
for run in gradient cmaes; do
  g=$OUT/$run/gains.json
  [ -f "$g" ] || continue
  [ -f "$OUT/$run/heldout/montecarlo.json" ] || cx montecarlo --n 4096 --seed 77 --gains "$g" --f32 --quiet --out "$OUT/$run/heldout"
  [ -f "$OUT/$run/beyond/montecarlo.json" ] || cx montecarlo --n 1024 --seed 78 --ranges beyond --delay-ticks 1 \
    --gains "$g" --f32 --quiet --out "$OUT/$run/beyond"
done
