"""oprl: offline preference-based reward learning (OPRL, Shin, Dragan & Brown, TMLR 2023)."""

# Importing oprl changes nothing in the process: process settings (OMP_WAIT_POLICY, MUJOCO_GL,
# threads, allocator) are chosen by oprl_cli.runtime.configure(), which `oprl` calls first thing
# and Python-API users call themselves (before importing torch).
from oprl_cli.runtime import configure  # noqa: E402,F401
from oprl_cli.version import __version__  # noqa: F401

#: the public Python API (:mod:`oprl_cli.api`), imported on first use so that ``import
#: oprl_cli`` stays cheap: ``import oprl_cli as oprl; oprl.choose_queries(...)``
_API = ("collect", "pool", "choose_queries", "label", "fit_reward", "relabel", "train_policy",
        "evaluate", "degradation", "reward_config", "teacher", "algorithm_config")
__all__ = ["__version__", "configure", *_API]


def __getattr__(name: str):
    if name in _API:
        from oprl_cli import api

        return getattr(api, name)
    raise AttributeError(f"module 'oprl_cli' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
