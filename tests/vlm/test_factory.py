from __future__ import annotations

import pytest

from recovlm.vlm import BACKENDS, CachedClient, ResponseCache, make_client, parse_spec
from recovlm.vlm.openai_backend import OpenAIClient
from recovlm.vlm.usage import estimate_cost, price_for
from recovlm.vlm.base import Usage, VLMClient


@pytest.mark.parametrize("spec,expected", [
    ("openai:gpt-4o", ("openai", "gpt-4o")),
    ("openai:qwen2.5vl:7b", ("openai", "qwen2.5vl:7b")),
    ("anthropic:claude-sonnet-4-5", ("anthropic", "claude-sonnet-4-5")),
    ("hf:/models/smolvlm", ("hf", "/models/smolvlm")),
    ("hf:C:/models/x", ("hf", "C:/models/x")),
    ("OpenAI:gpt-4o", ("openai", "gpt-4o")),
])
def test_parse_spec(spec, expected):
    assert parse_spec(spec) == expected


@pytest.mark.parametrize("spec", ["gpt-4o", "openai:", "gemini:pro", ":gpt-4o", ""])
def test_bad_specs_list_backends(spec):
    with pytest.raises(ValueError) as ei:
        parse_spec(spec)
    for b in BACKENDS:
        assert b in str(ei.value)


def test_make_client_openai_compatible(openai_server, monkeypatch, tmp_path):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    c = make_client("openai:qwen2.5vl:7b", base_url=openai_server.url + "/v1",
                    structured="json_object")
    assert isinstance(c, OpenAIClient) and isinstance(c, VLMClient)
    assert c.name == "openai:qwen2.5vl:7b" and c.structured == "json_object"
    cached = make_client("openai:qwen2.5vl:7b", base_url=openai_server.url + "/v1",
                         cache=ResponseCache(tmp_path / "c.sqlite"))
    assert isinstance(cached, CachedClient) and cached.name == "openai:qwen2.5vl:7b"
    off = make_client("openai:x", base_url=openai_server.url + "/v1",
                      cache=ResponseCache(tmp_path / "d.sqlite", "off"))
    assert isinstance(off, OpenAIClient)


def test_hf_rejects_base_url_and_missing_folder(tmp_path):
    with pytest.raises(ValueError, match="base-url"):
        make_client("hf:/x", base_url="http://localhost:8000/v1")
    with pytest.raises(ValueError, match="nothere"):  # one line at the command line
        make_client(f"hf:{tmp_path / 'nothere'}")


def test_prices():
    assert price_for("gpt-4o") == {"input": 2.5, "output": 10.0}
    assert price_for("gpt-4o-mini-2024-07-18")["input"] == 0.15
    assert price_for("gpt-4o-2024-08-06")["input"] == 2.5
    assert price_for("claude-sonnet-4-5-20250929")["output"] == 15.0
    assert price_for("openai/gpt-4o")["input"] == 2.5
    assert price_for("qwen2.5vl:7b") is None
    assert estimate_cost("llava", Usage(10, 10)) is None
    assert estimate_cost("gpt-4o", Usage(1_000_000, 0)) == pytest.approx(2.5)
