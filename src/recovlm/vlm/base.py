"""The one small interface every VLM backend implements.

A request is a list of :class:`Message` (role + parts: text or image) and, optionally, a
pydantic model the answer must validate against. A backend returns a :class:`VLMResponse` with
the raw text, the parsed object (when a schema was given), token usage, latency, request size
and a cost estimate. Policies, the case runner and the harness depend only on this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel

Role = Literal["system", "user", "assistant"]


@dataclass(frozen=True)
class ImagePart:
    """An image in a message: an RGB uint8 array, or a path to an image file."""

    image: np.ndarray | Path
    label: str = ""  # free-text name for logs ("top view", "reference image")


Part = str | ImagePart


@dataclass
class Message:
    role: Role
    parts: list[Part]

    @classmethod
    def system(cls, text: str) -> "Message":
        return cls("system", [text])

    @classmethod
    def user(cls, *parts: Part) -> "Message":
        return cls("user", list(parts))

    @classmethod
    def assistant(cls, text: str) -> "Message":
        return cls("assistant", [text])


@dataclass
class Usage:
    input_tokens: int = 0
    output_tokens: int = 0


@dataclass
class VLMResponse:
    text: str
    parsed: BaseModel | None = None
    usage: Usage = field(default_factory=Usage)
    latency_s: float = 0.0
    request_bytes: int = 0
    cost_usd: float | None = None
    cached: bool = False
    model: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


class VLMError(RuntimeError):
    """A model call failed in a way the caller should see (auth, exhausted retries...)."""


class AuthenticationError(VLMError):
    """The backend rejected the credentials: retrying cannot help."""


class ParseError(VLMError):
    """The answer could not be validated against the requested schema."""

    def __init__(self, message: str, text: str = "", response: "VLMResponse | None" = None):
        super().__init__(message)
        self.text = text
        self.response = response  # the call that produced the text (usage, cost), if any


@runtime_checkable
class VLMClient(Protocol):
    """What a policy needs from a model: send messages, get a (parsed) answer."""

    name: str  # "backend:model", for logs and cache keys

    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse: ...
