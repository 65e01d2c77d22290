"""Cost estimates from token usage, so benchmark reports can say what a run cost.

Prices live in ``prices.json`` (data, not code) because they change more often than the code.
A model that is not in the table (local models, unknown snapshots) has cost ``None``, never 0:
an unknown price must not look free.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

from .base import Usage

__all__ = ["price_table", "price_for", "estimate_cost"]


@lru_cache(maxsize=1)
def price_table() -> dict[str, dict[str, float]]:
    text = resources.files(__package__).joinpath("prices.json").read_text(encoding="utf-8")
    return json.loads(text)["models"]


def price_for(model: str) -> dict[str, float] | None:
    """USD per 1M input/output tokens for ``model``, by longest matching name prefix."""
    name = model.rsplit("/", 1)[-1].lower()  # "openai/gpt-4o" on routers -> "gpt-4o"
    best = None
    for key in price_table():
        if name == key or name.startswith(key + "-") or name.startswith(key + "@"):
            if best is None or len(key) > len(best):
                best = key
    return price_table()[best] if best else None


def estimate_cost(model: str, usage: Usage) -> float | None:
    price = price_for(model)
    if price is None:
        return None
    return (usage.input_tokens * price["input"] + usage.output_tokens * price["output"]) / 1e6
