"""From a sweep cell to the things that run it: the cell's identity (what its folder's
results are results of), the keyword options of its policy, and its model client put behind
the sweep's rate limiter.

The executors call these in whichever process runs the episode, so they take and return plain
data (the cell, the options) and never hold state.
"""

from __future__ import annotations

from typing import Any

from recovlm.eval.config import Cell
from recovlm.eval.options import BenchOptions
from recovlm.eval.runner import run_identity

#: group options that change how a cell is run but not its answers: not part of its identity
TRANSPORT_OPTIONS = frozenset({"timeout", "cache", "cache_mode", "base_url", "openvla_url",
                               "openpi_url", "retry_budget"})


def cell_endpoint(cell: Cell, opts: BenchOptions, cfg_base_url: str | None) -> str | None:
    """The server a cell's model answers at, when not its official API (see
    :func:`recovlm.vlm.urls.endpoint_of`): the command line's ``--base-url``, the group's,
    the config's, or the SDK's environment variable."""
    from recovlm.vlm.urls import endpoint_of

    if cell.model is None:
        return None
    base_url = opts.model.base_url or dict(cell.options).get("base_url") or cfg_base_url
    return endpoint_of(cell.model, base_url)


def cell_meta(cell: Cell, endpoint: str | None) -> dict[str, Any]:
    """The cell's meta (its summary's and records' identity fields), with its endpoint."""
    return {**cell.meta, **({"endpoint": endpoint} if endpoint else {})}


def cell_identity(cell: Cell, endpoint: str | None = None) -> dict[str, Any]:
    """What a cell folder's results are results of (see :mod:`recovlm.eval.outdir`)."""
    options = {k: v for k, v in cell.options if k not in TRANSPORT_OPTIONS}
    if cell.variation != "clean":  # clean: as before levels existed, so old sweeps resume
        options["variation"] = cell.variation
    return run_identity(cell_meta(cell, endpoint), cell.seed, options,
                        kind=cell.kind,
                        strategy=cell.strategy)


def policy_options(cell: Cell, opts: BenchOptions, cfg_defaults: dict[str, Any]) -> dict[str, Any]:
    """Keyword options for :func:`recovlm.policies.factory.make_policy`: the cell's own (those
    its policy takes: a group's options serve all its policies), its strategy and model, and
    the transport settings (command line first, then the config's). Plain data, so a job
    that carries them can be sent to a worker process or a Ray actor."""
    from recovlm.policies.factory import policy_parameters
    from recovlm.vlm.options import MODEL_OPTION_KEYS

    takes = policy_parameters(cell.policy) | set(MODEL_OPTION_KEYS)
    out: dict[str, Any] = {"task": cell.task,
                           **{k: v for k, v in cell.options if k in takes}}
    if cell.strategy is not None:
        out["strategy"] = cell.strategy
    transport = opts.model
    if cell.model is not None:
        out["vlm"] = cell.model
        for name in ("base_url", "cache", "cache_mode"):
            value = getattr(transport, name) or cfg_defaults.get(name)
            if value is not None:
                out[name] = str(value)
    if cell.policy == "openvla" and opts.openvla_url:
        out["openvla_url"] = opts.openvla_url
    if cell.policy == "openpi" and opts.openpi_url:
        out["openpi_url"] = opts.openpi_url
    if cell.model is not None or cell.policy in ("openvla", "openpi"):
        for name in ("timeout", "retry_budget"):
            if getattr(transport, name) is not None:
                out[name] = getattr(transport, name)
    return out


def wrap_policy_client(policy: Any, limiter: Any) -> bool:
    """Put the policy's VLM client behind ``limiter``; True when there was one to wrap."""
    if limiter is None:
        return False
    from recovlm.eval.ratelimit import RateLimitedClient
    from recovlm.vlm.base import VLMClient

    for attr in ("client", "vlm", "_client"):
        client = getattr(policy, attr, None)
        if isinstance(client, VLMClient) and not isinstance(client, RateLimitedClient):
            setattr(policy, attr, RateLimitedClient(client, limiter=limiter))
            return True
    return False
