"""One registry pattern for every kind of named thing a user picks on the command line or in
a config: tasks, policies, VLM backends, task-level recoverers, reference features.

``Registry(kind, ...)`` maps names to values; ``register(name)`` is a decorator (or a call
with the value); ``get(name)`` answers an unknown name with the closest known ones ("did you
mean"), as Gymnasium's registry does; ``names()`` lists them.

**A new entry is one module that registers itself.** A registry built with
``package="recovlm.vlm", decorator="BACKENDS.register"`` finds its entries in the modules of
that package without importing them: on the first lookup it reads the source of each module
(``pkgutil`` over the package's path, a text search for ``@BACKENDS.register(``) and records
every literal name there (``@BACKENDS.register("openai")`` declares ``openai`` in
``recovlm.vlm.openai_backend``). Listing names, ``name in registry`` and the "did you mean"
answer then import nothing; ``get(name)`` imports only the module that declares ``name``
(whose import registers it). So adding a backend is dropping ``my_backend.py`` with its
client class and its ``@BACKENDS.register("mine")`` constructor into ``recovlm/vlm/``, and an
optional SDK imported at the top of that module costs nothing until ``mine`` is used.

Keywords of a registration are facts its users read with ``info(name)``
(``@BACKENDS.register("literal", model_optional=True)``); literal ones are read from the
source too, so ``info`` imports nothing either. A declaration is a line that starts with the
decorator (a mention mid-line, in a comment or a docstring, is not); a module whose decorator
names no literal (``@register_task`` over a class that carries its id), a module without a
source file, and the modules of ``modules`` (an explicit list) are imported on the first
lookup. Subpackages are not read. A declared name whose module does not register it is an
``ImportError`` naming the module. A registry over a package lists its names sorted (the
same whatever was imported first); one without, in registration order.
"""

from __future__ import annotations

import difflib
import importlib
import os
import re
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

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


def _call_args(text: str, start: int) -> str | None:
    """The text of the parenthesised argument list opening at ``text[start]`` (quotes
    respected), or None when it does not close."""
    depth, quote, i = 0, "", start
    while i < len(text):
        c = text[i]
        if quote:
            if c == "\\":
                i += 1
            elif c == quote:
                quote = ""
        elif c in "\"'":
            quote = c
        elif c == "(":
            depth += 1
        elif c == ")":
            depth -= 1
            if depth == 0:
                return text[start:i + 1]
        i += 1
    return None


def declarations(source: str, decorator: str) -> list[tuple[str, dict[str, Any] | None]] | None:
    """``(name, keywords)`` for each literal name the ``@decorator("a", "b", key=...)`` lines
    of ``source`` declare, in order (keywords None unless all are literals); None when one of
    them names no literal (the module must be imported to know its names)."""
    import ast  # here, not at the top: `import recovlm` stays as cheap as it was

    found: list[tuple[str, dict[str, Any] | None]] = []
    for match in re.finditer(rf"^[ \t]*@{re.escape(decorator)}\b[ \t]*(\(?)", source, re.M):
        args = _call_args(source, match.end() - 1) if match.group(1) else None
        try:
            call = ast.parse(f"f{args}", mode="eval").body if args else None
        except SyntaxError:
            call = None
        literal = [a.value for a in getattr(call, "args", [])
                   if isinstance(a, ast.Constant) and isinstance(a.value, str)]
        if not literal:
            return None
        info: dict[str, Any] | None = {}
        for kw in call.keywords:  # type: ignore[union-attr]
            try:
                info[kw.arg] = ast.literal_eval(kw.value)  # type: ignore[index]
            except (ValueError, TypeError, SyntaxError):
                info = None
                break
        found += [(name, info) for name in literal]
    return found


def package_modules(package: str) -> list[tuple[str, str | None]]:
    """``(module name, its source file or None)`` for each module of ``package``, sorted;
    the package is imported (its ``__init__``), its modules are not."""
    import pkgutil

    pkg = sys.modules.get(package) or importlib.import_module(package)
    found: dict[str, str | None] = {}
    for path in list(getattr(pkg, "__path__", [])):
        for info in pkgutil.iter_modules([path]):
            file = os.path.join(path, info.name + ".py")
            found.setdefault(f"{package}.{info.name}",
                             None if info.ispkg or not os.path.isfile(file) else file)
    return sorted(found.items())


