"""Pieces shared by oprl's offline RL algorithms, re-exported from the modules that hold them.

The code lives in small modules that import each other in one direction only
(``data`` <- ``nets`` <- ``base``; ``optim`` and ``runtime`` stand alone; ``policy`` sits on
top of the algorithms), so there is no import cycle:

* :mod:`oprl_cli.rl.data` -- :class:`Spaces`, :class:`Normalization`, :class:`Batch`,
  :class:`ReplayBuffer`, :func:`td_lambda_returns`;
* :mod:`oprl_cli.rl.nets` -- :func:`mlp`, :class:`EnsembleMLP`, :func:`mixed_precision`,
  :class:`Actor`;
* :mod:`oprl_cli.rl.optim` -- :class:`FusedAdam`, :func:`adam`, :func:`soft_update`;
* :mod:`oprl_cli.rl.runtime` -- :func:`set_threads`, :func:`tune_allocator`;
* :mod:`oprl_cli.rl.base` -- :class:`Algorithm` (the interface the training driver relies on),
  config (de)serialisation, flattening state for HDF5;
* :mod:`oprl_cli.rl.policy` -- :func:`policy_from_config` (rebuilds any exported policy).

New code should import from those modules; this one keeps older imports working.
"""

from __future__ import annotations

from oprl_cli.rl.base import (Algorithm, config_from_dict, config_to_dict, flatten_state,
                              unflatten_state)
from oprl_cli.rl.data import (Batch, Normalization, ReplayBuffer, Spaces, recent_start,
                              td_lambda_reference, td_lambda_returns)
from oprl_cli.rl.nets import (LOG_2PI, MLP, PRECISIONS, Actor, ActorConfig, EnsembleLinear,
                              EnsembleMLP, check_precision, gaussian_log_prob, mixed_precision,
                              mlp)
from oprl_cli.rl.optim import FusedAdam, adam, soft_update
from oprl_cli.rl.policy import policy_from_config
from oprl_cli.rl.runtime import set_threads, tune_allocator

__all__ = [
    "LOG_2PI", "MLP", "PRECISIONS", "Actor", "ActorConfig", "Algorithm", "Batch",
    "EnsembleLinear", "EnsembleMLP", "FusedAdam", "Normalization", "ReplayBuffer", "Spaces",
    "adam", "check_precision", "config_from_dict", "config_to_dict", "flatten_state",
    "gaussian_log_prob", "mixed_precision", "mlp", "policy_from_config", "recent_start",
    "set_threads", "soft_update", "td_lambda_reference", "td_lambda_returns", "tune_allocator",
    "unflatten_state",
]
