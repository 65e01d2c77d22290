"""An HTTP 200 that is not a completion is an outage (retried, then VLMError), never an empty
answer; only a completion whose content fails the schema is a ParseError. Both SDK backends,
over real HTTP to a local server."""

from __future__ import annotations

import gzip
import json
import time

import pytest
from pydantic import BaseModel

from recovlm.vlm.base import Message, ParseError, VLMError
from recovlm.vlm.retry import DeadlineExceeded, RetryPolicy, with_deadline
from recovlm.vlm.urls import URLError, check_url
from tests.conftest_servers import Reply, anthropic_reply, chat_reply, fault_reply


class Answer(BaseModel):
    action: str


def _retry() -> RetryPolicy:
    return RetryPolicy(max_attempts=3, base_delay_s=0.0, sleep=lambda s: None)


def _edited(edit) -> Reply:
    reply = chat_reply('{"action": "up"}')
    edit(reply.body)
    return reply


def _raw_json(text: str) -> Reply:
    return Reply(body=text.encode(), headers={"Content-Type": "application/json"})


_GOOD = json.dumps(chat_reply('{"action": "up"}').body)

NOT_COMPLETIONS = {
    "html": Reply(body="<html><body>502 Bad Gateway</body></html>",
                  headers={"Content-Type": "text/html"}),
    "unparseable": Reply(body=b'{"choices": [', headers={"Content-Type": "application/json"}),
    "empty-choices": fault_reply("empty-choices"),
    "not-an-object": Reply(body=b'"hello"', headers={"Content-Type": "application/json"}),
    # issue 26: a 200 that parses but is not a usable completion
    "content-number": _edited(lambda b: b["choices"][0]["message"].update(content=12345)),
    "content-list": _edited(lambda b: b["choices"][0]["message"].update(content=["up"])),
    "tokens-string": _edited(lambda b: b["usage"].update(prompt_tokens="many")),
    "tokens-negative": _edited(lambda b: b["usage"].update(completion_tokens=-1e9)),
    "tokens-float": _edited(lambda b: b["usage"].update(completion_tokens=3.5)),
    "tokens-infinite": _raw_json(_GOOD.replace('"prompt_tokens": 11', '"prompt_tokens": 1e999')),
    "model-number": _edited(lambda b: b.update(model=7)),
    # a 64 KiB gzip body that inflates to 64 MiB, and a 9 MiB body: capped, never decoded
    "gzip-bomb": Reply(body=gzip.compress(b" " * (64 << 20), compresslevel=9),
                       headers={"Content-Type": "application/json", "Content-Encoding": "gzip"}),
    "huge-body": _raw_json(_GOOD[:-1] + ', "pad": "' + "x" * (9 << 20) + '"}'),
    "brotli-unasked": Reply(body=b"\x8b\x02\x80", headers={"Content-Type": "application/json",
                                                          "Content-Encoding": "br"}),
}


@pytest.mark.parametrize("name", list(NOT_COMPLETIONS))
def test_openai_200_that_is_not_a_completion_is_retried_then_an_outage(name, openai_server):
    from recovlm.vlm.openai_backend import OpenAIClient

    openai_server.default = NOT_COMPLETIONS[name]
    client = OpenAIClient("m", base_url=openai_server.url + "/v1", api_key="k", retry=_retry())
    with pytest.raises(VLMError) as err:
        client.complete([Message.user("hi")], Answer)
    assert not isinstance(err.value, ParseError)
    assert len(openai_server.requests) == 3  # retried like a 5xx
    assert openai_server.url in str(err.value)
    openai_server.default = chat_reply('{"action": "up"}')  # and a good reply still works
    assert client.complete([Message.user("hi")], Answer).parsed.action == "up"


def test_a_gzip_reply_within_the_cap_is_read(openai_server):
    from recovlm.vlm.openai_backend import OpenAIClient

    openai_server.default = Reply(body=gzip.compress(_GOOD.encode()),
                                  headers={"Content-Type": "application/json",
                                           "Content-Encoding": "gzip"})
    client = OpenAIClient("m", base_url=openai_server.url + "/v1", api_key="k", retry=_retry())
    response = client.complete([Message.user("hi")], Answer)
    assert response.parsed.action == "up" and response.usage.input_tokens == 11


