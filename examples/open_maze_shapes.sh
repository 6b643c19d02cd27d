#!/usr/bin/env bash
# Teach behaviours the open-maze data never shows: orbits and drawn shapes from <= 25 answers.
#
#   examples/open_maze_shapes.sh [--quick] [--out DIR] [--seeds N] [--tasks LIST]
#                                [--steps N] [--initial N] [--rounds N] [--per-round N]
#                                [--algo A] [--train-steps N] [--hidden LIST] [--episodes N]
#
# For each task (default: orbit-ccw, orbit-cw, stay-top, z-shape, digit-2) and each seed:
#
#   oprl collect maze2d-open                       (once; data seed 0, shared by every task)
#   oprl learn-reward --task TASK --acq ensem-dis  (a simulated teacher answering by the task's
#                                                   reward: --initial random + --rounds rounds
#                                                   of --per-round active queries)
#   oprl relabel --reward reward.h5 --normalize standard
#   oprl train-policy --algo iql                   (offline, on the learned reward)
#   oprl eval --task TASK --max-steps 300          (the task's return and behaviour metric)
#   oprl reward-map --model reward.h5 --task TASK --policy ...  (the picture: the learned
#                                                   reward over the arena beside the true task
#                                                   reward, the learned policy's rollouts drawn)
#
# and, beside it, the same policy training on the task's own reward (relabel --reward
# task:TASK), the ceiling a learned reward is compared with. The table (table.md, one row per
# task, reward and seed: the task return and the behaviour metrics that `oprl eval --task`
# reports) lands in DIR; its path is the only line on stdout. Progress goes to stderr. A rerun
# skips every step whose output exists (delete a file to redo it).
#
# Full size (the default): 300,000 steps of data, 3 seeds, 5 + 20 = 25 queries (rounds of 1),
# IQL for 30,000 steps (hidden 64,64), 10 evaluation episodes of 300 steps. Another schedule
# of answers (--initial, --rounds, --per-round; e.g. --rounds 19 --per-round 5: 100 answers,
# what the drawn shapes need, RESULTS.md section 5) names the learned reward's outputs and the
# table after it (learn-s0-5+19x5/, learned-s0-5+19x5.*, map-s0-5+19x5.png, table-5+19x5.md;
# in rounds of 1: learn-s0-5+10/ and so on), so they neither reuse nor overwrite the default
# schedule's; the task-reward policies are shared. --quick: a tiny size for the test suite
# (orbit-ccw only, 1 seed, 20,000 steps of data, 3 + 2 queries, 200 training steps, 1
# episode): it checks the plumbing, not the result.
# Sizes can also come from the environment: SEEDS, TASKS, STEPS, INITIAL, ROUNDS, PER_ROUND,
# ALGO, TRAIN_STEPS, HIDDEN, EPISODES; OPRL is the command to run (default: oprl).
set -euo pipefail

oprl=${OPRL:-oprl}
out=""
quick=0
seeds=${SEEDS:-}
tasks=${TASKS:-}
steps=${STEPS:-}
initial=${INITIAL:-}
rounds=${ROUNDS:-}
per_round=${PER_ROUND:-1}
algo=${ALGO:-iql}
train_steps=${TRAIN_STEPS:-}
hidden=${HIDDEN:-64,64}
episodes=${EPISODES:-}
max_steps=300

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' >&2; exit "${1:-2}"; }
while [[ $# -gt 0 ]]; do
    case $1 in
        --quick) quick=1 ;;
        --out) out=${2:?--out needs a folder}; shift ;;
        --seeds) seeds=${2:?--seeds needs a number}; shift ;;
        --tasks) tasks=${2:?--tasks needs a comma-separated list}; shift ;;
        --steps) steps=${2:?--steps needs a number}; shift ;;
        --initial) initial=${2:?--initial needs a number}; shift ;;
        --rounds) rounds=${2:?--rounds needs a number}; shift ;;
        --per-round) per_round=${2:?--per-round needs a number}; shift ;;
        --algo) algo=${2:?--algo needs a name}; shift ;;
        --train-steps) train_steps=${2:?--train-steps needs a number}; shift ;;
        --hidden) hidden=${2:?--hidden needs sizes}; shift ;;
        --episodes) episodes=${2:?--episodes needs a number}; shift ;;
        -h|--help) usage 0 ;;
        *) echo "open_maze_shapes.sh: unknown argument '$1'; see --help" >&2; exit 2 ;;
    esac
    shift
