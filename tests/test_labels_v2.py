"""Labels schema v2: per-answer `annotator`, `watch_s` and `gold` round-trip; a version-1 file
(written by oprl before them) still reads, with the defaults; damaged v2 fields are refused."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import (LABEL_NOT_GOLD, SCHEMA, Labels, append_labels,
                                     concat_labels, read_labels, take_labels, write_labels)

SHA = "ab" * 32


def _labels(n=4, off=0, **kw):
    return Labels("d.h5", SHA, None, np.arange(n) + off, np.arange(n) + 100 + off,
                  np.full(n, 10), np.full(n, -1), np.arange(n) % 3, [f"human:u{i}" for i in range(n)],
                  np.arange(n) + 1000.0, **kw)


def test_schema_is_version_2():
    assert SCHEMA.version == 2
    names = {f.path for f in SCHEMA.fields}
    assert {"annotator", "watch_s", "gold"} <= names


def test_round_trip_keeps_v2_fields(tmp_path):
    lab = _labels(annotator=["alice", "bob", "alice", "carol"],
                  watch_s=[1.5, np.nan, 0.0, 12.25], gold=[0, LABEL_NOT_GOLD, 2, 1])
    p = write_labels(lab, tmp_path / "l.h5", Provenance())
    back = read_labels(p)
    assert back.annotator == ["alice", "bob", "alice", "carol"]
    np.testing.assert_array_equal(back.watch_s, [1.5, np.nan, 0.0, 12.25])
    assert back.gold.tolist() == [0, LABEL_NOT_GOLD, 2, 1]
    assert back.gold.dtype == np.int8
    with h5py.File(p) as h5:
        assert int(h5.attrs["schema_version"]) == 2


def test_defaults_for_positional_constructor():
    lab = _labels(3)
    assert lab.annotator == lab.teacher
    assert np.isnan(lab.watch_s).all() and lab.watch_s.shape == (3,)
    assert (lab.gold == LABEL_NOT_GOLD).all()
    e = Labels.empty("d.h5", SHA)
    assert len(e) == 0 and e.annotator == [] and e.watch_s.shape == (0,)


def _as_v1(path):
    """Turn a written file into what oprl wrote before schema v2."""
    with h5py.File(path, "a") as h5:
        for k in ("annotator", "watch_s", "gold"):
            del h5[k]
        h5.attrs["schema_version"] = 1


def test_version_1_file_reads_with_defaults_and_appends_as_v2(tmp_path):
    p = write_labels(_labels(3), tmp_path / "old.h5", Provenance())
    _as_v1(p)
    old = read_labels(p)
    assert old.annotator == ["human:u0", "human:u1", "human:u2"]
    assert np.isnan(old.watch_s).all() and (old.gold == LABEL_NOT_GOLD).all()
    new = _labels(1, off=50, annotator=["dave"], watch_s=[2.0], gold=[1])
    append_labels(p, new, Provenance())
    both = read_labels(p)
    assert len(both) == 4
    assert both.annotator == ["human:u0", "human:u1", "human:u2", "dave"]
    assert both.gold.tolist() == [LABEL_NOT_GOLD] * 3 + [1]
    assert both.watch_s[3] == 2.0
    with h5py.File(p) as h5:
        assert int(h5.attrs["schema_version"]) == 2


def test_concat_and_take_keep_fields():
    a = _labels(2, annotator=["x", "y"], watch_s=[1.0, 2.0], gold=[0, -2])
    b = _labels(2, off=10, annotator=["z", "x"], watch_s=[3.0, np.nan], gold=[-2, 1])
    c = concat_labels(a, b)
    assert c.annotator == ["x", "y", "z", "x"] and c.gold.tolist() == [0, -2, -2, 1]
    t = take_labels(c, np.array([True, False, False, True]))
    assert t.annotator == ["x", "x"] and t.watch_s[0] == 1.0
    assert np.isnan(t.watch_s[1]) and t.gold.tolist() == [0, 1]


def test_same_pair_under_several_annotators_is_allowed(tmp_path):
    lab = Labels("d.h5", SHA, None, [5, 5, 5], [90, 90, 90], [10, 10, 10], [-1, -1, -1],
                 [0, 1, 0], ["human"] * 3, [1.0, 2.0, 3.0], annotator=["a", "b", "c"])
    back = read_labels(write_labels(lab, tmp_path / "k.h5", Provenance()))
    assert back.annotator == ["a", "b", "c"] and back.label.tolist() == [0, 1, 0]


@pytest.mark.parametrize("edit,what", [
    (lambda h5: h5["gold"].__setitem__(0, 5), "gold"),
    (lambda h5: h5["watch_s"].__setitem__(0, -1.0), "watch_s"),
    (lambda h5: h5["watch_s"].__setitem__(0, np.inf), "watch_s"),
])
def test_damaged_v2_fields_refused(tmp_path, edit, what):
    p = write_labels(_labels(3), tmp_path / "bad.h5", Provenance())
    with h5py.File(p, "a") as h5:
        edit(h5)
    with pytest.raises(FormatError, match=what):
        read_labels(p)


def test_annotator_of_wrong_length_refused(tmp_path):
    p = write_labels(_labels(3), tmp_path / "bad.h5", Provenance())
    with h5py.File(p, "a") as h5:
        del h5["annotator"]
        h5.create_dataset("annotator", data=np.array(["a"], dtype=object),
                          dtype=h5py.string_dtype())
    with pytest.raises(FormatError):
        read_labels(p)
