#!/usr/bin/env bash
# The paper's reward-degradation table (its Table 1): offline RL trained on the ground-truth
# reward (GT), on the dataset's average reward everywhere (Avg) and on zero reward (Zero),
# beside a uniform random policy, with the degradation %
#   max(GT - max(Avg, Zero, Random), 0) / (GT - min(Avg, Zero, Random)) x 100.
# A high value means the trivial rewards do much worse than the true one, so the dataset can
# tell good reward learning from bad. AWR as in the paper, and IQL beside it.
#
#   examples/degradation_table.sh [--quick] [--out DIR] [--seeds N] [--datasets LIST]
#                                 [--algos LIST] [--steps N] [--iterations N] [--iql-steps N]
#                                 [--eval-episodes N] [--workers N] [--preset NAME]
#
# Per dataset: oprl collect; per algorithm: oprl degradation (3 x SEEDS trainings); then
# oprl table. Size knobs (default = the paper's size, 3 seeds):
#   --seeds N          training seeds per reward (3)
#   --datasets LIST    comma-separated (maze2d-umaze,maze2d-medium,halfcheetah-random,hopper-random)
#   --algos LIST       comma-separated (awr,iql)
#   --steps N          steps collected per dataset (default: each dataset's, 1,000,000)
#   --iterations N     AWR iterations (default: 400, halfcheetah 1,000: the paper's)
#   --iql-steps N      IQL gradient steps (default: its default length, 100,000)
#   --eval-episodes N  evaluation episodes per policy (10)
#   --workers N        parallel trainings (default: oprl degradation's, one per core)
#   --preset NAME      passed to oprl degradation (e.g. paper)
#   DEG_OPTS, AWR_OPTS (env): more options for every oprl degradation / for the AWR ones
#                      (e.g. AWR_OPTS="--set recent_transitions=50000")
#   --quick            a tiny size for the test suite: maze2d-umaze 3,000 steps, 1 seed,
#                      2 short AWR iterations, 50 IQL steps
#
# Outputs under --out (default examples-out/degradation_table); a dataset or result that exists
# is reused (oprl degradation also reuses the finished trainings in its work folder). Progress
# goes to stderr; the path of the tables (DIR/tables/tables.md) to stdout.
set -euo pipefail

out=examples-out/degradation_table
seeds=3
datasets=maze2d-umaze,maze2d-medium,halfcheetah-random,hopper-random
algos=awr,iql
steps=""
iterations=""
iql_steps=""
episodes=10
workers=""
preset=""
quick=0
deg_opts=${DEG_OPTS:-}
awr_opts=${AWR_OPTS:-}

die() { printf 'degradation_table.sh: %s\n' "$*" >&2; exit 2; }
need() { [[ $# -ge 2 && -n $2 ]] || die "$1 needs a value"; }
while [[ $# -gt 0 ]]; do
  case $1 in
    --quick) quick=1; shift ;;
    --out) need "$@"; out=$2; shift 2 ;;
    --seeds) need "$@"; seeds=$2; shift 2 ;;
    --datasets) need "$@"; datasets=$2; shift 2 ;;
    --algos) need "$@"; algos=$2; shift 2 ;;
    --steps) need "$@"; steps=$2; shift 2 ;;
    --iterations) need "$@"; iterations=$2; shift 2 ;;
    --iql-steps) need "$@"; iql_steps=$2; shift 2 ;;
    --eval-episodes) need "$@"; episodes=$2; shift 2 ;;
    --workers) need "$@"; workers=$2; shift 2 ;;
    --preset) need "$@"; preset=$2; shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' >&2; exit 0 ;;
    *) die "unknown option '$1' (see --help)" ;;
  esac
done
if [[ $quick == 1 ]]; then
  seeds=1; datasets=maze2d-umaze; steps=${steps:-3000}; iterations=${iterations:-2}
  iql_steps=${iql_steps:-50}; episodes=2; workers=${workers:-1}
  awr_opts="--set actor_steps=20 --set critic_steps=10 $awr_opts"
fi
for v in seeds episodes; do
  [[ ${!v} =~ ^[1-9][0-9]*$ ]] || die "--${v/episodes/eval-episodes} must be a positive integer"
done
for v in steps iterations iql_steps workers; do
  [[ -z ${!v} || ${!v} =~ ^[1-9][0-9]*$ ]] || die "--${v//_/-} must be a positive integer"
done

say() { printf '\033[1m== %s\033[0m\n' "$*" >&2; }
mkdir -p "$out"
sizes="steps=${steps:-default} iterations=${iterations:-default} iql_steps=${iql_steps:-default}"
sizes+=" episodes=$episodes seeds=$seeds preset=${preset:-none} deg_opts=$deg_opts"
sizes+=" awr_opts=$awr_opts"
if [[ -f $out/sizes.txt ]]; then
  [[ $(cat "$out/sizes.txt") == "$sizes" ]] || die "$out was made with other sizes \
($(cat "$out/sizes.txt")); use another --out or remove it"
else
  printf '%s\n' "$sizes" > "$out/sizes.txt"
fi

IFS=, read -r -a ds_list <<< "$datasets"
IFS=, read -r -a algo_list <<< "$algos"
# shellcheck disable=SC2206
extra=($deg_opts)
# shellcheck disable=SC2206
awr_extra=($awr_opts)
[[ -n $preset ]] && extra+=(--preset "$preset")
[[ -n $workers ]] && extra+=(--workers "$workers")

results=()
for ds in "${ds_list[@]}"; do
  data=$out/data/$ds.h5
  if [[ -e $data ]]; then
    say "have $data"
  else
    say "$ds: collect ${steps:-its default number of} steps"
    oprl collect "$ds" ${steps:+--steps "$steps"} --seed 0 -o "$data" > /dev/null
  fi
  for algo in "${algo_list[@]}"; do
    case $algo in
      awr) it=${iterations:-$(case $ds in halfcheetah-*) echo 1000 ;; *) echo 400 ;; esac)}
           len=(--iterations "$it" "${awr_extra[@]}") ;;
      *) len=(); [[ -n $iql_steps ]] && len=(--steps "$iql_steps") ;;
    esac
    res=$out/$ds/$algo.degradation.json
    if [[ -e $res ]]; then
      say "have $res"
    else
      say "$ds: $algo on the GT, Avg and Zero rewards, $seeds seeds each"
      oprl degradation "$data" --algo "$algo" --seeds "$seeds" "${len[@]}" \
        --eval-episodes "$episodes" "${extra[@]}" -o "$res" > /dev/null
    fi
    results+=("$res")
  done
done

say "the table"
oprl table "${results[@]}" -o "$out/tables" --force
