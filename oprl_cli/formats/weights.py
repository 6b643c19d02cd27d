"""Weights + JSON config in HDF5: how oprl stores every network (no pickle, ever).

A weights group holds one dataset per tensor, named by its state-dict key with ``.`` kept
(HDF5 allows it), plus attributes ``keys`` (JSON list, in order) and ``shapes`` (JSON object).
Used by the `reward-model` and `policy` kinds.
"""

from __future__ import annotations

import json

import numpy as np

from oprl_cli.errors import FormatError


def write_weights(group, state: dict) -> None:
    """Write a state dict (tensors or arrays) into an h5py group."""
    keys = list(state.keys())
    shapes = {}
    for k in keys:
        v = state[k]
        if hasattr(v, "detach"):
            v = v.detach().cpu().numpy()
        v = np.asarray(v)
        group.create_dataset(k, data=v)
        shapes[k] = list(v.shape)
    group.attrs["keys"] = json.dumps(keys)
    group.attrs["shapes"] = json.dumps(shapes)


def read_weights(group, path: str) -> dict[str, np.ndarray]:
    """Read a weights group back as numpy arrays, checking it against its own shape table."""
    try:
        keys = json.loads(group.attrs["keys"])
        shapes = json.loads(group.attrs["shapes"])
    except (KeyError, ValueError) as e:
        raise FormatError(path, f"weights group '{group.name}' lacks its key/shape table",
                          "re-create the file with oprl") from e
    out = {}
    for k in keys:
        if k not in group:
            raise FormatError(path, f"weights group '{group.name}' is missing tensor '{k}'",
                              "the file is damaged; re-create it")
        a = group[k][()]
        if list(a.shape) != list(shapes.get(k, a.shape)):
            raise FormatError(path, f"tensor '{k}' has shape {list(a.shape)}, its table says "
                              f"{shapes.get(k)}", "the file is damaged; re-create it")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise FormatError(path, f"tensor '{k}' holds NaN or infinite values",
                              "the model diverged; re-train it")
        out[k] = a
    return out


def to_torch_state(state: dict[str, np.ndarray]):
    import torch

    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in state.items()}
