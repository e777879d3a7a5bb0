#!/usr/bin/env bash
# Which controller to use: the allocations and laws on N people (default 32) past the training ranges
# (seed 301, one tick of delay) and N inside them (seed 302), 20 s, float64, each person with
# and without the adaptive laws; σ = 500 unless the row says Table I or robust.  Every run is
# skipped once written; PAR runs side by side (default 2, one per core).
#   bash studies/robust/controllers.sh [run|table]     (docs/saturation.md shows the table)
set -euo pipefail
cd "$(dirname "$0")/../.."
D=studies/robust/controllers
PAR=${PAR:-2}
N=${N:-32}
beyond="--seed 301 --ranges beyond --delay-ticks 1"
inside="--seed 302"
rows() {  # NAME|FLAGS
  cat <<ROWS
beyond__pinv__sigma|$beyond --allocation pinv --law sigma
beyond__torque_weighted__sigma|$beyond --allocation torque_weighted --law sigma
beyond__torque_weighted__projection|$beyond --allocation torque_weighted --law projection
beyond__torque_weighted__augmented|$beyond --allocation torque_weighted --law augmented
beyond__torque_weighted__freeze|$beyond --allocation torque_weighted --law freeze
beyond__pinv__freeze|$beyond --allocation pinv --law freeze
beyond__table_i__torque_weighted__freeze|$beyond --gains table_i --allocation torque_weighted --law freeze
beyond__robust_freeze|$beyond --gains robust --law freeze
beyond__robust|$beyond --gains robust
inside__torque_weighted__freeze|$inside --allocation torque_weighted --law freeze
inside__table_i__torque_weighted__freeze|$inside --gains table_i --allocation torque_weighted --law freeze
inside__robust_freeze|$inside --gains robust --law freeze
inside__robust|$inside --gains robust
ROWS
}
case "${1:-run}" in
  run)
    mkdir -p $D
    while IFS='|' read -r name flags; do
      [ -f "$D/$name/montecarlo.json" ] && continue
      coopjax montecarlo --n "$N" $flags --quiet --out "$D/$name" > "$D/$name.log" 2>&1 &
      while [ "$(jobs -rp | wc -l)" -ge "$PAR" ]; do wait -n || true; done
    done < <(rows)
    wait ;;
  table) python studies/robust/controllers_table.py $(rows | cut -d'|' -f1 | sed "s|^|$D/|") | tee $D/table.md ;;
  *) echo "unknown phase $1" >&2; exit 2 ;;
esac
