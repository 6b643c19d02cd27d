"""Self-describing registries of oprl's extension points, and entry-point plugins.

Each extension point is one :class:`Registry`, made and filled by the domain that owns it (this
module knows none of them): algorithms (``oprl_cli.rl.ALGORITHM_REGISTRY``), acquisition
functions (``oprl_cli.reward.acquisition.ACQUISITION_REGISTRY``), task rewards
(``oprl_cli.envs.task_rewards.TASK_REGISTRY``) and environment families
(``oprl_cli.envs.families.FAMILY_REGISTRY``). A registry holds name -> entry, where an entry is
the object itself or a ``"module:attribute"`` string imported on first use, so that listing
names (help texts, error messages) never imports torch or gymnasium.

Installed packages add entries through Python entry points (the ecosystem's convention, as
pytest and Jupyter use), without editing oprl::

    # the plugin package's pyproject.toml
    [project.entry-points."oprl.tasks"]
    my-task = "my_oprl_plugin:my_task_reward"
    [project.entry-points."oprl.acquisitions"]
    my-acq = "my_oprl_plugin:MY_ACQUISITION"
    [project.entry-points."oprl.algorithms"]
    my-algo = "my_oprl_plugin.algo:MyAlgo"

Entry points are read once per process, and only when a name that is not built in is asked
for or the names are listed; a plugin's code is imported only when its entry is used. A plugin
that fails to import, or whose object is not what its group expects, stops the command with
one line naming the plugin, its entry point and its distribution. A built-in name wins over a
plugin of the same name.
"""

from __future__ import annotations

import importlib
import threading
import weakref
from typing import Any, Callable, Iterator

from oprl_cli.errors import OprlError

#: every registry made in this process (for :func:`reset_plugins`)
_REGISTRIES: "weakref.WeakSet[Registry]" = weakref.WeakSet()


class Registry:
    """name -> entry, the in-process entries first (built-ins, in the order registered), then
    the entry points of ``group``.

    ``kind`` names what the registry holds in messages ("task reward"). ``adapt(name, obj)``
    turns what a plugin's entry point (or a lazy built-in string) gives into an entry, raising
    :class:`TypeError` or :class:`ValueError` when it is not one.
    """

    def __init__(self, kind: str, group: str | None, builtins: dict[str, Any] | None = None,
                 adapt: Callable[[str, Any], Any] | None = None, option: str | None = None):
        self.kind = kind
        self.group = group
        self.option = option  # the CLI option that takes these names, for messages
        self._entries: dict[str, Any] = dict(builtins or {})
        self._adapt = adapt
        self._plugins: dict[str, Any] | None = None  # name -> EntryPoint, read once
        self._loaded: dict[str, Any] = {}
        self._lock = threading.RLock()
        _REGISTRIES.add(self)

    # ---- registration ---------------------------------------------------------------------
    def register(self, name: str, entry: Any, replace: bool = False) -> Any:
        """Add ``entry`` (an object or ``"module:attr"``) under ``name``; returns ``entry``."""
        with self._lock:
            if name in self._entries and not replace:
                raise ValueError(f"{self.kind} '{name}' is registered already")
            self._entries[name] = entry
            self._loaded.pop(name, None)
        return entry

    def unregister(self, name: str) -> None:
        with self._lock:
            self._entries.pop(name, None)
            self._loaded.pop(name, None)

    def reset_plugins(self) -> None:
        """Forget the entry points read so far (tests that change ``sys.path`` call this)."""
        with self._lock:
            self._plugins = None
            for k in [k for k in self._loaded if k not in self._entries]:
                del self._loaded[k]

    # ---- plugins ----------------------------------------------------------------------------
    def _entry_points(self) -> dict[str, Any]:
        with self._lock:
            if self._plugins is None:
                self._plugins = {}
                if self.group:
                    # lazy: importlib.metadata costs ~15 ms of start-up, and help texts list
                    # only the built-in names
                    from importlib.metadata import entry_points

                    for ep in entry_points(group=self.group):
                        self._plugins.setdefault(ep.name, ep)
            return self._plugins

    def _plugin_error(self, ep, why: str) -> OprlError:
        dist = getattr(getattr(ep, "dist", None), "name", None)
        frm = f" (distribution {dist})" if dist else ""
        return OprlError(f"plugin {self.kind} '{ep.name}' = {ep.value}{frm} in entry-point group "
                         f"{self.group} is broken: {why}; fix or uninstall that package")

    # ---- lookup -----------------------------------------------------------------------------
    def names(self, plugins: bool = True) -> list[str]:
        """Built-in and registered names in order, then the plugins' (without importing them)."""
        out = list(self._entries)
        if plugins:
            out += [n for n in self._entry_points() if n not in self._entries]
        return out

    def builtin_names(self) -> list[str]:
        """The in-process names (built in or registered by code), without the plugins'."""
        return list(self._entries)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._entries or name in self._entry_points())

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def items(self) -> list[tuple[str, Any]]:
        """(name, entry) of every name, importing lazy entries and plugins."""
        return [(n, self.get(n)) for n in self.names()]

    def is_plugin(self, name: str) -> bool:
        return name not in self._entries and name in self._entry_points()

    def unknown(self, name: str) -> OprlError:
        what = f"{self.option} '{name}' (no such {self.kind})" if self.option else \
            f"{self.kind} '{name}'"
        return OprlError(f"unknown {what}; choose one of {', '.join(self.names())}")

    def get(self, name: str) -> Any:
        """The entry called ``name``; OprlError listing the names when there is none."""
        with self._lock:
            if name in self._loaded:
                return self._loaded[name]
            if name in self._entries:
                obj = self._entries[name]
                if isinstance(obj, str):
                    obj = _import_target(obj)
                if self._adapt is not None:
                    obj = self._adapt(name, obj)
                self._loaded[name] = obj
                return obj
            ep = self._entry_points().get(name)
            if ep is None:
                raise self.unknown(name)
            try:
                obj = ep.load()
            except Exception as e:  # noqa: BLE001 - any import failure of foreign code
                raise self._plugin_error(ep, f"importing it failed with {type(e).__name__}: "
                                         f"{str(e).splitlines()[0] if str(e) else ''}") from e
            if self._adapt is not None:
                try:
                    obj = self._adapt(name, obj)
                except (TypeError, ValueError, AttributeError) as e:
                    raise self._plugin_error(ep, str(e)) from e
            self._loaded[name] = obj
            return obj


def _import_target(target: str) -> Any:
    mod, _, attr = target.partition(":")
    obj = importlib.import_module(mod)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


def reset_plugins() -> None:
    """Re-read the entry points of every registry on next use."""
    for r in list(_REGISTRIES):
        r.reset_plugins()
