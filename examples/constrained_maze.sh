#!/usr/bin/env bash
# The constrained medium maze: reach the goal but keep out of the middle region (the paper's
# constrained goal navigation). A reward learnt from simulated preferences of a teacher who
# answers by the task medium-constrained (goal reward minus 1 inside -1 <= x <= 1, 0 <= y <= 1;
# see `oprl eval --help`) against the dataset's own goal reward (maze-dense, the GT policy).
#
#   examples/constrained_maze.sh [--quick] [--out DIR] [--seeds N] [--steps S] [--rounds R]
#                                [--initial K] [--iterations I] [--episodes E]
#
# For each seed s = 0..N-1:
#   oprl learn-reward   K random + R active (ensem-dis) queries, teacher --task medium-constrained
#   oprl relabel        the dataset with the learnt reward
#   oprl train-policy   AWR, I iterations, seed s: on the learnt reward ("constrained") and on
#                       the dataset's own maze-dense reward ("GT"), at the same budget
# then `oprl eval --task medium-constrained` (E episodes per policy, evaluation seed 0) of both
# kinds: success rate (came within 0.5 of the goal), share of steps inside the region, task
# return; `oprl info DATA --task medium-constrained` gives the same for the data's own episodes;
# and `oprl reward-map` draws, for seed 0, the learnt reward beside the true task reward with
# 3 rollouts of each policy (DIR/reward-map-seed0.png).
#
# Sizes: default = 1M-step maze2d-medium data, 5 + 10 queries (the paper's medium schedule),
# AWR 100 iterations, 20 evaluation episodes, 3 seeds. --quick: 3,000 steps, 3 + 1 queries on
# a tiny pool and model, one short AWR iteration, 2 episodes of 60 steps, 1 seed (checks the
# chain, not the science). Reruns skip the steps whose outputs exist. Progress goes to stderr;
# the table's path (DIR/table.md, DIR/table.json beside it) to stdout.
set -euo pipefail

