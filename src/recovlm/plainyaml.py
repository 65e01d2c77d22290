"""YAML as the project's files use it: safe, and without anchors or aliases.

No config, task spec or prompt file needs ``&name`` / ``*name``, and nested aliases are how a
few hundred bytes of YAML become gigabytes (the "billion laughs"), so every file a user hands
recovlm is read through :func:`load`.
"""

from __future__ import annotations

from typing import Any

import yaml

__all__ = ["MAX_DEPTH", "YAMLAliasError", "YAMLNestingError", "load"]

#: the deepest nesting a file may have (the project's files nest a few levels; a few hundred
#: bytes of "[[[[..." would otherwise end in a RecursionError)
MAX_DEPTH = 64


class YAMLAliasError(yaml.YAMLError):
    """The text uses a YAML anchor or alias."""


class YAMLNestingError(yaml.YAMLError):
    """The text nests deeper than :data:`MAX_DEPTH`."""


class _NoAliasLoader(yaml.SafeLoader):
    def compose_node(self, parent: Any, index: Any) -> Any:  # type: ignore[override]
        event = self.peek_event()
        if self.check_event(yaml.AliasEvent):
            raise YAMLAliasError(f"line {event.start_mark.line + 1}: YAML aliases (*name) are "
                                 "not allowed; write the values out")
        if getattr(event, "anchor", None):
            raise YAMLAliasError(f"line {event.start_mark.line + 1}: YAML anchors (&name) are "
                                 "not allowed; write the values out")
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise YAMLNestingError(f"line {event.start_mark.line + 1}: nested more than "
                                       f"{MAX_DEPTH} levels deep")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def load(text: str) -> Any:
    """``yaml.safe_load`` that refuses anchors and aliases (:class:`YAMLAliasError`) and
    nesting past :data:`MAX_DEPTH` (:class:`YAMLNestingError`)."""
    return yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass
