"""The VLM recoverer through the real OpenAI SDK against the local fake server."""

import json

from recovlm.skills.failures import FAILURES
from recovlm.tasklevel.judge import VLMJudge
from recovlm.tasklevel.kind import run_suite
from recovlm.tasklevel.suite import grade_outcome
from recovlm.tasklevel.vlm_recoverer import VLMRecoverer, prompt
from recovlm.vlm import factory
from recovlm.vlm.cache import ResponseCache


def _client(server, cache=None):
    return factory.make_client("openai:test-model", base_url=server.url + "/v1", cache=cache)


def _summary(detected, plan, reason="seen"):
    return json.dumps({"detected": detected, "reason": reason, "plan": plan})


def _closed(ftype):
    return json.dumps({"failure_type": ftype})


def _images(body):
    n = 0
    for m in body["messages"]:
        if isinstance(m["content"], list):
            n += sum(1 for p in m["content"] if p.get("type") == "image_url")
    return n


def _text(body) -> str:
    """Everything a request says: its messages and its response format (schema)."""
    return json.dumps(body["messages"]) + json.dumps(body.get("response_format"))


def _trial(subset, suite, failure, sset="single"):
    return next(t for t in subset if t.suite == suite and t.failure.value == failure
                and t.structure_set == sset)


def test_original_is_one_query_then_the_summary_then_the_closed_set_branch(subset, openai_server):
    t = _trial(subset, "lego-pick", "pick_multiple")
    plan = ["Move to discard location", "Place", "Move to pickup location", "Pick"]
    openai_server.push("Yes, it holds two green blocks.", _summary(True, plan),
                       _closed("pick_multiple"))
    out = VLMRecoverer(_client(openai_server), strategy="original").run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 3
    assert _images(bodies[0]) == 2 and _images(bodies[1]) == 2  # both images, in the history
    assert bodies[0]["messages"][0]["role"] == "system"
    assert [x["kind"] for x in out.turns] == ["detection", "summary", "closed_set"]
    assert out.turns[-1]["branch"] and out.summary.failure_type == "pick_multiple"
    assert out.analysis_text == "Yes, it holds two green blocks."
    m, _ = grade_outcome(t, out)  # no judge: A falls back to the closed set
    assert m == {"detection": 1.0, "analysis": 1.0, "analysis_closed": 1.0, "planning": 1.0,
                 "planning_minimal": 1.0, "planning_verified": 1.0}


def test_no_failure_list_reaches_the_conversation_only_the_branch(subset, openai_server):
    """The failure ids and names appear in no request of the conversation (messages or the
    summary's JSON schema), only in the closed-set branch, which nothing later sees."""
    t = _trial(subset, "lego-place", "place_wrong_color")
    bad = ["Move to pickup location", "Pick", "Move to place location", "Place"]
    good = ["Pick", "Move to discard location", "Place", "Move to pickup location", "Pick",
            "Move to place location", "Place"]
    openai_server.push("yes", "no, it is red", "yes", "yes", "A red block was placed.",
                       "1. Pick ...", _summary(True, bad), _closed("place_wrong_color"),
                       _summary(True, good))
    out = VLMRecoverer(_client(openai_server), strategy="decomposed", replan_rounds=1).run_trial(t)
    bodies = openai_server.bodies
    kinds = [x["kind"] for x in out.turns]
    assert kinds == ["criterion"] * 4 + ["analysis", "plan", "summary", "closed_set", "replan"]
    names = [f.name for f in FAILURES.values() if f.number] + ["place_wrong_position",
                                                                "pick_multiple_wrong_color"]
    branch = kinds.index("closed_set")
    for i, body in enumerate(bodies):
        hits = [n for n in names if n.lower() in _text(body).lower()]
        assert bool(hits) == (i == branch), (kinds[i], hits)
    # the replan request continues the conversation without the branch
    assert bodies[-1]["messages"][:-1] == bodies[branch]["messages"][:-1]


def test_planning_text_is_the_same_for_original_and_decomposed(subset, openai_server):
    t = _trial(subset, "lego-place", "collapse", "stack")
    skills = prompt("skills").format(skills="X", phase="place")
    sent = {}
    for strategy, n_free in (("original", 1), ("decomposed", 6)):
        openai_server.requests.clear()
        openai_server.push(*["ok"] * n_free, _summary(False, []), _closed("none"))
        rec = VLMRecoverer(_client(openai_server), strategy=strategy, replan_rounds=0)
        out = rec.run_trial(t)
        planning_turn = out.turns[0 if strategy == "original" else n_free - 1]["text"]
        sent[strategy] = planning_turn[planning_turn.index("The robot can use only"):]
    assert sent["original"] == sent["decomposed"]
    assert "Preconditions: Pick needs an empty gripper" in sent["original"]
    assert skills.split("[")[0] in sent["original"]


