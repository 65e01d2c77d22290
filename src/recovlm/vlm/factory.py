"""Build a client from a ``BACKEND:MODEL`` spec, the form used on the command line and in
benchmark configs (see the README).

:data:`BACKENDS` is a :class:`recovlm.registry.Registry` of constructors ``(model, base_url,
options) -> VLMClient``. **A new backend is one module** in this package, nothing else edited:
its client class and, next to it, its constructor decorated with
``@BACKENDS.register("name")``. The registry finds the name by reading the package's modules
and imports that module only when the name is used, so listing backends, checking a spec and
``import recovlm`` import no SDK, and an SDK imported at the top of the module costs nothing
until the backend is used. ``options`` hold the caller's keywords and the model options
(:meth:`recovlm.vlm.options.ModelOptions.backend_options`: ``image``, ``timeout``,
``retry``, ``image_detail``); a constructor drops, by name, those that do not apply to it and
passes the rest to its client, so a misspelt keyword is still an error. Facts the factory
reads are keywords of the registration: ``model_optional=True`` (``literal:`` needs no
model), ``api_key_env="OPENAI_API_KEY"`` (a replaying cache gives a dummy key when it is
unset)."""

from __future__ import annotations

import os

from collections.abc import Callable
from typing import Any

from recovlm.registry import Registry

from .base import VLMClient
from .cache import CachedClient, ResponseCache

__all__ = ["BACKENDS", "parse_spec", "make_client"]

#: backend name -> constructor; each backend module of this package registers its own (found
#: by reading the modules, imported when its name is used: see :mod:`recovlm.registry`)
BACKENDS: Registry[Callable[[str, str | None, dict[str, Any]], VLMClient]] = Registry(
    "VLM backend", package="recovlm.vlm", decorator="BACKENDS.register")
#: what a replaying cache gives an API backend that has no key (a replay never reaches the
#: network, so it must not need one)
REPLAY_API_KEY = "replay-needs-no-key"


def drop_options(options: dict[str, Any], *names: str) -> dict[str, Any]:
    """``options`` without ``names``: a constructor's model options that do not apply to it."""
    return {k: v for k, v in options.items() if k not in names}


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
    if not model and not BACKENDS.info(backend).get("model_optional"):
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
    env_key = BACKENDS.info(backend).get("api_key_env")
    if (cache is not None and cache.mode == "replay" and env_key and "api_key" not in options
            and not os.environ.get(env_key)):
        options["api_key"] = REPLAY_API_KEY
    client = BACKENDS.get(backend)(model, base_url, options)
    if cache is not None and cache.mode != "off":
        client = CachedClient(client, cache)
    return client
