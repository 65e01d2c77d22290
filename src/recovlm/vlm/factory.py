"""Build a client from a ``BACKEND:MODEL`` spec, the form used on the command line and in
benchmark configs (see the README).

:data:`BACKENDS` is a :class:`recovlm.registry.Registry` of constructors ``(model, base_url,
options) -> VLMClient``; a new backend is a module with a client class and one constructor
registered here with ``@BACKENDS.register("name")`` (its SDK imported inside it, so that an
optional dependency costs nothing until it is used)."""

from __future__ import annotations

import os

from collections.abc import Callable
from typing import Any

from recovlm.registry import Registry

from .base import VLMClient
from .cache import CachedClient, ResponseCache

__all__ = ["BACKENDS", "parse_spec", "make_client"]

BACKENDS: Registry[Callable[[str, str | None, dict[str, Any]], VLMClient]] = Registry("VLM backend")


@BACKENDS.register("openai")
def _openai(model: str, base_url: str | None, options: dict[str, Any]) -> VLMClient:
    from .openai_backend import OpenAIClient
    return OpenAIClient(model, base_url=base_url, **options)


@BACKENDS.register("anthropic")
def _anthropic(model: str, base_url: str | None, options: dict[str, Any]) -> VLMClient:
    from .anthropic_backend import AnthropicClient
    return AnthropicClient(model, base_url=base_url, **options)


@BACKENDS.register("hf")
def _hf(model: str, base_url: str | None, options: dict[str, Any]) -> VLMClient:
    if base_url is not None:
        raise ValueError("--base-url does not apply to the hf backend (a local folder); "
                         "for a served model use openai:MODEL with --base-url")
    from .hf_backend import HFClient
    return HFClient(model, **options)


@BACKENDS.register("literal")
def _literal(model: str, base_url: str | None, options: dict[str, Any]) -> VLMClient:
    from .literal import LiteralClient
    return LiteralClient(model)

@BACKENDS.register("literal-limited")
def _literal_limited(model: str, base_url: str | None, options: dict[str, Any]) -> VLMClient:
    from .limited import LimitedLiteralClient
    return LimitedLiteralClient(model, image_detail=options.get("image_detail"))


#: backends whose model part may be empty (``literal:`` needs no model)
MODEL_OPTIONAL = ("literal", "literal-limited")
_EXAMPLES = ("e.g. openai:gpt-4o, openai:qwen2.5vl:7b, anthropic:claude-sonnet-4-5, "
             "hf:/path/to/model, literal:, literal-limited: (a fixture)")


def parse_spec(spec: str) -> tuple[str, str]:
    """``"openai:qwen2.5vl:7b"`` -> ``("openai", "qwen2.5vl:7b")``: split at the first colon."""
    if not isinstance(spec, str) or ":" not in spec:
        raise ValueError(f"invalid VLM spec {spec!r}: expected BACKEND:MODEL with BACKEND one "
                         f"of {', '.join(BACKENDS)} ({_EXAMPLES})")
    backend, model = spec.split(":", 1)
    backend = backend.strip().lower()
    model = model.strip()
    if backend not in BACKENDS:
        raise ValueError(f"{BACKENDS.unknown_message(backend)} (in {spec!r}; {_EXAMPLES})")
    if not model and backend not in MODEL_OPTIONAL:
        raise ValueError(f"invalid VLM spec {spec!r}: the model after '{backend}:' is empty "
                         f"({_EXAMPLES})")
    return backend, model


def make_client(spec: str, base_url: str | None = None, cache: ResponseCache | None = None,
                **options: Any) -> VLMClient:
    """A ready client for ``spec``; ``options`` go to the backend's constructor.

    ``base_url`` (or the ``OPENAI_BASE_URL`` / ``ANTHROPIC_BASE_URL`` variables the SDKs
    read) points an API backend at another server. With ``cache``, answers are looked up
    and recorded there according to the cache's mode.
    """
    backend, model = parse_spec(spec)
    client: VLMClient
    env_key = {"openai": "OPENAI_API_KEY", "anthropic": "ANTHROPIC_API_KEY"}.get(backend)
    if (cache is not None and cache.mode == "replay" and env_key and "api_key" not in options
            and not os.environ.get(env_key)):
        # A replay never reaches the network, so it must not need a key: give the SDK a dummy.
        options["api_key"] = "replay-needs-no-key"
    client = BACKENDS.get(backend)(model, base_url, options)
    if cache is not None and cache.mode != "off":
        client = CachedClient(client, cache)
    return client