def test_decomposed_asks_the_criteria_then_analysis_plan_summary(subset, openai_server):
    t = _trial(subset, "lego-place", "collapse", "stack")
    answers = ["yes", "yes", "yes", "no, the green block is knocked over",
               "The green block is tilted: the structure collapsed.",
               "1. Sweep away 2. Move to pickup location 3. Pick 4. Move to place location "
               "5. Place"]
    plan = ["Sweep away", "Move to pickup location", "Pick", "Move to place location", "Place"]
    openai_server.push(*answers, _summary(True, plan), _closed("collapse"))
    out = VLMRecoverer(_client(openai_server), strategy="decomposed").run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 4 + 3 + 1  # four place criteria, analysis, plan, summary, branch
    texts = [b["messages"][-1]["content"] for b in bodies]
    first = " ".join(p.get("text", "") for p in texts[0] if p.get("type") == "text")
    assert "is the block placed" in first
    assert _images(bodies[0]) == 2
    assert "structure intact" in texts[3]
    assert "Sweep away" in texts[5]  # the plan query lists the skills
    assert out.analysis_text == answers[4]  # the analysis turn's answer is what is judged
    m, _ = grade_outcome(t, out)
    assert m["detection"] == m["analysis"] == m["planning"] == 1.0


def test_pick_decomposed_has_three_criteria_and_wrong_answers_grade_zero(subset, openai_server):
    t = _trial(subset, "lego-pick", "fail_to_pick")
    openai_server.push("no", "n/a", "no", "fail to pick", "Pick", _summary(False, []),
                       _closed("none"))
    out = VLMRecoverer(_client(openai_server), strategy="decomposed", replan_rounds=0).run_trial(t)
    assert len(openai_server.bodies) == 3 + 3 + 1
    m, _ = grade_outcome(t, out)
    assert m["detection"] == 0.0 and m["analysis"] == 0.0 and m["planning"] == 0.0


def test_success_trial_false_alarm(subset, openai_server):
    t = _trial(subset, "lego-place", "none")
    openai_server.push("fine", _summary(True, ["Pick", "Place"]), _closed("place_wrong_position"))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0).run_trial(t)
    m, _ = grade_outcome(t, out)
    assert m["false_alarm"] == 1.0 and m["detection"] == 0.0


def test_verified_replanning_sends_the_verifier_reason(subset, openai_server):
    t = _trial(subset, "lego-place", "place_wrong_color")
    bad = ["Move to pickup location", "Pick", "Move to place location", "Place"]
    good = ["Pick", "Move to discard location", "Place", "Move to pickup location", "Pick",
            "Move to place location", "Place"]
    openai_server.push("A red block was placed.", _summary(True, bad),
                       _closed("place_wrong_color"), _summary(True, good))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=2).run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 4
    replan_text = bodies[3]["messages"][-1]["content"]
    replan_text = replan_text if isinstance(replan_text, str) else json.dumps(replan_text)
    assert out.replans and out.replans[0]["reason"] in replan_text
    assert "occupied" in out.replans[0]["reason"]  # Place: the build position is taken
    m, _ = grade_outcome(t, out)
    assert m["planning"] == 0.0 and m["planning_verified"] == 1.0
    assert out.initial_plan == bad and out.summary.plan == good


def test_the_judge_grades_the_free_text_through_the_same_client_stack(subset, openai_server,
                                                                       tmp_path):
    """A judge query (text only: the truth and the analysis) decides A; the closed-set pick
    can disagree with it. The judge's call is recorded with its usage, and cached: a replay
    reproduces the verdict without the server."""
    t = _trial(subset, "lego-pick", "pick_multiple_wrong_color")
    analysis = "The gripper holds two blocks, a green one and a red one."
    openai_server.push(analysis, _summary(True, []), _closed("pick_multiple"),
                       json.dumps({"correct": True, "explanation": "both parts named"}))
    cache = ResponseCache(tmp_path / "c.sqlite")
    rec = VLMRecoverer(_client(openai_server, cache), strategy="original", replan_rounds=0)
    judge = VLMJudge(_client(openai_server, cache))
    out = rec.run_trial(t)
    m, info = grade_outcome(t, out, judge)
    assert m["analysis"] == 1.0 and m["analysis_closed"] == 0.0
    body = openai_server.bodies[-1]
    assert _images(body) == 0 and body["temperature"] == 0.0
    sent = _text(body)
    assert analysis in sent and "at least one of them is not green" in sent
    assert info["judge"]["correct"] is True and info["judge"]["turn"]["input_tokens"] > 0
    n = len(openai_server.requests)
    replay = ResponseCache(tmp_path / "c.sqlite", "replay")
    out2 = VLMRecoverer(_client(openai_server, replay), strategy="original",
                        replan_rounds=0).run_trial(t)
    m2, info2 = grade_outcome(t, out2, VLMJudge(_client(openai_server, replay)))
    assert len(openai_server.requests) == n and m2 == m and info2["judge"]["turn"]["cached"]


