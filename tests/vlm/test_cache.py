from __future__ import annotations

import multiprocessing as mp
import threading
from pathlib import Path

import pytest

from recovlm.vlm import (CacheMissError, CachedClient, ImageEncoding, ImagePart, Message,
                         ParseError, ResponseCache, ScriptedClient, complete_structured,
                         make_client)
from recovlm.vlm.openai_backend import OpenAIClient
from tests.conftest_servers import chat_reply

from .conftest import SECRET, Move


@pytest.fixture
def live(openai_server, fast_retry, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    return OpenAIClient("gpt-4o", base_url=openai_server.url + "/v1", retry=fast_retry)


def ask(frame, text="Where?"):
    return [Message.system("sys"), Message.user(text, ImagePart(frame))]


def test_hit_does_not_reach_server(live, openai_server, tmp_path, frame):
    cache = ResponseCache(tmp_path / "c.sqlite")
    c = CachedClient(live, cache)
    openai_server.push(chat_reply('{"direction": "up", "steps": 2}', prompt_tokens=500))
    first = c.complete(ask(frame), Move, max_tokens=100)
    second = c.complete(ask(frame.copy()), Move, max_tokens=100)
    assert len(openai_server.requests) == 1
    assert not first.cached and second.cached
    assert second.text == first.text and second.parsed == first.parsed
    assert second.usage == first.usage and second.cost_usd == first.cost_usd
    assert second.request_bytes == first.request_bytes
    assert cache.hits == 1 and cache.misses == 1 and len(cache) == 1


@pytest.mark.parametrize("change", ["text", "param", "schema", "pixels", "encoding"])
def test_miss_when_request_differs(live, openai_server, tmp_path, frame, change):
    cache = ResponseCache(tmp_path / "c.sqlite")
    CachedClient(live, cache).complete(ask(frame))
    msgs, schema, params, client = ask(frame), None, {}, live
    if change == "text":
        msgs = ask(frame, "Where now?")
    elif change == "param":
        params = {"max_tokens": 7}
    elif change == "schema":
        schema = Move
        openai_server.push('{"direction": "up", "steps": 2}')
    elif change == "pixels":
        f2 = frame.copy()
        f2[0, 0] = 0
        f2[240:250, 300:310] = 255
        msgs = ask(f2)
    else:
        client = OpenAIClient("gpt-4o", base_url=live.base_url, retry=live.retry,
                              image=ImageEncoding(max_side=256))
    CachedClient(client, cache).complete(msgs, schema, **params)
    assert len(openai_server.requests) == 2 and len(cache) == 2


def test_refresh_always_calls_and_overwrites(live, openai_server, tmp_path, frame):
    path = tmp_path / "c.sqlite"
    openai_server.push("old", "new")
    CachedClient(live, ResponseCache(path)).complete(ask(frame))
    r = CachedClient(live, ResponseCache(path, "refresh")).complete(ask(frame))
    assert r.text == "new" and not r.cached and len(openai_server.requests) == 2
    again = CachedClient(live, ResponseCache(path, "use")).complete(ask(frame))
    assert again.text == "new" and again.cached and len(ResponseCache(path)) == 1


def test_replay(live, openai_server, tmp_path, frame):
    path = tmp_path / "c.sqlite"
    openai_server.push(chat_reply('{"direction": "left", "steps": 4}', completion_tokens=9))
    rec = CachedClient(live, ResponseCache(path)).complete(ask(frame), Move)
    rep = CachedClient(live, ResponseCache(path, "replay")).complete(ask(frame), Move)
    assert rep.cached and rep.parsed == rec.parsed and rep.usage == rec.usage
    assert rep.text == rec.text and len(openai_server.requests) == 1
    with pytest.raises(CacheMissError, match="openai:gpt-4o"):
        CachedClient(live, ResponseCache(path, "replay")).complete(ask(frame, "new question"))
    assert len(openai_server.requests) == 1


def test_invalid_answers_are_cached_and_replayed(live, openai_server, tmp_path, frame):
    path = tmp_path / "c.sqlite"
    openai_server.push("bad", "still bad")
    c = CachedClient(live, ResponseCache(path))
    r1 = complete_structured(c, ask(frame), Move)
    assert r1.parsed is None and len(openai_server.requests) == 2
    r2 = complete_structured(CachedClient(live, ResponseCache(path, "replay")), ask(frame),
                             Move)
    assert r2.parsed is None and r2.extra["parse_failure"] == r1.extra["parse_failure"]
    assert r2.cached and len(openai_server.requests) == 2
    with pytest.raises(ParseError):
        CachedClient(live, ResponseCache(path, "replay")).complete(ask(frame), Move)


def test_off_mode_and_bad_mode(live, openai_server, tmp_path, frame):
    c = CachedClient(live, ResponseCache(tmp_path / "c.sqlite", "off"))
    c.complete(ask(frame))
    c.complete(ask(frame))
    assert len(openai_server.requests) == 2
    with pytest.raises(ValueError, match="replay"):
        ResponseCache(tmp_path / "c.sqlite", "sometimes")  # type: ignore[arg-type]


def test_secret_never_written(openai_server, fast_retry, tmp_path, frame, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    path = tmp_path / "cache" / "c.sqlite"
    cache = ResponseCache(path)
    c = make_client("openai:gpt-4o", base_url=openai_server.url + "/v1", cache=cache,
                    retry=fast_retry)
    c.complete(ask(frame), extra_headers={"X-Api-Key": SECRET})
    c.complete(ask(frame, "second"))
    assert openai_server.requests[0].headers["x-api-key"] == SECRET  # it was really sent
    cache.close()
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert written, "cache wrote nothing"
    for p in written:
        assert b"SECRET123" not in p.read_bytes(), p


def test_threads_share_a_cache(tmp_path):
    cache = ResponseCache(tmp_path / "c.sqlite")
    inner = ScriptedClient(default=lambda msgs: "answer to " + msgs[0].parts[0])
    c = CachedClient(inner, cache)
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            for j in range(20):
                assert c.complete([Message.user(f"q{(i + j) % 10}")]).text == \
                    f"answer to q{(i + j) % 10}"
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(cache) == 10


def _proc_writer(path: str, worker: int) -> None:
    cache = ResponseCache(Path(path))
    c = CachedClient(ScriptedClient(default=lambda m: "a:" + m[0].parts[0]), cache)
    for j in range(25):
        c.complete([Message.user(f"w{worker}-{j}")])
        c.complete([Message.user(f"shared-{j % 5}")])


def test_processes_share_a_cache(tmp_path):
    path = str(tmp_path / "c.sqlite")
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_proc_writer, args=(path, w)) for w in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert all(p.exitcode == 0 for p in procs)
    assert len(ResponseCache(path)) == 3 * 25 + 5


def test_generic_client_key_uses_image_bytes(tmp_path, frame):
    inner = ScriptedClient(default="x")
    c = CachedClient(inner, ResponseCache(tmp_path / "c.sqlite"))
    c.complete([Message.user("a", ImagePart(frame))])
    c.complete([Message.user("a", ImagePart(frame.copy()))])
    f2 = frame.copy()
    f2[0, 0, 0] ^= 1
    c.complete([Message.user("a", ImagePart(f2))])
    assert len(inner.calls) == 2


def test_generic_client_key_uses_file_bytes(tmp_path, frame):
    from PIL import Image
    path = tmp_path / "f.png"
    Image.fromarray(frame).save(path)
    inner = ScriptedClient(default="x")
    c = CachedClient(inner, ResponseCache(tmp_path / "c.sqlite"))
    c.complete([Message.user("a", ImagePart(path))])
    c.complete([Message.user("a", ImagePart(str(path)))])  # type: ignore[arg-type]
    assert len(inner.calls) == 1


def test_replay_needs_no_api_key(tmp_path, monkeypatch):
    """A replay never reaches the network, so a missing key is no error."""
    from recovlm.vlm.base import Message
    from recovlm.vlm.cache import CacheMissError, ResponseCache
    from recovlm.vlm.factory import make_client

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    client = make_client("openai:gpt-4o", cache=ResponseCache(tmp_path / "c.sqlite", "replay"))
    with pytest.raises(CacheMissError):
        client.complete([Message.user("hello")])
