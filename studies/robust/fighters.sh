#!/usr/bin/env bash
# Who is the tail past the training ranges, and what fixed gains can do about it.
# `robust`'s gains with the freeze law they were tuned with, and with their load-translation gains (Γ1, Γ2, Γ3 of x, y, z) scaled by S = 0.5, 0.35, 0.2,
# on 32 people in the training ranges (seed 501) and 32 past them with one tick of delay
# (seed 502): seeds no tuned set was chosen on; then the same gains with the yielding law,
# which lowers them only under sustained saturation.  Two runs side by side, one core each;
# then fighters.py writes fighters.md.
#   bash studies/robust/fighters.sh        (skips the runs already there)
set -euo pipefail
cd "$(dirname "$0")/../.."
D=studies/robust/fighters
mkdir -p $D
python3 - <<'PY'
import json
from coopjax import experiments
base = json.load(open("coopjax/gainsets/robust.json"))
base["controller"]["law"] = "freeze"  # the law the gains were tuned with
base = {k: v for k, v in base.items() if not k.startswith("yield_")}
for s in ("0.5", "0.35", "0.2"):
    g = json.loads(json.dumps(base))
    for k in ("gamma1", "gamma2", "gamma3"):  # the first three components: the load's translation
        g[k] = [v * float(s) if i < 3 else v for i, v in enumerate(g[k])]
    json.dump(g, open(f"studies/robust/fighters/translation_x{s}.json", "w"), indent=2)
PY
pop() {  # pop CORE NAME GAINS [flags]
  local core=$1 name=$2; shift 2
  [ -f $D/${name}_inside/montecarlo.json ] || taskset -c $core coopjax montecarlo --n 32 --seed 501 --gains "$@" \
    --cases with --quiet --out $D/${name}_inside
  [ -f $D/${name}_beyond/montecarlo.json ] || taskset -c $core coopjax montecarlo --n 32 --seed 502 --ranges beyond \
    --delay-ticks 1 --gains "$@" --cases with --quiet --out $D/${name}_beyond
}
( pop 0 translation_x0.2 $D/translation_x0.2.json; pop 0 translation_x0.5 $D/translation_x0.5.json ) &
( pop 1 translation_x0.35 $D/translation_x0.35.json; pop 1 robust_freeze robust --law freeze ) &
wait
# the gains that yield only to saturation: robust's gains, the yielding law with T_y = 0.5 s, κ = 0.3
# (yield_sweep.sh then chose the law's defaults on the same people)
pop 0 yielding robust --law yielding --yield-time 0.5 --yield-floor 0.3 &
wait
python3 studies/robust/fighters.py > $D/../fighters.md
