#!/usr/bin/env bash
# The robust controller tuned: the torque-weighted allocation with the freeze law (r_on tuned
# with the gains), gradient against CMA-ES at equal search time (after compilation), the two
# side by side, one core each.  Every step trains on 8 fresh people over 5 s, half of them
# past the training ranges, all with one tick of delay, scored by the CVaR of the worst
# quarter; every 5 steps both validate on the same 16 held-out people (the same mix, 20 s).
#   bash studies/robust/run.sh PHASE     (each phase resumes what is already there)
#   tune127   127 numbers (--schedule 5 --no-tie): gradient_127/, cmaes_127/
#   blend127  the same with the blend of the first- and zeroth-order gradients (core 1): blend_127/
#   tune13    13 numbers (--tie, no schedule): gradient_13/, cmaes_13/
#   tune652   652 numbers (--schedule 40 --no-tie): gradient_652/, cmaes_652/
#   lever127  the gradient at 127 numbers with one lever changed, side by side: each person's
#             share clipped to the median's (core 0, gradient_127_clip/) and 0.1 s truncation
#             windows (core 1, gradient_127_window01/), the budget of cmaes_127 (1035 s)
#   inside127 the race of tune127 on people inside the training ranges only (no delay), where
#             every person's gradient stays bounded: gradient_127_inside/, cmaes_127_inside/
#   attitude127 the race of inside127 with attitude weighted ten times more (--attitude-weight 100:
#             1 cm counts like 10 mrad), since the targets are on attitude:
#             gradient_127_attitude/, cmaes_127_attitude/
#   attitude13, attitude652  the attitude race at 13 numbers (--tie) and at 652 (--schedule 40 --no-tie)
#   saturation127 the race of attitude127 with the torque excess weighted ten times more
#             (--saturation-weight 10), since the gradient's set saturates the arms of people who do not
#             hold the load: gradient_127_saturation/, cmaes_127_saturation/
#   val127    the race of attitude127 validated on 64 people instead of 16 (--val-n 64), so that
#             the best step is picked on as many people as the held-out report has:
#             gradient_127_val64/, cmaes_127_val64/
#   full127   the race of attitude127 with the gradient through the whole 5 s horizon (no truncation
#             window), so it sees what a gain of the adaptive laws does to the estimates after the
#             first second: gradient_127_full/, cmaes_127_full/
#   full13    the race of full127 at 13 numbers (--tie): gradient_13_full/, cmaes_13_full/
#   fullval127 the gradient of full127 validated on 64 people (--val-n 64; core 1, run beside the
#             first gradient run of full127): gradient_127_val64_full/
#   decay127  the gradient of attitude127 with its learning rate's cosine decay over 40 steps (--steps 40,
#             about what BUDGET=2400 buys) instead of 100 (core 0): gradient_127_attitude_decay/
#   mix13     CMA-ES at 13 numbers as in attitude13 but on the training mix of tune127 (half the
#             people past the ranges, one tick of delay), from Table I (core 1, cmaes_13_mix/) and
#             from cmaes_13_attitude's set (core 0, cmaes_13_mix_warm/)
#   yield15   CMA-ES on the training mix of mix13 with the yielding law, from `robust`: its 13 numbers
#             and the yield's two (core 0, cmaes_15_yield/), and the yield's two with r_on alone, the
#             gains kept (core 1, cmaes_3_yield/)
#   heldout_yield robust's gains with the yielding law's defaults on both populations of heldout
#             (robust_yielding/)
#   heldout   each tuned set of tune127 on 64 people in the training ranges (seed 77) and
#             32 past them with one tick of delay (seed 78), 20 s, with and without the laws
#   heldout_full the sets of full127 after 1,900 s (gains.json) and 1,400 s (gains_1300s.json): the
#             tuners' objective on 64 people of each of seeds 77 (the held-out report's), 79 and 1000003
#             (val127's validation) into heldout_loss_full.md, their held-out reports, and the
#             gradient's sets past the ranges with the yielding law (beyond_yielding*/)
#   heldout_full13 the sets of full13: the tuners' objective on the 64 people of seeds 77 and 79
#             into heldout_loss_full13.md; CMA-ES's held-out report and, with the yielding law, past the ranges
#   heldout_inside the inside and attitude races' sets on the 64 people of seed 77 (training ranges)
#   heldout_mix the sets of mix13 on both populations of heldout
#   table     the held-out comparison and the tuners' curves (`coopjax compare`)
# BUDGET (s of search per tuner) defaults to 900 for tune127 and 600 for the others; EXTEND=1 takes
# a finished run on to a larger BUDGET.
set -euo pipefail
cd "$(dirname "$0")/../.."
D=studies/robust
common=(--init table_i --allocation torque_weighted --law freeze --objective cvar --alpha 0.25
        --beyond-share 0.5 --delay-ticks 1 --batch 8 --horizon 5 --steps 100 --val-n 16 --val-every 5 --quiet)
