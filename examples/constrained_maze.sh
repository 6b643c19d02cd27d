#!/usr/bin/env bash
# The constrained medium maze: reach the goal but keep out of the middle region (the paper's
# constrained goal navigation). A reward learnt from simulated preferences of a teacher who
# answers by the task medium-constrained (goal reward minus 1 inside -1 <= x <= 1, 0 <= y <= 1;
# see `oprl eval --help`), against two references trained the same way: the true task reward
# itself (how well the offline RL does with a perfect reward) and the dataset's own goal reward
# maze-dense (the GT policy, which ignores the region).
#
#   examples/constrained_maze.sh [--quick] [--out DIR] [--seeds N] [--steps S] [--rounds R]
#                                [--per-round P] [--initial K] [--algo awr|iql] [--length L]
#                                [--hidden H] [--episodes E] [--snippet-steps N]
#
# For each seed s = 0..N-1:
#   oprl learn-reward   K random + R rounds of P active (ensem-dis) queries (P = 1 unless
#                       --per-round), teacher --task medium-constrained
#   oprl relabel        the dataset with the learnt reward (and, once, with task:medium-constrained)
#   oprl train-policy   --algo, L units, seed s, on each of the three rewards: the learnt one
#                       ("constrained"), the true task reward ("task") and maze-dense ("GT")
# then `oprl eval --task medium-constrained` (E episodes per policy, evaluation seed 0) of the
# three kinds: success rate (came within 0.5 of the goal), share of steps inside the region,
# task return; `oprl info DATA --task medium-constrained` gives the same for the data's own
# episodes; and `oprl reward-map` draws, for seed 0, the learnt reward beside the true task
# reward with 3 rollouts of each policy (DIR/reward-map-seed0-KEY.png).
#
# The "task" row tells the two gaps apart: learnt reward vs task row = what the reward learning
# loses; task row vs 100 % = what the offline RL cannot do even with the true reward. The only
# route from the left half to the goal that avoids the region is the long one (the bottom-left
# corridor, then up through cell (4,4) under the region). The task's goal term is exp(-D / 3),
# D the corridor distance to the goal, which rises all along that route; with the straight-line
# distance it used before, it fell twice (from cell (6,3) into (5,3), from (5,4) into (4,4)) and
# the policies stopped at those local maxima (RESULTS.md section 4). --algo iql trains IQL.
# The setting that meets the must-show on 12 seeds (RESULTS.md section 4, its first subsection):
#   --seeds 12 --rounds 19 --per-round 5 --snippet-steps 25 --algo iql --length 30000 --hidden 128,64
#
# Sizes: default = 1M-step maze2d-medium data, 5 + 25 queries (the paper's 25 active queries
# for this task), AWR 100 iterations (--length; --algo iql: 100,000 gradient steps, oprl's
# default), the algorithm's own networks (--hidden 128,64 gives IQL AWR's sizes, about 2.5x
# faster here), 20 evaluation episodes, 3 seeds, queries over snippets of 50 steps
# (--snippet-steps N: the pool's snippet length; 25 keeps out of the region on more seeds,
# RESULTS.md section 4; outputs learn-K+R[xP]-lenN). --quick: 3,000 steps, 3 + 1 queries on a tiny
# pool and model, a few tiny training steps, 2 episodes of 60 steps, 1 seed (checks the chain,
# not the science). Outputs are named after their sizes (learn-K+R or learn-K+RxP, ALGO-L), so reruns skip the steps
# whose outputs exist and other sizes do not reuse them. Progress goes to stderr; the table's
# path (DIR/table.md, DIR/table.json beside it) to stdout.
set -euo pipefail

out=examples-out/constrained_maze
seeds=3 steps=1000000 rounds=25 per_round=1 initial=5 algo=awr length="" hidden="" episodes=20 quick=0
snippet=50
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) quick=1 ;;
    --out) out=$2; shift ;;
    --seeds) seeds=$2; shift ;;
    --steps) steps=$2; shift ;;
    --rounds) rounds=$2; shift ;;
    --per-round) per_round=$2; shift ;;
    --initial) initial=$2; shift ;;
    --algo) algo=$2; shift ;;
    --length|--iterations) length=$2; shift ;;
    --hidden) hidden=$2; shift ;;
    --episodes) episodes=$2; shift ;;
    --snippet-steps) snippet=$2; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ {sub(/^# ?/, ""); print; next} NR > 1 {exit}' "$0"; exit 0 ;;
    *) echo "constrained_maze.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
case "$algo" in
  iql) len_flag=--steps; [ -n "$length" ] || length=100000 ;;
  awr) len_flag=--iterations; [ -n "$length" ] || length=100 ;;
  *) echo "constrained_maze.sh: --algo must be awr or iql, not $algo" >&2; exit 2 ;;
esac
[[ $snippet =~ ^[1-9][0-9]*$ ]] || {
  echo "constrained_maze.sh: --snippet-steps must be a positive whole number of steps, not '$snippet'" >&2; exit 2; }
learn_opts=() train_opts=() eval_opts=()
if [ "$quick" = 1 ]; then
  steps=3000 seeds=1 rounds=1 initial=3 episodes=2
  learn_opts=(--members 2 --hidden 32,16 --snippets 40 --pairs 200 --heldout 40)
  if [ "$algo" = iql ]; then length=20 train_opts=(--hidden 32,32)
  else length=1 train_opts=(--set actor_steps=20 --set critic_steps=10); fi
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
if [ ! -e "$out/task.h5" ]; then
  oprl relabel "$data" --reward "task:$task" -o "$out/task.h5" >/dev/null
fi