def test_repeats_are_sampled_at_the_release_settings_with_their_own_cache_entries(
        subset, openai_server, tmp_path, trials_root):
    """Two repeats of each trial: different answers, no temperature (the provider's default) and max_tokens 512 on the
    wire, no 'repeat' field sent; a replay gives each repeat back its own answers."""
    def answer(req):
        body = req.json
        fmt = (body.get("response_format") or {}).get("json_schema", {}).get("name")
        n = sum(1 for r in openai_server.requests if r.json.get("response_format") is None)
        if fmt == "OpenSummary":
            return _summary(n % 2 == 1, ["Pick"] if n % 2 == 1 else [])
        if fmt == "ClosedSetAnswer":
            return _closed("fail_to_pick")
        return f"answer {n}: the gripper is empty" if n % 2 else f"answer {n}: fine"
    openai_server.default = answer
    cache = ResponseCache(tmp_path / "c.sqlite")
    rec = VLMRecoverer(_client(openai_server, cache), strategy="original", replan_rounds=0,
                       sampling="release")
    kw = dict(seeds=1, structure_sets=["single"], failures=["fail_to_pick"],
              trials_root=trials_root, repeats=2)
    s = run_suite("lego-pick", rec, out=tmp_path / "a", **kw)
    bodies = openai_server.bodies
    assert len(bodies) == 2 * 3
    assert all("temperature" not in b and b["max_tokens"] == 512 and "repeat" not in b
               for b in bodies)
    recs = [json.loads(x) for x in (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()]
    assert [r["repeat"] for r in recs] == [0, 1]
    assert recs[0]["analysis_text"] != recs[1]["analysis_text"]
    keys = [r["turns"][0].get("cache_key") for r in recs]
    assert s["repeats"] == 2 and s["per_repeat"]["detection"]["rates"] == [1.0, 0.0]
    assert s["per_repeat"]["detection"]["mean"] == 0.5 and s["metrics"]["detection"]["n"] == 2
    n = len(openai_server.requests)
    replay = ResponseCache(tmp_path / "c.sqlite", "replay")
    rec2 = VLMRecoverer(_client(openai_server, replay), strategy="original", replan_rounds=0,
                        sampling="release")
    s2 = run_suite("lego-pick", rec2, out=tmp_path / "b", **kw)
    assert len(openai_server.requests) == n
    recs2 = [json.loads(x) for x in (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()]
    assert [r["analysis_text"] for r in recs2] == [r["analysis_text"] for r in recs]
    assert s2["per_repeat"] == s["per_repeat"]
    assert keys[0] and keys[1] and keys[0] != keys[1]  # same messages, own cache entries


def test_run_suite_with_the_vlm_writes_records(subset, openai_server, tmp_path, trials_root):
    openai_server.push(*[x for _ in range(5) for x in ("ok", _summary(False, []), _closed("none"))])
    rec = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0)
    s = run_suite("lego-place", rec, seeds=1, out=tmp_path, structure_sets=["single"],
                  failures=None, trials_root=trials_root)
    assert s["strategy"] == "original" and s["model"] == "openai:test-model"
    rows = {r["failure_type"]: r for r in s["per_failure_type"]}
    assert rows["none"]["false_alarm"] == 0 and rows["none"]["detection"] == 1
    lines = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(lines) == 5 and all(len(x["turns"]) == 3 for x in lines)


def test_logged_turns_are_exactly_what_was_sent_with_usage(subset, openai_server):
    """Every logged turn's text is the text of the request (the summary turn included: no
    unformatted ``{skills}``), and each turn records its tokens, cost and latency."""
    t = _trial(subset, "lego-pick", "fail_to_pick")
    plan = ["Move to pickup location", "Pick"]
    openai_server.push("No block is held.", _summary(True, plan), _closed("fail_to_pick"))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0).run_trial(t)
    bodies = openai_server.bodies
    assert [tt["kind"] for tt in out.turns] == ["detection", "summary", "closed_set"]
    for turn, body in zip(out.turns, bodies):
        last = body["messages"][-1]["content"]
        sent = last if isinstance(last, str) else "".join(
            p.get("text", "") for p in last if p.get("type") == "text")
        assert turn["text"] in sent and "{" + "failure_list}" not in turn["text"]
        assert "{" + "skills}" not in turn["text"] and "{" + "skill_text}" not in turn["text"]
        assert turn["input_tokens"] > 0 and turn["output_tokens"] > 0
        assert "latency_s" in turn and "cost_usd" in turn and "parse_failure" in turn


