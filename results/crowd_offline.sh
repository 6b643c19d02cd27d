#!/bin/bash
# results/crowd.md's offline crowd on maze2d-medium: 5 simulated annotators (beta 1, mistake
# 0-0.4), K = 3 of them per pair, 60 random pairs; merge by majority; fit-reward (3 seeds) and
# held-out accuracy; one AWR policy (100 iterations, RESULTS.md's medium budget) per label set.
# usage: results/crowd_offline.sh OUT DATA   (DATA: maze2d-medium, 300,000 steps, seed 0)
set -euo pipefail
O=$1 DATA=$2
export OPRL_THREADS=1 MUJOCO_GL=egl
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$O"
step() { local t=$1; shift; [[ -e $t ]] || "$@" > /dev/null; }
step "$O/pool.h5" oprl pool "$DATA" -o "$O/pool.h5" --seed 0
step "$O/q.h5" oprl query "$O/pool.h5" --acq random -n 60 --seed 0 -o "$O/q.h5"
k=0
for m in 0.0 0.1 0.2 0.3 0.4; do
  step "$O/raw-m$m.h5" oprl label --oracle "$O/q.h5" --beta 1 --mistake "$m" --seed "$k" \
    -o "$O/raw-m$m.h5"
  k=$((k + 1))
done
step "$O/rational.h5" oprl label --oracle "$O/q.h5" -o "$O/rational.h5"
[[ -e $O/crowd.h5 ]] || python "$here/crowd_offline.py" "$O" "$O/q.h5"
oprl info "$O/crowd.h5" --json > "$O/crowd-info.json"
step "$O/majority.h5" oprl labels merge "$O/crowd.h5" --rule majority -o "$O/majority.h5"
step "$O/soft.h5" oprl labels merge "$O/crowd.h5" --rule soft -o "$O/soft.h5"
# the noisiest annotator alone on all 60 pairs, and on its own assigned pairs only
cp -n "$O/raw-m0.4.h5" "$O/noisiest-all.h5"
step "$O/noisiest-own.h5" oprl labels merge "$O/crowd.h5" --rule annotator=m0.4 -o "$O/noisiest-own.h5"
for set in majority soft rational noisiest-all noisiest-own; do
  for s in 0 1 2; do
    step "$O/fit/$set-s$s.json" bash -c "oprl fit-reward $O/$set.h5 --pool $O/pool.h5 --seed $s -o $O/fit/$set-s$s.h5 --json > $O/fit/$set-s$s.json.tmp && mv $O/fit/$set-s$s.json.tmp $O/fit/$set-s$s.json"
  done
done
date -u; uptime
for set in majority rational noisiest-all; do
  step "$O/pol/$set/policy.h5" bash -c "oprl relabel $DATA --reward $O/fit/$set-s0.h5 -o $O/pol/$set/relabeled.h5 && oprl train-policy $O/pol/$set/relabeled.h5 --algo awr --iterations 100 --seed 0 --set recent_transitions=50000 -o $O/pol/$set/policy.h5 && rm $O/pol/$set/relabeled.h5"
  date -u; uptime
done
echo CROWD-OK