done
if [[ $quick == 1 ]]; then
    : "${seeds:=1}" "${tasks:=orbit-ccw}" "${steps:=20000}" "${initial:=3}"
    : "${rounds:=2}" "${train_steps:=200}" "${episodes:=1}"
    default_schedule=3+2
    lr_opts=(--snippets 100 --pairs 500 --heldout 50 --members 2 --hidden 32,32)
else
    : "${seeds:=3}" "${tasks:=orbit-ccw,orbit-cw,stay-top,z-shape,digit-2}" "${steps:=300000}"
    : "${initial:=5}" "${rounds:=20}" "${train_steps:=30000}" "${episodes:=10}"
    default_schedule=5+20
    lr_opts=()
fi
[[ $per_round =~ ^[1-9][0-9]*$ ]] || {
    echo "open_maze_shapes.sh: --per-round must be a positive whole number of queries, not '$per_round'" >&2
    exit 2; }
# the learned reward's outputs carry the schedule (INITIAL+ROUNDS, xPER_ROUND unless 1) unless
# it is the size's default, so a rerun at another schedule neither reuses nor overwrites them
labels=$((initial + rounds * per_round))
schedule=$initial+$rounds
[[ $per_round == 1 ]] || schedule+=x$per_round
key=""
[[ $schedule == "$default_schedule" ]] || key=-$schedule
out=${out:-examples-out/open_maze_shapes}
IFS=, read -r -a task_list <<< "$tasks"
mkdir -p "$out"
say() { printf '\033[1m== %s\033[0m\n' "$*" >&2; }
# run "$@" only when its output $1 does not exist yet (a rerun skips finished steps)
step() { local f=$1; shift; if [[ -e $f ]]; then say "have $f"; else "$@" > /dev/null; fi; }

# evaluate STEM TASK SEED: STEM.policy.h5 -> STEM.eval.h5 and its --json summary STEM.eval.json
evaluate() {
    if [[ -e $1.eval.json ]]; then say "have $1.eval.json"; return; fi
    $oprl eval "$1.policy.h5" --task "$2" --max-steps "$max_steps" --episodes "$episodes" \
        --seeds "$3" -o "$1.eval.h5" --force --json > "$1.eval.json.tmp"
    mv "$1.eval.json.tmp" "$1.eval.json"
}

data=$out/open.h5
step "$data" $oprl collect maze2d-open --steps "$steps" --seed 0 -o "$data"

for task in "${task_list[@]}"; do
    d=$out/$task
    mkdir -p "$d"
    say "$task: the task's own reward (the ceiling)"
    step "$d/task-reward.h5" $oprl relabel "$data" --reward "task:$task" --normalize standard \
        -o "$d/task-reward.h5"
    for s in $(seq 0 $((seeds - 1))); do
        step "$d/task-s$s.policy.h5" $oprl train-policy "$d/task-reward.h5" --algo "$algo" \
            --steps "$train_steps" --hidden "$hidden" --seed "$s" -o "$d/task-s$s.policy.h5"
        evaluate "$d/task-s$s" "$task" "$s"
    done
    for s in $(seq 0 $((seeds - 1))); do
        say "$task seed $s: $labels oracle answers -> learned reward -> policy"
        lr=$d/learn-s$s$key l=$d/learned-s$s$key
        step "$lr/reward.h5" $oprl learn-reward "$data" --task "$task" --acq ensem-dis \
            --initial "$initial" --rounds "$rounds" --per-round "$per_round" --seed "$s" \
            "${lr_opts[@]}" -o "$lr"
        step "$l.h5" $oprl relabel "$data" --reward "$lr/reward.h5" \
            --normalize standard -o "$l.h5"
        step "$l.policy.h5" $oprl train-policy "$l.h5" --algo "$algo" \
            --steps "$train_steps" --hidden "$hidden" --seed "$s" -o "$l.policy.h5"
        evaluate "$l" "$task" "$s"
        step "$d/map-s$s$key.png" $oprl reward-map "$data" --model "$lr/reward.h5" --task "$task" \
            --policy "$l.policy.h5" --episodes 2 --max-steps "$max_steps" \
            --seed "$s" -o "$d/map-s$s$key.png"
    done
