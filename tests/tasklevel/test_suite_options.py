"""Suite seeds (S .. S+N-1, N > 5), the recorded predicted failure type, and the CLI options
--seed / --episodes / --replan-rounds / --image-max-side on the way to the suite."""

from __future__ import annotations

import base64
import io
import json

import pytest
from PIL import Image
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.vlm.options import ModelOptions
from recovlm.skills.failures import FailureType
from recovlm.skills.grading import CaseSummary
from recovlm.tasklevel import cli as tcli
from recovlm.tasklevel import kind as tkind
from recovlm.tasklevel.kind import run_suite
from recovlm.tasklevel.suite import (TrialOutcome, confusion_counts, grade_outcome,
                                     predicted_failure_type)
from recovlm.tasklevel.trials import trial_keys

runner = CliRunner()


def _s(detected: bool, ftype: str, plan: list[str] | None = None) -> CaseSummary:
    return CaseSummary(detected=detected, failure_type=ftype, reason="r", plan=plan or [])


def test_trial_seeds_start_at_the_run_seed_and_may_exceed_five():
    default = trial_keys("lego-pick")
    per_type = [k for k in default if k[1] is FailureType.FAIL_TO_PICK]
    assert len(per_type) == 15 and sorted({k[2] for k in per_type}) == [0, 1, 2, 3, 4]
    keys = trial_keys("lego-place", 10, seed=5)
    assert sorted({k[2] for k in keys}) == list(range(5, 15))
    assert len(keys) == 10 * 3 * 5  # seeds x structure sets x (4 failures + success)
    with pytest.raises(ValueError):
        trial_keys("lego-pick", 0)
    with pytest.raises(ValueError, match="structure set"):
        trial_keys("lego-pick", 1, ["nope"])


@pytest.mark.parametrize("summary, truth, predicted", [
    (None, "fail_to_pick", "no_answer"),
    (_s(True, "pick_multiple"), "pick_multiple", "pick_multiple"),
    (_s(True, "pick_wrong_color"), "pick_multiple", "pick_wrong_color"),
    (_s(False, "none"), "pick_multiple", "none"),
    (_s(False, "none"), "none", "none"),
    (_s(True, "none"), "none", "other"),  # says failure, names none: contradicts itself
    (_s(False, "collapse"), "none", "other"),
    (_s(True, "other"), "collapse", "other"),
])
def test_predicted_type_equals_truth_exactly_when_analysis_scores(subset, summary, truth, predicted):
    assert predicted_failure_type(summary) == predicted
    suite = "lego-place" if truth in ("collapse",) else "lego-pick"
    trial = next(t for t in subset if t.failure.value == truth and t.suite == suite)
    m, _ = grade_outcome(trial, TrialOutcome(summary=summary))
    assert (predicted == truth) == bool(m["analysis"])


class _Stub:
    """Names fail_to_pick for everything: right on one type, wrong elsewhere."""

    name, strategy, model = "stub", None, None

    def run_trial(self, trial):
        return TrialOutcome(summary=_s(True, "fail_to_pick", ["Pick"]))


def test_run_suite_records_seed_range_and_prediction(subset, tmp_path, trials_root):
    s = run_suite("lego-pick", _Stub(), seeds=2, seed=0, out=tmp_path, structure_sets=["single"],
                  failures=[FailureType.FAIL_TO_PICK, FailureType.NONE], trials_root=trials_root)
    recs = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["failure_type"], r["seed"]) for r in recs) == [
        ("fail_to_pick", 0), ("fail_to_pick", 1), ("none", 0), ("none", 1)]
    assert {r["predicted_failure_type"] for r in recs} == {"fail_to_pick"}
    assert all(r["trial"].endswith(f"seed{r['seed']}") for r in recs)
    assert all(r["trial_generation_s"] > 0 for r in recs)
    assert s["seed"] == 0 and s["seeds"] == 2 and s["trial_seeds"] == [0, 1]
    assert s["structure_sets"] == ["single"]
    assert s["confusion"]["fail_to_pick"] == {"fail_to_pick": 2}
    assert s["confusion"]["none"] == {"fail_to_pick": 2}
    assert confusion_counts("lego-pick", recs) == s["confusion"]
    with pytest.raises(ValueError, match="not in lego-pick"):
        run_suite("lego-pick", _Stub(), seeds=1, out=tmp_path / "x", failures=["collapse"])


