#!/usr/bin/env bash
# The saturation study: the allocations x the adaptive laws on held-out people, in phases
# that skip every run already written (run a phase again, or after copying OUT back, and it
# goes on where it stopped):
#   bash studies/saturation/study.sh PHASE [OUT]
#   grid     {pinv, torque_weighted} x {sigma, freeze, projection, augmented} at σ = 500 and
#            Table I, and the unsaturated reference (the paper's controller with the arms'
#            effort limits x10) for both, on N held-out people (seed 77, 20 s, with and
#            without the adaptive laws): OUT/<gains>__<allocation>__<law> and
#            OUT/<gains>__x10
#   beyond RUN..  the named grid runs past the training ranges (1024 people, seed 78,
#            stiffness up to 100 N m/rad, lag up to 0.3 s, +-25% load mass, one tick of
#            delay; adaptive laws on): OUT/beyond__RUN
#   table    the comparison table of every grid run (`coopjax compare`): OUT/table
# Settings: N (default 4096), PREC (default --f32; "" for float64, the CPU version),
# PAR (Monte Carlo processes side by side, default 4), GAINS (default "sigma_500 table_i").
# The CPU version of the study: N=64 PREC= PAR=1 bash studies/saturation/study.sh grid studies/saturation/cpu64
set -eu
phase=${1:?phase: grid, beyond or table}
OUT=${2:-studies/saturation/gpu}
N=${N:-4096}
PREC=${PREC---f32}
PAR=${PAR:-4}
GAINS=${GAINS:-sigma_500 table_i}
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
mc() {  # a Monte Carlo run once per folder: the folder, then its flags
  local out=$1; shift
  [ -f "$out/montecarlo.json" ] || cx montecarlo "$@" $PREC --quiet --out "$out" > "$out.log" 2>&1 \
    || { echo "failed: $out (see $out.log)" >&2; return 1; }
}
grid_runs() {  # one line per run: folder and flags, the paper's controller and the torque-weighted first
  for g in $GAINS; do
    for al in pinv__sigma torque_weighted__sigma x10 torque_weighted__freeze torque_weighted__augmented \
              torque_weighted__projection pinv__freeze pinv__augmented pinv__projection; do
      if [ $al = x10 ]; then echo "$OUT/${g}__x10 --gains $g --effort-scale 10"
      else echo "$OUT/${g}__${al} --gains $g --allocation ${al%%__*} --law ${al#*__}"; fi
    done
  done
}
mkdir -p "$OUT"
case $phase in
  grid)
    while read -r out flags; do
      mc "$out" --n "$N" --seed 77 $flags &
      while [ "$(jobs -rp | wc -l)" -ge "$PAR" ]; do wait -n || true; done
    done < <(grid_runs)
    wait ;;
  beyond)
    shift $(( $# < 2 ? $# : 2 ))
    for run in "$@"; do
      g=${run%%__*}; rest=${run#*__}; a=${rest%%__*}; l=${rest#*__}
      mc "$OUT/beyond__$run" --n 1024 --seed 78 --ranges beyond --delay-ticks 1 --cases with --gains "$g" \
        --allocation "$a" --law "$l"
    done ;;
  table)
    entries=()
    for d in "$OUT"/*__*; do
      case $(basename "$d") in beyond__*|*__beyond|*.log) continue ;; esac  # past the ranges: laws on only
      [ -f "$d/montecarlo.json" ] && entries+=(--entry "$(basename "$d")=$d")
    done
    cx compare "${entries[@]}" --out "$OUT/table" ;;
  *) echo "unknown phase $phase" >&2; exit 2 ;;
esac
