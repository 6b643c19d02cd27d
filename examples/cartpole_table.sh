#!/usr/bin/env bash
# The paper's open-ended CartPole table: in how many of 200 steps a behaviour is shown, in the
# random data vs by a policy trained offline on a reward learnt from simulated preferences.
#
#   examples/cartpole_table.sh [--quick] [--out DIR] [--seeds N] [--rounds R] [--initial K]
#                              [--algo awr|iql] [--iterations I] [--iql-steps S]
#                              [--episodes E] [--tasks "balance windmill-cw"] [--wrap "balance"]
#
# For each task T of balance, windmill-cw, windmill-ccw (the task rewards cartpole-T, see
# `oprl eval --help`) and each seed s = 0..N-1, on the dataset `oprl collect cartpole-free`
# (theta as integrated) or, for the tasks named by --wrap (default: balance),
# `oprl collect cartpole-free-wrapped` (the same trajectories, theta wrapped to [-pi, pi)):
#   oprl learn-reward   K random + R active (ensem-dis) queries answered by --task cartpole-T
#   oprl relabel        the dataset with the learnt reward
#   oprl train-policy   seed s, balance: IQL, S gradient steps (--hidden 64,64, expectile
#                       0.9); the windmills: AWR, I iterations (--algo awr|iql: one for all)
# then `oprl eval POLICIES --task cartpole-T` (E episodes per policy, evaluation seed 0) gives
# the policy column (mean over the N policies, SE over them) and `oprl info DATA --task
# cartpole-T` the data column (the same count over the dataset's 1,000 trajectories). The
# table also shows cartpole-alive's data count (CartPole-v1's own 12-degree test), which is
# what matches the paper's 23.07 (see `oprl eval --help` and RESULTS.md), counted on the
# raw-angle data.
#
# Why balance uses the wrapped angle: half of the random data's balanced steps come after the
# pole has swung round (raw |theta| near 2 pi, 4 pi, ...). Fed the raw angle, a reward network
# learnt from 30 preferences ranked snippets by |x| and |theta_dot| (what early, still-balanced
# snippets also show) instead of by the angle, and AWR on it spun the pole and balanced less
# than the random data (RESULTS.md section 3). The windmill tasks depend on the sign of
# theta_dot only and reach 200 of 200 steps on the raw-angle data; --wrap "" gives the old
# table, --wrap "balance windmill-cw windmill-ccw" every task on the wrapped data.
#
# Why balance uses IQL: AWR improves on the behaviour policy by one step (advantages of the
# data's own random policy), and even on the TRUE balance indicator it stops at 65-80 steps
# (20 or 100 iterations); IQL (expectile 0.9, close to max-Q dynamic programming) reaches
# 180.8 steps on the true indicator after 5,000 steps and, on the learnt rewards, 122-180
# after 15,000 (58-90 after 5,000: the learnt reward's values take longer to propagate). The
# windmills' rewards are met by AWR already; 50 iterations instead of 20 removed the spread
# between seeds (RESULTS.md section 3).
#
# Paper (steps of 200, data vs OPRL): balance 23.07 vs 111.35, windmill CW 71.39 vs 128.20,
# CCW 72.12 vs 190.37.
#
# Sizes: default = 1,000 random trajectories of 200 steps (the paper's data), 5 + 25 queries,
# IQL 15,000 steps (balance), AWR 50 iterations (windmills), 10 evaluation episodes, 3 seeds.
# --quick: balance only (wrapped data, IQL 50 steps; --tasks windmill-cw: one short AWR
# iteration on the raw data), 20 trajectories, 3 + 1 queries on a tiny pool and model, 2
# episodes, 1 seed (checks the chain, not the science). Reruns skip the steps whose outputs
# exist (a policy file is named after its algorithm and length: DIR/TASK/seedS/policy-iql15000.h5
# for IQL 15,000 steps). Progress goes to stderr; the table's path (DIR/table.md, with
# DIR/table.json beside it) to stdout.
set -euo pipefail

out=examples-out/cartpole_table
seeds=3 rounds=25 initial=5 episodes=10 quick=0 algo="" iterations="" iql_steps=""
tasks="" wrap=balance
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) quick=1 ;;
    --out) out=$2; shift ;;
    --seeds) seeds=$2; shift ;;
    --rounds) rounds=$2; shift ;;
    --initial) initial=$2; shift ;;
    --algo) algo=$2; shift ;;
    --iterations) iterations=$2; shift ;;
    --iql-steps) iql_steps=$2; shift ;;
    --episodes) episodes=$2; shift ;;
    --tasks) tasks=$2; shift ;;
    --wrap) wrap=$2; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ {sub(/^# ?/, ""); print; next} NR > 1 {exit}' "$0"; exit 0 ;;
    *) echo "cartpole_table.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
case "$algo" in
  ""|awr|iql) ;;
  *) echo "cartpole_table.sh: --algo $algo: not awr or iql (see --help)" >&2; exit 2 ;;