def _user_texts(body) -> list[str]:
    return [" ".join(p.get("text", "") for p in m["content"] if p.get("type") == "text")
            if isinstance(m["content"], list) else m["content"]
            for m in body["messages"] if m["role"] == "user"]


def test_paper_wording_pick_is_the_release_conversation(subset, openai_server):
    """`decomposed+wording=paper`: the release's system message and its pick case's turns
    (the reference with the first, the observation with each of the next three), its
    planning text with its six actions, then the structured summary recovlm grades."""
    from recovlm.tasklevel.vlm_recoverer import PAPER

    t = _trial(subset, "lego-pick", "pick_multiple")
    answers = ["It holds a green block.", "Yes.", "No, two blocks are held.", "Yes, green.",
               "No: the gripper picked up two green blocks.",
               "1. Move gripper to discard location 2. Release ... 4. Pick"]
    plan = ["Move to discard location", "Place", "Move to pickup location", "Pick"]
    openai_server.push(*answers, _summary(True, plan), _closed("pick_multiple"))
    out = VLMRecoverer(_client(openai_server), strategy=PAPER).run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 6 + 1 + 1
    assert bodies[0]["messages"][0]["content"] == ("You are an AI assistant that helps the "
                                                   "user detect the error in the robot's "
                                                   "operation")
    assert [_images(b) for b in bodies[:4]] == [1, 2, 3, 4]  # one more image per turn
    said = _user_texts(bodies[5])
    assert said[0].startswith(f"The goal of the gripper is to pick one {t.target_color} lego "
                              "block shown in this image")
    assert "Remeber in the reference image" in said[2]  # the release's text, verbatim
    assert said[4].startswith("Based on all previous queries, is the gripper successfully "
                              f"pick up single {t.target_color} block?")
    assert "6. Sweap away tilted block at current location to clear it." in said[5]
    assert [x["kind"] for x in out.turns][:6] == ["reference", "observation", "observation",
                                                  "observation", "analysis", "plan"]
    assert out.analysis_text == answers[4]
    m, _ = grade_outcome(t, out)
    assert m["detection"] == m["planning"] == 1.0


def test_paper_wording_place_asks_position_only_of_its_wrong_position_cases(subset,
                                                                           openai_server):
    """As in the release: one place question; "on the correct position?" only in the
    wrong-position (its fail7) trials, which the docs say is a hint the release gave."""
    from recovlm.tasklevel.vlm_recoverer import PAPER, paper_turns, prompt_fields

    kinds = {f: [k for k, _, _ in paper_turns("place", {**prompt_fields("t", "place", "red"),
                                                         "failure_type": f})]
             for f in ("fail_to_place", "place_wrong_position")}
    assert kinds["fail_to_place"] == ["reference", "observation", "analysis", "plan"]
    assert kinds["place_wrong_position"] == ["reference", "observation", "analysis",
                                             "position", "plan"]
    t = _trial(subset, "lego-place", "place_wrong_position")
    openai_server.push("ok", "placed", "Yes.", "No, it is one stud to the left.", "plan",
                       _summary(True, ["Pick", "Place"]), _closed("place_wrong_position"))
    out = VLMRecoverer(_client(openai_server), strategy=PAPER).run_trial(t)
    assert "one stud to the left" in out.analysis_text  # the position answer is judged too


def test_paper_wording_has_no_original_conversation():
    import pytest

    from recovlm.tasklevel.vlm_recoverer import build
    from recovlm.vlm.options import ModelOptions

    with pytest.raises(ValueError, match="only its optimized task-level conversation"):
        build("original+wording=paper", ModelOptions(spec="literal:"), 0, None)


def test_a_model_judge_is_checked_by_the_rule_judge(subset, openai_server):
    """Where a model grades A, the offline rule judge grades the same analysis beside it,
    and the summary counts how often they agree."""
    from recovlm.tasklevel.suite import judge_agreement

    t = _trial(subset, "lego-pick", "pick_multiple")
    openai_server.push("The gripper holds two green blocks.", _summary(True, []),
                       _closed("pick_multiple"),
                       json.dumps({"correct": True, "explanation": "named"}))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0).run_trial(t)
    _, info = grade_outcome(t, out, VLMJudge(_client(openai_server)))
    assert info["rule_judge"]["correct"] is True
    assert info["rule_judge"]["predicted"] == "pick_multiple"
    agree = judge_agreement([{"grading": info}, {"grading": {**info, "rule_judge": {
        "correct": False}}}])
    assert agree == {"agree": 1, "n": 2, "rate": 0.5}
