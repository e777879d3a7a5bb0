#!/usr/bin/env bash
# The three gradient estimators from σ = 500 with the paper's allocation on this CPU, 10
# steps each on the same training people (seed 0, 8 per step over 5 s) and the same 16
# held-out people, and the first-order estimator with diverged people scored by their
# approach to the bound (--diverged-score approach), and with the windup precursor in the
# objective (--windup-weight 0.1); then the figure and the table.
#   bash studies/estimators/run.sh [first|zeroth|blend|approach|windup|figure]   (each phase resumes)
set -euo pipefail
cd "$(dirname "$0")/../.."
common=(--init sigma_500 --batch 8 --horizon 5 --steps 10 --val-n 16 --val-every 10 --zo-pairs 4 --quiet)
run() {  # run NAME ESTIMATOR [more flags]
  local out=studies/estimators/$1 estimator=$2
  shift 2
  if [ -f "$out/checkpoint.npz" ]; then coopjax tune "${common[@]}" --estimator "$estimator" "$@" --resume "$out"
  else coopjax tune "${common[@]}" --estimator "$estimator" "$@" --out "$out"; fi
}
case "${1:-all}" in
  first|zeroth|blend) run "$1" "$1" ;;
  approach) run approach first --diverged-score approach ;;
  windup) run windup first --windup-weight 0.1 ;;
  figure) python studies/estimators/figure.py ;;
  all) run first first; run zeroth zeroth; run blend blend; run approach first --diverged-score approach
       run windup first --windup-weight 0.1
       python studies/estimators/figure.py ;;
esac
