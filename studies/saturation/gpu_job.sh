#!/usr/bin/env bash
# The saturation study's GPU session (one H100/H200), run detached by the device tool's
# gpu_job.sh: the grid on 4096 held-out people in order of priority (σ = 500 first, then
# Table I), then the best runs past the training ranges, then the table.  Every phase skips
# the runs already written, so a second session goes on where this one stopped.
# The study folder is tarred into $JOB_OUT/sat.tar every 20 s.
set -u
export XLA_PYTHON_CLIENT_PREALLOCATE=false   # processes share the card
S=$JOB_OUT/sat; mkdir -p $S
T=$JOB_OUT/times.txt
mark() { echo "$(date +%s) $(date -u +%T) $*" >> $T; }
snap() { tar -C $JOB_OUT -cf $JOB_OUT/.sat.tar sat times.txt 2>/dev/null; mv $JOB_OUT/.sat.tar $JOB_OUT/sat.tar; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $T
python3 -c 'import jax; print(jax.__version__, jax.devices())' | tee -a $T
( while sleep 20; do echo "$(date -u +%T) $(nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv,noheader)" >> $JOB_OUT/smi.txt; snap; done ) & loop=$!
mark "grid sigma_500 start"
GAINS=sigma_500 PAR=${PAR:-5} bash studies/saturation/study.sh grid $S; mark "grid sigma_500 done"
bash studies/saturation/study.sh table $S; mark "table 1 done"
bash studies/saturation/study.sh beyond $S sigma_500__torque_weighted__sigma sigma_500__torque_weighted__freeze \
  sigma_500__pinv__freeze; mark "beyond done"
GAINS=table_i PAR=${PAR:-5} bash studies/saturation/study.sh grid $S; mark "grid table_i done"
bash studies/saturation/study.sh table $S; mark "table done"
kill $loop; snap
