"""Anthropic Messages backend (Claude).

The SDK is an optional extra, imported only when this backend is used. Structured answers
come from a forced tool call (the tool's ``input_schema`` is the pydantic schema), which
Claude follows far more reliably than a "reply in JSON" instruction; ``structured="json"``
falls back to plain text and tolerant parsing.
"""

from __future__ import annotations

import inspect
import json
import os
import time
from typing import Any, Literal

from pydantic import BaseModel

from ._backend import BaseBackend, EncodedMessage, schema_json, schema_name
from .base import AuthenticationError, Usage, VLMResponse
from .http import sdk_http_client
from .images import EncodedImage, ImageEncoding
from .retry import (BadReplyError, RetryPolicy, call_with_retry, parse_reply, reply_text,
                    sdk_error_classifier, token_count, with_deadline)
from .urls import check_url, endpoint_of
from .usage import estimate_cost
from .factory import BACKENDS, drop_options

__all__ = ["AnthropicClient"]

INSTALL_HINT = "the anthropic backend needs the anthropic SDK: pip install 'recovlm[anthropic]'"


def _import_anthropic() -> Any:
    try:
        import anthropic
    except ImportError as e:
        raise ImportError(INSTALL_HINT) from e
    return anthropic




def _message_of(raw: Any) -> Any:
    """The ``Message`` of a raw 200 reply, or :class:`BadReplyError` when the body is not one
    (a gateway's HTML page, a body that does not parse): an outage, retried."""
    from anthropic.types import Message as AnthropicMessage

    msg = parse_reply(raw, AnthropicMessage, "a message")
    if not isinstance(msg.content, list):
        raise BadReplyError(f"HTTP {raw.status_code} reply is not a message: {str(msg)[:120]!r}")
    status = raw.status_code
    for block in msg.content:
        if getattr(block, "type", "") == "text":
            reply_text(getattr(block, "text", None), "text block", status, optional=False)
    reply_text(getattr(msg, "model", None), "model", status)
    u = getattr(msg, "usage", None)
    for name in ("input_tokens", "output_tokens"):
        token_count(getattr(u, name, None), f"usage.{name}", status)
    return msg  # an empty content list is the model's (empty) answer: a parse failure at most


