#!/usr/bin/env bash
# The sets of `run.sh full127` (after 1,900 s and after 1,400 s of search) scored by their runs'
# objective on 64 people in the training ranges of each of three seeds (77: the held-out
# report's people; 79: a second draw; 1000003: the 64-person validation of `run.sh val127`),
# one seed per process, into heldout_loss_full.md.
#   bash tuning/robust/heldout_full.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
D=tuning/robust G=$D/gradient_127_full C=$D/cmaes_127_full
{ python $D/heldout_loss.py $G $G:gains_1300s.json $C $C:gains_1300s.json
  for seed in 79 1000003; do echo; python $D/heldout_loss.py --seed $seed $G $G:gains_1300s.json $C $C:gains_1300s.json; done
} > $D/heldout_loss_full.md
