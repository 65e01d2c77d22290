"""The photo-case runner: conversation order, images per turn, saved answers, broken folders,
and D/A/P grading, against a scripted in-test client and (when available) the real openai
backend over HTTP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image
from pydantic import BaseModel

from recovlm.cases import (CaseFormatError, discover_cases, label_from_name, load_answers,
                           load_case, run_cases)
from recovlm.skills import FailureType
from recovlm.vlm.base import (AuthenticationError, ImagePart, Message, ParseError, Usage,
                              VLMResponse)

SYSTEM = "You are a robot failure analyst."


def jpeg(path: Path, size=(64, 48), color=(200, 30, 30), orientation: int | None = None):
    im = Image.new("RGB", size, color)
    if orientation is None:
        im.save(path, "JPEG")
    else:
        exif = Image.Exif()
        exif[0x0112] = orientation
        im.save(path, "JPEG", exif=exif.tobytes())


def make_case(root: Path, name: str, queries=None, images=("ref.jpg", "obs.jpg"),
              raw: str | None = None, exif_on: str | None = None) -> Path:
    d = root / name
    d.mkdir(parents=True)
    for img in images:
        jpeg(d / img, size=(80, 60) if img != exif_on else (120, 40),
             orientation=6 if img == exif_on else None)
    if queries is None:
        queries = [["This is the reference image.", ["ref.jpg"]],
                   ["This is the current observation.", ["obs.jpg"]],
                   ["Is the block attached? Right colour? One block?", None],
                   ["What is the error?", None],
                   ["Skills: Pick, Place, Sweep away, Move to pickup location, Move to place "
                    "location, Move to discard location. How do you recover?", ["ref.jpg",
                                                                                  "obs.jpg"]],
                   ["Summarize the actions as a numbered list.", None]]
    text = raw if raw is not None else json.dumps(
        {"system_msg": SYSTEM, "query": queries, "record_points": {"error": 3, "plan": 5}})
    (d / "query.json").write_text(text)
    return d


def summary_json(detected=True, failure_type="pick_multiple", plan=None) -> str:
    if plan is None:
        plan = ["Move to discard location", "Place", "Move to pickup location", "Pick"]
    return json.dumps({"detected": detected, "failure_type": failure_type,
                       "reason": "scripted", "plan": plan})


class ScriptedClient:
    """A VLMClient that answers from per-case scripts and records every request."""

    name = "scripted:test"

    def __init__(self, summaries: dict[str, str] | None = None, fail_on: str | None = None,
                 verdicts: dict[str, bool] | None = None):
        self.summaries = summaries or {}
        self.fail_on = fail_on
        self.verdicts = verdicts or {}  # first query text -> the judge's verdict (default yes)
        self.calls: list[tuple[list[Message], type[BaseModel] | None]] = []

    def _case(self, messages: list[Message]) -> str:
        return next((p.label for m in messages for p in m.parts
                     if isinstance(p, ImagePart) and p.label.startswith("case:")), "")

    def complete(self, messages, schema=None, **params) -> VLMResponse:
        self.calls.append((list(messages), schema))
        first_user = next(m for m in messages if m.role == "user")
        key = first_user.parts[0]
        if self.fail_on and self.fail_on in key:
            raise RuntimeError("server exploded")
        if schema is not None and schema.__name__ == "JudgeVerdict":
            step = key.split("The robot's step: ", 1)[1].split("\n", 1)[0]
            text = json.dumps({"correct": self.verdicts.get(step, True), "explanation": "x"})
            return VLMResponse(text=text, parsed=schema.model_validate_json(text),
                               usage=Usage(3, 2), model="scripted")
        if schema is not None:
            text = self.summaries.get(key, summary_json())
            try:
                return VLMResponse(text=text, parsed=schema.model_validate_json(text),
                                   usage=Usage(5, 5), model="scripted")
            except Exception as e:
                raise ParseError(f"bad: {e}", text=text) from None
        n = sum(m.role == "user" for m in messages)
        return VLMResponse(text=f"answer {n}", usage=Usage(10 * n, n), latency_s=0.01,
                           model="scripted")


# ---------------------------------------------------------------------------------------------

def test_labels_from_folder_names():
    assert label_from_name("pick_fail1_case1") == ("pick", FailureType.FAIL_TO_PICK)
    assert label_from_name("pick_fail4_case3") == ("pick", FailureType.PICK_MULTIPLE_WRONG_COLOR)
    assert label_from_name("place_fail5_case1") == ("place", FailureType.FAIL_TO_PLACE)
    assert label_from_name("place_fail1_case1") == ("place", FailureType.FAIL_TO_PLACE)
    assert label_from_name("place_fail7_case2") == ("place", FailureType.PLACE_WRONG_POSITION)
    assert label_from_name("place_fail3") == ("place", FailureType.PLACE_WRONG_POSITION)
    assert label_from_name("place_fail8_case3") == ("place", FailureType.COLLAPSE)
    assert label_from_name("pick_success_case1") == ("pick", FailureType.NONE)
    assert label_from_name("pick_fail7_case1") == ("pick", None)
    assert label_from_name("holiday_photos") == (None, None)


def test_conversation_turns_and_images_in_order(tmp_path):
    make_case(tmp_path / "in", "pick_fail2_case1", exif_on="obs.jpg")
    client = ScriptedClient()
    report = run_cases([tmp_path / "in"], client, tmp_path / "out", closed_set=True)
    rec = report.records[0]
    assert rec.error is None and len(rec.turns) == 6
    # 6 conversation calls, the summary, the closed-set branch, the judge
    assert len(client.calls) == 9
    for i, (msgs, schema) in enumerate(client.calls[:6]):
        assert schema is None
        assert msgs[0].role == "system" and msgs[0].parts == [SYSTEM]
        roles = [m.role for m in msgs[1:]]
        assert roles == ["user", "assistant"] * i + ["user"]
        # earlier answers are fed back in order
        assert [m.parts[0] for m in msgs[1:] if m.role == "assistant"] == \
            [f"answer {k + 1}" for k in range(i)]
    last_msgs, schema = client.calls[6]
    assert schema is not None and schema.__name__ == "OpenSummary"
    assert last_msgs[-1].role == "user" and "JSON" in last_msgs[-1].parts[0]
    assert "pick_multiple" not in last_msgs[-1].parts[0]  # no failure list in the summary
    branch, schema = client.calls[7]
    assert schema.__name__ == "ClosedSetAnswer" and "pick_multiple" in branch[-1].parts[0]
    assert branch[:-2] == last_msgs  # the conversation, its summary, then the branch question
    judged, schema = client.calls[8]
    assert schema.__name__ == "JudgeVerdict"
    assert not any(isinstance(p, ImagePart) for m in judged for p in m.parts)
    # the judged analysis: the answers after the images, before the recovery question
    assert "answer 3\n\nanswer 4" in judged[-1].parts[0] and rec.analysis_text == \
        "answer 3\n\nanswer 4"
    assert rec.grade.judge["correct"] is True and rec.grade.analysis
    images = [[p.image.name for p in m.parts if isinstance(p, ImagePart)]
              for m in last_msgs if m.role == "user"]
    assert images == [["ref.jpg"], ["obs.jpg"], [], [], ["ref.jpg", "obs.jpg"], [], []]
    for m in last_msgs:
        for p in m.parts:
            if isinstance(p, ImagePart):
                assert p.image.is_absolute() and p.image.is_file()
    assert rec.recorded == {"error": "answer 4", "plan": "answer 6"}


def test_answers_saved_and_read_back(tmp_path):
    make_case(tmp_path / "in", "place_fail6_case2")
    client = ScriptedClient(summaries={"This is the reference image.": summary_json(
        failure_type="place_wrong_color",
        plan=["1. Pick up the wrong block", "2. Move to discard location", "3. Place",
              "4. Move to pickup location", "5. Pick", "6. Move to place location",
              "7. Place"])})
    report = run_cases(tmp_path / "in" / "place_fail6_case2", client, tmp_path / "out", closed_set=True)
    saved = load_answers(tmp_path / "out" / "place_fail6_case2")
    assert saved == report.records[0]
    assert [t.answer for t in saved.turns] == [f"answer {k}" for k in range(1, 7)]
    assert saved.turns[1].images == ["obs.jpg"] and saved.turns[1].input_tokens == 20
    assert saved.label == "place_wrong_color" and saved.client == "scripted:test"
    assert saved.summary_turn.index == 6 and saved.summary_turn.input_tokens == 5
    assert saved.summary.failure_type == "place_wrong_color"
    assert (saved.grade.detection, saved.grade.analysis, saved.grade.planning) == \
        (True, True, True)
    lines = (tmp_path / "out" / "cases.jsonl").read_text().splitlines()
    assert len(lines) == 1
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["metrics"]["planning"] == {"mean": 1.0, "count": 1, "n": 1}
    assert "Place a block of the wrong color" in (tmp_path / "out" / "summary.md").read_text()


def test_broken_cases_recorded_others_complete(tmp_path):
    root = tmp_path / "in"
    make_case(root, "pick_fail1_case1")
    make_case(root, "pick_fail1_case2", images=("ref.jpg",))  # obs.jpg missing
    make_case(root, "pick_fail2_case1", raw="{not json")
    make_case(root, "pick_fail2_case2", raw=json.dumps({"system_msg": "x", "query": {"a": 1}}))
    make_case(root, "pick_fail3_case1", queries=[["look", ["../pick_fail1_case1/ref.jpg"]]])
    make_case(root, "pick_fail3_case2", queries=[["look", [str(root / "pick_fail1_case1" /
                                                               "ref.jpg")]]])
    make_case(root, "pick_fail4_case1", queries=[["look", 3]])
    make_case(root, "place_fail5_case1")
    (root / "place_fail6_case1").mkdir()  # no query.json at all
    (root / "notes").mkdir()  # not a case: ignored
    client = ScriptedClient()
    report = run_cases([root], client, tmp_path / "out", closed_set=True)
    by = {r.case: r for r in report.records}
    assert list(by) == ["pick_fail1_case1", "pick_fail1_case2", "pick_fail2_case1",
                        "pick_fail2_case2", "pick_fail3_case1", "pick_fail3_case2",
                        "pick_fail4_case1", "place_fail5_case1", "place_fail6_case1"]
    assert by["pick_fail1_case1"].error is None and len(by["pick_fail1_case1"].turns) == 6
    assert by["place_fail5_case1"].error is None
    assert "obs.jpg" in by["pick_fail1_case2"].error and "does not exist" in \
        by["pick_fail1_case2"].error
    assert "not valid JSON" in by["pick_fail2_case1"].error
    assert "'query' must be" in by["pick_fail2_case2"].error
    assert "outside the case folder" in by["pick_fail3_case1"].error
    assert "absolute path" in by["pick_fail3_case2"].error
    assert "images must be a list" in by["pick_fail4_case1"].error
    assert "no query.json" in by["place_fail6_case1"].error
    for name, rec in by.items():  # every case, broken or not, has its answers.json
        assert load_answers(tmp_path / "out" / name).error == rec.error
    # no model call was spent on a broken case: 2 good cases x 9 calls
    assert len(client.calls) == 18
    assert report.total.errors == 7 and report.total.n == 2


def test_missing_images_can_be_skipped(tmp_path):
    make_case(tmp_path, "pick_fail1_case2", images=("ref.jpg",))
    client = ScriptedClient()
    report = run_cases([tmp_path / "pick_fail1_case2"], client, tmp_path / "out",
                       missing_images="skip", closed_set=True)
    rec = report.records[0]
    assert rec.error is None and rec.turns[1].images == []
    assert any("obs.jpg" in w for w in rec.warnings)


def test_symlink_escape_rejected(tmp_path):
    outside = tmp_path / "secret.jpg"
    jpeg(outside)
    d = make_case(tmp_path / "in", "pick_fail1_case1", queries=[["look", ["link.jpg"]]])
    (d / "link.jpg").symlink_to(outside)
    with pytest.raises(CaseFormatError, match="outside the case folder"):
        load_case(d)


def test_model_error_mid_conversation_keeps_partial_answers(tmp_path):
    make_case(tmp_path / "in", "pick_fail1_case1")
    make_case(tmp_path / "in", "pick_fail2_case1",
              queries=[["explode please", None], ["never asked", None]])

    class Flaky(ScriptedClient):
        def complete(self, messages, schema=None, **params):
            if sum(m.role == "user" for m in messages) == 2 and "explode" in \
                    messages[1].parts[0]:
                raise RuntimeError("server exploded")
            return super().complete(messages, schema, **params)

    report = run_cases([tmp_path / "in"], Flaky(), tmp_path / "out", closed_set=True)
    by = {r.case: r for r in report.records}
    assert "server exploded" in by["pick_fail2_case1"].error
    assert len(load_answers(tmp_path / "out" / "pick_fail2_case1").turns) == 1
    assert by["pick_fail1_case1"].grade is not None


def test_authentication_error_stops_the_run(tmp_path):
    make_case(tmp_path / "in", "pick_fail1_case1")

    class NoKey(ScriptedClient):
        def complete(self, messages, schema=None, **params):
            raise AuthenticationError("bad key")

    with pytest.raises(AuthenticationError):
        run_cases([tmp_path / "in"], NoKey(), tmp_path / "out", closed_set=True)
    assert load_answers(tmp_path / "out" / "pick_fail1_case1").error == "authentication failed"


def test_dap_grading_and_table(tmp_path):
    root = tmp_path / "in"
    scripts = {}

    def case(name, text, **summary):
        make_case(root, name, queries=[[text, ["ref.jpg"]], ["What now?", ["obs.jpg"]]])
        scripts[text] = summary_json(**summary)

    # pick multiple: right on all three
    case("pick_fail2_case1", "t1", failure_type="Pick multiple blocks")
    # pick multiple: detected, wrong analysis, plan places before discarding (bad)
    case("pick_fail2_case2", "t2", failure_type="pick_wrong_color",
         plan=["Pick", "Move to discard location", "Place"])
    # pick multiple: missed entirely
    case("pick_fail2_case3", "t3", detected=False, failure_type="none", plan=[])
    # wrong position: right type, plan starts with Place while the gripper is empty
    case("place_fail7_case1", "t4", failure_type="place_wrong_position",
         plan=["Place", "Pick"])
    # collapse, numbered within the place phase (place_fail4 == failure 8)
    case("place_fail4_case1", "t5", failure_type="collapse",
         plan=["Sweep away the fallen block", "Move to the pickup location",
               "Pick up a green brick", "Move to the place location", "Place it"])
    # summary that never validates: scored as a miss, flagged
    case("place_fail5_case1", "t6")
    scripts["t6"] = "I think it went fine."
    client = ScriptedClient(summaries=scripts, verdicts={"t2": False})
    report = run_cases([root], client, tmp_path / "out", closed_set=True)
    rows = {r.failure_type: r for r in report.rows}
    pm = rows["pick_multiple"]
    assert (pm.n, pm.detection, pm.analysis, pm.planning) == (3, 2, 1, 1)
    assert (pm.analysis_closed, pm.planning_minimal) == (1, 1)
    wp = rows["place_wrong_position"]
    assert (wp.n, wp.detection, wp.analysis, wp.planning) == (1, 1, 1, 0)
    by = {r.case: r for r in report.records}
    assert "step 1" in by["place_fail7_case1"].grade.plan_reason
    co = rows["collapse"]
    assert (co.n, co.detection, co.analysis, co.planning) == (1, 1, 1, 1)
    ftp = rows["fail_to_place"]
    assert (ftp.n, ftp.detection, ftp.analysis, ftp.planning) == (1, 0, 0, 0)
    assert by["place_fail5_case1"].grading_error
    assert [r.failure_type for r in report.rows] == [
        "fail_to_pick", "pick_multiple", "pick_wrong_color", "pick_multiple_wrong_color",
        "fail_to_place", "place_wrong_color", "place_wrong_position", "collapse"]
    t = report.total
    assert (t.n, t.detection, t.analysis, t.planning, t.errors) == (6, 4, 3, 2, 0)
    md = report.to_markdown()
    assert "| Pick multiple blocks | 3 | 2/3 | 1/3 | 1/3 | 1/3 | 1/3 | 0 |" in md
    # the judge was asked only where the detection was right (not for the missed t3)
    judged = [c for c in client.calls if c[1] is not None and c[1].__name__ == "JudgeVerdict"]
    assert len(judged) == 4


def test_discover_accepts_parents_and_cases(tmp_path):
    a = make_case(tmp_path / "p1", "pick_fail1_case10")
    b = make_case(tmp_path / "p1", "pick_fail1_case2")
    c = make_case(tmp_path / "p2", "place_fail8_case1")
    assert discover_cases([tmp_path / "p1", c, b]) == [b, a, c]
    with pytest.raises(FileNotFoundError):
        discover_cases([tmp_path / "nope"])


def test_exif_photo_is_rotated_and_downscaled_for_the_model(tmp_path):
    """The photo case's EXIF-6 image must reach a model upright and small."""
    images = pytest.importorskip("recovlm.vlm.images")
    d = make_case(tmp_path, "pick_fail1_case1", exif_on="obs.jpg")
    enc = images.encode_image(d / "obs.jpg", images.ImageEncoding(max_side=30))
    assert (enc.width, enc.height) == (10, 30)  # stored 120x40, orientation 6: portrait