esac
for v in "--iterations $iterations" "--iql-steps $iql_steps"; do
  if ! [[ "$v" =~ ^--[a-z-]+\ ([1-9][0-9]*)?$ ]]; then
    echo "cartpole_table.sh: $v: not a positive whole number (see --help)" >&2; exit 2
  fi
done
steps=200000
learn_opts=()
if [ "$quick" = 1 ]; then
  steps=4000 seeds=1 rounds=1 initial=3 episodes=2 tasks=${tasks:-balance}
  learn_opts=(--members 2 --hidden 32,16 --snippets 40 --pairs 200 --heldout 40)
fi
tasks=${tasks:-balance windmill-cw windmill-ccw}
# a task's algorithm: --algo, else IQL for balance and AWR for the windmills; its length:
# AWR --iterations (default 50; --quick 1 short one), IQL --iql-steps (default 15,000; --quick 50)
task_algo() {
  if [ -n "$algo" ]; then echo "$algo"; else case "$1" in balance) echo iql ;; *) echo awr ;; esac; fi
}
if [ "$quick" = 1 ]; then : "${iterations:=1}" "${iql_steps:=50}"; fi
: "${iterations:=50}" "${iql_steps:=15000}"
algo_length() { case "$1" in awr) echo "$iterations" ;; iql) echo "$iql_steps" ;; esac; }
train_args() {  # ALGO LENGTH -> the train-policy options
  case "$1" in
    awr) echo "--algo awr --iterations $2"
         if [ "$quick" = 1 ]; then echo "--set actor_steps=20 --set critic_steps=10"; fi ;;
    iql) echo "--algo iql --steps $2 --hidden 64,64 --set expectile=0.9" ;;
  esac
}
unit_of() { case "$1" in awr) echo iterations ;; iql) echo steps ;; esac; }
say() { printf '== %s\n' "$*" >&2; }
mkdir -p "$out"

wrapped() { case " $wrap " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }
raw_data=$out/cartpole.h5 wrapped_data=$out/cartpole-wrapped.h5
need_wrapped=0
for t in $tasks; do if wrapped "$t"; then need_wrapped=1; fi; done
if [ ! -e "$raw_data" ]; then  # always: the alive count is taken on the raw angle
  say "collect cartpole-free ($steps steps)"
  oprl collect cartpole-free --steps "$steps" --seed 0 -o "$raw_data" >/dev/null
fi
if [ "$need_wrapped" = 1 ] && [ ! -e "$wrapped_data" ]; then
  say "collect cartpole-free-wrapped ($steps steps, the same trajectories)"
  oprl collect cartpole-free-wrapped --steps "$steps" --seed 0 -o "$wrapped_data" >/dev/null
fi

for t in $tasks; do
  task=cartpole-$t
  if wrapped "$t"; then data=$wrapped_data dir=$out/$t-wrapped; else data=$raw_data dir=$out/$t; fi
  a=$(task_algo "$t"); len=$(algo_length "$a"); run=$a$len
  read -r -a targs <<<"$(train_args "$a" "$len" | tr '\n' ' ')"
  policies=()
  for s in $(seq 0 $((seeds - 1))); do
    d=$dir/seed$s
    mkdir -p "$d"
    if [ ! -e "$d/learn/reward.h5" ]; then
      say "$t seed $s: learn-reward ($initial + $rounds queries, teacher --task $task)"
      oprl learn-reward "$data" --task "$task" --acq ensem-dis --initial "$initial" \
        --rounds "$rounds" --seed "$s" "${learn_opts[@]}" -o "$d/learn" --force >/dev/null
    fi
    if [ ! -e "$d/relabeled.h5" ]; then
      oprl relabel "$data" --reward "$d/learn/reward.h5" -o "$d/relabeled.h5" >/dev/null
    fi
    if [ ! -e "$d/policy-$run.h5" ]; then
      say "$t seed $s: train-policy $a ($len $(unit_of "$a"))"
      oprl train-policy "$d/relabeled.h5" "${targs[@]}" --seed "$s" -o "$d/policy-$run.h5" \
        >/dev/null
    fi
    policies+=("$d/policy-$run.h5")
  done
  ev=$dir/eval-${seeds}seeds-${episodes}ep-$run  # redone when a count or the algorithm changes
  if [ ! -e "$ev.json" ]; then
    say "$t: eval ${#policies[@]} policies, $episodes episodes each (--task $task)"
    oprl eval "${policies[@]}" --task "$task" --episodes "$episodes" --seeds 0 \
      -o "$ev.h5" --force --json > "$ev.json.tmp" 2>/dev/null
    mv "$ev.json.tmp" "$ev.json"
  fi
  if [ ! -e "$dir/data.json" ]; then
    oprl info "$data" --task "$task" --json > "$dir/data.json.tmp" 2>/dev/null
    mv "$dir/data.json.tmp" "$dir/data.json"
  fi
