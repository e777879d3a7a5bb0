#!/usr/bin/env bash
# Every measurement that waits for a GPU, in one detached, resumable job on one H100/H200:
#   bash tuning/gpu_session.sh            (started by the device tool's gpu_job.sh: JOB_OUT set)
# Phases, in order of priority (a short lease still brings back the first two):
#   a  bench: float32 and float64 at 8192 and 32768 people with the MuJoCo C + NumPy baseline of
#      the same host, the reverse gradient at 1024 people x 500 ticks (one program), then
#      4096 x 2000 ticks, compile times in each report
#   b  the saturation grid at σ = 500 on the 4096 held-out people (seed 77), the robust
#      controller first where the package ships it, then the best controllers past the
#      training ranges (1024 people, seed 78, one tick of delay)
#   c  the physics levers at 32768 people in float32 (MJX's quaternion helpers among them)
#   d  the gradient levers at 1024 people x 100 ticks
#   e  the Warp backend's bench rows, where the package has the backend
#   f  the robust controller's tuning at GPU size, where the package ships `robust`
# Every step skips what its output folder already holds, and the job starts from
# tuning/gpu_session/out (what an earlier lease brought back, unpacked there), so a second
# lease goes on where the first stopped.  $JOB_OUT/session.tar snapshots it all every 20 s.
set -u
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # processes share the card
S=$JOB_OUT/session; mkdir -p $S
[ -d tuning/gpu_session/out ] && cp -rn tuning/gpu_session/out/. $S/
T=$S/times.txt
mark() { echo "$(date +%s) $(date -u +%T) $*" >> $T; }
snap() { tar -C $JOB_OUT -cf $JOB_OUT/.session.tar session 2>/dev/null; mv $JOB_OUT/.session.tar $JOB_OUT/session.tar; }
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
once() {  # once OUTPUT LOG CMD...: run CMD unless OUTPUT exists
  local out=$1 log=$2; shift 2
  [ -e "$out" ] && return 0
  mark "start $(basename $out)"; "$@" > "$log" 2>&1; mark "exit $? $(basename $out)"
}
has_gains() { python3 -c "import sys; from coopjax import experiments; sys.exit(0 if '$1' in experiments.gain_names() else 1)" 2>/dev/null; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $T
python3 -c 'import jax; print(jax.__version__, jax.devices())' | tee -a $T; nproc >> $T
( while sleep 20; do echo "$(date -u +%T) $(nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv,noheader)" >> $S/smi.txt; snap; done ) & loop=$!

# (a) throughput and the gradient's cost
once $S/bench.json $S/bench.log cx bench --batch 8192,32768 --dtypes float32,float64 --grad-batch 1024 \
  --grad-ticks 500 --grad-modes reverse --baseline-scenarios 8 --out $S/bench.json
once $S/bench_grad_4096.json $S/bench_grad_4096.log cx bench --batch '' --dtypes float32 --grad-batch 4096 \
  --grad-ticks 2000 --grad-modes reverse --baseline-scenarios 0 --out $S/bench_grad_4096.json
snap

# (b) the saturation grid at σ = 500, the robust controller first
mkdir -p $S/sat
if has_gains robust; then
  for pop in "heldout --n 4096 --seed 77" "beyond --n 1024 --seed 78 --ranges beyond --delay-ticks 1 --cases with"; do
    set -- $pop; name=$1; shift
    once $S/sat/robust__$name/montecarlo.json $S/sat/robust__$name.log cx montecarlo "$@" --gains robust --f32 \
      --quiet --out $S/sat/robust__$name
  done
fi
GAINS=sigma_500 PAR=${PAR:-5} bash tuning/saturation/study.sh grid $S/sat >> $S/sat.log 2>&1; mark "grid done"
bash tuning/saturation/study.sh beyond $S/sat sigma_500__torque_weighted__freeze sigma_500__torque_weighted__sigma \
  sigma_500__pinv__freeze >> $S/sat.log 2>&1; mark "beyond done"
[ -d $S/sat/table ] || { bash tuning/saturation/study.sh table $S/sat >> $S/sat.log 2>&1; mark "sat table done"; }
snap

# (c) the physics levers, (d) the gradient levers
once $S/physics_levers/table.md $S/physics_levers.log python3 tuning/physics/levers.py --batch 32768 --ticks 100 \
  --out $S/physics_levers
once $S/gradient_levers/table.md $S/gradient_levers.log python3 tuning/gradient/levers.py --batch 1024 --ticks 100 \
  --f32 --out $S/gradient_levers
snap

# (e) the Warp backend beside the JAX one, where warp-lang is installed (its wheel travels in parts)
if python3 -c 'import warp' 2>/dev/null; then
  once $S/bench_warp.json $S/bench_warp.log cx bench --backends jax,warp --batch 8192,32768 --dtypes float32 \
    --grad-batch 0 --baseline-scenarios 8 --out $S/bench_warp.json
fi

# (f) the robust controller tuned at GPU size, where it ships
if has_gains robust && [ -f tuning/robust/gpu.sh ]; then bash tuning/robust/gpu.sh $S/robust >> $S/robust.log 2>&1; fi
mark "session done"; kill $loop; snap
