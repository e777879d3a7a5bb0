#!/usr/bin/env bash
# Gradient against CMA-ES on 126 tuned numbers at CPU size: the 51 untied gains and a gain
# schedule of σ, Γ_d and Γ_K on 5 knots of the saturation ratio (--schedule 5 --no-tie),
# from σ = 500 with the paper's allocation and law.  The two tuners run at the same time,
# one core each, with the same search-time budget (after compilation); then the same
# 16 held-out people (seed 77, 20 s) for each, and the table and figure of `coopjax compare`.
# tune27/heldout27: the same with the gains and the schedule tied (--tie: 12 + 15 = 27 numbers).
#   bash studies/schedule/run.sh [tune|tune27|heldout|heldout27|table]   (each phase resumes)
set -euo pipefail
cd "$(dirname "$0")/../.."
D=studies/schedule
BUDGET=${BUDGET:-900}
common=(--init sigma_500 --schedule 5 --no-tie --batch 8 --horizon 5 --steps 100 --val-n 16 --val-every 5
        --time-budget "$BUDGET" --quiet)
run() {  # run NAME CORE [flags]
  local out=$D/$1 core=$2
  shift 2
  if [ -f "$out/checkpoint.npz" ]; then taskset -c "$core" coopjax tune "${common[@]}" "$@" --resume "$out"
  else taskset -c "$core" coopjax tune "${common[@]}" "$@" --out "$out"; fi
}
heldout() { [ -f "$D/$1/heldout/montecarlo.json" ] || coopjax montecarlo --n 16 --seed 77 --gains "$D/$1/gains.json" --quiet --out "$D/$1/heldout"; }
case "${1:-all}" in
  tune) run gradient 0 > $D/gradient.log 2>&1 & run cmaes 1 --method cmaes > $D/cmaes.log 2>&1 & wait ;;
  tune27) run gradient_27 0 --tie > $D/gradient_27.log 2>&1 & run cmaes_27 1 --tie --method cmaes > $D/cmaes_27.log 2>&1 & wait ;;
  heldout) heldout gradient; heldout cmaes ;;
  heldout27) heldout gradient_27; heldout cmaes_27 ;;
  table) coopjax compare --entry "σ = 500=studies/cpu_first/heldout_sigma_500" \
           --entry "gradient, 126 numbers=$D/gradient/heldout,$D/gradient" \
           --entry "CMA-ES, 126 numbers=$D/cmaes/heldout,$D/cmaes" \
           --entry "gradient, 27 numbers=$D/gradient_27/heldout,$D/gradient_27" \
           --entry "CMA-ES, 27 numbers=$D/cmaes_27/heldout,$D/cmaes_27" \
           --entry "gradient, 12 numbers=studies/cpu_gradient/heldout,studies/cpu_gradient" \
           --entry "CMA-ES, 12 numbers=studies/cpu_cmaes/heldout,studies/cpu_cmaes" --margin-n 4 --out $D/table ;;
  all) "$0" tune; "$0" tune27; "$0" heldout; "$0" heldout27; "$0" table ;;
esac
