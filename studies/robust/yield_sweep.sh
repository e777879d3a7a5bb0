#!/usr/bin/env bash
# The yielding law's two numbers chosen on people no tuned set was chosen on: `robust`'s gains
# with the yielding law at yield_time T_y in {0.25, 0.5, 1, 2} s and yield_floor κ in {0.2,
# 0.3, 0.45}, on fighters.sh's populations (32 people in the training ranges, seed 501; 32 past
# them with one tick of delay, seed 502; 20 s, float64, with the adaptive laws), two queues
# side by side, one core each; then yield_sweep.py writes yield_sweep.md and names the pair
# whose worst ratio to robust's attitude targets is smallest.
#   bash studies/robust/yield_sweep.sh        (skips the runs already there; CORES="1 1" runs both queues on core 1)
set -euo pipefail
cd "$(dirname "$0")/../.."
D=studies/robust/yield_sweep
mkdir -p $D
read -r c0 c1 <<< "${CORES:-0 1}"
pop() {  # pop CORE T K
  local core=$1 t=$2 k=$3 name=T${2}_K${3}
  [ -f $D/${name}_inside/montecarlo.json ] || taskset -c $core coopjax montecarlo --n 32 --seed 501 --gains robust \
    --law yielding --yield-time $t --yield-floor $k --cases with --quiet --out $D/${name}_inside
  [ -f $D/${name}_beyond/montecarlo.json ] || taskset -c $core coopjax montecarlo --n 32 --seed 502 --ranges beyond \
    --delay-ticks 1 --gains robust --law yielding --yield-time $t --yield-floor $k --cases with --quiet \
    --out $D/${name}_beyond
}
( for t in 0.25 0.5; do for k in 0.2 0.3 0.45; do pop $c0 $t $k; done; done ) > $D/queue0.log 2>&1 &
( for t in 1 2; do for k in 0.2 0.3 0.45; do pop $c1 $t $k; done; done ) > $D/queue1.log 2>&1 &
wait
python3 studies/robust/yield_sweep.py > $D/../yield_sweep.md