class Registry(Generic[T]):
    """Names -> values of one kind (see the module docstring)."""

    def __init__(self, kind: str, modules: tuple[str, ...] = (),
                 error: type[UnknownNameError] = UnknownNameError, *,
                 package: str | None = None, decorator: str | None = None):
        if (package is None) != (decorator is None):
            raise ValueError("Registry: package and decorator go together")
        self.kind, self.modules, self.error = kind, tuple(modules), error
        self.package, self.decorator = package, decorator
        self._items: dict[str, T] = {}
        self._info: dict[str, dict[str, Any]] = {}
        self._declared: dict[str, str] = {}  # name -> the module that declares it
        self._declared_info: dict[str, dict[str, Any]] = {}  # its literal keywords
        self._pending: list[str] = []  # modules to import to know their names
        self._scanned = package is None
        self._loaded = not modules and package is None
        self._lock = threading.RLock()  # re-entrant: a module may look names up as it loads

    def register(self, name: str, value: T | None = None, **info: Any
                 ) -> Callable[[T], T] | T:
        """``@registry.register("name")`` over a class or function, or
        ``registry.register("name", value)``. A name registered twice to different values
        is an error (two modules claiming one id). Keywords are facts about the entry that
        its users read with :meth:`info` (``@BACKENDS.register("literal",
        model_optional=True)``)."""
        def add(item: T) -> T:
            if name in self._items and self._items[name] is not item:
                raise ValueError(f"{self.kind} {name!r} registered twice")
            self._items[name] = item
            self._info[name] = dict(info)
            return item
        return add if value is None else add(value)

    def info(self, name: str) -> dict[str, Any]:
        """The keywords ``name`` was registered with: read from its module's source when they
        are literals (nothing imported), else from the registration (the module imported)."""
        self._scan()
        if name not in self._items and name in self._declared_info:
            return dict(self._declared_info[name])
        self.get(name)
        return dict(self._info[name])

    def _scan(self) -> None:
        """Read the package's modules for declared names (once; imports none of them)."""
        if self._scanned:
            return
        with self._lock:
            if self._scanned:
                return
            declared: dict[str, str] = {}
            pending: list[str] = []
            for module, file in package_modules(self.package):
                try:
                    with open(file, encoding="utf-8") as fh:  # type: ignore[arg-type]
                        source = fh.read()
                except (OSError, TypeError):  # no source (a subpackage, bytecode only)
                    pending.append(module)
                    continue
                if f"@{self.decorator}" not in source:
                    continue
                found = declarations(source, self.decorator)
                if found is None:
                    pending.append(module)
                for name, info in found or ():
                    if name not in declared:
                        declared[name] = module
                        if info is not None:
                            self._declared_info[name] = info
            self._declared, self._pending = declared, pending
            self._scanned = True

    def _load(self) -> None:
        # under a lock, and marked loaded only once every module is in: another thread (an
        # executor's episode threads) must never see a half-filled registry
        self._scan()
        if self._loaded:
            return
        with self._lock:
            if not self._loaded:
                for module in (*self.modules, *self._pending):
                    importlib.import_module(module)
                self._loaded = True

    def _import_declaring(self, name: str) -> None:
        module = self._declared.get(name)
        if module is not None and name not in self._items:
            with self._lock:
                importlib.import_module(module)
            if name not in self._items:
                raise ImportError(f"{module} declares {self.kind} {name!r} "
                                  f"(@{self.decorator}) but did not register it")

    def names(self) -> list[str]:
        """The names: sorted for a registry over a package (whatever was imported first),
        else in registration order."""
        self._load()
        names = list(dict.fromkeys([*self._declared, *self._items]))
        return sorted(names) if self.package else names

    def __contains__(self, name: object) -> bool:
        self._scan()
        if name in self._items or name in self._declared:
            return True
        self._load()
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def get(self, name: str) -> T:
        try:
            known = name in self
        except TypeError:  # unhashable
            known = False
        if not known:
            raise self.error(self.unknown_message(name))
        self._import_declaring(name)
        return self._items[name]

    def unknown_message(self, name: object) -> str:
        return unknown_message(self.kind, name, self.names())
