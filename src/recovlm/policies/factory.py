"""Policy ids -> constructors (:data:`POLICIES`, a :class:`recovlm.registry.Registry`). A new
policy is a module with a class and a constructor registered here with
``@POLICIES.register("name")``.

Every constructor takes the model options as one checked
:class:`~recovlm.vlm.options.ModelOptions` (``model``) and names the rest of its options
explicitly. :func:`make_policy` still accepts one loose option set (``strategy``, ``vlm``,
``task``...) from the CLI and the sweep: an option of another policy left at None is dropped
(the CLI passes every flag), one that is given is refused, and a name no policy takes (a
misspelling) is a ``TypeError`` with the closest known names, never silently ignored.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from recovlm.policies.base import Policy
from recovlm.registry import Registry, UnknownNameError, unknown_message
from recovlm.vlm.options import MODEL_OPTION_KEYS, ModelOptions


class UnknownPolicyError(UnknownNameError):
    """A policy id that is not registered."""


POLICIES: Registry[Callable[..., Policy]] = Registry("policy", error=UnknownPolicyError)


@POLICIES.register("reference")
def _reference(strategy: Any = None, task: Any = None, model: ModelOptions | None = None
               ) -> Policy:
    """The scripted controller: it reads the task's state, so it needs no model (``task``
    and ``model`` are accepted, as every policy is given them, and not read)."""
    from recovlm.policies.reference import ReferencePolicy

    if strategy:
        raise ValueError("--strategy chooses how a VLM is prompted; the reference controller "
                         "uses no prompts (use --policy vlm)")

    return ReferencePolicy()


@POLICIES.register("vlm")
def _vlm(strategy: Any = None, task: Any = None, model: ModelOptions | None = None,
         client: Any = None, prompt_dir: str | None = None,
         params: dict[str, Any] | None = None) -> Policy:
    """``model``: the spec and transport (a ready ``client`` replaces them); ``task``: the
    task id, so the policy can say which key visual elements the task must show."""
    from recovlm.policies.vlm_policy import VLMPolicy
    from recovlm.prompting.strategy import DEFAULT_STRATEGY, get_strategy

    spec = get_strategy(strategy or DEFAULT_STRATEGY)  # unknown strategy -> ValueError, before any client
    if client is None:
        model = model or ModelOptions()
        if not model.spec:
            raise ValueError("--policy vlm needs a model: pass --vlm BACKEND:MODEL, e.g. "
                             "openai:gpt-4o, anthropic:claude-sonnet-4-5, or openai:MODEL "
                             "--base-url URL for a local OpenAI-compatible server")
        client = model.client(image_detail=spec.image_detail)
    return VLMPolicy(client, spec, task, prompt_dir=prompt_dir, params=params)


@POLICIES.register("openvla")
def _openvla(task: Any = None, model: ModelOptions | None = None,
             openvla_url: str | None = None, unnorm_key: str | None = None,
             scale: float = 1.0, client: Any = None) -> Policy:
    """``model``: only its timeout and retry budget apply (the server is ``openvla_url``)."""
    from recovlm.policies.openvla_policy import OpenVLAPolicy

    if client is None:
        from recovlm.policies.openvla_client import DEFAULT_UNNORM_KEY, OpenVLAClient

        model = model or ModelOptions()
        extra: dict[str, Any] = {}
        if model.timeout is not None:
            extra["timeout"] = float(model.timeout)
        if model.retry_budget is not None:
            extra["retry"] = model.retry_policy()
        client = OpenVLAClient(openvla_url or "http://127.0.0.1:8000",
                               unnorm_key=unnorm_key or DEFAULT_UNNORM_KEY, **extra)
    return OpenVLAPolicy(client, task, scale=scale)


def policy_parameters(policy_id: str) -> frozenset[str]:
    """The option names the constructor of ``policy_id`` takes (``model`` included)."""
    return frozenset(inspect.signature(POLICIES.get(policy_id)).parameters)


def _known_options() -> list[str]:
    names = {p for pid in POLICIES.names() for p in policy_parameters(pid)}
    return sorted(names | set(MODEL_OPTION_KEYS))


def make_policy(policy_id: str, *, model: ModelOptions | None = None, **options: Any) -> Policy:
    """The policy ``policy_id`` built with ``options`` (see the module docstring).

    The model options come either as ``model`` or loose (``vlm``, ``base_url``, ``cache``,
    ``cache_mode``, ``timeout``, ``image_max_side``, ``retry_budget``), not both."""
    build = POLICIES.get(policy_id)
    loose, rest = ModelOptions.split(options)
    if model is None:
        model = loose
    elif loose != ModelOptions():
        raise TypeError("make_policy: pass the model options as model=ModelOptions(...) or as "
                        "keywords, not both")
    accepted = policy_parameters(policy_id)
    known = _known_options()
    for name in list(rest):
        if name in accepted:
            continue
        if name not in known:
            raise TypeError(unknown_message("policy option", name, known))
        if rest[name] is not None:
            raise ValueError(f"option {name!r} does not apply to --policy {policy_id} "
                             f"(it takes {', '.join(sorted(accepted - {'model'}))})")
        del rest[name]
    return build(model=model, **rest)
