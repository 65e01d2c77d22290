"""The library entry point: Corrector(client, strategy, spec).decide(images) -> Decision."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from recovlm.corrector import Corrector
from recovlm.policies.base import Decision
from recovlm.vlm.scripted import ScriptedClient


def test_the_example_loop_reaches_the_goal(capsys):
    path = Path(__file__).resolve().parents[1] / "examples" / "corrector_sim_camera.py"
    spec = importlib.util.spec_from_file_location("corrector_example", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    result = example.main("literal:", seed=3)
    assert result["start"] == 0.0 and result["end"] >= 0.58  # target-reach's ceiling
    assert "step  0:" in capsys.readouterr().out


def test_decide_asks_the_paper_queries_and_move_scales_by_the_step():
    client = ScriptedClient(["The cube is left of the square.", '{"action": "up"}',
                             "It is level with it.", '{"action": "aligned"}'] * 2)
    c = Corrector(client, "full", "target-reach")
    assert set(c.key_visual_elements) == {"goal_area", "target_marker"}
    img = {"top": np.zeros((48, 64, 3), np.uint8)}
    d = c.decide(img)
    assert isinstance(d, Decision) and d.actions == ("up",)
    assert [q["name"] for q in d.queries] == ["detector:up/down", "correction:up/down",
                                             "detector:forward/backward",
                                             "correction:forward/backward"]
    assert c.move(d).translation_m == pytest.approx((0.0, 0.04, 0.0))
    d2 = c.decide(img)  # the second step is 2% shorter
    assert d2.info["step"] == 1
    assert c.move(d2).translation_m == pytest.approx((0.0, 0.04 * 0.98, 0.0))
    assert c.move(Decision(actions=())).kind == "hold"
    assert c.move(Decision(action="stop")).kind == "stop"
    assert c.move(Decision(move_m=(0.5, 0.5, 0.5), info={"step": 0})).translation_m == \
        pytest.approx((0.04, 0.04, 0.0))  # a free move is clipped to the step, table plane


def test_decide_refuses_images_it_cannot_use():
    c = Corrector(ScriptedClient([]), "full", "target-reach")
    with pytest.raises(ValueError, match="needs an image for cameras \\['top'\\]"):
        c.decide({"side": np.zeros((4, 4, 3), np.uint8)})
    with pytest.raises(ValueError, match="RGB uint8 array"):
        c.decide({"top": np.zeros((4, 4), np.float32)})
    with pytest.raises(ValueError, match="step must be 0 or more"):
        c.decide({"top": np.zeros((4, 4, 3), np.uint8)}, step=-1)
