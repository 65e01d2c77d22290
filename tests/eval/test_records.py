"""The two record layouts (EpisodeRecord, TrialRecord): checked when written and when read,
a newer schema refused with a clear line, older records still read."""

from __future__ import annotations

import json

import pytest

from recovlm.eval.records import (RECORD_SCHEMA, EpisodeLogError, EpisodeRecord, TrialRecord,
                                  append_episode, check_record, is_trial, read_episodes,
                                  record_key)

EPISODE = {"episode": 3, "seed": 11, "task": "target-reach", "metrics": {"coverage": 0.5},
           "steps": [{"step": 1, "action": "up"}]}
TRIAL = {"trial": "lego-pick/single/fail_to_pick/seed0", "repeat": 1, "task": "lego-pick",
         "metrics": {"detection": 1.0}, "turns": [{"index": 0, "text": "q", "answer": "a"}],
         "predicted_failure_type": "fail_to_pick"}


def test_each_layout_is_recognised_one_way_and_keeps_every_field():
    ep, tr = check_record(EPISODE), check_record(TRIAL)
    assert isinstance(ep, EpisodeRecord) and isinstance(tr, TrialRecord)
    assert ep.model_dump()["task"] == "target-reach"  # fields not named are kept
    assert tr.model_dump()["predicted_failure_type"] == "fail_to_pick"
    assert (is_trial(EPISODE), is_trial(TRIAL)) == (False, True)
    assert record_key(EPISODE) == 3 and record_key(TRIAL) == (TRIAL["trial"], 1)


@pytest.mark.parametrize("bad, says", [
    ({"episode": -1, "metrics": {}}, "episode"),
    ({"episode": True, "metrics": {}}, "episode"),
    ({"episode": 0}, "metrics"),
    ({"trial": 7, "metrics": {}}, "trial"),
    ({"hello": "world"}, "not an episode record"),
    ([1, 2], "JSON object"),
])
def test_a_malformed_record_is_refused_with_its_field(bad, says):
    with pytest.raises(ValueError, match=says):
        check_record(bad)


def test_the_writer_refuses_a_malformed_record_and_writes_nothing(tmp_path):
    log = tmp_path / "episodes.jsonl"
    append_episode(log, EPISODE)
    with pytest.raises(ValueError, match="metrics"):
        append_episode(log, {"episode": 4, "seed": 1})
    assert [r["episode"] for r in read_episodes(log)] == [3]
    assert read_episodes(log)[0]["record_schema"] == RECORD_SCHEMA


def test_older_records_read_and_newer_ones_are_one_clear_error(tmp_path):
    log = tmp_path / "episodes.jsonl"
    log.write_text(json.dumps(EPISODE) + "\n" + json.dumps({**TRIAL, "steps": []}) + "\n")
    assert [record_key(r) for r in read_episodes(log)] == [3, (TRIAL["trial"], 1)]
    log.write_text(json.dumps({**EPISODE, "record_schema": RECORD_SCHEMA + 1}) + "\n")
    with pytest.raises(EpisodeLogError, match="line 1.*newer recovlm"):
        read_episodes(log)


def test_a_suite_trial_is_written_as_a_trial_record_with_its_turns_once(tmp_path):
    from recovlm.tasklevel.reference_recoverer import ReferencePolicy
    from recovlm.tasklevel.kind import run_suite

    run_suite("lego-pick", ReferencePolicy(), seeds=1, out=tmp_path,
              structure_sets=["single"], failures=["fail_to_pick"])
    (rec,) = read_episodes(tmp_path / "episodes.jsonl")
    assert isinstance(check_record(rec), TrialRecord)
    assert "steps" not in rec and isinstance(rec["turns"], list)
