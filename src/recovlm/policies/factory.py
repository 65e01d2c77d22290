"""Policy ids -> constructors (:data:`POLICIES`, a :class:`recovlm.registry.Registry`). **A new
policy is one module** in :mod:`recovlm.policies`, nothing else edited: its class and, next to
it, a constructor decorated with ``@POLICIES.register("name")``. The registry finds the id by
reading the package's modules and imports the module when the id is used.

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
from typing import TYPE_CHECKING, Any

from recovlm.registry import Registry, UnknownNameError, unknown_message
from recovlm.vlm.options import MODEL_OPTION_KEYS, ModelOptions

if TYPE_CHECKING:
    from recovlm.policies.base import Policy


class UnknownPolicyError(UnknownNameError):
    """A policy id that is not registered."""


#: policy id -> constructor; each policy module of this package registers its own (found by
#: reading the modules, imported when its id is used: see :mod:`recovlm.registry`)
POLICIES: Registry[Callable[..., "Policy"]] = Registry(
    "policy", error=UnknownPolicyError, package="recovlm.policies",
    decorator="POLICIES.register")


def policy_parameters(policy_id: str) -> frozenset[str]:
    """The option names :func:`make_policy` takes for ``policy_id``: its constructor's
    (``model`` included), and ``monitor``, which any policy may be watched by."""
    return frozenset(inspect.signature(POLICIES.get(policy_id)).parameters) | {"monitor"}


def _known_options() -> list[str]:
    names = {p for pid in POLICIES.names() for p in policy_parameters(pid)}
    return sorted(names | set(MODEL_OPTION_KEYS))


def make_policy(policy_id: str, *, model: ModelOptions | None = None,
                monitor: str | None = None, **options: Any) -> "Policy":
    """The policy ``policy_id`` built with ``options`` (see the module docstring).

    The model options come either as ``model`` or loose (``vlm``, ``base_url``, ``cache``,
    ``cache_mode``, ``timeout``, ``image_max_side``, ``retry_budget``), not both. ``monitor``
    (vlm | oscillation | none): the policy watched by that monitor, the model's VLM policy
    (``strategy``) or the reference taking over on a failure (:mod:`.monitored`)."""
    build = POLICIES.get(policy_id)
    loose, rest = ModelOptions.split(options)
    if model is None:
        model = loose
    elif loose != ModelOptions():
        raise TypeError("make_policy: pass the model options as model=ModelOptions(...) or as "
                        "keywords, not both")
    if monitor is not None:
        from recovlm.policies.monitored import check_monitor, watched

        check_monitor(monitor, model)
        strategy = rest.pop("strategy", None)
        base = make_policy(policy_id, model=model, **rest)
        corrector = (make_policy("vlm", model=model, task=rest.get("task"), strategy=strategy)
                     if model.spec is not None else make_policy("reference"))
        return watched(base, monitor, corrector)
    accepted = policy_parameters(policy_id)
    known: list[str] = []
    for name in list(rest):
        if name in accepted:
            continue
        known = known or _known_options()  # every policy's: imports their modules
        if name not in known:
            raise TypeError(unknown_message("policy option", name, known))
        if rest[name] is not None:
            raise ValueError(f"option {name!r} does not apply to --policy {policy_id} "
                             f"(it takes {', '.join(sorted(accepted - {'model'}))})")
        del rest[name]
    return build(model=model, **rest)
