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


# ----------------------------------------------------------------- things without a marker
# Without the key visual elements the words name things by what they look like ("What you
# see: The water bottle is pale cyan, with a white cap ..."); the reader finds them by those
# words, and only by them.
PALE_CYAN, WHITE, BROWN = (200, 230, 240), (250, 250, 250), (150, 90, 40)


def looks_question(rel: str, tool_point="the centre", target_point="the centre") -> str:
    return ("Consider only the up/down direction. What is the relative position of the red "
            "tape to the water bottle along this direction, and in which direction should the "
            'red tape move?\n- "up": moves the red tape towards the top of the image\n'
            '- "down": moves the red tape towards the bottom of the image\n'
            f'- "aligned": {tool_point} of the red tape is {rel} {target_point} of the water '
            "bottle in the image, to within half a step (1.0 cm); no move along this direction.")


def ask_with(system, image, text, schema=None):
    msgs = [Message.system(system), Message.user(ImagePart(image), text)]
    return LiteralClient().complete(msgs, schema)


def bottle_scene(tape_row: int, cap: bool = True) -> np.ndarray:
    img = np.zeros((480, 640, 3), np.uint8)
    img[200:300, 300:340] = PALE_CYAN        # the body: rows 200-300, 40 px = 4 cm
    if cap:
        img[100:200, 310:330] = WHITE        # a tall white cap on top: the bottle is 100-300
    img[tape_row - 4:tape_row + 4, 150:170] = (230, 20, 20)
    return img


@pytest.mark.parametrize("looks,expected", [
    ("The water bottle is pale cyan, with a white cap.", ALIGNED),  # the cap is part of it
    ("The water bottle is pale cyan.", "down"),  # the words leave the cap out: body only
    ("", None),  # no words about it: it cannot be found
])
def test_a_thing_is_found_by_what_the_words_say_it_looks_like(looks, expected):
    system = f"What you see: {looks} Sizes: The water bottle is 4 cm wide."
    text = looks_question("at the same height as")
    resp = ask_with(system, bottle_scene(200), text, axis_action_model(UP, False, False))
    if expected is None:
        assert resp.parsed.action == ALIGNED
        assert "no colour" in ask_with(system, bottle_scene(200), text).text
    else:
        assert resp.parsed.action == expected


def test_a_gap_the_words_state_is_kept():
    system = "What you see: The water bottle is pale cyan. Sizes: The water bottle is 4 cm wide."
    text = looks_question("about 3 cm above", "the bottom edge", "the top edge")
    # bottle top at row 200 (no cap), 10 px/cm: the tape's bottom edge should be at row 170
    for row, answer in ((166, ALIGNED), (120, "down"), (205, "up")):
        resp = ask_with(system, bottle_scene(row, cap=False), text,
                        axis_action_model(UP, False, False))
        assert resp.parsed.action == answer, row


def test_a_later_clause_is_used_where_the_first_shade_is_not_in_view():
    # seen from above the bottle is "a white circle on the brown board": a white square on the
    # cream floor nearby is not it
    img = np.full((480, 640, 3), (240, 230, 200), np.uint8)
    img[100:300, 200:500] = BROWN
    yy, xx = np.mgrid[:480, :640]
    img[(yy - 200) ** 2 + (xx - 260) ** 2 < 20 ** 2] = WHITE   # the bottle, at column 260
    img[380:440, 420:480] = WHITE                               # a white square on the floor
    img[196:204, 396:404] = (230, 20, 20)                       # the tape, at column 400
    system = ("What you see: The water bottle is pale cyan, with a white cap; seen from above it "
              "is a white circle on the brown board. Sizes: The water bottle is 4 cm wide.")
    text = (looks_question("at the same left-right position as")
            .replace("up/down", "left/right").replace('"up": moves the red tape towards the top',
                                                      '"left": moves the red tape towards the left')
            .replace('"down": moves the red tape towards the bottom',
                     '"right": moves the red tape towards the right'))
    lr = Axis("left/right", ("left", "right"), ("top",), (0.0, 1.0, 0.0))
    resp = ask_with(system, img, text, axis_action_model(lr, False, False))
    assert resp.parsed.action == "left"


def test_the_lowest_pieces_the_words_name_are_taken_over_bigger_ones_above():
    # two small grey pads low in the image, a big grey rim above them: "the lowest" decides
    img = np.full((480, 640, 3), (230, 200, 160), np.uint8)
    img[80:120, 200:440] = (170, 170, 170)     # the rim: large, high
    img[300:340, 250:264] = (150, 150, 150)    # left pad
    img[260:300, 380:394] = (150, 150, 150)    # right pad, higher: the line rises to the right
    img[250:290, 260:400] = (250, 220, 20)     # the yellow block, long side level
    system = ("What you see: The fingertips of the gripper are two small grey pads, one at the end "
              "of each of its black fingers, and they are the lowest grey parts of the gripper in "
              "the image.")
    text = ("What is the relative orientation of the gripper to the yellow block, and which way "
            'should the gripper rotate?\n- "rotate-left": turns the gripper counter-clockwise as seen '
            'from above (counter-clockwise in the image)\n- "rotate-right": turns the gripper '
            'clockwise as seen from above (clockwise in the image)\n- "aligned": the line through '
            "the two fingertips of the gripper is parallel to the long side of the yellow block in "
            "the image, to within half a step (2.5 degrees); no move along this direction.")
    rot = Axis("rotate-left/rotate-right", ("rotate-left", "rotate-right"), ("top",),
               (0.0, 0.0, 0.0), 1.0)
    resp = ask_with(system, img, text, axis_action_model(rot, False, False))
    assert resp.parsed.action == "rotate-right"  # the pads' line turns clockwise onto level


def test_a_pad_that_touches_a_rim_through_a_short_neck_is_still_a_pad():
    # the far pad's corner meets the cover's rim above it: opened together they are one
    # blob that is not solid (a rim and a pad), and the pad must be told apart from the rim
    from recovlm.vlm.literal import _blobs
    img = np.full((480, 640, 3), (230, 200, 160), np.uint8)
    grey = (150, 150, 150)
    img[80:100, 120:300] = grey                # the rim: a long bar ...
    img[100:180, 280:300] = grey               # ... with an arm: an L, not solid
    img[185:235, 250:282] = grey               # the pad, just below the arm
    img[176:189, 272:284] = grey               # the short neck where its corner meets the arm
    img[265:300, 343:356] = grey               # the near pad, on its own
    pads = sorted((b.bbox for b in _blobs(img, "grey")), key=lambda b: b[0])
    assert len(pads) == 2, pads
    (x0, y0, x1, y1), near = pads
    assert (x0, y1) == (250, 235) and 174 <= y0 <= 186 and 282 <= x1 <= 286
    assert near == (343, 265, 356, 300)
