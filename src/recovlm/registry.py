"""One registry pattern for every kind of named thing a user picks on the command line or in
a config: tasks, policies, VLM backends (and, in time, strategies, recoverers, features).

``Registry(kind, modules)`` maps names to values; ``register(name)`` is a decorator (or a
call with the value); ``get(name)`` answers an unknown name with the closest known ones
("did you mean"), as Gymnasium's registry does; ``names()`` lists them in registration order.
The ``modules`` that hold registrations are imported on the first lookup, so importing the
registry stays cheap and a module registers itself when it is loaded.
"""

from __future__ import annotations

import difflib
import importlib
import threading
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


def unknown_message(kind: str, name: object, known: list[str]) -> str:
    """``unknown task 'target-rech'; did you mean 'target-reach'? known: ...``"""
    close = difflib.get_close_matches(str(name), known, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ";"
    return f"unknown {kind} {name!r}{hint} known: {', '.join(known)}"


class UnknownNameError(KeyError):
    """A name that is not registered; the message lists the closest and the known names."""

    def __str__(self) -> str:
        return str(self.args[0])


class Registry(Generic[T]):
    """Names -> values of one kind (see the module docstring)."""

    def __init__(self, kind: str, modules: tuple[str, ...] = (),
                 error: type[UnknownNameError] = UnknownNameError):
        self.kind, self.modules, self.error = kind, modules, error
        self._items: dict[str, T] = {}
        self._loaded = not modules
        self._lock = threading.RLock()  # re-entrant: a module may look names up as it loads

    def register(self, name: str, value: T | None = None) -> Callable[[T], T] | T:
        """``@registry.register("name")`` over a class or function, or
        ``registry.register("name", value)``. A name registered twice to different values
        is an error (two modules claiming one id)."""
        def add(item: T) -> T:
            if name in self._items and self._items[name] is not item:
                raise ValueError(f"{self.kind} {name!r} registered twice")
            self._items[name] = item
            return item
        return add if value is None else add(value)

    def _load(self) -> None:
        # under a lock, and marked loaded only once every module is in: another thread (an
        # executor's episode threads) must never see a half-filled registry
        if self._loaded:
            return
        with self._lock:
            if not self._loaded:
                for module in self.modules:
                    importlib.import_module(module)
                self._loaded = True

    def names(self) -> list[str]:
        self._load()
        return list(self._items)

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def get(self, name: str) -> T:
        self._load()
        try:
            return self._items[name]
        except (KeyError, TypeError):
            raise self.error(self.unknown_message(name)) from None

    def unknown_message(self, name: object) -> str:
        return unknown_message(self.kind, name, self.names())
