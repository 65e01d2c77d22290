"""OpenAI chat-completions backend: GPT-4o and any OpenAI-compatible server.

vLLM, Ollama, SGLang and LM Studio all speak this protocol, so one backend covers the open
models too; only the structured-output flavour differs between servers, hence the
``structured`` switch. The official SDK is used (not raw HTTP) so that its request format
is the one users' servers are tested against.
"""

from __future__ import annotations

import os
import time
from typing import Any, Literal
from urllib.parse import urlparse

import openai
from pydantic import BaseModel

from ._backend import BaseBackend, EncodedMessage, schema_json, schema_name
from .base import AuthenticationError, Usage, VLMResponse
from .http import sdk_http_client
from .images import EncodedImage, ImageEncoding
from .retry import (BadReplyError, RetryPolicy, call_with_retry, parse_reply, reply_text,
                    sdk_error_classifier, token_count, with_deadline)
from .urls import check_url, endpoint_of
from .usage import estimate_cost
from .factory import BACKENDS

__all__ = ["OpenAIClient", "StructuredMode"]

StructuredMode = Literal["json_schema", "json_object", "none"]
OFFICIAL_HOST = "api.openai.com"


def _is_official(base_url: str | None) -> bool:
    return base_url is None or (urlparse(base_url).hostname or "") == OFFICIAL_HOST


classify_openai = sdk_error_classifier(openai)


def completion_of(raw: Any) -> Any:
    """The ``ChatCompletion`` of a raw 200 reply, or :class:`BadReplyError` when the body is
    not one (a gateway's HTML page, a body that does not parse, ``choices: []``): that is an
    outage, retried like a 5xx, never an empty answer."""
    from openai.types.chat import ChatCompletion

    completion = parse_reply(raw, ChatCompletion, "a chat completion")
    choices = completion.choices
    if not isinstance(choices, list) or not choices:
        raise BadReplyError(f"HTTP {raw.status_code} reply has no choices (the server "
                            "returned no answer)")
    message = getattr(choices[0], "message", None)
    if message is None:
        raise BadReplyError(f"HTTP {raw.status_code} reply's first choice has no message")
    status = raw.status_code
    reply_text(message.content, "message content", status)
    reply_text(getattr(completion, "model", None), "model", status)
    u = getattr(completion, "usage", None)
    for name in ("prompt_tokens", "completion_tokens"):
        token_count(getattr(u, name, None), f"usage.{name}", status)
    return completion


class OpenAIClient(BaseBackend):
    """``openai:MODEL``; ``base_url`` (or ``OPENAI_BASE_URL``) selects another server."""

    backend = "openai"

    def __init__(self, model: str, *, base_url: str | None = None, api_key: str | None = None,
                 timeout: float = 120.0, structured: StructuredMode = "json_schema",
                 image_detail: Literal["auto", "low", "high"] | None = None,
                 image: ImageEncoding | None = None, retry: RetryPolicy | None = None,
                 default_params: dict[str, Any] | None = None,
                 http_client: Any = None) -> None:
        # temperature 0: benchmark runs should be as repeatable as the API allows;
        # pass default_params={} (or temperature=None per call) for models that reject it.
        super().__init__(model, image=image, retry=retry,
                         default_params={"temperature": 0.0} if default_params is None
                         else default_params)
        if structured not in ("json_schema", "json_object", "none"):
            raise ValueError("structured must be 'json_schema', 'json_object' or 'none'")
        self.structured: StructuredMode = structured
        self.image_detail = image_detail
        self.base_url = base_url or os.environ.get("OPENAI_BASE_URL") or None
        if self.base_url is not None:
            check_url(self.base_url, "--base-url" if base_url else "OPENAI_BASE_URL")
        key = api_key or os.environ.get("OPENAI_API_KEY") or None
        if key is None:
            if _is_official(self.base_url):
                raise AuthenticationError(
                    "no OpenAI API key: set the OPENAI_API_KEY environment variable "
                    "(or pass --base-url for a local OpenAI-compatible server)")
            key = "EMPTY"  # local servers (vLLM, Ollama) ignore it but the SDK needs one
        self._secret = key
        self.timeout = float(timeout)  # per request; the retry budget caps it further
        if http_client is None:  # reply bodies capped before anything inflates them
            http_client = sdk_http_client(openai)
        self._client = openai.OpenAI(base_url=self.base_url, api_key=key, max_retries=0,
                                     timeout=timeout, http_client=http_client)

    def __repr__(self) -> str:  # never show the key
        return f"OpenAIClient(model={self.model!r}, base_url={self.base_url!r})"

    def settings(self) -> dict[str, Any]:
        # the server is part of the key: an answer recorded against one server never replays
        # for another (the official API adds nothing, so its recorded keys stay as they were)
        endpoint = endpoint_of(f"openai:{self.model}", self.base_url)
        return {"structured": self.structured, "image_detail": self.image_detail,
                **({"endpoint": endpoint} if endpoint else {})}

    # -- wire format ---------------------------------------------------------------------
    def _image_part(self, img: EncodedImage) -> dict[str, Any]:
        url: dict[str, Any] = {"url": img.data_uri}
        if self.image_detail:
            url["detail"] = self.image_detail
        return {"type": "image_url", "image_url": url}

    def to_wire(self, prepared: list[EncodedMessage]) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        for m in prepared:
            has_image = any(isinstance(p, EncodedImage) for p in m.parts)
            if m.role != "user" and has_image:
                raise ValueError(f"images are only allowed in user messages, not {m.role}")
            if not has_image:
                out.append({"role": m.role, "content": "\n\n".join(m.parts)})  # type: ignore
                continue
            content = [self._image_part(p) if isinstance(p, EncodedImage)
                       else {"type": "text", "text": p} for p in m.parts]
            out.append({"role": m.role, "content": content})
        return out

    def response_format(self, schema: type[BaseModel] | None) -> dict[str, Any] | None:
        if schema is None or self.structured == "none":
            return None
        if self.structured == "json_object":
            return {"type": "json_object"}
        return {"type": "json_schema",
                "json_schema": {"name": schema_name(schema),
                                "schema": schema_json(schema), "strict": False}}

    # -- call ----------------------------------------------------------------------------
    def _send(self, prepared: list[EncodedMessage], schema: type[BaseModel] | None,
              params: dict[str, Any]) -> VLMResponse:
        params = dict(params)
        timeout = float(params.pop("timeout", None) or self.timeout)
        kwargs: dict[str, Any] = {"model": self.model, "messages": self.to_wire(prepared),
                                  **params}
        fmt = self.response_format(schema)
        if fmt is not None:
            kwargs["response_format"] = fmt
        stats: dict[str, Any] = {}

        def attempt(attempt_timeout: float) -> Any:
            raw = self._client.with_options(timeout=attempt_timeout) \
                .chat.completions.with_raw_response.create(**kwargs)
            return raw, completion_of(raw)

        def once(attempt_timeout: float) -> Any:
            return with_deadline(lambda: attempt(attempt_timeout), attempt_timeout)

        t0 = time.perf_counter()
        raw, completion = call_with_retry(
            once, self.retry, classify_openai,
            what=f"{self.name} request to {self.base_url or 'https://' + OFFICIAL_HOST + '/v1'}",
            auth_hint="Check OPENAI_API_KEY"
                      + (f" for {self.base_url}." if self.base_url else "."),
            secrets=[self._secret], timeout_s=timeout, stats=stats)
        latency = time.perf_counter() - t0
        choice = completion.choices[0]
        text = choice.message.content or ""
        finish = choice.finish_reason
        refusal = getattr(choice.message, "refusal", None)
        u = completion.usage
        usage = Usage(int(getattr(u, "prompt_tokens", 0) or 0),
                      int(getattr(u, "completion_tokens", 0) or 0))
        extra: dict[str, Any] = {"finish_reason": finish, "http_attempts": stats["attempts"],
                                 "retry_wait_s": stats["waited_s"]}
        if stats["errors"]:
            extra["http_errors"] = stats["errors"]
        if refusal:
            extra["refusal"] = refusal
        return VLMResponse(text=text, usage=usage, latency_s=latency,
                           request_bytes=len(raw.http_request.content or b""),
                           cost_usd=estimate_cost(self.model, usage),
                           model=completion.model or self.model, extra=extra)


@BACKENDS.register("openai", api_key_env="OPENAI_API_KEY")
def build(model: str, base_url: str | None, options: dict[str, Any]) -> OpenAIClient:
    """``openai:MODEL``: OpenAI, or any OpenAI-compatible server at ``base_url``; every model
    option applies."""
    return OpenAIClient(model, base_url=base_url, **options)