done
if [ ! -e "$out/alive-data.json" ]; then
  oprl info "$raw_data" --task cartpole-alive --json > "$out/alive-data.json.tmp" 2>/dev/null
  mv "$out/alive-data.json.tmp" "$out/alive-data.json"
fi

# ---- the table (jq: no Python) ----
paper() {
  case "$1" in
    balance) echo "23.07 111.35" ;; windmill-cw) echo "71.39 128.20" ;;
    windmill-ccw) echo "72.12 190.37" ;; *) echo "- -" ;;
  esac
}
rows=()
for t in $tasks; do
  read -r pd pp <<<"$(paper "$t")"
  if wrapped "$t"; then dir=$out/$t-wrapped ds=cartpole-free-wrapped; else dir=$out/$t ds=cartpole-free; fi
  a=$(task_algo "$t"); len=$(algo_length "$a")
  rows+=("$(jq -n --arg task "$t" --arg ds "$ds" --argjson pd "\"$pd\"" --argjson pp "\"$pp\"" \
    --arg algo "$a" --argjson len "$len" --arg unit "$(unit_of "$a")" \
    --slurpfile data "$dir/data.json" --slurpfile ev "$dir/eval-${seeds}seeds-${episodes}ep-$a$len.json" '
    ($data[0].task_metrics.behaviour.steps) as $d | ($ev[0].summary.behaviour.steps) as $p |
    {task: $task, dataset: $ds, algo: $algo, length: $len, length_unit: $unit,
     data_steps: $d.mean, data_se: $d.se, data_episodes:
     $data[0].task_metrics.episodes, policy_steps: $p.mean, policy_se: $p.se,
     policy_units: $p.units, policy_episodes: $ev[0].summary.episodes_per_unit,
     paper_data: $pd, paper_policy: $pp}')")
done
alive=$(jq '.task_metrics.behaviour.steps' "$out/alive-data.json")
printf '%s\n' "${rows[@]}" | jq -s --argjson alive "$alive" --argjson seeds "$seeds" \
  --argjson rounds "$rounds" --argjson initial "$initial" \
  --argjson steps "$steps" --arg wrap "$wrap" \
  '{rows: ., alive_data: $alive, sizes: {dataset_steps: $steps, seeds: $seeds,
    queries: ($initial + $rounds), initial: $initial, rounds: $rounds, acquisition: "ensem-dis",
    wrapped_tasks: ($wrap | split(" ") | map(select(. != "")))}}' \
  > "$out/table.json.tmp"
mv "$out/table.json.tmp" "$out/table.json"
{
  echo "# Open-ended CartPole: steps of 200 showing the behaviour"
  echo
  jq -r '.sizes | "Data: \(.dataset_steps / 200) random trajectories of 200 steps. Policy: " +
    "offline RL (column `offline RL`) on a reward from \(.queries) simulated preferences " +
    "(\(.initial) random + \(.rounds) \(.acquisition)), \(.seeds) seed(s); mean ± SE over " +
    "seeds (data: over trajectories)."' "$out/table.json"
  echo
  echo "| task | data | policy | offline RL | paper data | paper policy |"
  echo "|---|---|---|---|---|---|"
  jq -r 'def pm(m; s): if s == null then "\(m * 100 | round / 100)"
           else "\(m * 100 | round / 100) ± \(s * 100 | round / 100)" end;
    .rows[] | "| \(.task)\(if .dataset == "cartpole-free-wrapped" then " (wrapped theta)"
      else "" end) | \(pm(.data_steps; .data_se)) | \(pm(.policy_steps; .policy_se)) " +
    "| \(.algo) \(.length) \(.length_unit) | \(.paper_data) | \(.paper_policy) |"' "$out/table.json"
  jq -r '.alive_data | "| alive (CartPole-v1 test, data only) | \(.mean * 100 | round / 100) " +
    "± \(.se * 100 | round / 100) | | | 23.07 (balance) | |"' "$out/table.json"
} > "$out/table.md.tmp"
mv "$out/table.md.tmp" "$out/table.md"
say "table: $out/table.md"
echo "$out/table.md"