def test_through_real_openai_backend_over_http(tmp_path, openai_server):
    """The same runner, with the real openai SDK client talking to a local fake server."""
    factory = pytest.importorskip("recovlm.vlm.factory")
    import base64
    import io

    root = tmp_path / "in"
    d = make_case(root, "pick_fail3_case1", images=("ref.jpg",),
                  queries=[["Reference image.", ["ref.jpg"]], ["Observation.", ["obs.jpg"]],
                           ["Recovery plan?", None]])
    jpeg(d / "obs.jpg", size=(1600, 1200), orientation=6)  # phone photo, rotation in EXIF
    make_case(root, "pick_fail3_case2", raw="[]")  # broken: the run must go on
    openai_server.push("It shows one green block.", "The gripper holds a red block.",
                       "1. Move to discard location\n2. Place\n3. Move to pickup location\n"
                       "4. Pick", summary_json(failure_type="pick_wrong_color"),
                       json.dumps({"failure_type": "pick_wrong_color"}),
                       json.dumps({"correct": True, "explanation": "a red block, not green"}))
    client = factory.make_client("openai:test-model", base_url=openai_server.url + "/v1")
    report = run_cases([root], client, tmp_path / "out", closed_set=True)
    by = {r.case: r for r in report.records}
    assert "must hold an object" in by["pick_fail3_case2"].error
    rec = by["pick_fail3_case1"]
    assert rec.error is None, rec.error
    assert [t.answer for t in rec.turns][1] == "The gripper holds a red block."
    assert rec.turns[0].input_tokens == 11 and rec.turns[0].output_tokens == 7
    assert (rec.grade.detection, rec.grade.analysis, rec.grade.planning) == (True, True, True)

    bodies = openai_server.bodies
    assert len(bodies) == 6  # 3 turns, the summary, the closed-set branch, the judge
    assert bodies[3].get("response_format") is not None  # the structured summary
    assert bodies[5]["response_format"]["json_schema"]["name"] == "JudgeVerdict"
    last = bodies[3]["messages"]
    assert [m["role"] for m in last] == ["system", "user", "assistant", "user", "assistant",
                                         "user", "assistant", "user"]

    def images_of(msg):
        content = msg["content"]
        if isinstance(content, str):
            return []
        return [p["image_url"]["url"] for p in content if p.get("type") == "image_url"]

    per_turn = [len(images_of(m)) for m in last if m["role"] == "user"]
    assert per_turn == [1, 1, 0, 0]
    uri = images_of(last[3])[0]
    assert uri.startswith("data:image/")
    im = Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1])))
    assert im.height > im.width and max(im.size) <= 1024  # upright and downscaled


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_image_is_found_before_any_model_call(tmp_path, damage):
    d = make_case(tmp_path / "in", "pick_fail1_case1")
    obs = d / "obs.jpg"  # named by the second turn: the first would be sent before it
    data = obs.read_bytes()
    obs.write_bytes(b"not a jpeg at all" if damage == "garbage" else data[: len(data) // 2])
    with pytest.raises(CaseFormatError, match="obs.jpg.*cannot be decoded"):
        load_case(d)
    client = ScriptedClient()
    report = run_cases([tmp_path / "in"], client, tmp_path / "out", closed_set=True)
    rec = report.records[0]
    assert rec.error and "cannot be decoded" in rec.error and rec.turns == []
    assert client.calls == []  # checked before a single model call
    skipped = load_case(d, missing_images="skip")
    assert skipped.turns[1].images == [] and any("obs.jpg" in w for w in skipped.warnings)


def test_the_closed_set_question_is_opt_in(tmp_path):
    """By default a case is the paper's conversation and its summary: the closed-set branch
    (which resends every photo) is asked only with closed_set=True (--closed-set)."""
    root = tmp_path / "in"
    make_case(root, "pick_fail1_case1")
    plain, branched = ScriptedClient(), ScriptedClient()
    run_cases([root], plain, tmp_path / "plain")
    run_cases([root], branched, tmp_path / "branched", closed_set=True)
    assert len(branched.calls) == len(plain.calls) + 1
    assert load_answers(tmp_path / "plain" / "pick_fail1_case1").closed_set_turn is None
    assert load_answers(tmp_path / "branched" / "pick_fail1_case1").closed_set_turn is not None
