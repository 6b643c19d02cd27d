#!/usr/bin/env bash
# Usage: benchmarks/demo_ties.sh random|soft|first OUT_DIR   (writes OUT_DIR/ties.txt: round,
# tie-break, top score, pairs at the top, pairs left after the tie-break, scored pairs)
# examples/demo.sh's steps 1-3 (the same commands and seeds) with an explicit --tie-break on
# every `oprl query`, recording each round's ties from `oprl info --json`.
set -euo pipefail
TB=$1; OUT=$2; SEED=0
mkdir -p "$OUT"
data=$(oprl collect maze2d-umaze --steps 60000 --seed "$SEED" -o "$OUT/umaze" --force)
model=$(oprl pool "$data" --snippets 400 --pairs 5000 --seed "$SEED" -o "$OUT/pool.h5" --force \
  | oprl query --acq random -n 5 --seed "$SEED" -o "$OUT/queries-0.h5" --force \
  | oprl label --oracle -o "$OUT/labels.h5" --force \
  | oprl fit-reward --pool "$OUT/pool.h5" --seed "$SEED" -o "$OUT/reward-0.h5" --force)
for r in $(seq 1 10); do
  oprl query "$OUT/pool.h5" --model "$model" --labels "$OUT/labels.h5" --acq ensem-dis -n 1 \
      --seed "$r" --tie-break "$TB" -o "$OUT/queries-$r.h5" --force \
    | oprl label --oracle -o "$OUT/labels.h5" >/dev/null
  model=$(oprl fit-reward "$OUT/labels.h5" --init "$model" --epochs 1 --pool "$OUT/pool.h5" \
      --seed "$r" -o "$OUT/reward-$r.h5" --force --json | python -c "import json,sys; d=json.loads(sys.stdin.read()); print(d['output'])" 2>/dev/null || true)
  [ -n "$model" ] || model="$OUT/reward-$r.h5"
  oprl info "$OUT/queries-$r.h5" --json | python -c "
import json,sys; d=json.load(sys.stdin); s=d['search']
print($r, s['tie_break'], s['top_score'], s['top_ties'], s['top_ties_after'], s['scored'])" >> "$OUT/ties.txt"
done
oprl info "$model" --json > "$OUT/final-model.json"
