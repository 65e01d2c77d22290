"""Policy ids -> constructors. A new policy is a module with a class and one entry here."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from recovlm.policies.base import Policy


def _reference(**_: Any) -> Policy:
    from recovlm.policies.reference import ReferencePolicy

    return ReferencePolicy()


POLICIES: dict[str, Callable[..., Policy]] = {"reference": _reference}


class UnknownPolicyError(KeyError):
    def __str__(self) -> str:
        return self.args[0]


def make_policy(policy_id: str, **options: Any) -> Policy:
    try:
        factory = POLICIES[policy_id]
    except KeyError:
        raise UnknownPolicyError(f"unknown policy {policy_id!r}; known: {', '.join(POLICIES)}") from None
    return factory(**options)
