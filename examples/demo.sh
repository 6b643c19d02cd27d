#!/usr/bin/env bash
# The demo pipeline on a small built-in default: a 60k-step U-maze dataset, a reward learnt from
# 15 simulated preference answers, an AWR policy trained offline on the learnt reward, and its
# evaluation. Run it with `make demo` (which sets up .venv first). About 3-7 minutes on 2 cores.
set -euo pipefail
OUT=${OUT:-demo-out}
SEED=${SEED:-0}
mkdir -p "$OUT"
say() { printf '\n\033[1m== %s\033[0m\n' "$*" >&2; }

say "1. collect a small D4RL-equivalent maze2d-umaze dataset (no download)"
data=$(oprl collect maze2d-umaze --steps 60000 --seed "$SEED" -o "$OUT/umaze" --force)
oprl info "$data" >/dev/null

say "2. one active round as a pipeline: pool -> random initial queries -> oracle -> fit-reward"
model=$(oprl pool "$data" --snippets 400 --pairs 5000 --seed "$SEED" -o "$OUT/pool.h5" --force \
  | oprl query --acq random -n 5 --seed "$SEED" -o "$OUT/queries-0.h5" --force \
  | oprl label --oracle -o "$OUT/labels.h5" --force \
  | oprl fit-reward --pool "$OUT/pool.h5" --seed "$SEED" -o "$OUT/reward-0.h5" --force)

say "3. ten more active rounds (ensemble disagreement), each refitting the reward"
for r in $(seq 1 10); do
  oprl query "$OUT/pool.h5" --model "$model" --labels "$OUT/labels.h5" --acq ensem-dis -n 1 \
      --seed "$r" -o "$OUT/queries-$r.h5" --force \
    | oprl label --oracle -o "$OUT/labels.h5" >/dev/null
  model=$(oprl fit-reward "$OUT/labels.h5" --init "$model" --epochs 1 --pool "$OUT/pool.h5" \
      --seed "$r" -o "$OUT/reward-$r.h5" --force)
done

say "4. render the last query as a side-by-side GIF"
oprl render "$OUT/queries-10.h5" -o "$OUT/gifs" --png --force >/dev/null

say "5. relabel the dataset with the learnt reward and train AWR offline"
relabeled=$(oprl relabel "$data" --reward "$model" -o "$OUT/umaze-learned" --force)
policy=$(oprl train-policy "$relabeled" --algo awr --iterations 20 --seed "$SEED" \
  -o "$OUT/policy.h5" --force)

say "6. evaluate in the maze's evaluation environment (ground-truth reward)"
oprl eval "$policy" --episodes 5 --seeds 0 -o "$OUT/eval.h5" --force --json
say "done: files in $OUT/"
