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
    report = run_cases([root], client, tmp_path / "out")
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
    report = run_cases([root], client, tmp_path / "out")
    by = {r.case: r for r in report.records}
    assert f"more than the {MAX_TURNS}" in by["pick_fail1_case1"].error
    assert "--max-turns" in by["pick_fail1_case1"].error
    assert client.calls == 6  # 3 turns, the summary, the closed-set branch, the judge
    result = runner.invoke(app, ["cases", str(root / "pick_fail1_case1"), "--vlm", "openai:x",
                                 "--base-url", "http://127.0.0.1:9/v1", "--max-turns", "0",
                                 "--out", str(tmp_path / "o")], env={"OPENAI_API_KEY": "sk-x"})
    assert result.exit_code == 2 and "--max-turns must be at least 1" in result.output
    _case(tmp_path / "long", "pick_fail1_case3", turns=80)
    more = run_cases([tmp_path / "long"], Client(), tmp_path / "o2", max_turns=100, grade=False)
    assert more.records[0].error is None and len(more.records[0].turns) == 80