run() {  # run NAME CORE BUDGET [flags]
  local out=$D/$1 core=$2 budget=$3
  shift 3
  if [ -z "${EXTEND:-}" ] && [ -f "$out/gains.json" ] && grep -q '"complete": true' "$out/manifest.json" 2>/dev/null
  then return 0; fi  # EXTEND=1 resumes a finished run to a larger BUDGET
  if [ -f "$out/checkpoint.npz" ]; then taskset -c "$core" coopjax tune "${common[@]}" --time-budget "$budget" "$@" --resume "$out"
  else taskset -c "$core" coopjax tune "${common[@]}" --time-budget "$budget" "$@" --out "$out"; fi
}
pair() {  # pair SIZE BUDGET [flags]: both tuners at once
  local size=$1 budget=$2
  shift 2
  run gradient_$size 0 "$budget" --warmup 1 --window 1 "$@" > $D/gradient_$size.log 2>&1 &
  run cmaes_$size 1 "$budget" --method cmaes "$@" > $D/cmaes_$size.log 2>&1 &
  wait
}
attitude_common=(--init table_i --allocation torque_weighted --law freeze --objective cvar --alpha 0.25
                 --attitude-weight 100 --batch 8 --horizon 5 --steps 100 --val-n 16 --val-every 5 --quiet)
