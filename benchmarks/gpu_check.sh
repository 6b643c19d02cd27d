#!/usr/bin/env bash
# The GPU path, proven when a GPU is lent (issue 27, item 5): one prepared script for one call.
#
# What it does, each step under its own `timeout`, about 8 minutes at most in all:
#   1. python -m pytest -m cuda tests/test_cuda.py     every --device cuda path against the CPU
#   2. benchmarks/bench_vs_d3rlpy.py --device cuda     oprl and d3rlpy 2.8.1, both on the GPU
#   3. benchmarks/bench_awr_sweep.py DATA --what table --device cuda
#   4. benchmarks/bench_relabel.py --dataset DATA --device cuda --precision float32,bfloat16
#   5. benchmarks/bench_live_latency.py --dataset DATA --answers 15 --verify --device cuda
# DATA is made here: 1M synthetic transitions of maze2d-umaze's shape (4-D observations, 2-D
# actions, 300-step episodes; benchmarks/bench_rl.py's synthetic()). The GPU machine cannot
# collect the real umaze (no MuJoCo there, no network), and these timings depend on the sizes,
# not on the values. Record that beside the figures.
#
# Where it runs: the device tool's machine (nvidia-h100-x1: one H100, 16 cores, no network),
# in the repository root of a copy of the working tree, e.g.
#     run(command="bash benchmarks/gpu_check.sh", carry=[".whl"], timeout_s=560)
# It installs nothing from the network and builds nothing. It expects there:
#   * a python3 (or $PYTHON) with a CUDA build of torch, numpy, h5py, imageio, pillow and
#     pytest: the tool's 'cuda' image has them (its torch is 2.11.0+cu130, not the 2.13.0 that
#     pyproject.toml pins: say so beside the figures). oprl is not installed: PYTHONPATH is the
#     repository root. The compiled step loop is CPU-only; the CPU reference runs of the tests
#     build it if that machine has a C compiler, else they fall back to torch's loop.
#   * .whl/ (ignored by git, so name it in carry): wheels of what the image lacks, fetched
#     beforehand on a machine that reaches PyPI (this one, at no device time) with
#         bash benchmarks/gpu_check.sh --fetch-wheels
#     .whl/oprl/   oprl's pins the image may lack or hold in other versions (typer 0.29.3 and
#                  pydantic, rich 15.0.0, gymnasium 1.4.0 for the degradation tests' Pendulum)
#     .whl/d3rlpy/ d3rlpy 2.8.1 and what it needs beside the image's packages (gymnasium
#                  1.0.0, gym 0.26.2 built here from its sdist, ...; scikit-learn and scipy
#                  it takes from the image), installed apart from oprl's: the two gymnasium
#                  pins conflict, which is why d3rlpy has its own venv at home
#     Without .whl/oprl the image's typer and rich are used and the degradation tests skip;
#     without .whl/d3rlpy (or if it does not import) step 2 is left out, the summary says so
#     (on a development machine bench_vs_d3rlpy.py's own venv is used instead).
#
# What comes back: $OUT/ (set by the device tool; ./gpu-out elsewhere) holds env.txt (machine,
# driver, versions), one NAME.txt per step and summary.txt (each step's exit code and
# seconds): 7 files, within the tool's 8. The figures go into PERFORMANCE.md, section "The GPU
# path (issue 27 item 5)", under the machine's name that env.txt gives.
#
#     bash benchmarks/gpu_check.sh --fetch-wheels   # here, with PyPI: fill .whl/
#     bash benchmarks/gpu_check.sh --dry-run        # here, on the CPU: every step at tiny
#                                                   # sizes with --device cpu (the plumbing)
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
WHEELS=${WHEELS:-$ROOT/.whl}
PY=${PYTHON:-python3}

# exact versions: oprl's pins (pyproject.toml) and what they need; d3rlpy's side as its venv at
# home has it (bench_vs_d3rlpy.py creates that venv with pip install torch d3rlpy==2.8.1)
OPRL_WHEELS=(typer==0.29.3 rich==15.0.0 pydantic==2.14.4 pydantic-core==2.50.5
             annotated-types==0.8.0 typing-inspection==0.4.5 annotated-doc==0.0.7
             shellingham==1.5.4 typing-extensions==4.16.0 markdown-it-py==4.4.0 mdurl==0.1.2
             pygments==2.21.1 gymnasium==1.4.0 farama-notifications==0.0.6 cloudpickle==3.1.3)
D3RLPY_WHEELS=(d3rlpy==2.8.1 gymnasium==1.0.0 farama-notifications==0.0.6 gym-notices==0.1.0
               dataclasses-json==0.6.7 marshmallow==3.26.2 structlog==26.1.0
               typing-inspect==0.9.0 mypy-extensions==1.2.0 typing-extensions==4.16.0
               cloudpickle==3.1.3 tqdm==4.70.2)
D3RLPY_SDISTS=(gym==0.26.2)  # no wheel on PyPI: built into one here (pure Python)

