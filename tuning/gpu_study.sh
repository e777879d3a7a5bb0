#!/usr/bin/env bash
# The tuning study on one GPU (issue #15), in resumable phases:
#   bash tuning/gpu_study.sh PHASE [OUT]
# OUT (default tuning/gpu) holds one run folder per tuner; run a phase again with the same
# OUT, or after copying the folder back, and every tuner resumes from its checkpoint with
# its budget summed over the calls (--time-budget counts the time after compilation).
#
# Both tuners simulate the same 1024 x 5 s scenario-seconds a step: the gradient step runs
# 1024 people, a CMA-ES generation scores 16 candidates x 64 people = 1024 rows, and the
# 1024 validation people (seed 1000003, 20 s) run the same 1024-row forward program.
#   s500, table_i   gradient tuning and CMA-ES from that start, BUDGET s after compile each
#   heldout         Monte Carlo of every gain set on 4096 fresh people (seed 77)
#   table           the comparison table and the cost figure (`coopjax compare`)
set -eu
phase=${1:?phase: s500, table_i, heldout or table}
OUT=${2:-tuning/gpu}
BUDGET=${BUDGET:-420}
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
common="--f32 --horizon 5 --val-n 1024 --time-budget $BUDGET --quiet"
tuner() {  # name, then the tuner's own flags
  local name=$1; shift
  if [ -f "$OUT/$name/checkpoint.npz" ]; then cx tune $common "$@" --resume "$OUT/$name"
  else cx tune $common "$@" --out "$OUT/$name"; fi
}
mkdir -p "$OUT"
case $phase in
  s500|table_i)
    init=$([ "$phase" = s500 ] && echo sigma_500 || echo table_i)
    tuner "gradient_$phase" --init $init --batch 1024 --person-clip 10 --steps 40 --warmup 3 --val-every 5
    tuner "cmaes_$phase" --init $init --method cmaes --popsize 16 --batch 64 --steps 400 --val-every 20 ;;
  heldout)
    for g in table_i sigma_500; do
      [ -f "$OUT/heldout_$g/montecarlo.json" ] || cx montecarlo --n 4096 --seed 77 --gains $g --f32 --out "$OUT/heldout_$g"
    done
    for run in "$OUT"/gradient_* "$OUT"/cmaes_*; do
      if [ -f "$run/gains.json" ] && [ ! -f "$run/heldout/montecarlo.json" ]; then
        cx montecarlo --n 4096 --seed 77 --gains "$run/gains.json" --f32 --out "$run/heldout"
      fi
    done ;;
  table)
    entries=(--entry "Table I=$OUT/heldout_table_i" --entry "σ = 500=$OUT/heldout_sigma_500")
    for run in "$OUT"/gradient_* "$OUT"/cmaes_*; do
      if [ -f "$run/heldout/montecarlo.json" ]; then entries+=(--entry "$(basename "$run")=$run/heldout,$run"); fi
    done
    cx compare "${entries[@]}" --margin-n 64 --out "$OUT/table" ;;
  *) echo "unknown phase $phase" >&2; exit 2 ;;
esac
