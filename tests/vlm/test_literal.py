"""The literal answerer reads only the pixels it is sent and the words of the query."""

from __future__ import annotations

import json

import numpy as np
import pytest

from recovlm.prompting.answers import ALIGNED
from recovlm.prompting.axes import Axis
from recovlm.prompting.answers import axis_action_model, directions_model
from recovlm.vlm.base import ImagePart, Message
from recovlm.vlm.factory import make_client, parse_spec
from recovlm.vlm.literal import LiteralClient

SYSTEM = "Task: move the blue cube onto the red square. Sizes: The blue cube is 4 cm wide."
UP = Axis("up/down", ("up", "down"), ("top",), (0.0, 1.0, 0.0))
FWD = Axis("forward/backward", ("forward", "backward"), ("top",), (1.0, 0.0, 0.0))


def scene(cube_uv, square_uv=(320, 240)) -> np.ndarray:
    """A synthetic image: no simulator, only pixels (a 40 px blue cube = 4 cm, so 10 px/cm)."""
    img = np.full((480, 640, 3), 200, np.uint8)
    u, v = square_uv
    img[v - 6:v + 6, u - 6:u + 6] = (230, 20, 20)
    u, v = cube_uv
    img[v - 20:v + 20, u - 20:u + 20] = (20, 40, 230)
    return img


def axis_question(axis: Axis, rows: bool, directions: dict[str, str]) -> str:
    rel = "at the same height as" if rows else "at the same left-right position as"
    lines = [f"Consider only the {axis.name} direction. What is the relative position of the "
             f"blue cube to the red square along this direction, and in which direction should "
             f"the blue cube move?"]
    lines += [f'- "{a}": moves the blue cube towards the {d} of the image'
              for a, d in directions.items()]
    lines.append(f'- "aligned": the centre of the blue cube is {rel} the centre of the red square '
                 "in the image, to within half a step (2.0 cm); no move along this direction.")
    return "\n".join(lines)


def ask(image, text, schema=None):
    msgs = [Message.system(SYSTEM), Message.user(ImagePart(image), text)]
    return LiteralClient().complete(msgs, schema)


def test_spec_needs_no_model_and_builds_the_client():
    assert parse_spec("literal:") == ("literal", "")
    client = make_client("literal:")
    assert isinstance(client, LiteralClient) and client.name == "literal:"


@pytest.mark.parametrize("cube,up_down,fwd_back", [
    ((200, 400), "up", "forward"),     # below and left of the square
    ((450, 100), "down", "backward"),  # above and right
    ((330, 235), ALIGNED, ALIGNED),    # 1 cm off: within half a step (2 cm)
    ((345, 240), ALIGNED, "backward"),  # 2.5 cm right: move back
])
def test_structured_answers_follow_the_pixels(cube, up_down, fwd_back):
    img = scene(cube)
    up = ask(img, axis_question(UP, True, {"up": "top", "down": "bottom"}),
             axis_action_model(UP, False, False))
    fwd = ask(img, axis_question(FWD, False, {"forward": "right", "backward": "left"}),
              axis_action_model(FWD, False, False))
    assert up.parsed.action == up_down and fwd.parsed.action == fwd_back
    assert up.cost_usd == 0.0


def test_the_words_decide_the_direction_not_the_scene():
    # the same pixels, with the prompt saying "up" moves the cube down the image: a literal
    # reader trusts the words, so it answers the other way
    img = scene((200, 400))
    flipped = ask(img, axis_question(UP, True, {"up": "bottom", "down": "top"}),
                  axis_action_model(UP, False, False))
    assert flipped.parsed.action == "down"


def test_free_text_detector_turn_then_summary_in_the_same_conversation():
    img = scene((200, 400))
    q = axis_question(UP, True, {"up": "top", "down": "bottom"})
    reason = ask(img, q)
    assert reason.parsed is None and '"up"' in reason.text and "px" in reason.text
    msgs = [Message.system(SYSTEM), Message.user(ImagePart(img), q), Message.assistant(reason.text),
            Message.user('Please summarize your previous description into one of the options:\n'
                         + "\n".join(q.splitlines()[1:]) + '\nReply with only a JSON object.')]
    summary = LiteralClient().complete(msgs, axis_action_model(UP, False, False))
    assert summary.parsed.action == "up"


def test_one_query_names_a_direction_per_axis():
    text = ("What is the relative position of the blue cube to the red square, and in which "
            "direction should the blue cube move?\n1. up/down:\n"
            + "\n".join("   " + l for l in axis_question(UP, True, {"up": "top", "down": "bottom"}).splitlines()[1:])
            + "\n2. forward/backward:\n"
            + "\n".join("   " + l for l in axis_question(FWD, False, {"forward": "right", "backward": "left"}).splitlines()[1:]))
    resp = ask(scene((450, 100)), text, directions_model("t", (UP, FWD)))
    assert json.loads(resp.text) == {"up_down": "down", "forward_backward": "backward"}


def test_a_thing_named_without_a_colour_cannot_be_found():
    text = axis_question(UP, True, {"up": "top", "down": "bottom"}).replace("the blue cube", "the gripper")
    resp = ask(scene((200, 400)), text)
    assert "cannot tell" in resp.text and "no colour" in resp.text
    structured = ask(scene((200, 400)), text, axis_action_model(UP, False, False))
    assert structured.parsed.action == ALIGNED  # no credit for words a perceiver cannot use
