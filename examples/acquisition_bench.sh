#!/usr/bin/env bash
# The acquisition benchmark of results/acquisition.md: held-out preference accuracy against the
# number of labels for every acquisition (the paper's five, the soft / entropy / k-centre ones,
# and the hard-vote disagreements under each --tie-break), 9 seeds, on maze2d-umaze,
# maze2d-medium and halfcheetah-random; reward learning only (a rational oracle on the
# dataset's ground-truth reward). Then `oprl table` writes the tables with IQM, bootstrap
# intervals and the probability of improvement over Random (rliable: pip install 'oprl[stats]').
#
#   examples/acquisition_bench.sh [--quick] [--out DIR] [--seeds N] [--datasets LIST]
#                                 [--acqs LIST] [--steps N]
#
# Per dataset (the paper's schedules): maze2d-umaze and maze2d-medium 5 initial pairs + 10
# rounds of 1, halfcheetah-random 50 + 15 rounds of 10. Per seed s, one pool (oprl's default:
# 1,000 snippets of 50 steps, 10,000 pairs, 1,000 held-out pairs, seed s) shared by every
# acquisition; each (acquisition, seed) is `oprl learn-reward DATA --acq ACQ --seed s`
# [--tie-break T for ACQ@T], run in one process by benchmarks/acquisition_table.py (the
# dataset is read once). A run whose summary.json exists is not run again, so the script can
# be stopped and re-run to continue.
#
#   --seeds N        seeds 0..N-1 (9)
#   --datasets LIST  comma-separated (maze2d-umaze,maze2d-medium,halfcheetah-random)
#   --acqs LIST      comma-separated acquisitions, ACQ@TIE for an explicit tie-break;
#                    random~dropout: random queries on an MC-dropout model (drop-*'s control)
#   --steps N        steps collected per dataset (1,000,000, the paper's)
#   --quick          a tiny check of the whole chain (the test suite runs it): 20,000 umaze
#                    steps, 2 seeds, 4 acquisitions, 2 rounds of 2 queries, a small pool
#
# Writes OUT/data/*.h5, OUT/runs/DATASET/ACQ-seedS/ (learn-reward's files), OUT/tables/;
# prints the path of OUT/tables/tables.md.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(dirname "$HERE")
PY=${PYTHON:-python}
OUT=acq-bench
SEEDS=9
DATASETS=maze2d-umaze,maze2d-medium,halfcheetah-random
ACQS=random,ensem-dis@random,ensem-dis@soft,ensem-dis@first,ensem-info,ensem-soft,ensem-ent,ensem-kcenter,drop-dis@random,drop-dis@soft,drop-info,drop-soft,drop-ent,drop-kcenter
STEPS=1000000
QUICK=0
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) QUICK=1 ;;
    --out) OUT=$2; shift ;;
    --seeds) SEEDS=$2; shift ;;
    --datasets) DATASETS=$2; shift ;;
    --acqs) ACQS=$2; shift ;;
    --steps) STEPS=$2; shift ;;
    -h|--help) sed -n '2,29p' "$0"; exit 0 ;;
    *) echo "acquisition_bench.sh: error: unknown option '$1'; see --help" >&2; exit 2 ;;
  esac
  shift
done
EXTRA=()
if [ "$QUICK" = 1 ]; then
  STEPS=20000; SEEDS=2; DATASETS=maze2d-umaze; ACQS=random,ensem-dis@soft,ensem-kcenter,random~dropout
  EXTRA=(--snippets 60 --pairs 300 --heldout 60)
fi
mkdir -p "$OUT/data" "$OUT/runs"
say() { printf '== %s\n' "$*" >&2; }
seeds=$(seq -s, 0 $((SEEDS - 1)))
IFS=, read -r -a dsets <<< "$DATASETS"
for d in "${dsets[@]}"; do
  data="$OUT/data/$d.h5"
  if [ ! -e "$data" ]; then
    say "collect $d ($STEPS steps)"
    oprl collect "$d" --steps "$STEPS" --seed 0 -o "$data" >/dev/null
  fi
  case "$d" in
    halfcheetah*) sched=(--initial 50 --per-round 10 --rounds 15) ;;
    *) sched=(--initial 5 --per-round 1 --rounds 10) ;;
  esac
  [ "$QUICK" = 1 ] && sched=(--initial 4 --per-round 2 --rounds 2)
  mkdir -p "$OUT/runs/$d"
  say "$d: ${sched[*]}, seeds $seeds, acquisitions $ACQS"
  "$PY" "$ROOT/benchmarks/acquisition_table.py" "$data" --out "$OUT/runs/$d" --resume \
    --seeds "$seeds" --acqs "$ACQS" "${sched[@]}" "${EXTRA[@]}" >"$OUT/runs/$d/table.md.tmp" \
    2> >(tee -a "$OUT/runs/$d.log" >&2) || { echo "acquisition_bench.sh: error: $d failed" >&2; exit 1; }
  mv "$OUT/runs/$d/table.md.tmp" "$OUT/runs/$d/table.md"
done
oprl table "$OUT/runs" -o "$OUT/tables" --force