fetch_wheels() {  # for CPython 3.12 on x86-64 Linux, the image's
  local plat=(--only-binary=:all: --python-version 3.12 --implementation cp
              --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64
              --platform manylinux2014_x86_64)
  mkdir -p "$WHEELS/oprl" "$WHEELS/d3rlpy"
  "$PY" -m pip download --quiet --no-deps "${plat[@]}" -d "$WHEELS/oprl" "${OPRL_WHEELS[@]}" &&
    "$PY" -m pip download --quiet --no-deps "${plat[@]}" -d "$WHEELS/d3rlpy" \
      "${D3RLPY_WHEELS[@]}" &&
    "$PY" -m pip wheel --quiet --no-deps -w "$WHEELS/d3rlpy" "${D3RLPY_SDISTS[@]}" || return 1
  du -sh "$WHEELS"/*
  echo "wheels in $WHEELS; it must stay out of git (.gitignore has /.whl/) and travel with" \
       "carry=[\".whl\"]"
}

tree_hash() {  # of the sources that ran: bash benchmarks/gpu_check.sh --tree-hash, anywhere
  find oprl_cli benchmarks tests -type f \( -name '*.py' -o -name '*.c' -o -name '*.sh' \) \
    -not -path '*/__pycache__/*' | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -c1-16
}

DRY=0
case "${1:-}" in
  --fetch-wheels) fetch_wheels; exit ;;
  --tree-hash) tree_hash; exit ;;
  --dry-run) DRY=1 ;;
  "") ;;
  *) echo "usage: bash benchmarks/gpu_check.sh [--fetch-wheels | --dry-run | --tree-hash]" >&2
     exit 2 ;;
esac

OUT=${OUT:-$ROOT/gpu-out}
mkdir -p "$OUT"
WORK=$(mktemp -d /tmp/oprl-gpu-check.XXXXXX)
SUMMARY=$OUT/summary.txt
ENVF=$OUT/env.txt
: >"$SUMMARY"
DEV=cuda
[ $DRY = 1 ] && DEV=cpu
export PYTHONUNBUFFERED=1 MUJOCO_GL=egl

note() { echo "$*" | tee -a "$SUMMARY"; }

# ---- the machine and the Python it offers ------------------------------------------------------
{
  echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "host: $(uname -srm); $(nproc) cores; $(free -g 2>/dev/null | awk '/Mem:/{print $2 " GiB"}')"
  echo "cpu: $(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2-)"
  if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>&1
  else
    echo "nvidia-smi: not found"
  fi
  echo "tree: $(git -C "$ROOT" log -1 --format='%H %cI %s' 2>/dev/null || echo 'no git here')"
  # tree_hash (below) run in a checkout says whether it is the tree that ran here
  echo "tree hash: $(tree_hash)"
  echo "dry run: $DRY (device $DEV)"
} >"$ENVF" 2>&1

SITE_OPRL=$WORK/site-oprl
SITE_D3=$WORK/site-d3rlpy
if ls "$WHEELS"/oprl/*.whl >/dev/null 2>&1; then
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$SITE_OPRL" \
    "$WHEELS"/oprl/*.whl >>"$ENVF" 2>&1 && echo "installed $WHEELS/oprl into $SITE_OPRL" >>"$ENVF" \
    || note "could not install $WHEELS/oprl (see env.txt); going on with the image's packages"
else
  echo "no $WHEELS/oprl: the image's typer and rich; no gymnasium (degradation tests skip)" >>"$ENVF"
fi
export PYTHONPATH="$ROOT:$SITE_OPRL${PYTHONPATH:+:$PYTHONPATH}"
"$PY" - >>"$ENVF" 2>&1 <<'EOF'
import importlib.metadata as md
import platform
import sys

import torch

print(f"python {platform.python_version()} at {sys.executable}")
print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, cuDNN "
      f"{torch.backends.cudnn.version()}, GPUs {torch.cuda.device_count()}"
      + "".join(f"; {i}: {torch.cuda.get_device_name(i)}" for i in range(torch.cuda.device_count())))
print("tf32 matmul allowed:", torch.backends.cuda.matmul.allow_tf32)
for n in ("numpy", "h5py", "typer", "rich", "pydantic", "gymnasium", "imageio", "pillow",
          "pytest"):
    try:
        print(f"  {n} {md.version(n)}")
    except md.PackageNotFoundError:
        print(f"  {n}: missing")
import oprl_cli
print("oprl from", oprl_cli.__file__)
EOF
if [ $DRY = 0 ] && ! "$PY" -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
  note "no CUDA GPU visible to $PY (see env.txt): nothing to check here"
  exit 2
fi

# ---- d3rlpy's side: its own packages, through a python that puts them first -------------------
D3ARGS=(skip)
if ls "$WHEELS"/d3rlpy/*.whl >/dev/null 2>&1; then
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$SITE_D3" \
    "$WHEELS"/d3rlpy/*.whl >>"$ENVF" 2>&1 || note "could not install $WHEELS/d3rlpy"
  mkdir -p "$WORK/d3rlpy-venv/bin"
  PYABS=$("$PY" -c 'import sys; print(sys.executable)')
  printf '#!/bin/sh\nPYTHONPATH="%s" exec "%s" "$@"\n' "$SITE_D3" "$PYABS" \
    >"$WORK/d3rlpy-venv/bin/python"
  chmod +x "$WORK/d3rlpy-venv/bin/python"
  if "$WORK/d3rlpy-venv/bin/python" -c "import d3rlpy; print('d3rlpy', d3rlpy.__version__, \
      'on torch', __import__('torch').__version__)" >>"$ENVF" 2>&1; then
    D3ARGS=(--venv "$WORK/d3rlpy-venv")
  else
    echo "d3rlpy from $WHEELS/d3rlpy does not import here (above)" >>"$ENVF"
  fi
fi
if [ "${D3ARGS[*]}" = skip ] && [ -x "$HOME/.cache/oprl-bench/d3rlpy-venv/bin/python" ]; then
  D3ARGS=()  # bench_vs_d3rlpy.py's own venv (a development machine)
  echo "d3rlpy: bench_vs_d3rlpy.py's own venv in ~/.cache/oprl-bench" >>"$ENVF"
fi

# ---- the data ------------------------------------------------------------------------------------
N=1000000
[ $DRY = 1 ] && N=30000
DATA=$WORK/umaze-shaped.h5
"$PY" - "$DATA" "$N" >>"$ENVF" 2>&1 <<'EOF'
import sys
import time

sys.path.insert(0, "benchmarks")
from bench_rl import synthetic
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset

t = time.perf_counter()
ds = synthetic(int(sys.argv[2]), 4, 2, 300)
ds.meta["name"] = "synthetic umaze-shaped"
write_dataset(ds, sys.argv[1], Provenance.make(seed=0), fmt="hdf5")
print(f"data: {len(ds):,} synthetic transitions (4-D obs, 2-D actions, 300-step episodes) -> "
      f"{sys.argv[1]} in {time.perf_counter() - t:.1f} s")
EOF
[ -f "$DATA" ] || { note "could not make the data set (see env.txt)"; exit 1; }

# ---- the steps -----------------------------------------------------------------------------------
step() {  # step NAME TIMEOUT_S COMMAND...: output to $OUT/NAME.txt, a line in summary.txt
  local name=$1 limit=$2
  shift 2
  local t0=$SECONDS
  echo "\$ $*" >"$OUT/$name.txt"
  timeout -k 10 "$limit" "$@" >>"$OUT/$name.txt" 2>&1
  local rc=$?
  local why=""
  [ $rc = 124 ] || [ $rc = 137 ] && why="  TIMED OUT after ${limit}s"
  note "$(printf '%-19s exit %-3s %4ss%s' "$name" "$rc" "$((SECONDS - t0))" "$why")"
  tail -n 4 "$OUT/$name.txt"
}

note "gpu_check: device $DEV; data $N transitions; outputs in $OUT"
step test_cuda 150 "$PY" -m pytest -m cuda tests/test_cuda.py -v -ra --tb=short \
  -p no:cacheprovider

if [ "${D3ARGS[*]}" = skip ]; then
  note "bench_vs_d3rlpy     left out: no $WHEELS/d3rlpy (bash benchmarks/gpu_check.sh --fetch-wheels)"
elif [ $DRY = 1 ]; then
  step bench_vs_d3rlpy 100 "$PY" benchmarks/bench_vs_d3rlpy.py --device "$DEV" --no-install \
    "${D3ARGS[@]}" --algos bc,awr --seconds 0.3 --repeats 1 --transitions 5000
else
  step bench_vs_d3rlpy 100 "$PY" benchmarks/bench_vs_d3rlpy.py --device "$DEV" --no-install \
    "${D3ARGS[@]}" --seconds 1 --repeats 3
fi

if [ $DRY = 1 ]; then
  AWR_SET=(--iterations 1 --set critic_steps=20 --set actor_steps=40)
else
  AWR_SET=(--iterations 2)
fi
step bench_awr_sweep 60 "$PY" benchmarks/bench_awr_sweep.py "$DATA" --what table --device "$DEV" \
  "${AWR_SET[@]}"

step bench_relabel 60 "$PY" benchmarks/bench_relabel.py --dataset "$DATA" --device "$DEV" \
  --precision float32,bfloat16 --workdir "$WORK/relabel"

if [ $DRY = 1 ]; then
  LIVE=(--answers 2 --think-s 0.3 --snippets 40 --pairs 200 --members 2)
else
  LIVE=(--answers 15)
fi
step bench_live_latency 90 "$PY" benchmarks/bench_live_latency.py --dataset "$DATA" --device "$DEV" \
  --verify --workdir "$WORK/live" "${LIVE[@]}"

rm -rf "$WORK"
note "gpu_check: done; the figures go into PERFORMANCE.md under the machine in env.txt"