[ -z "$hidden" ] || train_opts+=(--hidden "$hidden")
tag=$algo$length${hidden:+-h$hidden} q=$initial+$rounds
[ "$per_round" = 1 ] || q=$initial+${rounds}x$per_round
# snippets of other than 50 steps: the pool's --length, and a key of their own
[ "$snippet" = 50 ] || { learn_opts+=(--length "$snippet"); q=$q-len$snippet; }
train() {  # train DATA OUT SEED WHAT
  if [ ! -e "$2" ]; then
    say "seed $3: train-policy $algo on $4 ($length ${len_flag#--})"
    oprl train-policy "$1" --algo "$algo" "$len_flag" "$length" --seed "$3" \
      "${train_opts[@]}" -o "$2" >/dev/null
  fi
}
learned=() true_task=() gt=()
for s in $(seq 0 $((seeds - 1))); do
  d=$out/seed$s
  mkdir -p "$d"
  if [ ! -e "$d/learn-$q/reward.h5" ]; then
    say "seed $s: learn-reward ($initial + $rounds x $per_round queries, teacher --task $task)"
    oprl learn-reward "$data" --task "$task" --acq ensem-dis --initial "$initial" \
      --rounds "$rounds" --per-round "$per_round" --seed "$s" "${learn_opts[@]}" \
      -o "$d/learn-$q" --force >/dev/null
  fi
  if [ ! -e "$d/learn-$q/relabeled.h5" ]; then
    oprl relabel "$data" --reward "$d/learn-$q/reward.h5" -o "$d/learn-$q/relabeled.h5" \
      >/dev/null
  fi
  train "$d/learn-$q/relabeled.h5" "$d/constrained-$q-$tag.policy.h5" "$s" \
    "the learnt reward ($q queries)"
  train "$out/task.h5" "$d/task-$tag.policy.h5" "$s" "the true task reward $task"
  train "$data" "$d/gt-$tag.policy.h5" "$s" "the GT reward maze-dense"
  learned+=("$d/constrained-$q-$tag.policy.h5")
  true_task+=("$d/task-$tag.policy.h5")
  gt+=("$d/gt-$tag.policy.h5")
done

key=$q-$tag
ev=$out/eval-$key-${seeds}seeds-${episodes}ep
if [ ! -e "$ev.json" ]; then
  say "eval ${#learned[@]} constrained + ${#true_task[@]} task + ${#gt[@]} GT policies," \
    "$episodes episodes each (--task $task)"
  oprl eval "${learned[@]}" "${true_task[@]}" "${gt[@]}" --task "$task" --episodes "$episodes" \
    --seeds 0 "${eval_opts[@]}" -o "$ev.h5" --force --json > "$ev.json.tmp" 2>/dev/null
  mv "$ev.json.tmp" "$ev.json"
fi
if [ ! -e "$out/data.json" ]; then
  oprl info "$data" --task "$task" --json > "$out/data.json.tmp" 2>/dev/null
  mv "$out/data.json.tmp" "$out/data.json"
fi
map=$out/reward-map-seed0-$key.png
if [ ! -e "$map" ]; then
  say "reward-map: learnt vs true reward, 3 rollouts of each seed-0 policy"
  oprl reward-map "$data" --model "$out/seed0/learn-$q/reward.h5" --task "$task" \
    --policy "${learned[0]}" --policy "${gt[0]}" --policy "${true_task[0]}" --episodes 3 \
    "${eval_opts[@]}" -o "$map" --force --json > "${map%.png}.json.tmp" 2>/dev/null
  mv "${map%.png}.json.tmp" "${map%.png}.json"
fi

# ---- the table (jq: no Python) ----
# units 0..N-1 of the report are the constrained policies, N..2N-1 the task ones, then GT
jq -n --slurpfile ev "$ev.json" --slurpfile data "$out/data.json" --argjson seeds "$seeds" \
  --argjson steps "$steps" --argjson rounds "$rounds" --argjson initial "$initial" --argjson per_round "$per_round" \
  --argjson snippet "$snippet" \
  --arg algo "$algo" --argjson length "$length" --arg unit "${len_flag#--}" \
  --arg hidden "$hidden" '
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
  {rows: [row("learnt reward (constrained)"; 0), row("true task reward (medium-constrained)"; 1),
          row("GT reward (maze-dense)"; 2)],
   data: {episodes: $data[0].task_metrics.episodes,
          region_share: $data[0].task_metrics.behaviour.region_share.mean,
          task_return: $data[0].task_metrics.return.mean},
   sizes: {dataset_steps: $steps, seeds: $seeds, queries: ($initial + $rounds * $per_round),
           initial: $initial, rounds: $rounds, per_round: $per_round, acquisition: "ensem-dis",
           snippet_steps: $snippet,
           algo: $algo, length: $length, length_unit: $unit, hidden: $hidden,
           eval_episodes: $s.episodes_per_unit}}' \
  > "$out/table.json.tmp"
mv "$out/table.json.tmp" "$out/table.json"
{
  echo "# Constrained medium maze (task medium-constrained)"
  echo
  jq -r '.sizes | "Data: maze2d-medium, \(.dataset_steps) steps. Every policy: " +
    "\(.algo | ascii_upcase) \(.length) \(.length_unit)" +
    (if .hidden == "" then "" else " (hidden \(.hidden))" end) +
    ", \(.seeds) seed(s); the constrained " +
    "one on a reward from " +
    "\(.queries) simulated preferences (\(.initial) random + \(.rounds)" +
    (if .per_round == 1 then "" else " x \(.per_round)" end) + " \(.acquisition)" +
    ", snippets of \(.snippet_steps) steps). " +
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
    "rollouts: red = constrained policy, white = GT-reward policy, orange = task-reward policy)."
} > "$out/table.md.tmp"
mv "$out/table.md.tmp" "$out/table.md"
say "table: $out/table.md"
echo "$out/table.md"
