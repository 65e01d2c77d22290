"""The VLM recoverer through the real OpenAI SDK against the local fake server."""

import json

from recovlm.tasklevel.suite import grade_outcome, run_suite
from recovlm.tasklevel.vlm_recoverer import VLMRecoverer
from recovlm.vlm import factory


def _client(server):
    return factory.make_client("openai:test-model", base_url=server.url + "/v1")


def _summary(detected, ftype, plan):
    return json.dumps({"detected": detected, "failure_type": ftype, "reason": "seen",
                       "plan": plan})


def _images(body):
    n = 0
    for m in body["messages"]:
        if isinstance(m["content"], list):
            n += sum(1 for p in m["content"] if p.get("type") == "image_url")
    return n


def _trial(subset, suite, failure, sset="single"):
    return next(t for t in subset if t.suite == suite and t.failure.value == failure
                and t.structure_set == sset)


def test_original_is_one_query_then_the_summary(subset, openai_server):
    t = _trial(subset, "lego-pick", "pick_multiple")
    plan = ["Move to discard location", "Place", "Move to pickup location", "Pick"]
    openai_server.push("Yes, it holds two green blocks.", _summary(True, "pick_multiple", plan))
    out = VLMRecoverer(_client(openai_server), strategy="original").run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 2
    assert _images(bodies[0]) == 2 and _images(bodies[1]) == 2  # both images, in the history
    assert bodies[0]["messages"][0]["role"] == "system"
    m, _ = grade_outcome(t, out)
    assert m == {"detection": 1.0, "analysis": 1.0, "planning": 1.0, "planning_verified": 1.0}


def test_decomposed_asks_the_criteria_then_analysis_plan_summary(subset, openai_server):
    t = _trial(subset, "lego-place", "collapse", "stack")
    answers = ["yes", "yes", "yes", "no, the green block is knocked over", "collapse",
               "1. Sweep away 2. Move to pickup location 3. Pick 4. Move to place location "
               "5. Place"]
    plan = ["Sweep away", "Move to pickup location", "Pick", "Move to place location", "Place"]
    openai_server.push(*answers, _summary(True, "collapse", plan))
    out = VLMRecoverer(_client(openai_server), strategy="decomposed").run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 4 + 3  # four place criteria, analysis, plan, summary
    texts = [b["messages"][-1]["content"] for b in bodies]
    first = " ".join(p.get("text", "") for p in texts[0] if p.get("type") == "text")
    assert "is the block placed" in first
    assert _images(bodies[0]) == 2
    assert "structure intact" in texts[3]
    assert "Sweep away" in texts[5]  # the plan query lists the skills
    assert [x["kind"] for x in out.turns] == ["criterion"] * 4 + ["analysis", "plan", "summary"]
    m, _ = grade_outcome(t, out)
    assert m["detection"] == m["analysis"] == m["planning"] == 1.0


def test_pick_decomposed_has_three_criteria_and_wrong_answers_grade_zero(subset, openai_server):
    t = _trial(subset, "lego-pick", "fail_to_pick")
    openai_server.push("no", "n/a", "no", "fail to pick", "Pick",
                       _summary(False, "none", []))
    out = VLMRecoverer(_client(openai_server), strategy="decomposed", replan_rounds=0).run_trial(t)
    assert len(openai_server.bodies) == 3 + 3
    m, _ = grade_outcome(t, out)
    assert m["detection"] == 0.0 and m["analysis"] == 0.0 and m["planning"] == 0.0


def test_success_trial_false_alarm(subset, openai_server):
    t = _trial(subset, "lego-place", "none")
    openai_server.push("fine", _summary(True, "place_wrong_position", ["Pick", "Place"]))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0).run_trial(t)
    m, _ = grade_outcome(t, out)
    assert m["false_alarm"] == 1.0 and m["detection"] == 0.0


def test_verified_replanning_sends_the_verifier_reason(subset, openai_server):
    t = _trial(subset, "lego-place", "place_wrong_color")
    bad = ["Move to pickup location", "Pick", "Move to place location", "Place"]
    good = ["Pick", "Move to discard location", "Place", "Move to pickup location", "Pick",
            "Move to place location", "Place"]
    openai_server.push("A red block was placed.", _summary(True, "place_wrong_color", bad),
                       _summary(True, "place_wrong_color", good))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=2).run_trial(t)
    bodies = openai_server.bodies
    assert len(bodies) == 3
    replan_text = bodies[2]["messages"][-1]["content"]
    replan_text = replan_text if isinstance(replan_text, str) else json.dumps(replan_text)
    assert out.replans and out.replans[0]["reason"] in replan_text
    assert "occupied" in out.replans[0]["reason"]  # Place: the build position is taken
    m, _ = grade_outcome(t, out)
    assert m["planning"] == 0.0 and m["planning_verified"] == 1.0
    assert out.initial_plan == bad and out.summary.plan == good


def test_run_suite_with_the_vlm_writes_records(subset, openai_server, tmp_path, trials_root):
    openai_server.push(*[x for _ in range(5) for x in ("ok", _summary(False, "none", []))])
    rec = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0)
    s = run_suite("lego-place", rec, seeds=1, out=tmp_path, structure_sets=["single"],
                  failures=None, trials_root=trials_root)
    assert s["strategy"] == "original" and s["model"] == "openai:test-model"
    rows = {r["failure_type"]: r for r in s["per_failure_type"]}
    assert rows["none"]["false_alarm"] == 0 and rows["none"]["detection"] == 1
    lines = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(lines) == 5 and all(len(x["turns"]) == 2 for x in lines)


def test_logged_turns_are_exactly_what_was_sent_with_usage(subset, openai_server):
    """Every logged turn's text is the text of the request (the summary turn included: no
    unformatted ``{failure_list}``), and each turn records its tokens, cost and latency."""
    t = _trial(subset, "lego-pick", "fail_to_pick")
    plan = ["Move to pickup location", "Pick"]
    openai_server.push("No block is held.", _summary(True, "fail_to_pick", plan))
    out = VLMRecoverer(_client(openai_server), strategy="original", replan_rounds=0).run_trial(t)
    bodies = openai_server.bodies
    assert [tt["kind"] for tt in out.turns] == ["detection", "summary"]
    for turn, body in zip(out.turns, bodies):
        last = body["messages"][-1]["content"]
        sent = last if isinstance(last, str) else "".join(
            p.get("text", "") for p in last if p.get("type") == "text")
        assert turn["text"] in sent and "{" + "failure_list}" not in turn["text"]
        assert "{" + "skills}" not in turn["text"]
        assert turn["input_tokens"] > 0 and turn["output_tokens"] > 0
        assert "latency_s" in turn and "cost_usd" in turn and "parse_failure" in turn
