"""Hostile case folders: a decompression-bomb image and a case with thousands of turns are
each recorded as that case's failure, before any model call, and the run goes on."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

from PIL import Image
from typer.testing import CliRunner

from recovlm.cases import run_cases
from recovlm.cases.format import MAX_IMAGE_PIXELS, MAX_TURNS, image_problem
from recovlm.cli import app
from recovlm.vlm.base import Usage, VLMResponse

runner = CliRunner()


def _png_bomb(path: Path, side: int = 60_000) -> None:
    """A valid PNG header for a side x side grey image, in a few hundred bytes."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(b"\x00" * (side + 1) * 4)) + chunk(b"IEND", b""))


def _case(root: Path, name: str, turns: int = 3, image=None) -> Path:
    d = root / name
    d.mkdir(parents=True)
    for img in ("ref.jpg", "obs.jpg"):
        Image.new("RGB", (64, 48), (200, 30, 30)).save(d / img)
    if image is not None:
        image(d / "obs.jpg")
    query = [["This is the correct result.", ["ref.jpg"]], ["This happened.", ["obs.jpg"]]]
    query += [[f"Question {i}?", None] for i in range(turns - 2)]
    (d / "query.json").write_text(json.dumps({"system_msg": "s", "query": query}))
    return d


class Client:
    name = "scripted:limits"

    def __init__(self):
        self.calls = 0

    def complete(self, messages, schema=None, **params):
        self.calls += 1
        text = json.dumps({"detected": True, "failure_type": "fail_to_pick", "reason": "r",
                           "plan": ["Pick"]}) if schema is not None else "ok"
        parsed = schema.model_validate_json(text) if schema is not None else None
        return VLMResponse(text=text, parsed=parsed, usage=Usage(1, 1), model="scripted")


def test_decompression_bomb_is_that_case_failure_and_the_run_goes_on(tmp_path):
    for side in (9_000, 60_000):  # 81 M pixels: our bound; 3.6 G: PIL's own bound too
        bomb = tmp_path / f"bomb{side}.png"
        _png_bomb(bomb, side)
        assert bomb.stat().st_size < 2000
        assert f"more than the {MAX_IMAGE_PIXELS:,} pixels" in image_problem(bomb)
    root = tmp_path / "in"
    _case(root, "pick_fail1_case1", image=lambda p: _png_bomb(p, 9_000))
    _case(root, "pick_fail1_case2")
    client = Client()
    report = run_cases([root], client, tmp_path / "out", closed_set=True)
    by = {r.case: r for r in report.records}
    assert f"more than the {MAX_IMAGE_PIXELS:,} pixels" in by["pick_fail1_case1"].error
    assert by["pick_fail1_case2"].grade is not None
    # only the good case was sent: 3 turns, the summary, the closed-set branch, the judge
    assert client.calls == 3 + 3
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["errors"] == 1 and summary["metrics"]["detection"]["n"] == 1


def test_turns_per_case_are_bounded_and_configurable(tmp_path):
    root = tmp_path / "in"
    _case(root, "pick_fail1_case1", turns=3000)
    _case(root, "pick_fail1_case2")
    client = Client()
    report = run_cases([root], client, tmp_path / "out", closed_set=True)
    by = {r.case: r for r in report.records}
    assert f"more than the {MAX_TURNS}" in by["pick_fail1_case1"].error
    assert "--max-turns" in by["pick_fail1_case1"].error
    assert client.calls == 6  # 3 turns, the summary, the closed-set branch, the judge
    result = runner.invoke(app, ["cases", "--closed-set", str(root / "pick_fail1_case1"), "--vlm", "openai:x",
                                 "--base-url", "http://127.0.0.1:9/v1", "--max-turns", "0",
                                 "--out", str(tmp_path / "o")], env={"OPENAI_API_KEY": "sk-x"})
    assert result.exit_code == 2 and "--max-turns must be at least 1" in result.output
    _case(tmp_path / "long", "pick_fail1_case3", turns=80)
    more = run_cases([tmp_path / "long"], Client(), tmp_path / "o2", max_turns=100, grade=False, closed_set=True)
    assert more.records[0].error is None and len(more.records[0].turns) == 80