def _capture(monkeypatch) -> dict:
    seen: dict = {}

    def fake_run_suite(task, rec, **kw):
        seen.update(kw, task=task, rec=rec)
        raise FileExistsError("captured")  # the CLI turns it into a clean error exit

    monkeypatch.setattr(tkind, "run_suite", fake_run_suite)
    return seen


def test_cli_seed_and_episodes_reach_the_suite(monkeypatch, tmp_path):
    seen = _capture(monkeypatch)
    res = runner.invoke(app, ["run", "lego-place", "--seed", "5", "--episodes", "10",
                              "--out", str(tmp_path)])
    assert res.exit_code == 2 and "captured" in res.output
    assert seen["seed"] == 5 and seen["seeds"] == 10 and seen["task"] == "lego-place"
    runner.invoke(app, ["run", "lego-pick", "--out", str(tmp_path)])
    assert seen["seed"] == 0 and seen["seeds"] == 5  # the paper's 15 trials per type
    res = runner.invoke(app, ["run", "lego-pick", "--episodes", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "positive" in res.output


def test_cli_replan_rounds_and_image_size_reach_the_recoverer(monkeypatch, tmp_path, openai_server):
    seen = _capture(monkeypatch)
    base = ["run", "lego-pick", "--policy", "vlm", "--vlm", "openai:test-model", "--base-url",
            openai_server.url + "/v1", "--out", str(tmp_path)]
    runner.invoke(app, base + ["--replan-rounds", "0", "--image-max-side", "96"])
    assert seen["rec"].replan_rounds == 0
    assert seen["rec"].client.image_encoding.max_side == 96
    runner.invoke(app, base)
    assert seen["rec"].replan_rounds == 2
    res = runner.invoke(app, base + ["--replan-rounds", "-1"])
    assert res.exit_code == 2 and "replan" in res.output


def test_replan_rounds_zero_sends_no_replan_and_images_are_downscaled(subset, openai_server):
    t = next(x for x in subset if x.suite == "lego-place" and x.failure.value == "place_wrong_color")
    bad = json.dumps({"detected": True, "failure_type": "place_wrong_color", "reason": "r",
                      "plan": ["Place"]})  # not viable: the gripper is empty
    openai_server.default = lambda req: bad if req.json.get("response_format") else "It failed."
    for rounds, calls in ((0, 3), (2, 5)):  # question, summary, closed-set branch, replans
        start = len(openai_server.requests)
        model = ModelOptions(spec="openai:test-model", base_url=openai_server.url + "/v1",
                             image_max_side=128)
        rec = tcli.make_recoverer("vlm", "original", model, replan_rounds=rounds)
        out = rec.run_trial(t)
        assert len(openai_server.requests) - start == calls
        assert len(out.replans) == rounds
    first = openai_server.bodies[0]["messages"][1]["content"]
    url = next(p["image_url"]["url"] for p in first if p.get("type") == "image_url")
    im = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert max(im.size) == 128


def test_cli_image_max_side_reaches_motion_policies(monkeypatch, tmp_path):
    import recovlm.policies.factory as pf

    seen: dict = {}

    def fake_make_policy(policy_id, **kw):
        seen.update(kw)
        raise ValueError("captured")

    monkeypatch.setattr(pf, "make_policy", fake_make_policy)
    res = runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--vlm", "openai:m",
                              "--image-max-side", "320", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "captured" in res.output
    assert seen["model"].image_max_side == 320


def test_timeout_reaches_the_task_level_client():
    from recovlm.tasklevel.cli import make_recoverer

    model = ModelOptions(spec="openai:test-model", base_url="http://127.0.0.1:9/v1", timeout=7.5)
    rec = make_recoverer("vlm", "decomposed", model)
    assert rec.client.timeout == 7.5
    with pytest.raises(ValueError, match="--timeout must be a positive"):
        ModelOptions.build(spec="openai:test-model", timeout=0)


def test_cli_judge_repeats_sampling_reach_the_suite(monkeypatch, tmp_path, openai_server):
    """Defaults: one sample per trial at the release's sampling, judged by the model under
    test (the rule judge for the reference); bad values get one line."""
    seen = _capture(monkeypatch)
    base = ["run", "lego-pick", "--policy", "vlm", "--vlm", "openai:test-model", "--base-url",
            openai_server.url + "/v1", "--out", str(tmp_path)]
    runner.invoke(app, base)
    assert seen["repeats"] == 1 and seen["judge"].name == "openai:test-model"
    assert seen["rec"].sampling == "release"
    assert seen["rec"].params == {"temperature": None, "max_tokens": 512}
    runner.invoke(app, base + ["--repeats", "3", "--judge", "rule", "--sampling", "greedy"])
    assert seen["repeats"] == 3 and seen["judge"].name == "rule"
    assert seen["rec"].params == {"temperature": 0.0}
    runner.invoke(app, ["run", "lego-place", "--out", str(tmp_path)])
    assert seen["judge"].name == "rule" and seen["rec"].name == "reference"
    for args, msg in ((base + ["--repeats", "0"], "--repeats"),
                      (base + ["--sampling", "hot"], "--sampling"),
                      (base + ["--judge", "nope:x"], "--judge"),
                      (["run", "lego-pick", "--sampling", "greedy", "--out", str(tmp_path)],
                       "--sampling applies to --policy vlm"),
                      (["run", "target-reach", "--repeats", "2", "--out", str(tmp_path)],
                       "task-level suites")):
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and msg in res.output, res.output


def test_reference_repeats_resume_by_trial_and_repeat(tmp_path, trials_root):
    """Samples are identified by (trial, repeat): a resumed run keeps what is there and
    adds only the missing repeats; the reference's repeats are identical."""
    from recovlm.tasklevel.cli import make_recoverer

    kw = dict(seeds=1, structure_sets=["single"], failures=["pick_multiple"],
              trials_root=trials_root, out=tmp_path)
    s1 = run_suite("lego-pick", make_recoverer("reference"), repeats=1, **kw)
    s3 = run_suite("lego-pick", make_recoverer("reference"), repeats=3, resume=True, **kw)
    recs = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["trial"].split("/")[2], r["repeat"]) for r in recs) == [
        ("pick_multiple", 0), ("pick_multiple", 1), ("pick_multiple", 2)]
    assert s1["episodes"] == 1 and s3["episodes"] == 3 and s3["repeats"] == 3
    assert s3["per_repeat"]["analysis"] == {"rates": [1.0, 1.0, 1.0], "mean": 1.0, "sd": 0.0,
                                            "min": 1.0, "max": 1.0}
    row = next(r for r in s3["per_failure_type"] if r["failure_type"] == "pick_multiple")
    assert row["n"] == 3 and row["per_repeat"]["planning"] == [1, 1, 1]
    assert s3["mode"]["judge"] == "rule" and s3["mode"]["closed_set"] == "detection"
    with pytest.raises(ValueError, match="repeats"):
        run_suite("lego-pick", make_recoverer("reference"), repeats=0, **kw)


def test_the_papers_table_iii_has_one_copy_covering_every_failure_type():
    from recovlm.skills.failures import FAILURE_IDS
    from recovlm.tasklevel.suite import paper_table3

    table = paper_table3()
    assert sorted(table) == sorted(FAILURE_IDS)
    assert table["fail_to_pick"] == (15, 15, 8) and table["collapse"] == (15, 15, 15)
    assert sum(d for d, _, _ in table.values()) == 116  # the paper's total D of 120
