#!/usr/bin/env bash
# A crowd labels live: one `oprl label --serve --active` server, five simulated annotators of
# different noise answering through the page's own HTTP API, then the agreement, a majority
# merge and a reward fitted from the merged labels.
#
#   examples/crowd.sh [--quick] [--out DIR] [--env ENV] [--steps N] [-n PAIRS] [--per-pair K]
#                     [--acq A] [--think-s S]
#
#   oprl collect ENV                                  (the data)
#   oprl pool                                         (candidate pairs, held-out pairs)
#   oprl label --serve --active POOL --acq A -n PAIRS --per-pair K   (the server, background)
#   oprl label --oracle --remote URL --annotator NAME --beta 1 --mistake M   (x5: M = 0, 0.1,
#                                                      0.2, 0.3, 0.4; each pair asked of K)
#   oprl info crowd.h5                                (per-annotator counts and agreement)
#   oprl labels merge crowd.h5 --rule majority        (one label per pair)
#   oprl fit-reward merged.h5 --pool POOL             (held-out accuracy of the merged labels)
#
# The server ends by itself when every pair has its K answers and prints the labels path.
# stdout carries only the reward model's path; progress goes to stderr.
# Full size (default): maze2d-medium, 200,000 steps, 60 pairs, K = 3, ensem-dis.
# --quick (the test suite): maze2d-umaze, 3,000 steps, 4 pairs, K = 3, random picks, a tiny
# reward model: it checks the plumbing, not the result.
# OPRL is the command to run (default: oprl).
set -euo pipefail

oprl=${OPRL:-oprl}
OUT=crowd-out; ENVN=maze2d-medium; STEPS=200000; N=60; K=3; ACQ=ensem-dis; THINK=0
SNIPPETS=400; PAIRS=5000; FIT=()
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) ENVN=maze2d-umaze; STEPS=3000; N=4; ACQ=random; SNIPPETS=24; PAIRS=80
             FIT=(--members 3 --hidden 32,32 --epochs 3 --lr 1e-3); shift ;;
    --out) OUT=$2; shift 2 ;;
    --env) ENVN=$2; shift 2 ;;
    --steps) STEPS=$2; shift 2 ;;
    -n) N=$2; shift 2 ;;
    --per-pair) K=$2; shift 2 ;;
    --acq) ACQ=$2; shift 2 ;;
    --think-s) THINK=$2; shift 2 ;;
    -h|--help) sed -n '2,24p' "$0" >&2; exit 0 ;;
    *) echo "crowd.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
mkdir -p "$OUT"
say() { printf '== %s\n' "$*" >&2; }

say "1. data and pool ($ENVN, $STEPS steps)"
data=$($oprl collect "$ENVN" --steps "$STEPS" --seed 0 -o "$OUT/data" --force)
pool=$($oprl pool "$data" --snippets "$SNIPPETS" --pairs "$PAIRS" --seed 0 -o "$OUT/pool.h5" \
  --force)

say "2. the server: $N pairs chosen live by $ACQ, each asked of $K annotators"
rm -f "$OUT/crowd.h5" "$OUT/crowd.h5.live.json"
$oprl label --serve --active "$pool" --acq "$ACQ" -n "$N" --per-pair "$K" --port 0 \
  -o "$OUT/crowd.h5" >"$OUT/server.out" 2>"$OUT/server.err" &
server=$!
trap 'kill "$server" 2>/dev/null || true' EXIT
url=""
for _ in $(seq 1 600); do
  url=$(sed -n 's/^url: \(http[^ ]*\).*/\1/p' "$OUT/server.err" | head -1)
  [ -n "$url" ] && break
  kill -0 "$server" 2>/dev/null || { cat "$OUT/server.err" >&2; exit 1; }
  sleep 0.1
done
[ -n "$url" ] || { echo "crowd.sh: the server printed no url" >&2; exit 1; }
say "   serving at $url"

say "3. five simulated annotators, Boltzmann beta 1, mistakes 0 to 0.4"
pids=()
i=0
for m in 0 0.1 0.2 0.3 0.4; do
  name="ann-$i"
  $oprl label --oracle --remote "$url" --annotator "$name" --beta 1 --mistake "$m" \
    --seed "$i" --think-s "$THINK" >"$OUT/$name.out" 2>"$OUT/$name.err" &
  pids+=($!)
  i=$((i + 1))
done
for p in "${pids[@]}"; do wait "$p"; done
wait "$server"
trap - EXIT
labels=$(cat "$OUT/server.out")
[ -n "$labels" ] || { cat "$OUT/server.err" >&2; exit 1; }
say "   $labels"

say "4. agreement"
$oprl info "$labels" >&2

say "5. majority merge (oprl labels merge) and a reward from it"
merged=$($oprl labels merge "$labels" --rule majority -o "$OUT/merged.h5" --force)
$oprl fit-reward "$merged" --pool "$pool" --seed 0 "${FIT[@]}" -o "$OUT/reward.h5" --force
