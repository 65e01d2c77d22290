"""Identity is content (issue 26, point 1): a strategy is its parts, not its name, and part
values have their types (a quoted "false" does not turn a part on)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.records import read_episodes
from recovlm.prompting.strategy import get_strategy

runner = CliRunner()
LITERAL = ["run", "target-reach", "--policy", "vlm", "--vlm", "literal:", "--episodes", "1",
           "--no-frames"]


def _strategy_file(tmp_path, name: str, parts: str) -> str:
    path = tmp_path / f"{name}-{abs(hash(parts))}.yaml"
    path.write_text(f"recovlm_strategy: 1\nname: {name}\nparts: {parts}\n")
    return str(path)


def test_a_strategy_file_named_like_a_preset_is_not_resumed_as_it(tmp_path):
    out = tmp_path / "run"
    first = runner.invoke(app, [*LITERAL, "--strategy", "full", "--out", str(out)])
    assert first.exit_code == 0, first.output
    impostor = _strategy_file(tmp_path, "full", "{base: relative, visual_elements: false}")
    result = runner.invoke(app, [*LITERAL[:-3], "--episodes", "2", "--no-frames",
                                 "--strategy", impostor, "--resume", "--out", str(out)])
    assert result.exit_code != 0 and "Traceback" not in result.output
    (line,) = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert "strategy_parts" in line
    assert len(read_episodes(out / "episodes.jsonl")) == 1
    # the same parts under another file name and name are the same run
    same = json.loads((out / "run.json").read_text())["identity"]["strategy_parts"]
    twin = _strategy_file(tmp_path, "full", json.dumps({"base": "full"}))
    again = runner.invoke(app, [*LITERAL[:-3], "--episodes", "2", "--no-frames",
                                "--strategy", twin, "--resume", "--out", str(out)])
    assert again.exit_code == 0, again.output
    assert get_strategy(twin).parts() == same
    assert len(read_episodes(out / "episodes.jsonl")) == 2


@pytest.mark.parametrize("parts", ['{visual_elements: "false"}', "{decompose_axes: 1}",
                                   "{view_labels: yes please}"])
def test_a_part_that_is_not_true_or_false_is_refused(tmp_path, parts):
    path = _strategy_file(tmp_path, "mine", parts)
    with pytest.raises(ValueError, match="must be true or false"):
        get_strategy(path)


def test_a_spec_string_part_must_say_true_or_false():
    assert get_strategy("full+view_labels=off").view_labels is False
    assert get_strategy("relative+decompose_axes=yes").decompose_axes is True
    with pytest.raises(ValueError, match="must be true or false, not 'maybe'"):
        get_strategy("full+view_labels=maybe")
