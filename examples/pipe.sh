#!/usr/bin/env bash
# The reward-learning pipeline in one line: every command prints the path of what it wrote,
# and the next one reads its input path from stdin.
#
#   examples/pipe.sh DATASET [FIT-REWARD OPTIONS]     (prints the reward model's path)
#
# pool: snippets and candidate pairs of DATASET (written beside it);
# query: 5 pairs (random: the first round has no labels to score with);
# label: a rational simulated teacher answers from the dataset's rewards;
# fit-reward: a 7-member Bradley-Terry ensemble on those labels.
set -euo pipefail
data=${1:?usage: $0 DATASET [FIT-REWARD OPTIONS]}
shift
oprl=${OPRL:-oprl}

$oprl pool "$data" | $oprl query --acq random -n 5 | $oprl label --oracle | $oprl fit-reward "$@"
