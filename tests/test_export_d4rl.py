"""`oprl export --format d4rl`: a flat D4RL-style HDF5 that D4RL code and oprl read back."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import read_dataset, write_dataset
from reward_helpers import synthetic_dataset


def d4rl_get_dataset(path) -> dict:
    """What D4RL's OfflineEnv.get_dataset does with a file (its loop, transcribed)."""
    def get_keys(h5file):
        keys = []

        def visitor(name, item):
            if isinstance(item, h5py.Dataset):
                keys.append(name)
        h5file.visititems(visitor)
        return keys

    data = {}
    with h5py.File(path, "r") as f:
        for k in get_keys(f):
            try:
                data[k] = f[k][:]
            except ValueError:
                data[k] = f[k][()]
    for key in ("observations", "actions", "rewards", "terminals"):
        assert key in data, key
    n = data["observations"].shape[0]
    assert data["actions"].shape[0] == n
    assert data["rewards"].shape in ((n,), (n, 1))
    assert data["terminals"].shape in ((n,), (n, 1))
    return data


def _dataset(episodes=12, terminal_every=3, eval_env=True):
    ds = synthetic_dataset(n_episodes=episodes, mean_len=40, seed=1)
    # some episodes end in a terminal state, the rest are cut
    ends = ds.episode_ends - 1
    term = ds.terminals.copy()
    tout = ds.timeouts.copy()
    term[ends[::terminal_every]] = True
    tout[ends[::terminal_every]] = False
    ds.terminals, ds.timeouts = term, tout
    ds.infos = {"goal": np.tile(np.float32([1, 1]), (len(ds), 1)),
                "qpos": ds.observations[:, :2].copy()}
    if eval_env:
        ds.meta["eval_env_spec"] = {"id": "PointMaze_UMaze-v3", "max_episode_steps": 300}
    ds.meta["ref_min_score"], ds.meta["ref_max_score"] = 1.5, 90.0
    return ds


def _same(a, b):
    for k in ("observations", "next_observations", "actions", "rewards", "terminals",
              "timeouts"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert set(a.infos) == set(b.infos)
    for k in a.infos:
        np.testing.assert_array_equal(a.infos[k], b.infos[k])


@pytest.mark.parametrize("source", ["hdf5", "minari"])
def test_export_round_trips_through_oprls_d4rl_reader(cli, tmp_path, source):
    ds = _dataset(eval_env=source == "hdf5")  # Minari would build the eval env
    src = tmp_path / ("src.h5" if source == "hdf5" else "src")
    write_dataset(ds, src, Provenance.make(seed=0), fmt=source)
    out = tmp_path / "out.hdf5"
    r = cli("export", src, "--format", "d4rl", "-o", out, "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert info["output"] == str(out) and info["steps"] == len(ds)
    assert info["episodes"] == ds.num_episodes
    back = read_dataset(out)
    assert back.source_format == "d4rl"
    _same(read_dataset(src), back)
    if source == "hdf5":
        assert back.meta["eval_env_spec"]["id"] == "PointMaze_UMaze-v3"
    assert back.meta["goal"] == [1.0, 1.0] and back.meta["task"] == "synthetic"
    assert back.meta["ref_max_score"] == 90.0
    # D4RL's own loader reads it; its arrays are the dataset's
    d = d4rl_get_dataset(out)
    np.testing.assert_array_equal(d["rewards"], ds.rewards)
    np.testing.assert_array_equal(d["timeouts"], ds.timeouts)
    np.testing.assert_array_equal(d["infos/goal"], ds.infos["goal"])
    assert float(d["metadata/ref_min_score"]) == 1.5
    with h5py.File(out) as h5:
        assert "kind" not in h5.attrs and "command" in h5.attrs
        assert h5["observations"].chunks is not None  # written in chunks
    # again from the export itself (a D4RL source)
    out2 = tmp_path / "again.hdf5"
    assert cli("export", out, "-o", out2).code == 0
    _same(back, read_dataset(out2))
    assert cli("export", out, "-o", out2).code == 2  # exists: never overwritten silently


def test_export_streams_in_chunks_with_the_same_result(tmp_path, monkeypatch):
    """Chunk boundaries change nothing, also for a D4RL source without next_observations
    (whose next row is the next chunk's first)."""
    from oprl_cli.formats import d4rl

    ds = _dataset()
    src = tmp_path / "raw.hdf5"
    with h5py.File(src, "w") as h5:  # a raw D4RL file: no next_observations
        for k in ("observations", "actions", "rewards", "terminals", "timeouts"):
            h5.create_dataset(k, data=getattr(ds, k))
    whole = read_dataset(src)
    prov = Provenance.make()
    ds = _dataset(eval_env=False)
    for rows in (7, 64, 10_000):
        out = tmp_path / f"o{rows}.hdf5"
        chunks = list(d4rl.iter_chunks(src, rows=rows))
        assert len(chunks) == -(-len(ds) // rows)
        d4rl.write_d4rl(iter(chunks), out, {}, prov)
        _same(whole, read_dataset(out))
    mdir = tmp_path / "m"
    write_dataset(ds, mdir, prov, fmt="minari")
    d4rl.write_d4rl(d4rl.iter_chunks(mdir, rows=13), tmp_path / "m.hdf5", {}, prov)
    _same(read_dataset(mdir), read_dataset(tmp_path / "m.hdf5"))


def test_export_bad_input(cli, tmp_path):
    r = cli("export", tmp_path / "nope.h5", "-o", tmp_path / "x.hdf5")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    ds = _dataset(episodes=4)
    write_dataset(ds, tmp_path / "d.h5", Provenance.make(), fmt="hdf5")
    r = cli("export", tmp_path / "d.h5", "--format", "rlds", "-o", tmp_path / "x.hdf5")
    assert r.code == 2 and "--format" in r.err
