from __future__ import annotations

import pytest

from recovlm.vlm.base import Message, ParseError
from recovlm.vlm.parsing import complete_structured, extract_json_candidates, parse_answer
from recovlm.vlm.scripted import ScriptedClient

from .conftest import Move


@pytest.mark.parametrize("text", [
    '{"direction": "up", "steps": 2}',
    '  \n{"direction": "up", "steps": 2}\n',
    'Sure! ```json\n{"direction": "up", "steps": 2}\n```',
    '```\n{"direction": "up", "steps": 2}\n```',
    'The gripper is below the target, so {"direction": "up", "steps": 2} is my answer.',
    'Reasoning: {"note": "braces } in a string {"} then {"direction": "up", "steps": 2}',
])
def test_tolerant_extraction(text):
    assert parse_answer(text, Move) == Move(direction="up", steps=2)


def test_no_json_and_off_schema():
    with pytest.raises(ParseError, match="no JSON object") as ei:
        parse_answer("I would move up.", Move)
    assert ei.value.text == "I would move up."
    with pytest.raises(ParseError, match="direction") as ei:
        parse_answer('{"direction": "sideways", "steps": 1}', Move)
    assert "https://" not in str(ei.value)
    with pytest.raises(ParseError):
        parse_answer('{"direction": "up", "steps": 1', Move)  # truncated


def test_never_evaluates():
    with pytest.raises(ParseError):
        parse_answer("__import__('os').system('echo hacked')", Move)
    assert extract_json_candidates("{'direction': 'up'}") == []  # python dict is not JSON


def test_complete_structured_retries_once_with_error():
    client = ScriptedClient(["not json at all", '{"direction": "down", "steps": 1}'])
    resp = complete_structured(client, [Message.user("where?")], Move)
    assert resp.parsed == Move(direction="down", steps=1)
    assert resp.extra["attempts"] == 2
    second = client.calls[1].messages
    assert second[-2].role == "assistant" and second[-2].parts == ["not json at all"]
    assert "no JSON object" in second[-1].parts[0]


def test_complete_structured_gives_up_after_second_failure():
    client = ScriptedClient(['{"direction": "sideways"}', "still nothing"])
    resp = complete_structured(client, [Message.user("where?")], Move)
    assert resp.parsed is None
    assert "no JSON object" in resp.extra["parse_failure"]
    assert len(client.calls) == 2
    assert "direction" in client.calls[1].messages[-1].parts[0]


def test_complete_structured_first_try():
    client = ScriptedClient(['{"direction": "left", "steps": 3}'])
    resp = complete_structured(client, [Message.user("where?")], Move)
    assert resp.parsed.direction == "left" and resp.extra["attempts"] == 1
