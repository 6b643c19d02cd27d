#!/usr/bin/env bash
# Sample pair GIFs (and static PNG summaries) for every task oprl can render.
#
#   bash examples/gifs/make_samples.sh [OUT_DIR]     # default: examples/gifs
#
# For each task: a small dataset (oprl collect), a pool, one random query, then
# `oprl render --png`. Each GIF shows snippet A (left) and B (right) in step.
# Needs MUJOCO_GL=egl (the default oprl sets) for the MuJoCo tasks.
set -euo pipefail
out="${1:-$(dirname "$0")}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$out"
run() { "$@" >/dev/null 2>"$work/err" || { cat "$work/err" >&2; exit 1; }; }
#        task                 steps  snippet length  panel size
for spec in "maze2d-umaze       20000  50  200" \
            "maze2d-medium      20000  50  200" \
            "cartpole-free       2000  50  200" \
            "halfcheetah-random  3000  30  144" \
            "hopper-random       3000  15  144"; do
  read -r task steps length size <<<"$spec"
  run oprl collect "$task" --steps "$steps" --format hdf5 -o "$work/$task.h5"
  run oprl pool "$work/$task.h5" --length "$length" --snippets 8 --pairs 8 --heldout 1 \
    -o "$work/$task.pool.h5"
  run oprl query "$work/$task.pool.h5" --acq random -n 1 --seed 3 -o "$work/$task.q.h5"
  run oprl render "$work/$task.q.h5" -o "$work/gifs-$task" --png --size "$size" --fps 12
  cp "$work/gifs-$task"/*.gif "$out/$task.gif"
  cp "$work/gifs-$task"/*.png "$out/$task.png"
  echo "$out/$task.gif"
done
