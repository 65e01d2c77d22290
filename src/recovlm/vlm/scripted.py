"""A VLMClient with canned answers, for testing policies and strategies without a model.

It behaves like a real backend after the network: answers are validated against the
schema (so an invalid canned answer raises ParseError, as a real one would), and every call
is recorded so tests can check the prompts and images a policy sent.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from pydantic import BaseModel

from ._backend import finish_response
from .base import Message, Usage, VLMError, VLMResponse

__all__ = ["ScriptedClient", "ScriptedCall"]

Answer = str | Callable[[list[Message]], str]


@dataclass
class ScriptedCall:
    messages: list[Message]
    schema: type[BaseModel] | None
    params: dict[str, Any]


class ScriptedClient:
    """Answers from a queue (strings, or callables of the messages), then ``default``."""

    def __init__(self, answers: Iterable[Answer] = (), *, default: Answer | None = None,
                 name: str = "scripted:test") -> None:
        self.name = name
        self._queue: deque[Answer] = deque(answers)
        self.default = default
        self.calls: list[ScriptedCall] = []

    def push(self, *answers: Answer) -> None:
        self._queue.extend(answers)

    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        self.calls.append(ScriptedCall(list(messages), schema, dict(params)))
        answer = self._queue.popleft() if self._queue else self.default
        if answer is None:
            raise VLMError(f"{self.name}: no scripted answer left for call {len(self.calls)}")
        text = answer(messages) if callable(answer) else answer
        resp = VLMResponse(text=text, usage=Usage(0, 0), model=self.name.split(":", 1)[-1])
        return finish_response(resp, schema)