attitude() {  # attitude SIZE BUDGET SUFFIX [flags]: the race of inside127 with attitude weighted, at SIZE
  local budget=$2 name=${1}_$3        # numbers, into gradient_SIZE_SUFFIX/ and cmaes_SIZE_SUFFIX/
  shift 3
  common=("${attitude_common[@]}")
  local window=(--window 1)          # NO_WINDOW=1: the gradient through the whole horizon
  [ -n "${NO_WINDOW:-}" ] && window=()
  run gradient_$name 0 "$budget" --warmup 1 "${window[@]}" "$@" > $D/gradient_$name.log 2>&1 &
  run cmaes_$name 1 "$budget" --method cmaes "$@" > $D/cmaes_$name.log 2>&1 &
  wait
}
heldout_in() {  # heldout_in RUN [GAINS SUFFIX]: the 64 people in the training ranges (seed 77), into RUN/heldoutSUFFIX/
  local o=$D/$1/heldout${3:-}
  [ -f "$o/montecarlo.json" ] || coopjax montecarlo --n 64 --seed 77 --gains "$D/$1/${2:-gains.json}" --quiet --out "$o"
}
heldout_beyond() {  # heldout_beyond RUN [GAINS SUFFIX [LAW]]: the 32 people past them (seed 78, a tick of delay),
  local o=$D/$1/beyond${4:+_$4}${3:-} law=()   # into RUN/beyondSUFFIX/, with LAW into RUN/beyond_LAWSUFFIX/
  [ -n "${4:-}" ] && law=(--law "$4")
  [ -f "$o/montecarlo.json" ] || coopjax montecarlo --n 32 --seed 78 --ranges beyond --delay-ticks 1 \
    --gains "$D/$1/${2:-gains.json}" "${law[@]}" --quiet --out "$o"
}
heldout() { heldout_in "$@"; heldout_beyond "$@"; }  # heldout RUN [GAINS SUFFIX]: both populations
heldout_losses() {  # heldout_losses OUT "SEEDS" RUN[:GAINS]...: heldout_loss.py per seed, two at once, one core
  local out=$1 seeds=($2) i=0 seed first=1   # each, into OUT (written once all are done)
  shift 2
  [ -f "$out" ] && return 0
  for seed in "${seeds[@]}"; do
    taskset -c $(( i++ % 2 )) python $D/heldout_loss.py --seed "$seed" "$@" > "$out.$seed.part" &
    while [ "$(jobs -rp | wc -l)" -ge 2 ]; do wait -n; done
  done
  wait
  for seed in "${seeds[@]}"; do [ -n "$first" ] || echo; cat "$out.$seed.part"; first=; done > "$out.part"
  mv "$out.part" "$out" && for seed in "${seeds[@]}"; do rm "$out.$seed.part"; done
}
case "${1:?phase: tune127, blend127, lever127, inside127, attitude127, saturation127, val127, full127, full13, fullval127, attitude13, attitude652, mix13, yield15, tune13, tune652, heldout, heldout_full, heldout_full13, heldout_inside, heldout_mix, heldout_yield or table}" in
  tune127) pair 127 "${BUDGET:-900}" --schedule 5 --no-tie ;;
  blend127) run blend_127 1 "${BUDGET:-900}" --warmup 1 --window 1 --estimator blend --schedule 5 --no-tie \
              > $D/blend_127.log 2>&1 ;;
  lever127) run gradient_127_clip 0 "${BUDGET:-1035}" --warmup 1 --window 1 --person-clip 1 --schedule 5 --no-tie \
              > $D/gradient_127_clip.log 2>&1 &
            run gradient_127_window01 1 "${BUDGET:-1035}" --warmup 1 --window 0.1 --chunk 0.1 --schedule 5 --no-tie \
              > $D/gradient_127_window01.log 2>&1 &
            wait ;;
  inside127) common=(--init table_i --allocation torque_weighted --law freeze --objective cvar --alpha 0.25
                     --batch 8 --horizon 5 --steps 100 --val-n 16 --val-every 5 --quiet)
             run gradient_127_inside 0 "${BUDGET:-600}" --warmup 1 --window 1 --schedule 5 --no-tie \
               > $D/gradient_127_inside.log 2>&1 &
             run cmaes_127_inside 1 "${BUDGET:-600}" --method cmaes --schedule 5 --no-tie > $D/cmaes_127_inside.log 2>&1 &
             wait ;;
  attitude127) attitude 127 "${BUDGET:-1200}" attitude --schedule 5 --no-tie ;;
  val127) attitude 127 "${BUDGET:-1300}" val64 --schedule 5 --no-tie --val-n 64 ;;
  saturation127) attitude 127 "${BUDGET:-1300}" saturation --schedule 5 --no-tie --saturation-weight 10 ;;
  full127) NO_WINDOW=1 attitude 127 "${BUDGET:-1300}" full --schedule 5 --no-tie ;;
  full13) NO_WINDOW=1 attitude 13 "${BUDGET:-600}" full --tie ;;
  fullval127) common=("${attitude_common[@]}")
              run gradient_127_val64_full 1 "${BUDGET:-1300}" --warmup 1 --schedule 5 --no-tie --val-n 64 \
                > $D/gradient_127_val64_full.log 2>&1 ;;
  decay127) common=("${attitude_common[@]}")
            run gradient_127_attitude_decay 0 "${BUDGET:-2400}" --warmup 1 --window 1 --schedule 5 --no-tie --steps 40 \
              > $D/gradient_127_attitude_decay.log 2>&1 ;;
  attitude13) attitude 13 "${BUDGET:-600}" attitude --tie ;;
  attitude652) attitude 652 "${BUDGET:-600}" attitude --schedule 40 --no-tie ;;
  mix13) common=("${attitude_common[@]}" --beyond-share 0.5 --delay-ticks 1 --method cmaes --tie)
         run cmaes_13_mix_warm 0 "${BUDGET:-1000}" --init $D/cmaes_13_attitude/gains.json > $D/cmaes_13_mix_warm.log 2>&1 &
         run cmaes_13_mix 1 "${BUDGET:-1000}" > $D/cmaes_13_mix.log 2>&1 &
         wait ;;
  yield15) common=("${attitude_common[@]}" --beyond-share 0.5 --delay-ticks 1 --method cmaes --tie --law yielding
                   --init robust)
           run cmaes_15_yield 0 "${BUDGET:-900}" > $D/cmaes_15_yield.log 2>&1 &
           run cmaes_3_yield 1 "${BUDGET:-900}" --fixed gamma1,gamma2,gamma3,gamma_d,gamma_k,sigma \
             > $D/cmaes_3_yield.log 2>&1 &
           wait ;;
  heldout_yield) o=$D/robust_yielding  # robust's gains with the yielding law's defaults
                 [ -f $o/heldout/montecarlo.json ] || coopjax montecarlo --n 64 --seed 77 --gains robust --law yielding \
                   --quiet --out $o/heldout > $D/heldout_robust_yielding.log 2>&1 &
                 [ -f $o/beyond/montecarlo.json ] || coopjax montecarlo --n 32 --seed 78 --ranges beyond --delay-ticks 1 \
                   --gains robust --law yielding --quiet --out $o/beyond > $D/beyond_robust_yielding.log 2>&1 &
                 wait ;;
  tune13) pair 13 "${BUDGET:-600}" --tie ;;
  tune652) pair 652 "${BUDGET:-600}" --schedule 40 --no-tie ;;
  heldout_inside)  # the inside races' tuned sets on the 64 people in the training ranges (seed 77)
           for r in $(cd $D && ls -d gradient_*_inside cmaes_*_inside gradient_*_attitude cmaes_*_attitude \
                                   gradient_*_saturation cmaes_*_saturation gradient_*_val64 cmaes_*_val64 2>/dev/null); do
             [ -f "$D/$r/gains.json" ] || continue
             [ -f "$D/$r/heldout/montecarlo.json" ] || coopjax montecarlo --n 64 --seed 77 --gains "$D/$r/gains.json" \
               --quiet --out "$D/$r/heldout" > "$D/heldout_$r.log" 2>&1 &
           done; wait ;;
  heldout_full) G=$D/gradient_127_full C=$D/cmaes_127_full
                heldout_losses $D/heldout_loss_full.md "77 79 1000003" $G $G:gains_1300s.json $C $C:gains_1300s.json
                for r in gradient_127_full cmaes_127_full; do heldout $r; heldout $r gains_1300s.json _1300s; done
                heldout_beyond gradient_127_full gains.json "" yielding
                heldout_beyond gradient_127_full gains_1300s.json _1300s yielding ;;
  heldout_full13) heldout_losses $D/heldout_loss_full13.md "77 79" $D/gradient_13_full $D/cmaes_13_full
                  # CMA-ES's set: the held-out report, and past the ranges with the yielding law
                  heldout_in cmaes_13_full & heldout_beyond cmaes_13_full gains.json "" yielding & wait ;;
  heldout_mix) heldout cmaes_13_mix > $D/heldout_cmaes_13_mix.log 2>&1 &
               heldout cmaes_13_mix_warm > $D/heldout_cmaes_13_mix_warm.log 2>&1 & wait ;;
  heldout) heldout gradient_127 > $D/heldout_gradient.log 2>&1 & heldout cmaes_127 > $D/heldout_cmaes.log 2>&1 & wait ;;
  table) entries=()
         for r in gradient_127 cmaes_127; do entries+=(--entry "$r=$D/$r/heldout,$D/$r"); done
         coopjax compare "${entries[@]}" --margin-n 4 --out $D/table ;;
  *) echo "unknown phase $1" >&2; exit 2 ;;
esac
