"""`oprl labels import|export`: Uni-RLHF, Preference Transformer, LiRE and npz label sets.

The foreign files here are written by this test's own few lines (plain ``pickle.dump`` of numpy
arrays and lists, as those projects do), never by oprl's exporter; their indices are computed
with d4rl.qlearning_dataset's own loop (skip timeout rows, stop before the last row).
"""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest

from conftest import run_cli
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import dataset_sha256, read_dataset
from oprl_cli.formats.labels import Labels, read_labels, write_labels
from oprl_cli.formats.pool import read_pool
from reward_helpers import write_synthetic

L = 20


def d4rl_qlearning_rows(timeouts) -> list[int]:
    """The raw rows d4rl.qlearning_dataset keeps, in its order (its loop, transcribed)."""
    rows = []
    for i in range(len(timeouts) - 1):
        if timeouts[i]:
            continue  # final_timestep and not terminate_on_end: skipped
        rows.append(i)
    return rows


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A dataset, a pool with held-out pairs, and native labels on pairs that
    qlearning_dataset can express, answered by the ground-truth return."""
    from conftest import run_cli as rc

    d = tmp_path_factory.mktemp("foreign")
    data = write_synthetic(d / "data.h5", n_episodes=24, mean_len=90, seed=3)
    r = rc("pool", data, "-L", L, "--snippets", 120, "--pairs", 300, "--heldout", 80,
           "-o", d / "pool.h5")
    assert r.code == 0, r.err
    ds = read_dataset(data)
    pool = read_pool(d / "pool.h5")
    qrows = d4rl_qlearning_rows(ds.timeouts)
    qindex = {r: j for j, r in enumerate(qrows)}
    a_rows, b_rows = pool.pair_rows(heldout=False)[:2]
    a_rows, b_rows = np.asarray(a_rows), np.asarray(b_rows)

    def expressible(s):  # every row of the segment is a qlearning row, consecutive
        return all((s + t) in qindex for t in range(L)) and \
            qindex[s + L - 1] - qindex[s] == L - 1
    keep = [i for i in range(len(a_rows)) if expressible(a_rows[i]) and expressible(b_rows[i])]
    keep = keep[:70]
    assert len(keep) >= 40, len(keep)
    sa, sb = a_rows[keep], b_rows[keep]
    ret = lambda s: float(ds.rewards[s:s + L].sum())  # noqa: E731
    diff = np.array([ret(x) - ret(y) for x, y in zip(sa, sb)])
    native = np.where(diff > 0, 0, 1).astype(np.int8)
    native[np.abs(diff) < 1e-6] = 2
    lab = Labels(str(data), dataset_sha256(data), None, sa, sb, np.full(len(sa), L),
                 np.full(len(sa), -1), native, ["oracle:test"] * len(sa), np.zeros(len(sa)))
    write_labels(lab, d / "native.labels.h5", Provenance.make([str(data)]))
    foreign = np.where(native == 0, 0, np.where(native == 1, 1, -1))
    q1 = np.array([qindex[s] for s in sa])
    q2 = np.array([qindex[s] for s in sb])
    return {"dir": d, "data": data, "pool": d / "pool.h5", "native": d / "native.labels.h5",
            "q1": q1, "q2": q2, "label": foreign, "ds": ds, "qindex": qindex, "qrows": qrows}


def write_uni_rlhf(folder, q1, q2, label, length, env="synth-v0", uid="0f1e2d3c"):
    """What Uni-RLHF's annotation tool saves: three pickles of int64 arrays."""
    folder.mkdir(parents=True, exist_ok=True)
    tail = f"_domain_mujoco_env_{env}_num_{len(label)}_len_{length}_{uid}.pkl"
    for name, arr in (("human_label", label), ("indices_1", q1), ("indices_2", q2)):
        with open(folder / f"{name}{tail}", "wb") as f:
            pickle.dump(np.asarray(arr, np.int64), f)
    return folder


def write_pt(folder, q1, q2, label):
    """What Preference Transformer's human_label/<env>/ holds: int32 indices, a list of ints."""
    folder.mkdir(parents=True, exist_ok=True)
    n = len(label)
    with open(folder / f"indices_num{n}", "wb") as f:
        pickle.dump(np.asarray(q1, np.int32), f)
    with open(folder / f"indices_2_num{n}", "wb") as f:
        pickle.dump(np.asarray(q2, np.int32), f)
    with open(folder / "label_human", "wb") as f:
        pickle.dump([int(v) for v in label], f)
    return folder


def heldout_accuracy(cli, labels, pool, out):
    r = cli("fit-reward", labels, "--pool", pool, "--members", "2", "--hidden", "32,16",
            "--epochs", "3", "--lr", "1e-3", "--seed", "0", "-o", out, "--json")
    assert r.code == 0, r.err
    return json.loads(r.out)["heldout_accuracy"]


