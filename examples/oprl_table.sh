#!/usr/bin/env bash
# The paper's OPRL table: offline RL on a reward learnt from a few simulated preferences, for
# each acquisition (Random, EnsemDis, EnsemInfo, DropDis, DropInfo), normalised as the paper
# does (uniform random policy 0, the policy trained on the ground-truth reward 100), with the
# held-out preference accuracy after each round.
#
#   examples/oprl_table.sh [--quick] [--out DIR] [--seeds N|A-B] [--datasets LIST] [--acqs LIST]
#                          [--steps N] [--iterations N] [--eval-episodes N] [--rounds N]
#                          [--preset NAME] [--keep-relabeled] [--curve-rounds LIST]
#                          [--algo awr|iql] [--iql-steps N]
#
# Per dataset (the paper's schedules): maze2d-umaze 5 initial pairs + 5 rounds of 1,
# maze2d-medium 5 + 10 rounds of 1, halfcheetah-random 50 + 15 rounds of 10. Per (dataset,
# acquisition, seed s):
#   oprl learn-reward DATA --acq ACQ --seed s      (oracle teacher on the dataset's GT reward)
#   oprl relabel DATA --reward reward.h5 ; oprl train-policy --algo awr --seed s (or --algo)
# and per seed the GT-reward policy at the same budget (oprl train-policy DATA --seed s);
# every policy of seed s is evaluated with evaluation seed s, scored against the uniform
# random policy's return (--random-return) and that seed's GT-reward policy (--gt-return).
# Then `oprl table` writes the tables (markdown, JSON, CSV) and learning curves (PNG).
#
# Size knobs (default = the paper's size, 3 seeds):
#   --seeds N|A-B      training seeds 0..N-1 (3), or A..B: more seeds for a folder that has
#                      others (seeds are not among the sizes, so one folder collects them all
#                      and `oprl table` reports every seed found). The uniform random policy
#                      (score 0) is evaluated on the evaluation seeds A..B of this run, and
#                      the seeds of this run are scored against that mean
#   --datasets LIST    comma-separated (maze2d-umaze,maze2d-medium,halfcheetah-random)
#   --acqs LIST        comma-separated (random,ensem-dis,ensem-info,drop-dis,drop-info)
#   --steps N          steps collected per dataset (default: each dataset's, 1,000,000)
#   --iterations N     AWR iterations, the same for the GT-reward and the learned-reward
#                      policies (default: 400 for the mazes, 1,000 for halfcheetah, the paper's)
#   --algo awr|iql     the offline RL of every policy, the GT-reward ones included (awr, the
#                      paper's; iql is oprl's addition, not in the paper's table)
#   --iql-steps N      IQL gradient steps (default: oprl's, 100,000); --iterations is AWR's
#   --eval-episodes N  evaluation episodes per policy (10)
#   --rounds N         active rounds instead of the dataset's schedule
#   --preset NAME      passed to learn-reward and train-policy (e.g. paper)
#   --keep-relabeled   keep the relabelled datasets (default: removed once trained on)
#   --curve-rounds LIST  also train and evaluate policies on the reward models of these
#                      earlier rounds (e.g. 0,2; learn-reward --keep-models): the points of
#                      the normalised-return-vs-labels curve (one more training per round,
#                      acquisition and seed)
#   LEARN_OPTS, TRAIN_OPTS (env): more options for learn-reward / train-policy
#   --quick            a tiny size for the test suite: maze2d-umaze, 1 seed, 3,000 steps,
#                      random and ensem-dis, a small reward model, 2 short AWR iterations
#
# Outputs under --out (default examples-out/oprl_table); finished steps are skipped when the
# script runs again with the same sizes. Progress goes to stderr; the path of the tables
# (DIR/tables/tables.md) to stdout.
set -euo pipefail

out=examples-out/oprl_table
seeds=3
datasets=maze2d-umaze,maze2d-medium,halfcheetah-random
acqs=random,ensem-dis,ensem-info,drop-dis,drop-info
steps=""
iterations=""
algo=awr
iql_steps=""
episodes=10
rounds=""
preset=""
keep=0
curve=""
quick=0
seeds_given=0
learn_opts=${LEARN_OPTS:-}
train_opts=${TRAIN_OPTS:-}

