"""``recovlm bench`` overrides of a config (--episodes, --seed, --seeds, --strategies, --models,
--variation), each checked like the config's own fields, and what it prints: one line per cell
by default, the full tables with --verbose, only where the results are with --quiet."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.config import ConfigError, load_plan

runner = CliRunner()

CFG = """
name: ov
episodes: 3
seed: 0
save_frames: false
groups:
  - tasks: [target-reach]
    policies: [reference]
  - tasks: [grasp-1d]
    policies: [vlm]
    strategies: [full]
    models: ["literal:"]
  - tasks: [lego-pick]
    policies: [reference]
    options: {structure_sets: [single]}
"""


@pytest.fixture
def cfg(tmp_path):
    path = tmp_path / "ov.yaml"
    path.write_text(CFG)
    return path


def test_overrides_apply_to_every_group_they_fit(cfg):
    plan = load_plan(cfg, overrides={"episodes": 2, "seeds": [5, 6], "variation": ["mild"],
                                     "strategies": ["decomposed", "relative"],
                                     "models": ["literal:", "literal-limited:"]})
    cells = plan.cells
    assert {c.episodes for c in cells} == {2} and {c.seed for c in cells} == {5, 6}
    assert {c.variation for c in cells} == {"mild"}
    vlm = [c for c in cells if c.policy == "vlm"]
    assert {c.strategy for c in vlm} == {"decomposed", "relative"}
    assert {c.model for c in vlm} == {"literal:", "literal-limited:"}
    assert len(vlm) == 2 * 2 * 2  # strategies x models x seeds
    assert all(c.strategy is None and c.model is None for c in cells if c.policy == "reference")
    one = load_plan(cfg, overrides={"seed": 7})
    assert {c.seed for c in one.cells} == {7}


@pytest.mark.parametrize("overrides,message", [
    ({"episodes": 0}, "--episodes: Input should be greater than 0"),
    ({"variation": ["wild"]}, "--variation: Input should be 'clean', 'mild' or 'hard'"),
    ({"seed": 1, "seeds": [2]}, "--seed and --seeds both given"),
    ({"seeds": [-1]}, "--seeds: Input should be greater than or equal to 0"),
    ({"strategies": ["nonsense"]}, "unknown strategy 'nonsense'"),
    ({"models": ["nope"]}, "invalid VLM spec 'nope'"),
])
def test_a_bad_override_is_one_line(cfg, overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_plan(cfg, overrides=overrides)
    flags = {"episodes": "--episodes", "variation": "--variation", "strategies": "--strategies",
             "models": "--models"}
    args = [a for k, v in overrides.items() if k in flags
            for a in (flags[k], ",".join(map(str, v)) if isinstance(v, list) else str(v))]
    if args:
        res = runner.invoke(app, ["bench", str(cfg), "--dry-run", *args])
        assert res.exit_code == 2 and "error:" in res.output and "Traceback" not in res.output


def test_bench_prints_a_line_per_cell_the_tables_with_verbose_and_little_when_quiet(cfg, tmp_path):
    base = ["bench", str(cfg), "--tasks", "target-reach", "--episodes", "1", "--no-frames"]
    res = runner.invoke(app, base + ["--out", str(tmp_path / "a")], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "target-reach__reference__-__-: coverage " in res.output and "(n=1)" in res.output
    assert "### Table" not in res.output  # the tables are in the files
    assert (tmp_path / "a" / "tables.md").read_text().count("|") > 10
    res = runner.invoke(app, base + ["--out", str(tmp_path / "b"), "--verbose"],
                        env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "### Table II" in res.output
    res = runner.invoke(app, base + ["--out", str(tmp_path / "c"), "--quiet"],
                        env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "target-reach__reference__-__-:" not in res.output
    assert "results in" in res.output
    assert runner.invoke(app, base + ["--quiet", "--verbose"]).exit_code == 2
