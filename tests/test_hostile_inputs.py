"""Bad input is one clear line (issue 26): YAML nested hundreds of levels deep in every kind of
file recovlm reads, a config whose jobs would not fit in memory, and a Ray address nothing
answers at."""

from __future__ import annotations

import time

import pytest
from typer.testing import CliRunner

from recovlm import plainyaml
from recovlm.cli import app

runner = CliRunner()
DEEP = "a: " + "[" * 400 + "]" * 400 + "\n"


def _one_error(result) -> str:
    assert result.exit_code != 0 and "Traceback" not in result.output, result.output
    lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, result.output
    return lines[0]


def test_deep_yaml_is_refused_by_the_reader():
    with pytest.raises(plainyaml.YAMLNestingError, match="nested more than 64 levels"):
        plainyaml.load(DEEP)
    assert plainyaml.load("a: " + "[" * 10 + "1" + "]" * 10)["a"]  # shallow nesting reads


@pytest.mark.parametrize("kind", ["config", "spec", "strategy", "space", "kinova"])
def test_deep_yaml_in_every_file_kind_is_one_line(tmp_path, kind):
    path = tmp_path / f"{kind}.yaml"
    if kind == "strategy":
        path.write_text("recovlm_strategy: 1\nname: x\nparts: " + "[" * 400 + "]" * 400 + "\n")
    else:
        path.write_text(DEEP)
    args = {"config": ["bench", str(path), "--out", str(tmp_path / "o"), "--dry-run"],
            "spec": ["run", str(path), "--robot", "http://127.0.0.1:1", "--out",
                     str(tmp_path / "o")],
            "strategy": ["prompts", "target-reach", "--strategy", str(path), "--out",
                         str(tmp_path / "o")],
            "space": ["optimize", "target-reach", "--vlm", "literal-limited:", "--space",
                      str(path), "--out", str(tmp_path / "o"), "--dry-run"],
            "kinova": ["robot-server", "--kinova", str(path)]}[kind]
    assert "nested more than 64 levels" in _one_error(runner.invoke(app, args))


def test_a_config_of_a_billion_jobs_is_refused_before_building_them(tmp_path):
    cfg = tmp_path / "big.yaml"
    seeds = ", ".join(str(i) for i in range(10_000))
    cfg.write_text(f"episodes: 100000\ngroups:\n  - tasks: [target-reach]\n"
                   f"    policies: [reference]\n    seeds: [{seeds}]\n")
    t0 = time.monotonic()
    line = _one_error(runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "o"),
                                          "--dry-run"]))
    assert "1,000,000,000 episodes in all" in line and time.monotonic() - t0 < 30


def test_a_ray_address_nothing_answers_at_fails_fast():
    pytest.importorskip("ray")
    from recovlm.eval.executors.ray import RayUnavailableError, _check_reachable

    t0 = time.monotonic()
    with pytest.raises(RayUnavailableError, match="nothing answers there"):
        _check_reachable("127.0.0.1:1", timeout_s=1.0)
    with pytest.raises(RayUnavailableError, match="nothing answers there"):
        _check_reachable("ray://127.0.0.1:1", timeout_s=0.5)
    assert time.monotonic() - t0 < 10
    _check_reachable("auto")  # Ray's own lookup: not probed
