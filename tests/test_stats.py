"""The statistics layer of `oprl table` (oprl_cli.tables.stats, rliable): IQM with
stratified-bootstrap intervals, the probability of improvement and paired per-seed differences,
checked against direct numpy computations on small fixed arrays."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from oprl_cli.errors import OprlError

pytest.importorskip("rliable.library", reason="rliable (pip install 'oprl[stats]') is needed")

from oprl_cli.tables import stats  # noqa: E402


def direct_poi(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(((x[:, None] > y[None]) + 0.5 * (x[:, None] == y[None])).mean())


def direct_iqm(v):
    """Trim floor(n/4) values from each end, mean of the rest (scipy's trim_mean(v, 0.25))."""
    v = np.sort(np.asarray(v, float))
    k = int(0.25 * v.size)
    return float(v[k:v.size - k].mean())


def test_iqm_is_the_trimmed_mean_and_its_interval_brackets_it():
    v = [0.9, 0.1, 0.5, 0.7, 0.3, 0.8, 0.2, 0.6, 0.4]  # 9 seeds: the middle 5 are 0.3 .. 0.7
    st = stats.iqm_interval(v, reps=2000, seed=0)
    assert st["n"] == 9 and math.isclose(st["iqm"], 0.5) and math.isclose(direct_iqm(v), 0.5)
    assert st["lo"] < 0.5 < st["hi"] and 0.1 <= st["lo"] and st["hi"] <= 0.9
    # the same bootstrap done directly: resample seeds with replacement, IQM, percentiles
    rng = np.random.default_rng(1)
    boots = [direct_iqm(rng.choice(v, len(v))) for _ in range(4000)]
    lo, hi = np.percentile(boots, [2.5, 97.5])
    assert abs(st["lo"] - lo) < 0.05 and abs(st["hi"] - hi) < 0.05
    # seeded: the same numbers again; constant inputs: a zero-width interval
    assert stats.iqm_interval(v, reps=2000, seed=0) == st
    c = stats.iqm_interval([0.8] * 5, reps=500)
    assert math.isclose(c["lo"], 0.8) and math.isclose(c["hi"], 0.8)
    one = stats.iqm_interval([0.7])
    assert one["iqm"] == 0.7 and one["lo"] is None
    assert stats.iqm_interval([None, float("nan")])["n"] == 0


def test_probability_of_improvement_counts_ties_half():
    x, y = [3.0, 4.0, 5.0], [1.0, 2.0, 3.0]
    imp = stats.improvement(dict(enumerate(x)), dict(enumerate(y)), reps=1000)
    assert math.isclose(imp["poi"], 8.5 / 9) and math.isclose(direct_poi(x, y), 8.5 / 9)
    assert 0.0 <= imp["poi_lo"] <= imp["poi"] <= imp["poi_hi"] <= 1.0
    p = imp["paired"]
    assert p["diffs"] == [2.0, 2.0, 2.0] and p["wins"] == 3 and p["losses"] == 0
    assert p["mean_diff"] == 2.0 and p["diff_lo"] == 2.0 and p["diff_hi"] == 2.0


def test_improvement_interval_is_seeded():
    """rliable's independent bootstrap draws from numpy's global generator: the same seed still
    gives the same interval, and the global generator is left as it was."""
    x = {i: 0.8 + 0.01 * ((i * 7) % 9) for i in range(9)}
    y = {i: 0.79 + 0.01 * ((i * 4) % 9) for i in range(9)}
    np.random.seed(123)
    before = np.random.random()
    np.random.seed(123)
    a = stats.improvement(x, y, reps=500, seed=3)
    assert np.random.random() == before
    np.random.seed(999)
    b = stats.improvement(x, y, reps=500, seed=3)
    assert (a["poi_lo"], a["poi_hi"]) == (b["poi_lo"], b["poi_hi"])


def test_paired_differences_use_the_common_seeds_only():
    x = {0: 1.0, 1: 2.0, 2: 3.0, 5: 9.0}
    y = {0: 0.0, 1: 2.0, 2: 4.0, 7: 0.0}
    imp = stats.improvement(x, y, reps=500)
    p = imp["paired"]
    assert p["seeds"] == [0, 1, 2] and p["diffs"] == [1.0, 0.0, -1.0]
    assert (p["wins"], p["ties"], p["losses"]) == (1, 1, 1)
    assert p["mean_diff"] == 0.0 and p["p_better"] == 0.5
    assert p["diff_lo"] < 0 < p["diff_hi"]
    # the unpaired probability uses every run of both
    assert math.isclose(imp["poi"], direct_poi(list(x.values()), list(y.values())))


def test_significance_is_the_interval_above_one_half():
    y = {s: 0.80 + 0.001 * s for s in range(9)}
    better = {s: 0.90 + 0.001 * s for s in range(9)}
    same = {s: 0.80 + 0.001 * ((s * 5) % 9) for s in range(9)}
    b = stats.improvement(better, y, reps=1000)
    assert b["poi"] == 1.0 and b["poi_lo"] == 1.0 and b["significant"]
    s = stats.improvement(same, y, reps=1000)
    assert math.isclose(s["poi"], 0.5) and s["poi_lo"] < 0.5 < s["poi_hi"]
    assert not s["significant"]
    assert stats.fmt_poi(b).endswith("*") and not stats.fmt_poi(s).endswith("*")


def test_missing_rliable_is_a_one_line_error_naming_the_extra(monkeypatch):
    for name in [m for m in sys.modules if m == "rliable" or m.startswith("rliable.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "rliable", None)  # `import rliable` raises ImportError
    with pytest.raises(OprlError, match=r"pip install 'oprl\[stats\]'") as e:
        stats.iqm_interval([0.1, 0.2])
    assert "\n" not in str(e.value)


def _summary(folder, acq, seed, accs, tie_break=None):
    folder.mkdir(parents=True)
    hist = [{"round": r, "labels": 5 + r, "heldout_accuracy": a} for r, a in enumerate(accs)]
    obj = {"dataset": "maze2d-umaze.h5", "acquisition": acq, "initial": 5, "per_round": 1,
           "rounds": len(accs) - 1, "seed": seed, "history": hist}
    if tie_break:
        obj["tie_break"] = tie_break
    (folder / "summary.json").write_text(json.dumps(obj))


def test_oprl_table_reports_iqm_intervals_and_improvement(tmp_path, cli):
    root = tmp_path / "runs"
    rand = [0.80, 0.82, 0.78, 0.81, 0.79, 0.83, 0.80, 0.77, 0.84]
    for s in range(9):
        _summary(root / f"random-{s}", "random", s, [0.7, rand[s]])
        _summary(root / f"dis-{s}", "ensem-dis", s, [0.7, rand[s] + 0.05], "soft")
        _summary(root / f"ent-{s}", "ensem-ent", s, [0.7, rand[s] - 0.01 * (s % 2)])
    r = cli("table", str(root), "-o", str(tmp_path / "t"), "--reps", "500")
    assert r.code == 0, r.err
    acc = {a["acquisition"]: a for a in
           json.loads((tmp_path / "t" / "accuracy.json").read_text())["rows"]}
    assert set(acc) == {"random", "ensem-dis/soft", "ensem-ent"}
    last = acc["random"]["points"][-1]["boot"]
    assert math.isclose(last["iqm"], direct_iqm(rand))
    d = acc["ensem-dis/soft"]["vs_random"]
    assert math.isclose(d["poi"], direct_poi([a + 0.05 for a in rand], rand))
    assert d["significant"] and d["paired"]["wins"] == 9
    assert math.isclose(d["paired"]["mean_diff"], 0.05, abs_tol=1e-12)
    e = acc["ensem-ent"]["vs_random"]
    assert not e["significant"] and e["paired"]["losses"] == 4 and e["paired"]["ties"] == 5
    md = (tmp_path / "t" / "accuracy.md").read_text()
    assert "EnsemDis (soft ties) (n=9)" in md and "P(improvement over Random)" in md
    assert "+0.050 [+0.050, +0.050], 9/0/0" in md
    assert (tmp_path / "t" / "accuracy-maze2d-umaze.png").stat().st_size > 1000
    # --no-stats: the plain table
    r = cli("table", str(root), "-o", str(tmp_path / "u"), "--no-stats")
    assert r.code == 0 and "P(improvement" not in (tmp_path / "u" / "accuracy.md").read_text()
    assert cli("table", str(root), "-o", str(tmp_path / "v"), "--reps", "5").code == 2