done

# ---- the table: plain bash over the eval reports' --json (one line each) ---------------------
# "name": {"mean": X, ...} pairs of the summary's "behaviour" object, as "name=X" lines
metrics() {
    local rest=${1#*\"behaviour\": \{} re='^"([A-Za-z0-9_]+)": \{"mean": ([^,}]+)(.*)$'
    while [[ $rest =~ $re ]]; do
        printf '%s=%s\n' "${BASH_REMATCH[1]}" "${BASH_REMATCH[2]}"
        rest=${BASH_REMATCH[3]#*\}}
        rest=${rest#, }
    done
}
field() {  # the summary's "KEY": {"mean": X
    local re="\"$2\": \\{\"mean\": ([^,}]+)"
    [[ $1 =~ $re ]] && printf '%.4g' "${BASH_REMATCH[1]}" || printf 'n/a'
}
num() {  # a top-level number "KEY": X of a JSON object (learn-reward's summary.json)
    local re="\"$2\": ([-0-9.eE+]+)"
    if [[ $1 =~ $re ]]; then
        if [[ ${BASH_REMATCH[1]} == *.* ]]; then printf '%.3f' "${BASH_REMATCH[1]}"
        else printf '%s' "${BASH_REMATCH[1]}"; fi
    else printf 'n/a'; fi
}
table=$out/table$key.md
{
    echo "# Open-maze shapes: learned reward vs the task's own reward"
    echo
    echo "maze2d-open, $steps steps of data (seed 0); $labels oracle answers"
    echo "(ensem-dis: $initial random + $rounds rounds of $per_round active); $algo, $train_steps steps, hidden $hidden;"
    echo "eval: $episodes episodes of $max_steps steps, evaluation seed = training seed."
    echo
    echo "| task | reward | seed | task return | labels / held-out accuracy |" \
        "behaviour metrics (mean over episodes) |"
    echo "|---|---|---|---|---|---|"
    for task in "${task_list[@]}"; do
        for kind in task learned; do
            for s in $(seq 0 $((seeds - 1))); do
                stem=$out/$task/$kind-s$s
                [[ $kind == task ]] || stem+=$key  # the task-reward policies are shared
                j=$(< "$stem.eval.json")
                m=""
                while IFS== read -r k v; do
                    [[ -n $k ]] && m+="$k $(printf '%.3f' "$v"), "
                done < <(metrics "$j")
                acc=-
                if [[ $kind == learned ]]; then
                    sj=$(< "$out/$task/learn-s$s$key/summary.json")
                    acc="$(num "$sj" labels) / $(num "$sj" final_heldout_accuracy)"
                fi
                echo "| $task | $kind | $s | $(field "$j" return) | $acc | ${m%, } |"
            done
        done
    done
    echo
    echo "Pictures (learned reward | true task reward, 2 rollouts of the learned policy):"
    for task in "${task_list[@]}"; do
        for s in $(seq 0 $((seeds - 1))); do
            echo "- $task seed $s: [$task/map-s$s$key.png]($task/map-s$s$key.png)"
        done
    done
} > "$table.tmp"
mv "$table.tmp" "$table"
say "table: $table"
echo "$table"