die() { printf 'oprl_table.sh: %s\n' "$*" >&2; exit 2; }
need() { [[ $# -ge 2 && -n $2 ]] || die "$1 needs a value"; }
while [[ $# -gt 0 ]]; do
  case $1 in
    --quick) quick=1; shift ;;
    --out) need "$@"; out=$2; shift 2 ;;
    --seeds) need "$@"; seeds=$2; seeds_given=1; shift 2 ;;
    --datasets) need "$@"; datasets=$2; shift 2 ;;
    --acqs) need "$@"; acqs=$2; shift 2 ;;
    --steps) need "$@"; steps=$2; shift 2 ;;
    --iterations) need "$@"; iterations=$2; shift 2 ;;
    --algo) need "$@"; algo=$2; shift 2 ;;
    --iql-steps) need "$@"; iql_steps=$2; shift 2 ;;
    --eval-episodes) need "$@"; episodes=$2; shift 2 ;;
    --rounds) need "$@"; rounds=$2; shift 2 ;;
    --preset) need "$@"; preset=$2; shift 2 ;;
    --keep-relabeled) keep=1; shift ;;
    --curve-rounds) need "$@"; curve=$2; shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' >&2; exit 0 ;;
    *) die "unknown option '$1' (see --help)" ;;
  esac
done
if [[ $quick == 1 ]]; then
  # quick: the whole chain at a toy size (each command's overhead dominates)
  [[ $seeds_given == 1 ]] || seeds=1
  datasets=maze2d-umaze; steps=${steps:-3000}
  [[ $algo == awr ]] && iterations=${iterations:-2}
  episodes=2; rounds=${rounds:-2}
  [[ $acqs == random,ensem-dis,ensem-info,drop-dis,drop-info ]] && acqs=random,ensem-dis
  learn_opts="--members 3 --hidden 32,32 --snippets 40 --pairs 300 --heldout 100 $learn_opts"
  if [[ $algo == iql ]]; then
    iql_steps=${iql_steps:-20}; train_opts="--hidden 32,32 $train_opts"
  else
    train_opts="--set actor_steps=20 --set critic_steps=10 $train_opts"
  fi
fi
[[ $algo == awr || $algo == iql ]] || die "--algo must be awr or iql, not '$algo'"
[[ $algo == iql || -z $iql_steps ]] || die "--iql-steps is for --algo iql (AWR: --iterations)"
[[ $algo == awr || -z $iterations ]] || die "--iterations is AWR's (--algo iql: --iql-steps)"
[[ $episodes =~ ^[1-9][0-9]*$ ]] || die "--eval-episodes must be a positive integer"
if [[ $seeds =~ ^[1-9][0-9]*$ ]]; then
  first=0 last=$((seeds - 1))
elif [[ $seeds =~ ^([0-9]+)-([0-9]+)$ ]] && ((10#${BASH_REMATCH[1]} <= 10#${BASH_REMATCH[2]})); then
  first=$((10#${BASH_REMATCH[1]})) last=$((10#${BASH_REMATCH[2]}))
else
  die "--seeds must be a positive count N (seeds 0..N-1) or a range A-B with A <= B, not '$seeds'"
fi
[[ -z $curve || $curve =~ ^[0-9]+(,[0-9]+)*$ ]] || die "--curve-rounds must be like 0,2"
for v in steps iterations iql_steps rounds; do
  [[ -z ${!v} || ${!v} =~ ^[0-9]+$ ]] || die "--${v//_/-} must be an integer"
done

preset_opt=()
[[ -n $preset ]] && preset_opt=(--preset "$preset")
say() { printf '\033[1m== %s\033[0m\n' "$*" >&2; }
# run CMD... unless OUTPUT exists (a finished step: every command writes atomically)
step() {
  local target=$1; shift
  if [[ -e $target ]]; then
    say "have $target"
  else
    "$@" > /dev/null
  fi
}

# the sizes this folder was made with: a rerun with other sizes would mix results
mkdir -p "$out"
sizes="steps=${steps:-default} iterations=${iterations:-default} episodes=$episodes"
sizes+=" rounds=${rounds:-default} preset=${preset:-none} learn_opts=$learn_opts"
sizes+=" train_opts=$train_opts curve_rounds=${curve:-none}"
[[ $algo == awr ]] || sizes+=" algo=$algo iql_steps=${iql_steps:-default}"
if [[ -f $out/sizes.txt ]]; then
  [[ $(cat "$out/sizes.txt") == "$sizes" ]] || die "$out was made with other sizes \
($(cat "$out/sizes.txt")); use another --out or remove it"
else
  printf '%s\n' "$sizes" > "$out/sizes.txt"
fi

schedule() {  # the paper's: initial pairs, pairs per round, rounds
  case $1 in
    maze2d-umaze) echo "5 1 5" ;;
    maze2d-medium) echo "5 1 10" ;;
    halfcheetah-random) echo "50 10 15" ;;
    *) die "no OPRL schedule for dataset '$1' (maze2d-umaze, maze2d-medium, halfcheetah-random)" ;;
  esac
}
default_iterations() { case $1 in halfcheetah-*) echo 1000 ;; *) echo 400 ;; esac; }

IFS=, read -r -a ds_list <<< "$datasets"
IFS=, read -r -a acq_list <<< "$acqs"
# shellcheck disable=SC2206
learn_extra=($learn_opts)
# shellcheck disable=SC2206
train_extra=($train_opts)
IFS=, read -r -a curve_list <<< "$curve"
[[ -n $curve ]] && learn_extra+=(--keep-models)

