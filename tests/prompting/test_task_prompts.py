"""The prompt facts of every registered motion task (``prompts/motion/<task>/task.yaml``), read
through real tasks: what the four strategies say about key visual elements that are, or are
not, in the images."""

from __future__ import annotations

import re

import pytest

from recovlm.prompting import PRESETS, PromptBuilder, visual_elements_for
from recovlm.prompting.answers import PlainRotation
from recovlm.prompting.templates import task_facts
from recovlm.tasks import make_task
from recovlm.tasks.registry import get_task_class, task_ids

from .stubs import TwoViewStub

#: words that name each key visual element; none may appear in a text whose images hide it
MENTIONS = {
    "gripper_tape": [r"\btape\b", r"\bred\b"],
    "detector_box": [r"\bblue box", r"\bbounding box", r"\bdetector\b", r"\bdetected\b",
                     r"\bblue\b"],
    "target_marker": [r"\bred\b", r"\bsquares?\b", r"\bmarkers?\b", r"\bmarks?\b"],
    "goal_area": [r"\bgoal area\b", r"\bgreen\b"],
    "gripper_marker": [r"\bred\b", r"\bmarkers?\b"],
}
TASKS = task_ids()
STRATEGIES = ("original", "relative", "decomposed", "full")


@pytest.fixture(scope="module")
def built():
    """(task id, strategy) -> (task, queries of the first step); one task per element set."""
    tasks, out = {}, {}

    def get(task_id: str, strategy: str):
        if (task_id, strategy) not in out:
            spec = PRESETS[strategy]
            elements = visual_elements_for(spec, task_id)
            if (task_id, elements) not in tasks:
                tasks[task_id, elements] = make_task(task_id, key_visual_elements=elements)
            task = tasks[task_id, elements]
            obs = task.reset(7)
            out[task_id, strategy] = (task, PromptBuilder(task, spec).plan(obs, analysis="ANALYSIS"))
        return out[task_id, strategy]

    yield get
    for t in tasks.values():
        t.close()


def all_text(queries) -> str:
    return "\n".join(t["text"] for q in queries for t in q.texts())


def element_bullets(queries) -> list[list[str]]:
    """Per query: the bullet lines under "Key visual elements in the images:"."""
    out = []
    for q in queries:
        system = q.messages[0].parts[0]
        lines = system.splitlines()
        if "Key visual elements in the images:" not in lines:
            out.append([])
            continue
        i = lines.index("Key visual elements in the images:") + 1
        bullets = []
        while i < len(lines) and lines[i].startswith("- "):
            bullets.append(lines[i][2:])
            i += 1
        out.append(bullets)
    return out


@pytest.mark.parametrize("task_id", TASKS)
def test_every_motion_task_has_prompt_facts(task_id):
    cls = get_task_class(task_id)
    facts = task_facts(task_id)
    assert facts, f"{task_id}: no prompts/motion/{task_id}/task.yaml"
    assert set(MENTIONS) >= set(cls.visual_elements), "add the new element's words to MENTIONS"
    for key in ("names", "names_with_elements"):
        assert {"tool", "target"} <= set(facts[key]), (task_id, key)
    assert "scene_elements" not in facts, "scene elements are declared on the task class only"
    assert set(cls.scene_elements) <= set(cls.visual_elements)
    assert set(facts["elements"]) >= set(cls.visual_elements)
    assert set(facts["cameras"]) >= set(cls.cameras)
    assert facts["context"].strip()
    # the names used without elements must not name an element that can be hidden
    hidden = set(cls.visual_elements) - set(cls.scene_elements)
    for e in hidden:
        for pat in MENTIONS[e]:
            for name in facts["names"].values():
                assert not re.search(pat, name, re.I), (task_id, e, name)


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("task_id", TASKS)
def test_queries_name_only_what_the_images_show(built, task_id, strategy):
    task, queries = built(task_id, strategy)
    facts = task_facts(task_id)
    assert queries
    text = all_text(queries)
    hidden = set(task.visual_elements) - set(task.enabled_elements)
    if strategy != "full":
        assert set(task.enabled_elements) == set(task.scene_elements)
        assert "Key visual elements" not in text
        for e in sorted(hidden):
            for pat in MENTIONS[e]:
                m = re.search(pat, text, re.I)
                assert m is None, (f"{task_id}/{strategy}: {e!r} is hidden in the images but "
                                   f"the text says {text[max(0, m.start() - 60):m.end() + 60]!r}")
        return
    assert set(task.enabled_elements) == set(task.visual_elements) and not hidden
    wanted = [" ".join(facts["elements"][e].split()) for e in task.enabled_elements]
    for q, bullets in zip(queries, element_bullets(queries)):
        assert bullets == wanted, q.name
    for e in task.enabled_elements:
        desc = facts["elements"][e]
        assert desc.strip().lower() not in (e, e.replace("_", " "))  # described, not an id
        assert any(re.search(p, desc, re.I) for p in MENTIONS[e]), (e, desc)
        assert e not in text and f"- {e.replace('_', ' ')}\n" not in text