# ----------------------------------------------------------------- issue 26, point 8
def _scored(report) -> list:
    return [r for r in report.records if r.error is None]


def test_a_lone_surrogate_escape_is_that_case_failure_only(tmp_path):
    root = tmp_path / "cases"
    _case(root, "pick_fail1_case1")
    bad = _case(root, "pick_fail2_case1")
    text = (bad / "query.json").read_text().replace("This happened.", "This \\ud800 happened.")
    (bad / "query.json").write_text(text)
    report = run_cases(root, Client(), tmp_path / "out", closed_set=True)
    errors = {r.case: r.error for r in report.records if r.error}
    assert list(errors) == ["pick_fail2_case1"] and "lone surrogate" in errors["pick_fail2_case1"]
    assert [r.case for r in _scored(report)] == ["pick_fail1_case1"]
    json.loads((tmp_path / "out" / "summary.json").read_text())  # written, readable


def test_a_folder_name_that_is_not_utf8_is_that_case_failure_only(tmp_path):
    import os

    root = tmp_path / "cases"
    _case(root, "pick_fail1_case1")
    raw = os.fsencode(str(root)) + b"/pick_fail3_case\xff"
    os.mkdir(raw)
    good = root / "pick_fail1_case1"
    for f in ("ref.jpg", "obs.jpg", "query.json"):
        with open(os.fsencode(str(good / f)), "rb") as src, open(raw + b"/" + f.encode(), "wb") as dst:
            dst.write(src.read())
    report = run_cases(root, Client(), tmp_path / "out", closed_set=True)
    assert len(report.records) == 2
    bad = [r for r in report.records if r.error]
    assert len(bad) == 1 and "not UTF-8" in bad[0].error and "\ufffd" in bad[0].case
    assert len(_scored(report)) == 1
    assert (tmp_path / "out" / "cases.jsonl").read_text(encoding="utf-8").count("\n") == 2


def test_images_per_turn_and_per_case_are_bounded(tmp_path):
    from recovlm.cases.format import MAX_CASE_IMAGES, MAX_TURN_IMAGES

    root = tmp_path / "cases"
    flood = _case(root, "pick_fail1_case1")
    q = json.loads((flood / "query.json").read_text())
    q["query"][1][1] = ["obs.jpg"] * 2000
    (flood / "query.json").write_text(json.dumps(q))
    many = _case(root, "pick_fail2_case1", turns=12)
    q = json.loads((many / "query.json").read_text())
    for turn in q["query"][2:]:
        turn[1] = ["obs.jpg"] * MAX_TURN_IMAGES  # within a turn's cap, past the case's
    (many / "query.json").write_text(json.dumps(q))
    client = Client()
    report = run_cases(root, client, tmp_path / "out", closed_set=True)
    errors = {r.case: r.error for r in report.records}
    assert f"names 2000 images, more than the {MAX_TURN_IMAGES}" in errors["pick_fail1_case1"]
    assert f"more than the {MAX_CASE_IMAGES} a case may send" in errors["pick_fail2_case1"]
    assert client.calls == 0  # refused before any request


def test_cases_resume_with_another_model_is_refused(tmp_path):
    root = tmp_path / "cases"
    _case(root, "pick_fail1_case1")
    out = tmp_path / "out"
    run_cases(root, Client(), out, closed_set=True)

    class Other(Client):
        name = "scripted:other"

    from recovlm.eval.outdir import OutputDirError
    import pytest

    with pytest.raises(OutputDirError, match="another run .*client"):
        run_cases(root, Other(), out, resume=True, closed_set=True)
    (out / "run.json").unlink()
    with pytest.raises(OutputDirError, match="no readable run.json"):
        run_cases(root, Client(), out, resume=True, closed_set=True)
