"""Plugins: query strategies, encounter policies and DSI learners, built-in or installed.

One `Registry` per kind holds the built-ins (registered by the module that defines the kind's
interface) and what installed packages declare under the kind's entry-point group
(docs/extending.md). An installed package is the trust boundary: a scenario names a plugin,
never a module path, and only what `pip install` put in this environment is ever imported.

Discovery happens once per process, on the first lookup, so a process that never names a
plugin (a DSI node of a scenario without learners) imports none. A plugin that fails to load,
declares an unusable name or clashes with another is kept out, with the reason, and the
error naming an unknown plugin says it; it never stops the other plugins or the process.
"""

from __future__ import annotations

import os
import re
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, PackageNotFoundError, entry_points, version
from typing import Generic, TypeVar

T = TypeVar("T")

# One entry-point group per kind (pyproject.toml: [project.entry-points."ccl_fleet.strategies"]).
GROUPS = {"strategy": "ccl_fleet.strategies", "policy": "ccl_fleet.policies",
          "learner": "ccl_fleet.learners"}
BUILTIN = "ccl-fleet"  # the package of the built-ins
# A plugin's name crosses the bus (a program request's `strategy`, a status reply): short,
# lower case, no spaces; at most 32 characters as protocol.messages.Encounter allows.
NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
# Set (to anything but "" or "0") to load no installed plugin, only the built-ins.
DISABLE_ENV = "FLEET_DISABLE_PLUGINS"


def package_version(dist: str = BUILTIN) -> str:
    """The installed version of `dist` ("0+unknown" if it is not installed, e.g. a checkout)."""
    try:
        return version(dist)
    except PackageNotFoundError:
        return "0+unknown"


def adopter(kind: str, interface: type[T] | None = None, *, what: str = "",
            rules: Callable[[T], None] | None = None) -> Callable[[object, str], T]:
    """A Registry's `adopt`: what an entry point loaded, as an object of the kind, or
    TypeError/ValueError saying why it does not fit (the Registry keeps the plugin out).

    With an `interface` class, a subclass is instantiated and the object must be an instance
    whose `name` is its entry point's; without one, the object must be callable (`what` says
    its signature). `rules` adds the kind's own checks (ValueError).
    """
    def adopt(obj: object, name: str) -> T:
        if interface is None:
            if not callable(obj):
                raise TypeError(f"a {kind} is {what or 'a callable'}, got {obj!r}")
        else:
            if isinstance(obj, type) and issubclass(obj, interface):
                obj = obj()
            if not isinstance(obj, interface):
                raise TypeError(f"not a {interface.__module__}.{interface.__qualname__}: "
                                f"{obj!r}")
            own = getattr(obj, "name", None)
            if own != name:
                raise ValueError(f"the {kind} calls itself {own!r}, its entry point {name!r}")
        if rules is not None:
            rules(obj)  # type: ignore[arg-type]
        return obj  # type: ignore[return-value]

    return adopt


class UnknownPlugin(ValueError):
    """No usable plugin of that kind and name here; the message lists what there is."""


@dataclass(frozen=True)
class Plugin(Generic[T]):
    """One strategy, policy or learner: its name, the object, the package that ships it."""

    kind: str
    name: str
    obj: T
    package: str
    version: str

    @property
    def builtin(self) -> bool:
        return self.package == BUILTIN

    def label(self) -> str:
        """`margin (fleet-margin 0.1.0)`; a built-in is its bare name."""
        return self.name if self.builtin else f"{self.name} ({self.package} {self.version})"