out=examples-out/constrained_maze
seeds=3 steps=1000000 rounds=10 initial=5 iterations=100 episodes=20 quick=0
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) quick=1 ;;
    --out) out=$2; shift ;;
    --seeds) seeds=$2; shift ;;
    --steps) steps=$2; shift ;;
    --rounds) rounds=$2; shift ;;
    --initial) initial=$2; shift ;;
    --iterations) iterations=$2; shift ;;
    --episodes) episodes=$2; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ {sub(/^# ?/, ""); print; next} NR > 1 {exit}' "$0"; exit 0 ;;
    *) echo "constrained_maze.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
learn_opts=() train_opts=() eval_opts=()
if [ "$quick" = 1 ]; then
  steps=3000 seeds=1 rounds=1 initial=3 iterations=1 episodes=2
  learn_opts=(--members 2 --hidden 32,16 --snippets 40 --pairs 200 --heldout 40)
  train_opts=(--set actor_steps=20 --set critic_steps=10)
  eval_opts=(--max-steps 60)
fi
task=medium-constrained
say() { printf '== %s\n' "$*" >&2; }
mkdir -p "$out"

data=$out/medium.h5
if [ ! -e "$data" ]; then
  say "collect maze2d-medium ($steps steps)"
  oprl collect maze2d-medium --steps "$steps" --seed 0 -o "$data" >/dev/null
fi

learned=() gt=()
for s in $(seq 0 $((seeds - 1))); do
  d=$out/seed$s
  mkdir -p "$d"
  if [ ! -e "$d/learn/reward.h5" ]; then
    say "seed $s: learn-reward ($initial + $rounds queries, teacher --task $task)"
    oprl learn-reward "$data" --task "$task" --acq ensem-dis --initial "$initial" \
      --rounds "$rounds" --seed "$s" "${learn_opts[@]}" -o "$d/learn" --force >/dev/null
  fi
  if [ ! -e "$d/relabeled.h5" ]; then
    oprl relabel "$data" --reward "$d/learn/reward.h5" -o "$d/relabeled.h5" >/dev/null
  fi
  if [ ! -e "$d/constrained.policy.h5" ]; then
    say "seed $s: train-policy awr on the learnt reward ($iterations iterations)"
    oprl train-policy "$d/relabeled.h5" --algo awr --iterations "$iterations" --seed "$s" \
      "${train_opts[@]}" -o "$d/constrained.policy.h5" >/dev/null
  fi
  if [ ! -e "$d/gt.policy.h5" ]; then
    say "seed $s: train-policy awr on the GT reward maze-dense ($iterations iterations)"
    oprl train-policy "$data" --algo awr --iterations "$iterations" --seed "$s" \
      "${train_opts[@]}" -o "$d/gt.policy.h5" >/dev/null
  fi
  learned+=("$d/constrained.policy.h5")
  gt+=("$d/gt.policy.h5")
done

ev=$out/eval-${seeds}seeds-${episodes}ep  # redone when the seeds or episodes change
if [ ! -e "$ev.json" ]; then
  say "eval ${#learned[@]} constrained + ${#gt[@]} GT policies, $episodes episodes each" \
    "(--task $task)"
  oprl eval "${learned[@]}" "${gt[@]}" --task "$task" --episodes "$episodes" --seeds 0 \
    "${eval_opts[@]}" -o "$ev.h5" --force --json > "$ev.json.tmp" 2>/dev/null
  mv "$ev.json.tmp" "$ev.json"
fi
if [ ! -e "$out/data.json" ]; then
  oprl info "$data" --task "$task" --json > "$out/data.json.tmp" 2>/dev/null
  mv "$out/data.json.tmp" "$out/data.json"
fi
map=$out/reward-map-seed0.png
if [ ! -e "$map" ]; then
  say "reward-map: learnt vs true reward, 3 rollouts of each seed-0 policy"
  oprl reward-map "$data" --model "$out/seed0/learn/reward.h5" --task "$task" \
    --policy "${learned[0]}" --policy "${gt[0]}" --episodes 3 "${eval_opts[@]}" \
    -o "$map" --force --json > "$out/reward-map-seed0.json.tmp" 2>/dev/null
  mv "$out/reward-map-seed0.json.tmp" "$out/reward-map-seed0.json"
fi

# ---- the table (jq: no Python) ----
# units 0..N-1 of the report are the constrained policies, N..2N-1 the GT ones
jq -n --slurpfile ev "$ev.json" --slurpfile data "$out/data.json" --argjson seeds "$seeds" \
  --argjson steps "$steps" --argjson rounds "$rounds" --argjson initial "$initial" \
  --argjson iterations "$iterations" '
  def ms($v): ($v | length) as $n | ($v | add / $n) as $m |
    {mean: $m, se: (if $n > 1 then ((($v | map((. - $m) * (. - $m)) | add) / ($n - 1)) /
                                    $n | sqrt) else null end)};
  def part($x; $k): $x.units[($k * $seeds):(($k + 1) * $seeds)];
  $ev[0].summary as $s |
  def row($name; $k): (ms(part($s.success_rate; $k))) as $su |
    (ms(part($s.behaviour.region_share; $k))) as $rs | (ms(part($s.return; $k))) as $re |
    {policy: $name, success: $su.mean, success_se: $su.se, region_share: $rs.mean,
     region_share_se: $rs.se, task_return: $re.mean, task_return_se: $re.se,
     final_distance: ms(part($s.behaviour.final_distance; $k)).mean, units: $seeds,
     episodes_per_unit: $s.episodes_per_unit};
  {rows: [row("learnt reward (constrained)"; 0), row("GT reward (maze-dense)"; 1)],
   data: {episodes: $data[0].task_metrics.episodes,
          region_share: $data[0].task_metrics.behaviour.region_share.mean,
          task_return: $data[0].task_metrics.return.mean},
   sizes: {dataset_steps: $steps, seeds: $seeds, queries: ($initial + $rounds),
           initial: $initial, rounds: $rounds, acquisition: "ensem-dis",
           awr_iterations: $iterations, eval_episodes: $s.episodes_per_unit}}' \
  > "$out/table.json.tmp"
mv "$out/table.json.tmp" "$out/table.json"
{
  echo "# Constrained medium maze (task medium-constrained)"
  echo
  jq -r '.sizes | "Data: maze2d-medium, \(.dataset_steps) steps. Both policies: AWR " +
    "\(.awr_iterations) iterations, \(.seeds) seed(s); the constrained one on a reward from " +
    "\(.queries) simulated preferences (\(.initial) random + \(.rounds) \(.acquisition)). " +
    "Mean ± SE over seeds."' "$out/table.json"
  echo
  echo "| policy | success | share of steps in the region | task return | final distance |"
  echo "|---|---|---|---|---|"
  jq -r 'def r2: . * 1000 | round / 1000;
    def pm(m; s): if s == null then "\(m | r2)" else "\(m | r2) ± \(s | r2)" end;
    .rows[] | "| \(.policy) | \(pm(.success; .success_se)) | " +
    "\(pm(.region_share; .region_share_se)) | \(pm(.task_return; .task_return_se)) | " +
    "\(.final_distance | r2) |"' "$out/table.json"
  jq -r 'def r2: . * 1000 | round / 1000; .data | "| the data (\(.episodes) episodes) | | " +
    "\(.region_share | r2) | \(.task_return | r2) | |"' "$out/table.json"
  echo
  echo "Picture: $(basename "$map") (left: the learnt reward, right: the true task reward;" \
    "rollouts: red = constrained policy, white = GT-reward policy)."
} > "$out/table.md.tmp"
mv "$out/table.md.tmp" "$out/table.md"
say "table: $out/table.md"
echo "$out/table.md"