def test_openai_completion_with_invalid_content_is_a_parse_error(openai_server):
    from recovlm.vlm.openai_backend import OpenAIClient

    openai_server.default = chat_reply("not json at all")
    client = OpenAIClient("m", base_url=openai_server.url + "/v1", api_key="k", retry=_retry())
    with pytest.raises(ParseError):
        client.complete([Message.user("hi")], Answer)
    assert len(openai_server.requests) == 1  # an answer: not retried as an outage


def _anthropic_edited(edit) -> Reply:
    reply = anthropic_reply(tool_input={"action": "up"})
    edit(reply.body)
    return reply


@pytest.mark.parametrize("body", [
    Reply(body="<html>gateway</html>", headers={"Content-Type": "text/html"}),
    Reply(body=b"{", headers={"Content-Type": "application/json"}),
    _anthropic_edited(lambda b: b["usage"].update(input_tokens=-5)),
    _anthropic_edited(lambda b: b["usage"].update(output_tokens="lots")),
    _anthropic_edited(lambda b: b["content"].append({"type": "text", "text": 42})),
    _anthropic_edited(lambda b: b.update(model=["claude"])),
    Reply(body=gzip.compress(b" " * (64 << 20), compresslevel=9),
          headers={"Content-Type": "application/json", "Content-Encoding": "gzip"}),
])
def test_anthropic_200_that_is_not_a_message_is_an_outage(body, anthropic_server):
    pytest.importorskip("anthropic")
    from recovlm.vlm.anthropic_backend import AnthropicClient

    anthropic_server.default = body
    client = AnthropicClient("claude-x", base_url=anthropic_server.url, api_key="k",
                             retry=_retry())
    with pytest.raises(VLMError) as err:
        client.complete([Message.user("hi")], Answer)
    assert not isinstance(err.value, ParseError)
    assert len(anthropic_server.requests) == 3
    assert anthropic_server.url in str(err.value)
    assert "Traceback" not in str(err.value)
    anthropic_server.default = anthropic_reply(tool_input={"action": "up"})
    assert client.complete([Message.user("hi")], Answer).parsed.action == "up"


def test_slow_trickle_is_bounded_by_the_request_timeout(openai_server):
    from recovlm.vlm.openai_backend import OpenAIClient

    # the slow-trickle fault's reply, 8 bytes every 0.1 s: each read gets bytes well within the 0.5 s timeout (a trickle of
    # 0.5 s raced it: on a loaded machine a read timed out first, another error), while the
    # whole body would take tens of seconds: only the deadline on the whole reply ends it
    openai_server.default = Reply(body=chat_reply('{"action": "stop"}').body, trickle_s=0.1)
    client = OpenAIClient("m", base_url=openai_server.url + "/v1", api_key="k", timeout=0.5,
                          retry=RetryPolicy(max_attempts=2, base_delay_s=0.0, sleep=lambda s: None))
    t0 = time.perf_counter()
    with pytest.raises(VLMError, match="no complete reply within"):
        client.complete([Message.user("hi")], Answer)
    assert time.perf_counter() - t0 < 3  # the body alone would take over a minute


def test_with_deadline():
    assert with_deadline(lambda: 5, 1.0) == 5
    with pytest.raises(DeadlineExceeded):
        with_deadline(lambda: time.sleep(2), 0.05)
    with pytest.raises(KeyError):
        with_deadline(lambda: {}["x"], 1.0)


@pytest.mark.parametrize("url", ["not-a-url", "localhost:8000", "ftp://host/x", "http://",
                                 "http://host:99999/v1", ""])
def test_bad_urls_are_refused(url):
    with pytest.raises(URLError):
        check_url(url)


def test_good_urls_pass():
    for url in ("http://localhost:11434/v1", "https://api.openai.com/v1", "http://10.0.0.2:8000"):
        assert check_url(url) == url


def test_bad_base_url_is_refused_by_the_backend():
    from recovlm.vlm.openai_backend import OpenAIClient

    with pytest.raises(ValueError, match="not-a-url"):
        OpenAIClient("m", base_url="not-a-url", api_key="k")
