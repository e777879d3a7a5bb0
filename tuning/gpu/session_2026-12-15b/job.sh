# The GPU job of 2026-12-15 (second run). Timeline, one H100/H200:
#  A: gradient_s500 (its reverse-mode programs compile first, on the CPU)
#     beside it cmaes_table_i (forward programs: compiles in about 1 min, runs while A compiles)
#  B: gradient_table_i (same programs as A: the persistent cache serves them)
#  C: the held-out 4096 people of every tuned set, and 1024 people past the training ranges
#     for sigma_500 and each tuned set, all side by side
# The study folder is tarred into $JOB_OUT/gpu.tar every 20 s.
set -u
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # processes share the card
S=$JOB_OUT/gpu; mkdir -p $S/cmaes_s500
cp tuning/gpu/cmaes_s500/gains.json $S/cmaes_s500/
snap() { tar -C $JOB_OUT -cf $JOB_OUT/.gpu.tar gpu times.txt 2>/dev/null; mv $JOB_OUT/.gpu.tar $JOB_OUT/gpu.tar; }
T=$JOB_OUT/times.txt
mark() { echo "$(date +%s) $(date -u +%T) $*" >> $T; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $T
python3 -c 'import jax; print(jax.__version__, jax.devices())' | tee -a $T; nproc >> $T
( while sleep 20; do echo "$(date -u +%T) $(nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv,noheader)" >> $JOB_OUT/smi.txt; snap; done ) & loop=$!
B=${BUDGET:-150}
mark "A start"
( BUDGET=$B bash tuning/gpu_study.sh cmaes_table_i $S > $JOB_OUT/cmaes_table_i.txt 2>&1; mark "cmaes_table_i exit $?" ) & c=$!
BUDGET=$B bash tuning/gpu_study.sh gradient_s500 $S > $JOB_OUT/gradient_s500.txt 2>&1; mark "gradient_s500 exit $?"
wait $c; snap
mark "B start"
BUDGET=$B bash tuning/gpu_study.sh gradient_table_i $S > $JOB_OUT/gradient_table_i.txt 2>&1; mark "gradient_table_i exit $?"
snap; mark "C start"
pids=()
for r in cmaes_s500 cmaes_table_i gradient_s500 gradient_table_i; do
  ( bash tuning/gpu_study.sh heldout $S $r > $JOB_OUT/heldout_$r.txt 2>&1; mark "heldout $r exit $?" ) & pids+=($!)
done
for r in sigma_500 cmaes_s500 cmaes_table_i gradient_s500 gradient_table_i; do
  ( bash tuning/gpu_study.sh beyond $S $r > $JOB_OUT/beyond_$r.txt 2>&1; mark "beyond $r exit $?" ) & pids+=($!)
done
wait "${pids[@]}"
mark "C done"; kill $loop; snap