def test_uni_rlhf_and_pt_sets_fit_like_native_labels(cli, world, tmp_path):
    uni = write_uni_rlhf(tmp_path / "hopper_human_labels", world["q1"], world["q2"],
                         world["label"], L)
    pt = write_pt(tmp_path / "human_label" / "synth", world["q1"], world["q2"], world["label"])
    r = cli("labels", "import", uni, "--dataset", world["data"], "-o", tmp_path / "uni.h5",
            "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["refused"] == 0 and json.loads(r.out)["format"] == "uni-rlhf"
    r = cli("labels", "import", pt, "--dataset", world["data"], "-L", L, "-o",
            tmp_path / "pt.h5")
    assert r.code == 0, r.err
    native = read_labels(world["native"])
    for name in ("uni.h5", "pt.h5"):
        imp = read_labels(tmp_path / name)
        np.testing.assert_array_equal(imp.start_a, native.start_a)
        np.testing.assert_array_equal(imp.start_b, native.start_b)
        np.testing.assert_array_equal(imp.label, native.label)
        np.testing.assert_array_equal(imp.length, native.length)
    # the imported file records where it came from
    import h5py

    with h5py.File(tmp_path / "uni.h5") as h5:
        inputs = json.loads(h5.attrs["inputs"])
    assert any("human_label_domain_mujoco_env_synth-v0" in k for k in inputs)
    assert read_labels(tmp_path / "uni.h5").teacher[0].startswith("uni-rlhf:human_label")
    acc_native = heldout_accuracy(cli, world["native"], world["pool"], tmp_path / "rn.h5")
    acc_uni = heldout_accuracy(cli, tmp_path / "uni.h5", world["pool"], tmp_path / "ru.h5")
    acc_pt = heldout_accuracy(cli, tmp_path / "pt.h5", world["pool"], tmp_path / "rp.h5")
    assert acc_native is not None and 0 <= acc_native <= 1
    assert acc_uni == acc_native and acc_pt == acc_native


class Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickle_with_code_is_refused_and_runs_nothing(world, tmp_path):
    marker = tmp_path / "PWNED"
    uni = write_uni_rlhf(tmp_path / "evil", world["q1"], world["q2"], world["label"], L)
    name = next(p for p in uni.iterdir() if p.name.startswith("human_label"))
    with open(name, "wb") as f:
        pickle.dump([0, 1, Evil(marker)], f)
    # the pickle really would run code if loaded plainly
    assert b"system" in name.read_bytes()
    r = run_cli("labels", "import", uni, "--dataset", world["data"], "-o", tmp_path / "x.h5")
    assert r.code == 2, r.err
    assert len(r.err.strip().splitlines()) == 1, r.err
    assert "refused" in r.err and "system" in r.err and str(name.name) in r.err
    assert not marker.exists()
    assert not (tmp_path / "x.h5").exists()
    # a PT set likewise; an object that is a dict, not an array or list, is refused too
    pt = write_pt(tmp_path / "pt_evil", world["q1"], world["q2"], world["label"])
    with open(pt / "label_human", "wb") as f:
        pickle.dump(Evil(marker), f)
    r = run_cli("labels", "import", pt, "--dataset", world["data"], "-L", L)
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and not marker.exists()
    with open(pt / "label_human", "wb") as f:
        pickle.dump({"labels": [0, 1]}, f)
    r = run_cli("labels", "import", pt, "--dataset", world["data"], "-L", L)
    assert r.code == 2 and "dict" in r.err and len(r.err.strip().splitlines()) == 1


def test_restricted_unpickler_accepts_arrays_of_any_protocol(tmp_path):
    from oprl_cli.formats.foreign_labels import safe_load_pickle

    for proto in range(0, pickle.HIGHEST_PROTOCOL + 1):
        objs = [np.arange(5, dtype=np.int32), np.array([[0.5, 0.5], [1.0, 0.0]]), [1, -1, 0],
                np.int64(7), np.arange(3)[::2]]
        p = tmp_path / f"p{proto}"
        p.write_bytes(pickle.dumps(objs, protocol=proto))
        back = safe_load_pickle(p)
        for a, b in zip(objs, back):
            np.testing.assert_array_equal(a, b)


def test_segments_crossing_an_episode_end_are_counted_and_left_out(cli, world, tmp_path):
    ds = world["ds"]
    qindex = world["qindex"]
    # a segment starting 5 qlearning rows before an episode's last kept row crosses into the
    # next episode
    end = int(ds.episode_ends[4]) - 1  # a timeout row, dropped by qlearning_dataset
    cross = qindex[end - 5]
    q1 = np.concatenate([world["q1"], [cross]])
    q2 = np.concatenate([world["q2"], [world["q2"][0]]])
    lab = np.concatenate([world["label"], [0]])
    uni = write_uni_rlhf(tmp_path / "cross", q1, q2, lab, L)
    r = cli("labels", "import", uni, "--dataset", world["data"], "-o", tmp_path / "c.h5",
            "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["refused"] == 1 and "left out 1 of" in r.err
    assert len(read_labels(tmp_path / "c.h5")) == len(lab) - 1
    r = cli("labels", "import", uni, "--dataset", world["data"], "-o", tmp_path / "s.h5",
            "--strict")
    assert r.code == 2 and "1 of" in r.err and "crosses an episode end" in r.err
    # indices beyond the dataset: the wrong dataset, refused
    far = write_uni_rlhf(tmp_path / "far", [len(ds) + 10], [0], [0], L)
    r = cli("labels", "import", far, "--dataset", world["data"], "-o", tmp_path / "f.h5")
    assert r.code == 2 and "rows" in r.err


@pytest.mark.parametrize("fmt", ["uni-rlhf", "uni-rlhf-fake", "pt", "lire", "npz"])
def test_export_import_round_trip(cli, world, tmp_path, fmt):
    out = tmp_path / ("out.npz" if fmt == "npz" else "out.txt" if fmt == "lire" else "out")
    r = cli("labels", "export", world["native"], "--format", fmt, "-o", out, "--json")
    assert r.code == 0, r.err
    files = json.loads(r.out)["files"]
    r = cli("labels", "import", files[0], "--dataset", world["data"], "-L", L, "-o",
            tmp_path / "back.h5")
    assert r.code == 0, r.err
    a, b = read_labels(world["native"]), read_labels(tmp_path / "back.h5")
    for k in ("start_a", "start_b", "length", "label"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    if fmt == "uni-rlhf":  # the test's own reading of the written files: Uni-RLHF's meaning
        by = {os.path.basename(f).split("_domain_")[0]: f for f in files}
        with open(by["indices_1"], "rb") as f:
            np.testing.assert_array_equal(pickle.load(f), world["q1"])
        with open(by["human_label"], "rb") as f:
            got = pickle.load(f)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, world["label"])


def test_import_export_keeps_a_uni_rlhf_set_exactly(cli, world, tmp_path):
    uni = write_uni_rlhf(tmp_path / "in", world["q1"], world["q2"], world["label"], L,
                         uid="a1b2-c3")
    assert cli("labels", "import", uni, "--dataset", world["data"], "-o",
               tmp_path / "l.h5").code == 0
    r = cli("labels", "export", tmp_path / "l.h5", "-f", "uni-rlhf", "-o", tmp_path / "out")
    assert r.code == 0, r.err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == \
        sorted(p.name for p in uni.iterdir())
    for p in uni.iterdir():
        with open(p, "rb") as f1, open(tmp_path / "out" / p.name, "rb") as f2:
            x, y = pickle.load(f1), pickle.load(f2)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def test_lire_ranked_lists_and_npy(cli, world, tmp_path):
    q = world["q1"][:3]
    p = tmp_path / "lire.txt"
    p.write_text(f"# LiRE\n{q[0]} {q[1]} 1\n{q[1]} {q[2]} 2\n0 [{q[0]}, {q[1]}, {q[2]}]\n")
    r = cli("labels", "import", p, "--dataset", world["data"], "-L", L, "-o", tmp_path / "l.h5")
    assert r.code == 0, r.err
    lab = read_labels(tmp_path / "l.h5")
    rows = [world["qrows"][i] for i in q]
    # 1 = first better (A), 2 = equal; the ranked list (worst to best): every later one better
    assert lab.start_a.tolist() == [rows[0], rows[1], rows[0], rows[0], rows[1]]
    assert lab.start_b.tolist() == [rows[1], rows[2], rows[1], rows[2], rows[2]]
    assert lab.label.tolist() == [0, 2, 1, 1, 1]
    r = cli("labels", "import", p, "--dataset", world["data"], "-o", tmp_path / "m.h5")
    assert r.code == 2 and "--segment-length" in r.err
    npy = tmp_path / "pairs.npy"
    np.save(npy, np.stack([world["q1"], world["q2"], world["label"]], 1))
    r = cli("labels", "import", npy, "--dataset", world["data"], "-L", L, "-o",
            tmp_path / "n.h5")
    assert r.code == 0, r.err
    np.testing.assert_array_equal(read_labels(tmp_path / "n.h5").label,
                                  read_labels(world["native"]).label)
    bad = tmp_path / "obj.npz"
    np.savez(bad, indices_1=np.array([object()]), indices_2=world["q2"], label=world["label"])
    r = cli("labels", "import", bad, "--dataset", world["data"], "-L", L, "-o",
            tmp_path / "o.h5")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
