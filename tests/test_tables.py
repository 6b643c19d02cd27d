"""`oprl table`: result files -> the paper's tables (markdown / JSON / CSV) and PNG curves.

The inputs here are written with the real file formats (eval reports through
formats.eval_report, learn-reward summaries as learn-reward writes them, degradation results
as the API writes them) with chosen numbers, so that the aggregation can be checked against
hand-computed means and standard errors; examples/oprl_table.sh's test runs the real chain.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from oprl_cli.formats.common import Provenance, sha256_file
from oprl_cli.formats.eval_report import EvalReport, write_eval_report
from oprl_cli.rl.evaluate import summarize


def _se(v):
    v = np.asarray(v, float)
    return float(v.std(ddof=1) / math.sqrt(len(v)))


def learn_run(folder: Path, acq: str, seed: int, acc: list[float], rounds: int = 2,
              keep: bool = False) -> Path:
    """A learn-reward folder: summary.json and a reward.h5 (any content: matched by SHA)."""
    folder.mkdir(parents=True)
    (folder / "reward.h5").write_bytes(f"model {acq} {seed}".encode())
    if keep:
        for r in range(rounds + 1):
            (folder / f"reward-{r:02d}.h5").write_bytes(f"model {acq} {seed} r{r}".encode())
    hist = [{"round": r, "labels": 5 + r, "heldout_accuracy": acc[r], "acquisition": acq}
            for r in range(rounds + 1)]
    (folder / "summary.json").write_text(json.dumps({
        "dataset": str(folder / "no-such-dataset" / "maze2d-umaze.h5"), "acquisition": acq,
        "initial": 5, "per_round": 1, "rounds": rounds, "seed": seed,
        "reward": str(folder / "reward.h5"), "history": hist}))
    return folder / "reward.h5"


def eval_report(path: Path, models: list[Path | None], returns: list[list[float]],
                random_return=10.0, gt_return=110.0) -> Path:
    """An eval report of policies trained on data relabelled with ``models`` (one unit each)."""
    pols = [{"path": f"policy-{i}.h5", "algo": "awr",
             "reward": ({"source": "model", "model": str(m), "model_sha256": sha256_file(m)}
                        if m is not None else {"source": "ground-truth"})}
            for i, m in enumerate(models)]
    r = np.asarray(returns, np.float64)
    refs = {"random_return": random_return, "gt_return": gt_return}
    rep = EvalReport(returns=r, lengths=np.full(r.shape, 300, np.int64),
                     unit_policy=np.arange(len(models)), unit_seed=np.zeros(len(models), int),
                     policies=pols, env={"id": "PointMaze_UMazeDense-v3"}, reward="env",
                     episode_steps=300, references=refs,
                     summary=summarize(r, None, refs if random_return is not None else {}))
    write_eval_report(rep, path, Provenance.make(inputs=[]))
    return path


@pytest.fixture
def results(tmp_path):
    """2 acquisitions x 3 seeds, each policy evaluated on 2 episodes."""
    root = tmp_path / "res"
    scores = {"random": [50.0, 70.0, 90.0], "ensem-dis": [80.0, 95.0, 101.0]}
    for s in range(3):
        models, rets = [], []
        for acq in scores:
            m = learn_run(root / acq / f"seed{s}", acq, s, [0.6 + 0.01 * s, 0.7, 0.8 + s * 0.02])
            models.append(m)
            ret = 10.0 + scores[acq][s]  # score = 100 (R - 10) / (110 - 10) = R - 10
            rets.append([ret - 1.0, ret + 1.0])
        eval_report(root / f"eval-seed{s}.h5", models, rets)
    # the GT-reward policy's own report and an unrelated file are ignored
    eval_report(root / "gt-eval.h5", [None], [[110.0, 110.0]], None, None)
    (root / "notes.json").write_text("{}")
    return root, scores


def test_oprl_table_is_the_mean_and_se_over_seeds(results, tmp_path, cli):
    root, scores = results
    r = cli("table", str(root), "-o", str(tmp_path / "t"))
    assert r.code == 0, r.err
    assert r.out.strip() == str(tmp_path / "t" / "tables.md")
    data = json.loads((tmp_path / "t" / "oprl.json").read_text())
    assert data["acquisitions"] == ["random", "ensem-dis"]
    (row,) = data["rows"]
    assert row["dataset"] == "maze2d-umaze" and row["labels"] == 7
    for acq, sc in scores.items():
        c = row["cells"][acq]
        assert c["n"] == 3 and c["seeds"] == [0, 1, 2]
        assert c["mean"] == pytest.approx(np.mean(sc))
        assert c["se"] == pytest.approx(_se(sc))
        assert c["values"] == pytest.approx(sc)
    assert row["random_return"] == pytest.approx(10.0) and row["gt_return"] == 110.0
    md = (tmp_path / "t" / "oprl.md").read_text()
    assert "| maze2d-umaze |" in md and "EnsemDis" in md and "Random" in md
    assert f"{np.mean(scores['ensem-dis']):.1f} ± {_se(scores['ensem-dis']):.1f} (n=3)" in md
    with open(tmp_path / "t" / "oprl.csv") as f:
        rows = list(csv.DictReader(f))
    assert [x["acquisition"] for x in rows] == ["random", "ensem-dis"]
    assert float(rows[1]["mean"]) == pytest.approx(np.mean(scores["ensem-dis"]))


def test_reference_returns_are_means_over_seeds(tmp_path, cli):
    """Seed 0 with three acquisitions, seed 1 with one: the reference columns are the mean of
    the two seeds' references, not of the four policies' (which would weight seed 0 3:1)."""
    root = tmp_path / "res"
    acqs = {0: ["random", "ensem-dis", "drop-dis"], 1: ["random"]}
    gt = {0: 150.0, 1: 110.0}
    for s, names in acqs.items():
        models = [learn_run(root / a / f"seed{s}", a, s, [0.6, 0.7, 0.8]) for a in names]
        eval_report(root / f"eval-seed{s}.h5", models, [[60.0, 60.0]] * len(models),
                    random_return=10.0 * (s + 1), gt_return=gt[s])
    r = cli("table", str(root), "-o", str(tmp_path / "t"))
    assert r.code == 0, r.err
    (row,) = json.loads((tmp_path / "t" / "oprl.json").read_text())["rows"]
    assert row["gt_return"] == pytest.approx(130.0)   # (150 + 110) / 2, not 140
    assert row["random_return"] == pytest.approx(15.0)  # (10 + 20) / 2, not 12.5
    assert row["cells"]["random"]["n"] == 2 and row["cells"]["drop-dis"]["n"] == 1


def test_accuracy_table_and_curve(results, tmp_path, cli):
    root, _ = results
    r = cli("table", str(root), "-o", str(tmp_path / "t"))
    assert r.code == 0, r.err
    acc = json.loads((tmp_path / "t" / "accuracy.json").read_text())["rows"]
    assert [a["acquisition"] for a in acc] == ["random", "ensem-dis"]
    pts = acc[0]["points"]
    assert [p["labels"] for p in pts] == [5, 6, 7]
    assert pts[0]["mean"] == pytest.approx(np.mean([0.60, 0.61, 0.62]))
    assert pts[2]["se"] == pytest.approx(_se([0.80, 0.82, 0.84]))
    md = (tmp_path / "t" / "accuracy.md").read_text()
    assert "| Acquisition | 5 | 6 | 7 |" in md
    png = tmp_path / "t" / "accuracy-maze2d-umaze.png"
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert im.shape[0] > 200 and im.shape[1] > 300
    # the first two series' colours (Okabe-Ito blue and vermillion) are drawn
    for c in [(0, 114, 178), (213, 94, 0)]:
        assert (np.abs(im - np.array(c)).sum(axis=2) < 40).sum() > 50, c
    # no return curve without evaluations of earlier rounds' models
    assert not list((tmp_path / "t").glob("return-*.png"))


def test_return_curve_from_kept_models(tmp_path, cli):
    root = tmp_path / "res"
    for s in range(2):
        learn_run(root / "ensem-dis" / f"seed{s}", "ensem-dis", s, [0.6, 0.7, 0.8], keep=True)
        f = root / "ensem-dis" / f"seed{s}"
        models = [f / "reward-00.h5", f / "reward-01.h5", f / "reward.h5"]
        eval_report(root / f"eval-{s}.h5", models, [[30.0 + s], [60.0 + s], [90.0 + s]])
    r = cli("table", str(root), "-o", str(tmp_path / "t"), "--json")
    assert r.code == 0, r.err
    files = json.loads(r.out)["files"]
    assert any(f.endswith("return-maze2d-umaze.png") for f in files)
    (curve,) = json.loads((tmp_path / "t" / "oprl.json").read_text())["return_curves"]
    assert [p["labels"] for p in curve["points"]] == [5, 6, 7]
    assert [p["mean"] for p in curve["points"]] == pytest.approx([20.5, 50.5, 80.5])


def test_degradation_rows(tmp_path, cli):
    def deg(name, algo, gt, avg, zero, rnd, pct, file=None):
        st = lambda v: {"mean": float(np.mean(v)), "se": _se(v), "iqm": float(np.mean(v)),  # noqa: E731
                        "returns": list(v), "success_rate": None}
        obj = {"dataset": str(tmp_path / f"{name}.h5"), "algo": algo, "seeds": 3,
               "table": {"gt": st(gt), "avg": st(avg), "zero": st(zero)}, "random": st(rnd),
               "degradation_pct": pct, "pct_denominator": "range",
               "degradation_pct_by": {"range": pct, "abs-gt": 70.0}, "references": {},
               "jobs": []}
        p = tmp_path / "deg" / (file or f"{name}-{algo}.degradation.json")
        p.parent.mkdir(exist_ok=True)
        p.write_text(json.dumps(obj))
        return p

    deg("maze2d-medium", "awr", [130, 135, 140], [30, 31, 32], [34, 35, 36], [44, 45, 46], 86.3)
    deg("maze2d-umaze", "iql", [100, 101, 102], [50, 51, 52], [55, 56, 57], [49, 50, 51], 85.0)
    deg("maze2d-umaze", "awr", [104, 105, 106], [56, 57, 58], [55, 56, 57], [49, 50, 51], 87.3)
    r = cli("table", str(tmp_path / "deg"), "-o", str(tmp_path / "t"))
    assert r.code == 0, r.err
    rows = json.loads((tmp_path / "t" / "degradation.json").read_text())["rows"]
    # the paper's dataset order, AWR before IQL
    assert [(x["dataset"], x["algo"]) for x in rows] == [
        ("maze2d-umaze", "awr"), ("maze2d-umaze", "iql"), ("maze2d-medium", "awr")]
    assert rows[0]["gt"]["mean"] == pytest.approx(105) and rows[0]["degradation_pct"] == 87.3
    md = (tmp_path / "t" / "degradation.md").read_text()
    assert f"| maze2d-medium | AWR | 135.0 ± {_se([130, 135, 140]):.1f} |" in md
    # both denominators where the results file carries both (oprl degradation writes them)
    assert "| Degr. % (range) | Degr. % (abs(GT)) |" in md
    assert rows[2]["degradation_pct_by"] == {"range": 86.3, "abs-gt": 70.0}
    assert "| 86.3 | 70.0 |" in md
    assert not (tmp_path / "t" / "oprl.md").exists()
    # a second result for the same dataset and algorithm is ambiguous
    deg("maze2d-umaze", "awr", [1, 2, 3], [1, 2, 3], [1, 2, 3], [1, 2, 3], 0.0, "again.json")
    r = cli("table", str(tmp_path / "deg"), "-o", str(tmp_path / "t2"))
    assert r.code == 2 and "second degradation result" in r.err
    assert len(r.err.strip().splitlines()) == 1


def test_bad_inputs_are_one_line_errors(results, tmp_path, cli):
    root, _ = results
    # a file that is none of the three kinds, named explicitly
    r = cli("table", str(root / "notes.json"), "-o", str(tmp_path / "t"))
    assert r.code == 2 and "notes.json" in r.err and len(r.err.strip().splitlines()) == 1
    r = cli("table", str(tmp_path / "missing"), "-o", str(tmp_path / "t"))
    assert r.code == 2 and "no such file" in r.err
    # nothing to aggregate
    (tmp_path / "empty").mkdir()
    r = cli("table", str(tmp_path / "empty"), "-o", str(tmp_path / "t"))
    assert r.code == 2 and "no results" in r.err
    # an existing output needs --force
    assert cli("table", str(root), "-o", str(tmp_path / "t")).code == 0
    r = cli("table", str(root), "-o", str(tmp_path / "t"))
    assert r.code == 2 and "--force" in r.err
    assert cli("table", str(root), "-o", str(tmp_path / "t"), "--force").code == 0
    # a learned-reward policy evaluated without --random-return / --gt-return has no score
    m = root / "random" / "seed0" / "reward.h5"
    eval_report(root / "eval-seed0.h5", [m], [[50.0, 51.0]], None, None)
    r = cli("table", str(root), "-o", str(tmp_path / "t3"))
    assert r.code == 2 and "--gt-return" in r.err and "eval-seed0.h5" in r.err


def test_paths_from_stdin(results, tmp_path, cli):
    root, scores = results
    files = sorted(str(p) for p in root.rglob("summary.json")) + \
        sorted(str(p) for p in root.glob("eval-seed*.h5"))
    r = cli("table", "-o", str(tmp_path / "t"), input="\n".join(files) + "\n")
    assert r.code == 0, r.err
    row = json.loads((tmp_path / "t" / "oprl.json").read_text())["rows"][0]
    assert row["cells"]["ensem-dis"]["values"] == pytest.approx(scores["ensem-dis"])
    r = cli("table", "-o", str(tmp_path / "t2"), input="")
    assert r.code == 2 and "stdin" in r.err


def test_unlinked_policy_is_left_out_with_a_note(results, tmp_path, cli):
    root, scores = results
    stray = tmp_path / "stray.h5"
    stray.write_bytes(b"a reward model of no run given")
    eval_report(root / "stray-eval.h5", [stray], [[99.0, 99.0]])
    r = cli("table", str(root), "-o", str(tmp_path / "t"))
    # rich wraps stderr: a long path may break mid-word, a phrase at a space
    assert r.code == 0 and "stray-eval.h5" in r.err.replace("\n", "")
    assert "left out" in " ".join(r.err.split())
    row = json.loads((tmp_path / "t" / "oprl.json").read_text())["rows"][0]
    assert row["cells"]["random"]["values"] == pytest.approx(scores["random"])


def test_nice_ticks():
    from oprl_cli.tables.plot import nice_ticks

    assert nice_ticks(0.55, 0.83) == pytest.approx([0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85])
    assert nice_ticks(5, 10) == [5, 6, 7, 8, 9, 10]
    t = nice_ticks(-3.2, 117.0)
    assert t[0] <= -3.2 and t[-1] >= 117.0 and t[1] - t[0] == 20