class Registry(Generic[T]):
    """The plugins of one kind: the built-ins, then the group's entry points (loaded lazily).

    `adopt(obj, name)` turns what an entry point loads into the kind's object (e.g. a class
    into an instance) or raises TypeError/ValueError saying why it does not fit the interface
    (built-ins are the kind's objects already: they may do what plugins may not).
    """

    def __init__(self, kind: str, adopt: Callable[[object, str], T],
                 builtins: Iterable[tuple[str, T]] = ()) -> None:
        if kind not in GROUPS:
            raise ValueError(f"unknown plugin kind {kind!r}; kinds: {', '.join(GROUPS)}")
        self.kind, self.group, self._adopt = kind, GROUPS[kind], adopt
        self._version = package_version()
        self._plugins: dict[str, Plugin[T]] = {}
        self._broken: dict[str, str] = {}  # name -> why it was kept out
        self._loaded = False
        self._lock = threading.Lock()
        for name, obj in builtins:
            self.add_builtin(name, obj)

    def add_builtin(self, name: str, obj: T) -> None:
        if not NAME.fullmatch(name) or name in self._plugins:
            raise ValueError(f"built-in {self.kind} {name!r}: bad or repeated name")
        self._plugins[name] = Plugin(self.kind, name, obj, BUILTIN, self._version)

    # ------------------------------------------------------------------ discovery
    def _load(self) -> None:
        with self._lock:
            if self._loaded:
                return
            if os.environ.get(DISABLE_ENV, "") not in ("", "0"):
                self._loaded = True
                return
            found: dict[str, list[EntryPoint]] = {}
            for ep in entry_points(group=self.group):
                found.setdefault(ep.name, []).append(ep)
            for name, eps in sorted(found.items()):
                why = self._refusal(name, eps)
                if why:
                    self._broken[name] = why
                    continue
                ep = eps[0]
                dist = ep.dist.name if ep.dist is not None else "?"
                ver = ep.dist.version if ep.dist is not None else "?"
                try:
                    obj = self._adopt(ep.load(), name)
                except Exception as e:  # noqa: BLE001 - a broken plugin is kept out, named
                    self._broken[name] = (f"{dist} {ver}: {ep.value} failed to load: "
                                          f"{type(e).__name__}: {e}")[:500]
                    continue
                self._plugins[name] = Plugin(self.kind, name, obj, dist, ver)
            self._loaded = True

    def _refusal(self, name: str, eps: list[EntryPoint]) -> str:
        dists = sorted({ep.dist.name if ep.dist is not None else "?" for ep in eps})
        if not NAME.fullmatch(name):
            return (f"{', '.join(dists)}: the name must be 1-32 characters of a-z, 0-9, '_', "
                    "'-', starting with a letter")
        if name in self._plugins:
            return f"{', '.join(dists)}: {name!r} is a built-in {self.kind}; choose another name"
        if len(eps) > 1:
            return f"declared more than once ({', '.join(dists)}): uninstall all but one"
        return ""

    def reload(self) -> None:
        """Forget the installed plugins found so far: the next lookup discovers them again
        (after packages were installed or removed in this process's lifetime, e.g. a test)."""
        with self._lock:
            self._plugins = {n: p for n, p in self._plugins.items() if p.builtin}
            self._broken, self._loaded = {}, False

    # ------------------------------------------------------------------ lookups
    def plugins(self) -> dict[str, Plugin[T]]:
        """Every usable plugin of this kind by name, built-ins first."""
        self._load()
        return dict(self._plugins)

    def names(self) -> list[str]:
        return list(self.plugins())

    def broken(self) -> dict[str, str]:
        self._load()
        return dict(self._broken)

    def has(self, name: str) -> bool:
        return name in self.plugins()

    def info(self, name: str) -> Plugin[T]:
        """The plugin `name`; UnknownPlugin (listing what there is) if there is none."""
        p = self.plugins().get(name)
        if p is None:
            raise UnknownPlugin(self.unknown(name))
        return p

    def get(self, name: str) -> T:
        return self.info(name).obj

    def unknown(self, name: str) -> str:
        """`unknown strategy 'x'; built-in: ...; installed plugins: ...` (and the broken)."""
        ps = self.plugins()
        builtin = [n for n, p in ps.items() if p.builtin]
        installed = [p.label() for p in ps.values() if not p.builtin]
        text = (f"unknown {self.kind} {name!r}; built-in: {', '.join(builtin)}; installed "
                f"plugins ({self.group}): {', '.join(installed) or 'none'}")
        if os.environ.get(DISABLE_ENV, "") not in ("", "0"):  # not a failed install: said so
            text += f" ({DISABLE_ENV} is set: no installed plugin is loaded)"
        if name in self._broken:
            text += f"; {name!r} is installed but kept out: {self._broken[name]}"
        return text
