"""examples/crowd.sh --quick: a --serve --active server, five simulated annotators through its
HTTP API (K = 3), the merge, and a reward fitted from the merged labels."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from oprl_cli.formats.labels import read_labels

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "crowd.sh"


def _has_merge() -> bool:
    r = subprocess.run([sys.executable, "-m", "oprl_cli", "labels", "merge", "--help"],
                       capture_output=True, text=True)
    return r.returncode == 0


def test_crowd_quick(tmp_path):
    if not _has_merge():
        pytest.skip("`oprl labels merge` is not in this tree (it comes with issue 25's other "
                    "half)")
    bindir = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get("PATH", ""))
    env.pop("OPRL", None)
    out = tmp_path / "crowd"
    p = subprocess.run(["bash", str(SCRIPT), "--quick", "--out", str(out)], capture_output=True,
                       text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines() == [str(out / "reward.h5")]
    lab = read_labels(out / "crowd.h5")
    assert len(lab) == 4 * 3  # 4 pairs, each asked of K = 3 different annotators
    keys = {}
    for i in range(len(lab)):
        keys.setdefault((int(lab.start_a[i]), int(lab.start_b[i])), set()).add(lab.annotator[i])
    assert len(keys) == 4 and all(len(v) == 3 for v in keys.values())
    assert set(lab.annotator) <= {f"ann-{i}" for i in range(5)}
    assert len(read_labels(out / "merged.h5")) == 4
