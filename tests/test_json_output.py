"""--json output is strict JSON: a non-finite number (inf, nan) becomes null, never the
Infinity / NaN tokens that JSON parsers (jq, JavaScript, Go) reject."""

from __future__ import annotations

import json

import numpy as np
import pytest

from oprl_cli.cli.common import emit, emit_json
from oprl_cli.formats.common import strict_dumps


def strict_loads(text: str):
    def bad(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=bad)


def test_non_finite_numbers_become_null_in_emitted_json(capsys):
    emit_json({"best": float("inf"), "vals": [1.5, float("nan"), np.float32(2.0)],
               "nested": {"x": -float("inf")}})
    out = strict_loads(capsys.readouterr().out)
    assert out == {"best": None, "vals": [1.5, None, 2.0], "nested": {"x": None}}
    emit("/tmp/x.h5", as_json=True, ratio=float("nan"), n=3)
    assert strict_loads(capsys.readouterr().out) == {"output": "/tmp/x.h5", "ratio": None,
                                                     "n": 3}


def test_strict_dumps_refuses_nothing_finite_and_keeps_values():
    obj = {"a": 1, "b": [0.25, "s", None, True]}
    assert json.loads(strict_dumps(obj)) == obj
    with pytest.raises(ValueError):
        strict_loads(json.dumps({"a": float("inf")}))  # the check above can fail
