"""What all backends share: image encoding, parameter defaults, parsing, cache keys.

A call is split into ``prepare`` (encode images once), ``key_material`` (what identifies the
request, for the cache) and ``complete_prepared`` (send, then validate), so the cache can
key on the exact encoded bytes without encoding twice.
"""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

from pydantic import BaseModel

from .base import ImagePart, Message, ParseError, VLMResponse
from .images import EncodedImage, ImageEncoding, encode_image
from .parsing import parse_answer
from .retry import RetryPolicy

__all__ = ["EncodedMessage", "BaseBackend", "schema_name", "schema_json", "finish_response"]

# Call options that do not change the answer (or are secret): kept out of cache keys.
NON_KEY_PARAMS = frozenset({"timeout", "extra_headers", "api_key"})
# Call options that only name the request, never sent: ``repeat`` (the index of a repeated
# sample of the same conversation) keeps repeats apart in the cache, so repeat k replays
# its own answer instead of repeat 0's.
KEY_ONLY_PARAMS = frozenset({"repeat"})


@dataclass(frozen=True)
class EncodedMessage:
    role: str
    parts: tuple[str | EncodedImage, ...]


def schema_name(schema: type[BaseModel]) -> str:
    """A name that the OpenAI and Anthropic APIs accept (``^[a-zA-Z0-9_-]{1,64}$``)."""
    name = "".join(c if c.isalnum() or c in "_-" else "_" for c in schema.__name__)
    return name[:64] or "answer"


@lru_cache(maxsize=256)
def schema_json(schema: type[BaseModel]) -> dict[str, Any]:
    """``model_json_schema()``, computed once per class (it costs ~1 ms). Do not mutate."""
    return schema.model_json_schema()


class BaseBackend(ABC):
    backend: ClassVar[str] = ""

    def __init__(self, model: str, *, image: ImageEncoding | None = None,
                 retry: RetryPolicy | None = None,
                 default_params: dict[str, Any] | None = None) -> None:
        if not model:
            raise ValueError(f"{self.backend}: a model name is required")
        self.model = model
        self.name = f"{self.backend}:{model}"
        self.image_encoding = image or ImageEncoding()
        self.retry = retry or RetryPolicy()
        self.default_params: dict[str, Any] = dict(default_params or {})

    # -- the VLMClient protocol ----------------------------------------------------------
    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        return self.complete_prepared(self.prepare(messages), schema, **params)

    # -- steps ---------------------------------------------------------------------------
    def prepare(self, messages: list[Message]) -> list[EncodedMessage]:
        out = []
        for m in messages:
            parts: list[str | EncodedImage] = []
            for p in m.parts:
                if isinstance(p, ImagePart):
                    parts.append(encode_image(p.image, self.image_encoding))
                elif isinstance(p, str):
                    parts.append(p)
                else:
                    raise TypeError(f"message part must be str or ImagePart, not "
                                    f"{type(p).__name__}")
            out.append(EncodedMessage(m.role, tuple(parts)))
        return out

    def effective_params(self, params: dict[str, Any]) -> dict[str, Any]:
        """Defaults overridden by call params; a ``None`` value removes a default."""
        merged = {**self.default_params, **params}
        return {k: v for k, v in merged.items() if v is not None}

    def settings(self) -> dict[str, Any]:
        """Backend options that change the request (and so belong in the cache key)."""
        return {}

    def key_material(self, prepared: list[EncodedMessage], schema: type[BaseModel] | None,
                     params: dict[str, Any]) -> dict[str, Any]:
        msgs = []
        for m in prepared:
            parts: list[Any] = []
            for p in m.parts:
                if isinstance(p, EncodedImage):
                    parts.append({"image_sha256": hashlib.sha256(p.data).hexdigest(),
                                  "mime": p.mime, "size": [p.width, p.height]})
                else:
                    parts.append(p)
            msgs.append({"role": m.role, "parts": parts})
        return {
            "backend": self.backend,
            "model": self.model,
            "params": {k: v for k, v in self.effective_params(params).items()
                       if k not in NON_KEY_PARAMS},
            "settings": self.settings(),
            "messages": msgs,
            "schema": schema_json(schema) if schema is not None else None,
        }

    def complete_prepared(self, prepared: list[EncodedMessage],
                          schema: type[BaseModel] | None = None, **params: Any) -> VLMResponse:
        sent = {k: v for k, v in self.effective_params(params).items()
                if k not in KEY_ONLY_PARAMS}
        resp = self._send(prepared, schema, sent)
        return finish_response(resp, schema)

    @abstractmethod
    def _send(self, prepared: list[EncodedMessage], schema: type[BaseModel] | None,
              params: dict[str, Any]) -> VLMResponse:
        """Send the encoded conversation to the provider and return its raw response."""


def finish_response(resp: VLMResponse, schema: type[BaseModel] | None) -> VLMResponse:
    """Validate the text against ``schema``; a failure raises ParseError carrying ``resp``."""
    if schema is None:
        return resp
    try:
        resp.parsed = parse_answer(resp.text, schema)
    except ParseError as e:
        e.response = resp
        raise
    return resp
