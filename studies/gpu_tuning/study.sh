#!/usr/bin/env bash
# The tuning study on one GPU, in resumable phases:
#   bash studies/gpu_tuning/study.sh PHASE [OUT]
# OUT (default studies/gpu_tuning) holds one run folder per tuner; run a phase again with the same
# OUT, or after copying the folder back, and every tuner resumes from its checkpoint with
# its budget summed over the calls (--time-budget counts the time after compilation).
#
# Both tuners simulate the same 1024 x 5 s scenario-seconds a step: the gradient step runs
# 1024 people, a CMA-ES generation scores 16 candidates x 64 people = 1024 rows, and the
# 1024 validation people (seed 1000003, 20 s) run the same 1024-row forward program.
#   gradient_s500, gradient_table_i, cmaes_s500, cmaes_table_i
#                   one tuner from that start, BUDGET s after compile (default 420)
#   s500, table_i   both tuners from that start, one after the other
#   heldout [RUN..] Monte Carlo on 4096 fresh people (seed 77, 20 s) of Table I, σ = 500 and
#                   every finished run in OUT (or only the named runs), each once
#   beyond [RUN..]  the same past the training ranges (1024 people, seed 78, stiffness up to
#                   100 N m/rad, lag up to 0.3 s, +-25% load mass, one 10 ms tick of delay),
#                   adaptive laws on, for σ = 500 and the runs
#   table           the comparison table and the cost figure (`coopjax compare`)
set -eu
phase=${1:?phase: gradient_s500, gradient_table_i, cmaes_s500, cmaes_table_i, s500, table_i, heldout, beyond or table}
OUT=${2:-studies/gpu_tuning}
BUDGET=${BUDGET:-420}
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
common="--f32 --horizon 5 --val-n 1024 --time-budget $BUDGET --quiet"
gradient="--batch 1024 --person-clip 10 --steps 40 --warmup 3 --val-every 5"
cmaes="--method cmaes --popsize 16 --batch 64 --steps 400 --val-every 20"
tuner() {  # the run's name: METHOD_START
  local name=$1 method=${1%%_*} start=${1#*_}
  local init=$([ "$start" = s500 ] && echo sigma_500 || echo table_i)
  local flags=$([ "$method" = gradient ] && echo "$gradient" || echo "$cmaes")
  if [ -f "$OUT/$name/checkpoint.npz" ]; then cx tune $common $flags --init $init --resume "$OUT/$name"
  else cx tune $common $flags --init $init --out "$OUT/$name"; fi
}
mc() {  # a Monte Carlo run once per folder: the folder, then its flags
  local out=$1; shift
  [ -f "$out/montecarlo.json" ] || cx montecarlo "$@" --f32 --quiet --out "$out"
}
heldout() { mc "$2" --n 4096 --seed 77 --gains "$1"; }  # gains, folder
beyond() { mc "$2" --n 1024 --seed 78 --ranges beyond --delay-ticks 1 --cases with --gains "$1"; }
mkdir -p "$OUT"
case $phase in
  gradient_s500|gradient_table_i|cmaes_s500|cmaes_table_i) tuner "$phase" ;;
  s500|table_i) tuner "gradient_$phase"; tuner "cmaes_$phase" ;;
  heldout|beyond)
    shift $(( $# < 2 ? $# : 2 ))
    if [ $# -eq 0 ]; then
      set -- $([ $phase = heldout ] && echo table_i) sigma_500 $(cd "$OUT" && ls -d gradient_* cmaes_* 2>/dev/null)
    fi
    for run in "$@"; do
      case $run in
        table_i|sigma_500) $phase $run "$OUT/${phase}_$run" ;;  # a named gain set
        *) if [ -f "$OUT/$run/gains.json" ]; then $phase "$OUT/$run/gains.json" "$OUT/$run/$phase"; fi ;;
      esac
    done ;;
  table)
    entries=(--entry "Table I=$OUT/heldout_table_i" --entry "σ = 500=$OUT/heldout_sigma_500")
    for run in "$OUT"/gradient_* "$OUT"/cmaes_*; do
      if [ -f "$run/heldout/montecarlo.json" ]; then entries+=(--entry "$(basename "$run")=$run/heldout,$run"); fi
    done
    cx compare "${entries[@]}" --margin-n 64 --out "$OUT/table" ;;
  *) echo "unknown phase $phase" >&2; exit 2 ;;
esac
