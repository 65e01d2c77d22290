"""YAML as the project's files use it: safe, and without anchors or aliases.

No config, task spec or prompt file needs ``&name`` / ``*name``, and nested aliases are how a
few hundred bytes of YAML become gigabytes (the "billion laughs"), so every file a user hands
recovlm is read through :func:`load`.
"""

from __future__ import annotations

from typing import Any

import yaml

__all__ = ["YAMLAliasError", "load"]


class YAMLAliasError(yaml.YAMLError):
    """The text uses a YAML anchor or alias."""


class _NoAliasLoader(yaml.SafeLoader):
    def compose_node(self, parent: Any, index: Any) -> Any:  # type: ignore[override]
        event = self.peek_event()
        if self.check_event(yaml.AliasEvent):
            raise YAMLAliasError(f"line {event.start_mark.line + 1}: YAML aliases (*name) are "
                                 "not allowed; write the values out")
        if getattr(event, "anchor", None):
            raise YAMLAliasError(f"line {event.start_mark.line + 1}: YAML anchors (&name) are "
                                 "not allowed; write the values out")
        return super().compose_node(parent, index)


def load(text: str) -> Any:
    """``yaml.safe_load`` that refuses anchors and aliases (:class:`YAMLAliasError`)."""
    return yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass
