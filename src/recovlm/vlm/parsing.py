"""Turn a model's text into a validated pydantic object, tolerating the usual wrapping.

Models asked for JSON often add a sentence, a Markdown fence, or reasoning before the object,
and open models rarely honour ``response_format``. Parsing is therefore tolerant about where
the object is, and strict about what it contains (pydantic validation). Output is only ever
read with ``json.loads``: model text is never evaluated.
"""

from __future__ import annotations

import json
import re
from dataclasses import replace
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from .base import Message, ParseError, Usage, VLMClient, VLMResponse

__all__ = ["extract_json_candidates", "parse_answer", "complete_structured", "RETRY_PROMPT"]

M = TypeVar("M", bound=BaseModel)

_FENCE = re.compile(r"```[ \t]*(?:json|JSON|json5)?[ \t]*\n?(.*?)```", re.DOTALL)

RETRY_PROMPT = ("Your previous answer could not be used: {error}\n"
                "Answer again with only a JSON object that matches the requested schema, "
                "and no other text.")


def _balanced_objects(text: str) -> list[str]:
    """Every top-level ``{...}`` span, found with string and escape awareness."""
    spans: list[str] = []
    depth, start, in_str, esc = 0, -1, False, False
    for i, ch in enumerate(text):
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
            continue
        if ch == '"' and depth > 0:
            in_str = True
        elif ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}" and depth > 0:
            depth -= 1
            if depth == 0:
                spans.append(text[start:i + 1])
    return spans


def extract_json_candidates(text: str) -> list[dict[str, Any]]:
    """JSON objects found in ``text``, most likely first: whole text, fences, ``{...}``."""
    found: list[dict[str, Any]] = []
    sources = [text.strip()]
    sources += [m.group(1).strip() for m in _FENCE.finditer(text)]
    for src in sources:
        try:
            obj = json.loads(src)
        except (ValueError, RecursionError):
            continue
        if isinstance(obj, dict):
            found.append(obj)
    for span in _balanced_objects(text):
        try:
            obj = json.loads(span)
        except (ValueError, RecursionError):
            continue
        if isinstance(obj, dict) and obj not in found:
            found.append(obj)
    return found


def _describe(err: ValidationError) -> str:
    parts = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(x) for x in e.get("loc", ())) or "(root)"
        parts.append(f"{loc}: {e.get('msg', 'invalid')}")
    return "; ".join(parts)


def parse_answer(text: str, schema: type[M]) -> M:
    """The first JSON object in ``text`` that validates against ``schema``.

    Raises :class:`ParseError` (with ``text``) when there is no JSON object, or when none
    validates; the message says what was wrong, so it can be shown to the model.
    """
    candidates = extract_json_candidates(text or "")
    if not candidates:
        raise ParseError("the answer contains no JSON object", text=text)
    first_error: ValidationError | None = None
    for obj in candidates:
        try:
            return schema.model_validate(obj)
        except ValidationError as e:
            first_error = first_error or e
    assert first_error is not None
    raise ParseError(f"the JSON object does not match the schema {schema.__name__}: "
                     f"{_describe(first_error)}", text=text)


def _combine(first: VLMResponse | None, second: VLMResponse) -> VLMResponse:
    """The second response, carrying the cost of both calls."""
    if first is None:
        return second
    cost = None
    if first.cost_usd is not None and second.cost_usd is not None:
        cost = first.cost_usd + second.cost_usd
    return replace(
        second,
        usage=Usage(first.usage.input_tokens + second.usage.input_tokens,
                    first.usage.output_tokens + second.usage.output_tokens),
        latency_s=first.latency_s + second.latency_s,
        request_bytes=first.request_bytes + second.request_bytes,
        cost_usd=cost,
        cached=first.cached and second.cached,
        extra=dict(second.extra),
    )


def complete_structured(client: VLMClient, messages: list[Message], schema: type[BaseModel],
                        **params: Any) -> VLMResponse:
    """Ask for a ``schema`` answer; on an invalid answer, ask once more showing the error.

    Never raises for a bad answer: after a second failure the response has ``parsed=None``
    and ``extra["parse_failure"]`` holds the error (callers treat that as "stop").
    Usage, latency and cost of both calls are summed; ``extra["attempts"]`` counts them.
    Transport errors (:class:`VLMError` other than :class:`ParseError`) propagate.
    """
    try:
        resp = client.complete(messages, schema, **params)
        resp.extra.setdefault("attempts", 1)
        return resp
    except ParseError as e1:
        first_err = e1
    retry_messages = list(messages) + [
        Message.assistant(first_err.text or "(no answer)"),
        Message.user(RETRY_PROMPT.format(error=str(first_err))),
    ]
    try:
        second = client.complete(retry_messages, schema, **params)
        out = _combine(first_err.response, second)
        out.extra["attempts"] = 2
        out.extra["first_parse_error"] = str(first_err)
        return out
    except ParseError as e2:
        failed = e2.response or VLMResponse(text=e2.text, model=getattr(client, "name", ""))
        out = _combine(first_err.response, replace(failed, parsed=None))
        out.extra["attempts"] = 2
        out.extra["first_parse_error"] = str(first_err)
        out.extra["parse_failure"] = str(e2)
        return out