class AnthropicClient(BaseBackend):
    """``anthropic:MODEL``, e.g. ``anthropic:claude-sonnet-4-5``."""

    backend = "anthropic"

    def __init__(self, model: str, *, base_url: str | None = None, api_key: str | None = None,
                 timeout: float = 120.0, structured: Literal["tool", "json"] = "tool",
                 max_tokens: int = 1024, image: ImageEncoding | None = None,
                 retry: RetryPolicy | None = None,
                 default_params: dict[str, Any] | None = None) -> None:
        anthropic = _import_anthropic()
        # No temperature default: recent SDKs and models no longer accept sampling knobs.
        defaults = dict(default_params or {})
        defaults.setdefault("max_tokens", max_tokens)  # required by the Messages API
        super().__init__(model, image=image, retry=retry, default_params=defaults)
        if structured not in ("tool", "json"):
            raise ValueError("structured must be 'tool' or 'json'")
        self.structured = structured
        self.base_url = base_url or os.environ.get("ANTHROPIC_BASE_URL") or None
        if self.base_url is not None:
            check_url(self.base_url, "--base-url" if base_url else "ANTHROPIC_BASE_URL")
        key = api_key or os.environ.get("ANTHROPIC_API_KEY") or None
        if key is None:
            raise AuthenticationError("no Anthropic API key: set the ANTHROPIC_API_KEY "
                                      "environment variable")
        self._secret = key
        self.timeout = float(timeout)  # per request; the retry budget caps it further
        self._classify = sdk_error_classifier(anthropic)
        self._client = anthropic.Anthropic(  # reply bodies capped before anything inflates
            api_key=key, base_url=self.base_url, max_retries=0, timeout=timeout,
            http_client=sdk_http_client(anthropic))
        self._sdk_params = frozenset(
            inspect.signature(self._client.messages.create).parameters)

    def __repr__(self) -> str:
        return f"AnthropicClient(model={self.model!r}, base_url={self.base_url!r})"

    def settings(self) -> dict[str, Any]:
        endpoint = endpoint_of(f"anthropic:{self.model}", self.base_url)
        return {"structured": self.structured, **({"endpoint": endpoint} if endpoint else {})}

    def to_wire(self, prepared: list[EncodedMessage]) -> tuple[str, list[dict[str, Any]]]:
        system: list[str] = []
        turns: list[dict[str, Any]] = []
        for m in prepared:
            if m.role == "system":
                if any(isinstance(p, EncodedImage) for p in m.parts):
                    raise ValueError("images are not allowed in a system message")
                system.extend(p for p in m.parts if isinstance(p, str))
                continue
            blocks: list[dict[str, Any]] = []
            for p in m.parts:
                if isinstance(p, EncodedImage):
                    blocks.append({"type": "image", "source": {
                        "type": "base64", "media_type": p.mime, "data": p.base64}})
                elif p:  # the API rejects empty text blocks
                    blocks.append({"type": "text", "text": p})
            if not blocks:
                blocks.append({"type": "text", "text": "(empty)"})
            if turns and turns[-1]["role"] == m.role:  # the API wants alternating turns
                turns[-1]["content"].extend(blocks)
            else:
                turns.append({"role": m.role, "content": blocks})
        return "\n\n".join(system), turns

    def _send(self, prepared: list[EncodedMessage], schema: type[BaseModel] | None,
              params: dict[str, Any]) -> VLMResponse:
        system, turns = self.to_wire(prepared)
        params = dict(params)
        timeout = float(params.pop("timeout", None) or self.timeout)
        kwargs: dict[str, Any] = {"model": self.model, "messages": turns}
        body_extra: dict[str, Any] = dict(params.get("extra_body") or {})
        for k, v in params.items():
            if k == "extra_body":
                continue
            if k in self._sdk_params:
                kwargs[k] = v
            else:  # e.g. temperature, which some SDK versions no longer declare
                body_extra[k] = v
        if body_extra:
            kwargs["extra_body"] = body_extra
        if system:
            kwargs["system"] = system
        tool = None
        if schema is not None and self.structured == "tool":
            tool = schema_name(schema)
            kwargs["tools"] = [{"name": tool, "description": "Give the answer in this form.",
                                "input_schema": schema_json(schema)}]
            kwargs["tool_choice"] = {"type": "tool", "name": tool}
        stats: dict[str, Any] = {}

        def attempt(attempt_timeout: float) -> Any:
            raw = self._client.with_options(timeout=attempt_timeout) \
                .messages.with_raw_response.create(**kwargs)
            return raw, _message_of(raw)

        def once(attempt_timeout: float) -> Any:
            return with_deadline(lambda: attempt(attempt_timeout), attempt_timeout)

        t0 = time.perf_counter()
        raw, msg = call_with_retry(once, self.retry, self._classify,
                                   what=f"{self.name} request to "
                                        f"{self.base_url or 'https://api.anthropic.com'}",
                                   auth_hint="Check ANTHROPIC_API_KEY.",
                                   secrets=[self._secret], timeout_s=timeout, stats=stats)
        latency = time.perf_counter() - t0
        texts = [b.text for b in msg.content if getattr(b, "type", "") == "text"]
        tool_inputs = [b.input for b in msg.content if getattr(b, "type", "") == "tool_use"]
        extra: dict[str, Any] = {"stop_reason": msg.stop_reason,
                                 "http_attempts": stats["attempts"],
                                 "retry_wait_s": stats["waited_s"]}
        if stats["errors"]:
            extra["http_errors"] = stats["errors"]
        if tool_inputs:
            text = json.dumps(tool_inputs[0], ensure_ascii=False)
            if texts:
                extra["preamble"] = "\n".join(texts)
        else:
            text = "\n".join(texts)
        usage = Usage(int(msg.usage.input_tokens or 0), int(msg.usage.output_tokens or 0))
        return VLMResponse(text=text, usage=usage, latency_s=latency,
                           request_bytes=len(raw.http_request.content or b""),
                           cost_usd=estimate_cost(self.model, usage),
                           model=msg.model or self.model, extra=extra)


@BACKENDS.register("anthropic", api_key_env="ANTHROPIC_API_KEY")
def build(model: str, base_url: str | None, options: dict[str, Any]) -> AnthropicClient:
    """``anthropic:MODEL``; the image detail is an OpenAI knob and does not apply."""
    return AnthropicClient(model, base_url=base_url, **drop_options(options, "image_detail"))
