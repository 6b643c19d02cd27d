#!/bin/bash
# results/crowd.md's repeated offline crowds: N independent draws of the crowd of
# crowd_offline.sh (draw d: annotator k answers with --seed 10d+k, assignment seed d) on the
# same 60 queries; per draw, fit-reward (seed 0) on the majority-merged labels, on the noisiest
# annotator's own assigned answers and on all 60 of its answers; held-out accuracy on the
# pool's 1,000 held-out pairs. usage: results/crowd_draws.sh OUT POOL QUERIES N
set -euo pipefail
O=$1 P=$2 Q=$3 N=$4
export OPRL_THREADS=1 MUJOCO_GL=egl
here=$(cd "$(dirname "$0")" && pwd)
for d in $(seq 0 $((N - 1))); do
  D=$O/draw$d; mkdir -p "$D"
  k=0
  for m in 0.0 0.1 0.2 0.3 0.4; do
    [[ -e $D/raw-m$m.h5 ]] || oprl label --oracle "$Q" --beta 1 --mistake "$m" \
      --seed $((10 * d + k)) -o "$D/raw-m$m.h5" > /dev/null 2>&1
    k=$((k + 1))
  done
  [[ -e $D/crowd.h5 ]] || python "$here/crowd_offline.py" "$D" "$Q" "$d" > /dev/null
  [[ -e $D/majority.h5 ]] || oprl labels merge "$D/crowd.h5" -o "$D/majority.h5" > /dev/null 2>&1
  [[ -e $D/noisiest-own.h5 ]] || oprl labels merge "$D/crowd.h5" --rule annotator=m0.4 \
    -o "$D/noisiest-own.h5" > /dev/null 2>&1
  cp -n "$D/raw-m0.4.h5" "$D/noisiest-all.h5"
  for set in majority noisiest-own noisiest-all; do
    [[ -e $D/$set.fit.json ]] || { oprl fit-reward "$D/$set.h5" --pool "$P" --seed 0 \
      -o "$D/$set.reward.h5" --json > "$D/$set.fit.tmp" 2> /dev/null && mv "$D/$set.fit.tmp" "$D/$set.fit.json"; }
  done
  echo "draw $d done $(date -u +%T)"
done