def test_rotation_asks_for_a_turn_of_the_base(built):
    """The paper's rotation: a turn of the base, whose move in the image the words state."""
    _, [q] = built("rotation", "original")
    text = all_text([q])
    assert q.schema is PlainRotation
    assert "How to turn the robot's base so that the gripper is in line with the water bottle?" in text
    assert "which moves the gripper towards the right of the image" in text
    _, [q] = built("rotation", "relative")
    text = all_text([q])
    assert "relative position of the gripper to the water bottle" in text
    assert ('"rotate-left": turns the robot\'s base counter-clockwise as seen from above, which '
            "moves the gripper towards the right of the image") in text
    assert "to within half a step (2.3 cm)" in text  # half of 5 degrees at its 0.52 m reach


def test_wrist_rotation_asks_for_a_rotation(built):
    _, [q] = built("rotation-wrist", "original")
    text = all_text([q])
    assert q.schema is PlainRotation  # the paper's original answer: the amount alone
    assert "How to rotate the gripper so that it is aligned with the yellow block?" in text
    assert "How to move" not in text and "degrees" in text and "dx" not in text
    _, [q] = built("rotation-wrist", "relative")
    text = all_text([q])
    assert "relative orientation of the gripper to the yellow block" in text
    assert "relative position" not in text and "moves" not in text
    assert "towards the" not in text  # a turn has no image direction
    _, plan = built("rotation-wrist", "recovlm_full")
    assert "Judge the orientation by these elements" in all_text(plan)


def test_grasp_variants_share_one_file():
    shared = task_facts("grasp")
    for tid in ("grasp-1d", "grasp-2d", "grasp-3d"):
        f = task_facts(tid)
        assert f["elements"] == shared["elements"] and f["names"] == shared["names"]
        assert f["context"] != shared.get("context")
    assert task_facts("grasp-1d")["context"] != task_facts("grasp-3d")["context"]


def test_task_yaml_extends_merges_mappings(tmp_path):
    (tmp_path / "motion" / "base").mkdir(parents=True)
    (tmp_path / "motion" / "child").mkdir(parents=True)
    (tmp_path / "motion" / "base" / "task.yaml").write_text(
        "context: base\nnames: {tool: a, target: b}\nscene_elements: [x]\n")
    (tmp_path / "motion" / "child" / "task.yaml").write_text(
        "extends: base\nnames: {target: c}\nscene_elements: []\n")
    f = task_facts("child", str(tmp_path))
    assert f == {"context": "base", "names": {"tool": "a", "target": "c"}, "scene_elements": []}
    (tmp_path / "motion" / "base" / "task.yaml").write_text("extends: child\n")
    task_facts.cache_clear()
    with pytest.raises(ValueError, match="loop"):
        task_facts("child", str(tmp_path))
    task_facts.cache_clear()


def test_no_task_yaml_hidden_elements_get_plain_names():
    """Without a task.yaml, description() (which names the elements) is used only when the
    elements are shown."""
    task = TwoViewStub.make(elements=False)
    b = PromptBuilder(task, PRESETS["relative"])
    assert (b.tool, b.target) == ("the robot gripper", "the target")
    task = TwoViewStub.make(elements=True)
    b = PromptBuilder(task, PRESETS["full"])
    assert (b.tool, b.target) == ("the red tape on the gripper", "the red squares")


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("task_id", ["lego-assembly", "rotation", "grasp-3d"])
def test_what_things_look_like_is_said_only_without_the_elements(built, task_id, strategy):
    """The key visual elements stand in for the "What you see:" line (optimization 1): it is
    in every system message without them and in none with them."""
    _, queries = built(task_id, strategy)
    looks = [" ".join(s.split()) for s in task_facts(task_id)["looks"]]
    for q in queries:
        system = q.messages[0].parts[0]
        said = all(s in " ".join(system.split()) for s in looks)
        assert said == (strategy != "full"), (q.name, system[-400:])
