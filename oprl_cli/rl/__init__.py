"""Offline RL for oprl: one readable module per algorithm, a training driver, evaluation.

* :mod:`oprl_cli.rl.data` -- spaces, normalisation, replay batches from a
  :class:`~oprl_cli.formats.dataset.Dataset`, TD(lambda) returns;
  :mod:`~oprl_cli.rl.nets` -- MLPs (plain and fused ensembles), bfloat16 hidden layers, the
  policy network every algorithm exports; :mod:`~oprl_cli.rl.optim` -- fused Adam, Polyak
  averaging; :mod:`~oprl_cli.rl.base` -- the algorithm interface, config and state
  (de)serialisation; :mod:`~oprl_cli.rl.runtime` -- threads and allocator tuning;
  :mod:`~oprl_cli.rl.policy` -- rebuilding an exported policy
  (:mod:`~oprl_cli.rl.common` re-exports them all).
* :mod:`oprl_cli.rl.awr`, :mod:`~oprl_cli.rl.iql`, :mod:`~oprl_cli.rl.cql`,
  :mod:`~oprl_cli.rl.bc`, :mod:`~oprl_cli.rl.bcq`, :mod:`~oprl_cli.rl.bear` -- the algorithms
  (config dataclass, networks, pure losses,
  ``update(batch) -> dict[str, float]``, ``state_dict``).
* :mod:`oprl_cli.rl.train` -- the driver: seeding, threads, progress, checkpoints and resume,
  writing the `policy` file.
* :mod:`oprl_cli.rl.evaluate` -- rollouts in the dataset's evaluation env, normalised scores,
  mean / standard error / IQM over seeds.
* :mod:`oprl_cli.rl.degradation` -- the paper's GT / Avg / Zero / Random table, trainings in
  parallel worker processes.
"""

from __future__ import annotations

#: algorithm name -> module implementing it
ALGORITHMS: dict[str, str] = {
    "awr": "oprl_cli.rl.awr",
    "iql": "oprl_cli.rl.iql",
    "cql": "oprl_cli.rl.cql",
    "bc": "oprl_cli.rl.bc",
    "bcq": "oprl_cli.rl.bcq",
    "bear": "oprl_cli.rl.bear",
}
