"""The algorithm interface the training driver relies on, config (de)serialisation, and
flattening an algorithm's state for HDF5 (no pickle)."""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from typing import Any

import numpy as np
import torch
from torch import nn

from oprl_cli.errors import OprlError
from oprl_cli.rl.data import Batch, Normalization, ReplayBuffer, Spaces
from oprl_cli.rl.nets import Actor


def config_from_dict(cls, d: dict | None):
    """Build a config dataclass from a (JSON) dict; unknown keys are an error, tuples restored."""
    d = dict(d or {})
    names = {f.name: f for f in fields(cls)}
    bad = sorted(set(d) - set(names))
    if bad:
        raise OprlError(f"unknown {cls.__name__} option(s): {', '.join(bad)}; known: "
                        f"{', '.join(sorted(names))}")
    out = {}
    for k, v in d.items():
        default = names[k].default
        if isinstance(default, tuple) and isinstance(v, (list, tuple)):
            v = tuple(int(x) for x in v)
        elif isinstance(default, bool):
            v = bool(v)
        elif isinstance(default, int) and not isinstance(default, bool) and v is not None:
            v = int(v)
        elif isinstance(default, float) and v is not None:
            v = float(v)
        out[k] = v
    return cls(**out)


def config_to_dict(cfg) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}


# ---- algorithm interface ---------------------------------------------------------------------

class Algorithm:
    """What the training driver needs from an algorithm module's class.

    Subclasses set ``name``, ``unit`` ("step": one gradient update per unit; AWR: "iteration"),
    build ``self.actor`` and their other networks in ``__init__(config, spaces, norm)``, and
    implement ``update(batch) -> dict[str, float]``.
    """

    name = "base"
    unit = "step"
    discrete_ok = False
    #: which step loop trained it: "torch", or "compiled" once a step ran through
    #: oprl_cli.fused (recorded in the policy file's training record)
    step_loop = "torch"

    config: Any
    actor: Actor

    def __init__(self, config, spaces: Spaces, norm: Normalization):
        self.config = config
        self.spaces = spaces
        self.norm = norm
        self.counters: dict[str, int] = {"updates": 0}
        self._fast: Any = None  # the compiled step: None (not made yet), False (none applies)

    # the compiled step loop (oprl_cli.fused), for algorithms that have one
    def _compiled_step(self, lib):
        """The compiled step object for the loaded library ``lib`` (with ``usable()`` and
        ``step(batch)``), or None where this algorithm or its settings have none. Called once,
        on the first update; the library is only loaded when :meth:`_compiled_applies`."""
        return None

    def _compiled_applies(self) -> bool:
        """Whether a compiled step can apply at all (settings and device), before loading the
        library: float32 on the CPU."""
        return getattr(self.config, "precision", "float32") == "float32" and \
            next(self.actor.parameters()).device.type == "cpu"

    def _compiled(self):
        """The compiled step when it applies now (its Adam state made by a first torch step),
        else None: the autograd step."""
        if self._fast is None:
            from oprl_cli import fused

            lib = fused.library() if self._compiled_applies() else None
            self._fast = (self._compiled_step(lib) if lib is not None else None) or False
        if self._fast is False or not self._fast.usable():
            return None
        return self._fast

    def compiled_update(self, batch: Batch) -> dict[str, float] | None:
        """One update through the compiled step when it applies to this batch (the configured
        batch size), counted and recorded in :attr:`step_loop`; None: take the torch step."""
        fast = self._compiled() if batch.obs.shape[0] == self.config.batch_size else None
        if fast is None:
            return None
        self.step_loop = "compiled"
        out = fast.step(batch)
        self.counters["updates"] += 1
        return out

    # the driver calls these
    def prepare(self, buffer: ReplayBuffer) -> None:
        """Called once before training (and again after a resume)."""

    def finish(self) -> None:
        """Called once when training stops (done, failed or interrupted): release what
        :meth:`prepare` or training started (AWR: its actor worker process)."""

    def train_unit(self, buffer: ReplayBuffer) -> dict[str, float]:
        return self.update(buffer.sample(self.config.batch_size))

    def update(self, batch: Batch) -> dict[str, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def modules(self) -> dict[str, nn.Module]:  # pragma: no cover - abstract
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:  # pragma: no cover - abstract
        raise NotImplementedError

    # state
    def state_dict(self) -> dict:
        """Everything needed to resume: module weights, optimizer states, counters."""
        return {"modules": {k: m.state_dict() for k, m in self.modules().items()},
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()},
                "counters": dict(self.counters)}

    def load_state_dict(self, sd: dict) -> None:
        for k, m in self.modules().items():
            m.load_state_dict(sd["modules"][k])
        for k, o in self.optimizers().items():
            o.load_state_dict(sd["optimizers"][k])
        self.counters.update(sd.get("counters", {}))


# ---- flattening state for HDF5 (no pickle) ---------------------------------------------------

def flatten_state(sd: dict) -> tuple[dict[str, np.ndarray], dict]:
    """An algorithm state dict as flat arrays (HDF5 datasets) plus a JSON-able description."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict = {"modules": {}, "optimizers": {}, "counters": sd.get("counters", {})}
    for name, msd in sd["modules"].items():
        keys = []
        for k, v in msd.items():
            arrays[f"m/{name}/{k}"] = v.detach().cpu().numpy()
            keys.append(k)
        meta["modules"][name] = keys
    for name, osd in sd["optimizers"].items():
        state_keys = {}
        for pid, st in osd["state"].items():
            ks = []
            for k, v in st.items():
                if torch.is_tensor(v):
                    arrays[f"o/{name}/{pid}/{k}"] = v.detach().cpu().numpy()
                    ks.append([k, "tensor"])
                else:
                    ks.append([k, json.dumps(v)])
            state_keys[str(pid)] = ks
        meta["optimizers"][name] = {"state": state_keys, "param_groups": osd["param_groups"]}
    return arrays, meta


def unflatten_state(arrays: dict[str, np.ndarray], meta: dict) -> dict:
    sd: dict = {"modules": {}, "optimizers": {}, "counters": meta.get("counters", {})}
    for name, keys in meta["modules"].items():
        sd["modules"][name] = {k: torch.from_numpy(np.array(arrays[f"m/{name}/{k}"], order="C"))
                               for k in keys}
    for name, od in meta["optimizers"].items():
        state = {}
        for pid, ks in od["state"].items():
            st = {}
            for k, how in ks:
                if how == "tensor":
                    a = np.array(arrays[f"o/{name}/{pid}/{k}"], order="C")  # keeps 0-d
                    st[k] = torch.from_numpy(a)
                else:
                    st[k] = json.loads(how)
            state[int(pid)] = st
        sd["optimizers"][name] = {"state": state, "param_groups": od["param_groups"]}
    return sd