for ds in "${ds_list[@]}"; do
  read -r initial per_round n_rounds <<< "$(schedule "$ds")"
  n_rounds=${rounds:-$n_rounds}
  for c in "${curve_list[@]}"; do
    [[ $c -lt $n_rounds ]] || die "--curve-rounds $curve: round $c is not before the last ($n_rounds)"
  done
  if [[ $algo == awr ]]; then
    iters=${iterations:-$(default_iterations "$ds")}
    len=(--algo awr --iterations "$iters") what="AWR $iters iterations"
  else
    len=(--algo "$algo" ${iql_steps:+--steps "$iql_steps"})
    what="${algo^^} ${iql_steps:-its default number of} steps"
  fi
  data=$out/data/$ds.h5
  d=$out/$ds
  say "$ds: collect ${steps:-its default number of} steps"
  step "$data" oprl collect "$ds" ${steps:+--steps "$steps"} --seed 0 -o "$data"

  ref=$d/random-eval-seeds$first-$last.h5
  say "$ds: the uniform random policy (score 0), evaluation seeds $first-$last"
  step "$ref" oprl eval "$data" --uniform-random --episodes "$episodes" \
    --seeds "$first-$last" -o "$ref"

  for s in $(seq "$first" "$last"); do
    g=$d/gt/seed$s
    say "$ds seed $s: the GT-reward policy (score 100), $what"
    step "$g/policy.h5" oprl train-policy "$data" "${len[@]}" --seed "$s" \
      "${preset_opt[@]}" "${train_extra[@]}" -o "$g/policy.h5"
    step "$g/eval.h5" oprl eval "$g/policy.h5" --episodes "$episodes" --seeds "$s" \
      -o "$g/eval.h5"

    for acq in "${acq_list[@]}"; do
      r=$d/$acq/seed$s
      say "$ds seed $s: $acq, $initial initial + $n_rounds rounds of $per_round"
      step "$r/reward/summary.json" oprl learn-reward "$data" --acq "$acq" --initial "$initial" \
        --per-round "$per_round" --rounds "$n_rounds" --seed "$s" "${preset_opt[@]}" \
        "${learn_extra[@]}" -o "$r/reward"
      if [[ ! -e $r/policy.h5 ]]; then
        step "$r/relabeled.h5" oprl relabel "$data" --reward "$r/reward/reward.h5" \
          -o "$r/relabeled.h5"
      fi
      step "$r/policy.h5" oprl train-policy "$r/relabeled.h5" "${len[@]}" \
        --seed "$s" "${preset_opt[@]}" "${train_extra[@]}" -o "$r/policy.h5"
      [[ $keep == 1 ]] || rm -f "$r/relabeled.h5"
      policies=("$r/policy.h5")
      for c in "${curve_list[@]}"; do  # the policies of earlier rounds' models
        cc=$(printf %02d "$c")
        if [[ ! -e $r/policy-r$cc.h5 ]]; then
          step "$r/relabeled-r$cc.h5" oprl relabel "$data" --reward "$r/reward/reward-$cc.h5" \
            -o "$r/relabeled-r$cc.h5"
        fi
        step "$r/policy-r$cc.h5" oprl train-policy "$r/relabeled-r$cc.h5" "${len[@]}" \
          --seed "$s" "${preset_opt[@]}" "${train_extra[@]}" \
          -o "$r/policy-r$cc.h5"
        [[ $keep == 1 ]] || rm -f "$r/relabeled-r$cc.h5"
        policies+=("$r/policy-r$cc.h5")
      done

      # this acquisition's policies of seed s in one report, beside them (so a run with other
      # --acqs leaves it alone); redone when a policy, the policy list or a reference is newer
      # (a later run over other seeds rescores against its own random-policy reference)
      ev=$r/eval.h5
      fresh=1
      [[ -e $ev && -e $ev.policies && $(cat "$ev.policies") == "${policies[*]}" ]] || fresh=0
      for p in "${policies[@]}" "$ref" "$g/eval.h5"; do [[ $fresh == 1 && $ev -nt $p ]] || fresh=0; done
      if [[ $fresh == 1 ]]; then
        say "have $ev"
      else
        say "$ds seed $s: evaluate $acq's ${#policies[@]} learned-reward policies"
        oprl eval "${policies[@]}" --episodes "$episodes" --seeds "$s" \
          --random-return "$ref" --gt-return "$g/eval.h5" -o "$ev" --force > /dev/null
        printf '%s\n' "${policies[*]}" > "$ev.policies"
      fi
    done
    rm -f "$d/eval-seed$s.h5"  # the older layout's one report per seed (would count twice)
  done
done

say "the tables"
dirs=()
for ds in "${ds_list[@]}"; do dirs+=("$out/$ds"); done
oprl table "${dirs[@]}" -o "$out/tables" --force
