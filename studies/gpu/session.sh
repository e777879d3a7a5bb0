#!/usr/bin/env bash
# Every measurement that waits for a GPU, in one detached, resumable job on one H100/H200:
#   bash studies/gpu/session.sh            (started by the device tool's gpu_job.sh: JOB_OUT set)
# (phase a runs tests/test_gpu.py: the job must copy tests/ beside coopjax/ into its source folder)
# Every program runs at full float32 matrix precision (coopjax.precision).  Phases, in order of
# priority (a short lease still brings back the first ones):
#   a  the GPU test (float32 against float64 on 256 people) and the robust controller's
#      4096-person, 20 s Monte Carlo (seed 11) in float32 on JAX, in float64, and in float32 on
#      Warp where warp-lang is installed
#   b  bench: float32 on both backends at 8192, 32768 and 131072 people, float64 at 32768, the
#      MuJoCo C + NumPy baseline of the same host, the reverse gradient at 1024 people x 500 ticks
#   c  the profile of one tick on both backends at 32768 people (`coopjax profile`)
#   d  Warp's graph modes (the physics levers of the Warp path) at 32768 people
#   e  the saturation grid at σ = 500 on the 4096 held-out people (seed 77), float32
# Every step skips what its output folder already holds, and the job starts from
# $FROM (default studies/gpu/highest: what an earlier full-precision lease brought back,
# unpacked there; studies/gpu/out holds the TF32 lease of 2026-12-21 the docs still cite),
# so a second lease goes on where the first stopped.  $JOB_OUT/session.tar snapshots it all every 20 s.
set -u
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # processes share the card
S=$JOB_OUT/session; mkdir -p $S
FROM=${FROM:-studies/gpu/highest}
[ -d "$FROM" ] && cp -rn "$FROM"/. $S/
T=$S/times.txt
mark() { echo "$(date +%s) $(date -u +%T) $*" >> $T; }
snap() { tar -C $JOB_OUT -cf $JOB_OUT/.session.tar session 2>/dev/null; mv $JOB_OUT/.session.tar $JOB_OUT/session.tar; }
cx() { python3 -c 'import sys; from coopjax.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
once() {  # once OUTPUT LOG CMD...: run CMD unless OUTPUT exists
  local out=$1 log=$2; shift 2
  [ -e "$out" ] && return 0
  mark "start $(basename $out)"; "$@" > "$log" 2>&1; mark "exit $? $(basename $out)"
}
has_warp() { python3 -c 'import warp' 2>/dev/null; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $T
python3 -c 'import jax; print(jax.__version__, jax.devices())' | tee -a $T; nproc >> $T
( while sleep 20; do echo "$(date -u +%T) $(nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv,noheader)" >> $S/smi.txt; snap; done ) & loop=$!

# (a) the precision: the GPU test, then the Monte Carlo on both precisions and both backends
once $S/test_gpu.txt $S/test_gpu.log bash -c "python3 -m pytest -p no:cacheprovider -o addopts='' -m gpu tests/test_gpu.py -q > $S/test_gpu.out 2>&1; s=\$?; cp $S/test_gpu.out $S/test_gpu.txt; exit \$s"
MC="--n 4096 --seed 11 --gains robust --quiet"
once $S/mc/f32_jax/montecarlo.json $S/mc_f32_jax.log cx montecarlo $MC --f32 --backend jax --out $S/mc/f32_jax
once $S/mc/f64_jax/montecarlo.json $S/mc_f64_jax.log cx montecarlo $MC --backend jax --out $S/mc/f64_jax
if has_warp; then
  once $S/mc/f32_warp/montecarlo.json $S/mc_f32_warp.log cx montecarlo $MC --f32 --backend warp --out $S/mc/f32_warp
fi
snap

# (b) throughput on both backends and the gradient's cost
B=jax; has_warp && B=jax,warp
once $S/bench_f32.json $S/bench_f32.log cx bench --backends $B --batch 8192,32768,131072 --dtypes float32 \
  --grad-batch 1024 --grad-ticks 500 --grad-modes reverse --baseline-scenarios 8 --out $S/bench_f32.json
once $S/bench_f64.json $S/bench_f64.log cx bench --backends jax --batch 32768 --dtypes float64 --grad-batch 0 \
  --baseline-scenarios 0 --out $S/bench_f64.json
snap

# (c) where a tick's time goes
once $S/profile.json $S/profile.log cx profile --f32 --batch 32768 --backends $B --out $S/profile.json
snap

# (d) Warp's graph capture modes (MJX's put_model graph_mode), physics and whole tick
if has_warp; then
  for g in NONE WARP WARP_STAGED WARP_STAGED_EX; do
    once $S/graph_$g.json $S/graph_$g.log env COOPJAX_WARP_GRAPH_MODE=$g python3 -c "import sys; from coopjax.cli import main; sys.exit(main(['profile', '--f32', '--batch', '32768', '--backends', 'warp', '--out', '$S/graph_$g.json']))"
  done
fi
snap

# (e) the saturation grid at σ = 500, float32
mkdir -p $S/sat
GAINS=sigma_500 PAR=${PAR:-4} bash studies/saturation/study.sh grid $S/sat >> $S/sat.log 2>&1; mark "grid done"
[ -d $S/sat/table ] || { bash studies/saturation/study.sh table $S/sat >> $S/sat.log 2>&1; mark "sat table done"; }
mark "session done"; kill $loop; snap
