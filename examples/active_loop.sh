#!/usr/bin/env bash
# The active reward-learning loop of `oprl learn-reward`, written with the separate commands.
#
#   examples/active_loop.sh DATASET [ACQ] [ROUNDS] [SEED] [DIR]
#
# 5 random initial pairs, a 5-epoch fit, then ROUNDS rounds of: one query chosen by ACQ with the
# current model, a rational simulated teacher's answer, a 1-epoch warm-started refit (the
# paper's schedule). With the same seeds (SEED for the pool, SEED+r in round r) it writes the
# same queries, labels and reward model as
#
#   oprl learn-reward DATASET --acq ACQ --rounds ROUNDS --seed SEED -o DIR
#
# Extra pool options (e.g. for a small dataset) go in POOL_OPTS, extra fit-reward options (the
# same ones to learn-reward) in FIT_OPTS:
#   POOL_OPTS="--snippets 100 --pairs 1000" FIT_OPTS="--members 3" \
#       examples/active_loop.sh data.h5 ensem-dis 3
set -euo pipefail

data=${1:?usage: $0 DATASET [ACQ] [ROUNDS] [SEED] [DIR]}
acq=${2:-ensem-dis}
rounds=${3:-10}
seed=${4:-0}
dir=${5:-active-$acq-seed$seed}
oprl=${OPRL:-oprl}
# one Adam step per labelled pair, as learn-reward does
# shellcheck disable=SC2206
fit_opts=(--batch-size 1 ${FIT_OPTS:-})

mkdir -p "$dir"
# shellcheck disable=SC2086
pool=$($oprl pool "$data" --seed "$seed" ${POOL_OPTS:-} -o "$dir/pool.h5" --force)

# round 0: random initial pairs (query says so on stderr: there are no labels yet)
q=$($oprl query "$pool" --acq "$acq" -n 5 --seed "$seed" -o "$dir/queries-00.h5" --force)
labels=$($oprl label --oracle "$q" -o "$dir/labels.h5" --force --seed "$seed")
reward=$($oprl fit-reward "$labels" "${fit_opts[@]}" --epochs 5 --seed "$seed" --pool "$pool" \
         -o "$dir/reward.h5" --force)

for r in $(seq 1 "$rounds"); do
    s=$((seed + r))
    q=$($oprl query "$pool" --model "$reward" --labels "$labels" --acq "$acq" -n 1 --seed "$s" \
        -o "$dir/queries-$(printf %02d "$r").h5" --force)
    $oprl label --oracle "$q" -o "$labels" --seed "$s" > /dev/null        # appends
    $oprl fit-reward "$labels" --init "$reward" "${fit_opts[@]}" --epochs 1 --seed "$s" \
        --pool "$pool" -o "$reward" --force > /dev/null
done
echo "$reward"
