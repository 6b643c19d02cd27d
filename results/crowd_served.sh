#!/bin/bash
# results/crowd.md's crowd through the labelling server (oprl label --serve, h25a's page and
# HTTP API): the 60 queries of results/crowd_offline.sh, each asked of K = 3 different
# annotators (--per-pair 3); five simulated annotators answer over HTTP (--oracle --remote)
# with beta 1 and mistake 0-0.4, 0.2 s of thinking per pair. Which annotator gets which pair
# depends on who asks first, so this run is not bit-reproducible (the offline one is).
# usage: results/crowd_served.sh OUT QUERIES
set -euo pipefail
O=$1 Q=$2
export OPRL_THREADS=1 MUJOCO_GL=egl
mkdir -p "$O"
oprl label "$Q" --serve --per-pair 3 -o "$O/crowd.h5" > "$O/server.out" 2> "$O/server.err" &
srv=$!
for _ in $(seq 100); do grep -q "url:" "$O/server.err" 2>/dev/null && break; sleep 0.3; done
url=$(grep -o "http://[^ ]*" "$O/server.err" | head -1)
k=0 pids=()
for m in 0.0 0.1 0.2 0.3 0.4; do
  oprl label --oracle --remote "$url" --annotator "m$m" --beta 1 --mistake "$m" --seed "$k" \
    --think-s 0.2 > "$O/ann-m$m.out" 2> "$O/ann-m$m.err" &
  pids+=($!) k=$((k + 1))
done
for p in "${pids[@]}"; do wait "$p"; done
wait "$srv"  # it exits by itself once every pair has its 3 answers
oprl info "$O/crowd.h5" --json > "$O/crowd-info.json"
oprl labels merge "$O/crowd.h5" --rule majority -o "$O/majority.h5"
