"""Offline RL for oprl: one readable module per algorithm, a training driver, evaluation.

* :mod:`oprl_cli.rl.data` -- spaces, normalisation, replay batches from a
  :class:`~oprl_cli.formats.dataset.Dataset`, TD(lambda) returns;
  :mod:`~oprl_cli.rl.nets` -- MLPs (plain and fused ensembles), bfloat16 hidden layers, the
  policy network every algorithm exports; :mod:`~oprl_cli.rl.optim` -- fused Adam, Polyak
  averaging; :mod:`~oprl_cli.rl.base` -- the algorithm interface, config and state
  (de)serialisation; threads and allocator tuning are :mod:`oprl_cli.runtime`'s;
  :mod:`~oprl_cli.rl.policy` -- rebuilding an exported policy.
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

Algorithms are registered in :data:`ALGORITHM_REGISTRY` (:func:`get_algorithm`,
:func:`algorithm_names`); a new one is one file with an :class:`~oprl_cli.rl.base.Algorithm`
subclass that describes itself (:func:`check_algorithm_class`) plus one line in
:data:`ALGORITHM_REGISTRY` -- or an ``oprl.algorithms`` entry point of an installed package.
"""

from __future__ import annotations

from oprl_cli.registry import Registry

#: what an algorithm class must carry (see :func:`check_algorithm_class`)
REQUIRED_ATTRIBUTES = ("name", "config_class", "unit", "default_length", "checkpoint_every",
                       "policy_class", "discrete_ok")
UNITS = ("iteration", "step")


def check_algorithm_class(name: str, cls):
    """``cls`` if it is a usable algorithm class, else TypeError saying what is missing.

    An algorithm class (a subclass of :class:`oprl_cli.rl.base.Algorithm`) describes itself:
    ``config_class`` (its config dataclass), ``unit`` ("iteration" or "step": what
    ``train_unit`` does once), ``default_length`` (units of a default training),
    ``checkpoint_every`` (units between checkpoints), ``policy_class`` (the exported policy
    network, with ``from_config(dict)``, ``config_json()`` and ``act(obs)``) and
    ``discrete_ok`` (whether it trains on discrete actions).
    """
    if not isinstance(cls, type):
        raise TypeError(f"expected an algorithm class, got {type(cls).__name__}")
    missing = [a for a in REQUIRED_ATTRIBUTES if not hasattr(cls, a)]
    if missing:
        raise TypeError(f"algorithm class {cls.__name__} lacks {', '.join(missing)}")
    if cls.unit not in UNITS:
        raise TypeError(f"algorithm class {cls.__name__}: unit must be one of "
                        f"{', '.join(UNITS)}, not {cls.unit!r}")
    for a in ("default_length", "checkpoint_every"):
        v = getattr(cls, a)
        if not isinstance(v, int) or v <= 0:
            raise TypeError(f"algorithm class {cls.__name__}: {a} must be a positive int")
    if not hasattr(cls.policy_class, "from_config"):
        raise TypeError(f"algorithm class {cls.__name__}: policy_class has no from_config")
    return cls


def _adapt(name, obj):
    return check_algorithm_class(name, obj)


#: name -> algorithm class: the built-ins, one line each (``"module:Class"``, imported on
#: first use), then the ``oprl.algorithms`` entry points of installed packages
ALGORITHM_REGISTRY = Registry("algorithm", "oprl.algorithms", {
    "awr": "oprl_cli.rl.awr:AWR",
    "iql": "oprl_cli.rl.iql:IQL",
    "cql": "oprl_cli.rl.cql:CQL",
    "bc": "oprl_cli.rl.bc:BC",
    "bcq": "oprl_cli.rl.bcq:BCQ",
    "bear": "oprl_cli.rl.bear:BEAR",
}, _adapt, option="--algo")


def get_algorithm(name: str):
    """The algorithm class called ``name`` (built in or a plugin's); OprlError if unknown."""
    return ALGORITHM_REGISTRY.get(name)


def algorithm_class(algo):
    """``algo`` if it is an algorithm class, else the class registered under that name: the
    one place a name becomes a class on its way down."""
    return algo if isinstance(algo, type) else get_algorithm(algo)


def algorithm_names() -> list[str]:
    """Every algorithm name: the built-ins, then installed plugins' (nothing is imported)."""
    return ALGORITHM_REGISTRY.names()


def register_algorithm(cls, name: str | None = None, replace: bool = False):
    """Register an algorithm class in-process (a plugin's entry point does this for you)."""
    name = name or cls.name
    check_algorithm_class(name, cls)
    ALGORITHM_REGISTRY.register(name, cls, replace=replace)
    return cls
