"""Policy ids -> constructors (:data:`POLICIES`, a :class:`recovlm.registry.Registry`). A new
policy is a module with a class and a constructor registered here with
``@POLICIES.register("name")``.

Every constructor takes keyword options and ignores those it does not use, so the CLI and the
benchmark harness can pass one option set (``strategy``, ``vlm``, ``task``...) to any policy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from recovlm.policies.base import Policy
from recovlm.registry import Registry, UnknownNameError


class UnknownPolicyError(UnknownNameError):
    """A policy id that is not registered."""


POLICIES: Registry[Callable[..., Policy]] = Registry("policy", error=UnknownPolicyError)


def _positive_timeout(value: Any) -> float:
    """``--timeout``: seconds per request, checked before any client is built."""
    t = float(value)
    if not t > 0:
        raise ValueError(f"--timeout must be a positive number of seconds, not {value!r}")
    return t


@POLICIES.register("reference")
def _reference(strategy: Any = None, **_: Any) -> Policy:
    from recovlm.policies.reference import ReferencePolicy

    if strategy:
        raise ValueError("--strategy chooses how a VLM is prompted; the reference controller "
                         "uses no prompts (use --policy vlm)")

    return ReferencePolicy()


@POLICIES.register("vlm")
def _vlm(strategy: Any = None, vlm: str | None = None, base_url: str | None = None,
         cache: Any = None, cache_mode: str | None = None, image_max_side: int | None = None,
         task: Any = None, client: Any = None, prompt_dir: str | None = None,
         params: dict[str, Any] | None = None, timeout: float | None = None,
         **_: Any) -> Policy:
    """``vlm``: a BACKEND:MODEL spec (or a ready ``client``); ``cache``: a path or a
    ResponseCache; ``cache_mode``: use | refresh | replay | off; ``image_max_side``: pixels
    (0 keeps the size); ``task``: the task id, so the policy can say which key visual elements
    the task must show; ``timeout``: seconds per HTTP request (API backends; the retry budget
    caps it further; a local ``hf`` model has none)."""
    from recovlm.policies.vlm_policy import VLMPolicy
    from recovlm.prompting.strategy import DEFAULT_STRATEGY, get_strategy

    spec = get_strategy(strategy or DEFAULT_STRATEGY)  # unknown strategy -> ValueError, before any client
    if client is None:
        if not vlm:
            raise ValueError("--policy vlm needs a model: pass --vlm BACKEND:MODEL, e.g. "
                             "openai:gpt-4o, anthropic:claude-sonnet-4-5, or openai:MODEL "
                             "--base-url URL for a local OpenAI-compatible server")
        from recovlm.vlm.cache import CACHE_MODES, ResponseCache
        from recovlm.vlm.factory import make_client, parse_spec
        from recovlm.vlm.images import ImageEncoding

        if cache_mode is not None and cache_mode not in CACHE_MODES:
            raise ValueError(f"cache mode must be one of {', '.join(CACHE_MODES)}; got "
                             f"{cache_mode!r}")
        store = None
        if isinstance(cache, ResponseCache):
            store = cache
        elif cache:
            store = ResponseCache(cache, cache_mode or "use")
        elif cache_mode in ("refresh", "replay"):
            raise ValueError(f"--cache-mode {cache_mode} needs --cache PATH")

        options: dict[str, Any] = {}
        if image_max_side is not None:
            options["image"] = ImageEncoding(max_side=int(image_max_side) or None)
        if timeout is not None and parse_spec(vlm)[0] in ("openai", "anthropic"):
            options["timeout"] = _positive_timeout(timeout)
        if spec.image_detail != "default" and parse_spec(vlm)[0] in ("openai", "literal-limited"):
            options["image_detail"] = spec.image_detail  # a strategy's model knob
        client = make_client(vlm, base_url=base_url, cache=store, **options)
    return VLMPolicy(client, spec, task, prompt_dir=prompt_dir, params=params)


@POLICIES.register("openvla")
def _openvla(openvla_url: str | None = None, unnorm_key: str | None = None, task: Any = None,
             scale: float = 1.0, client: Any = None, timeout: float | None = None,
             **_: Any) -> Policy:
    from recovlm.policies.openvla_policy import OpenVLAPolicy

    if client is None:
        from recovlm.policies.openvla_client import DEFAULT_UNNORM_KEY, OpenVLAClient

        extra = {} if timeout is None else {"timeout": _positive_timeout(timeout)}
        client = OpenVLAClient(openvla_url or "http://127.0.0.1:8000",
                               unnorm_key=unnorm_key or DEFAULT_UNNORM_KEY, **extra)
    return OpenVLAPolicy(client, task, scale=scale)


def make_policy(policy_id: str, **options: Any) -> Policy:
    return POLICIES.get(policy_id)(**options)
