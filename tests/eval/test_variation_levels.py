"""Variation levels through the harness: ``recovlm run --variation``, ``variation:`` in sweep
configs, the level in every table row and summary, and the Lego suites' varied trials."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.bench import BenchOptions, run_bench
from recovlm.eval.config import ConfigError, load_plan
from recovlm.eval.tables import load_cells, table_one, table_three

runner = CliRunner()


def test_run_with_a_level_logs_it_and_refuses_to_resume_at_another(tmp_path):
    out = tmp_path / "run"
    args = ["run", "target-reach", "--episodes", "2", "--seed", "3", "--no-frames", "--out", str(out)]
    result = runner.invoke(app, [*args, "--variation", "mild"])
    assert result.exit_code == 0, result.output
    assert "variation=mild" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["variation"] == "mild"
    eps = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert all(ep["variation"] == "mild" and ep["scenario"]["variation"]["level"] == "mild"
               for ep in eps)
    assert eps[0]["scenario"]["variation"]["distractors"]
    # the same folder at another level is another run
    again = runner.invoke(app, [*args, "--variation", "clean", "--resume"])
    assert again.exit_code != 0 and "variation" in again.output


def test_run_refuses_an_unknown_level_in_one_line(tmp_path):
    result = runner.invoke(app, ["run", "rotation", "--variation", "foggy", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "--variation: unknown variation level 'foggy'; choose one of clean, mild, hard" \
        in " ".join(result.output.split())


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(text)
    return p


def test_config_variation_makes_one_cell_per_level_and_clean_keeps_its_folder_name(tmp_path):
    plan = load_plan(_write(tmp_path, """
episodes: 1
groups:
  - tasks: [target-reach]
    policies: [reference]
    variation: [clean, hard]
  - tasks: [rotation]
    variation: mild
"""))
    keys = sorted(c.key for c in plan.cells)
    assert keys == ["rotation__reference__-__-__mild", "target-reach__reference__-__-",
                    "target-reach__reference__-__-__hard"]
    default = load_plan(_write(tmp_path, "variation: hard\ngroups:\n  - tasks: [grasp-1d]\n"))
    assert [c.variation for c in default.cells] == ["hard"]
    with pytest.raises(ConfigError, match=r"groups\[0\]\.variation"):
        load_plan(_write(tmp_path, "groups:\n  - tasks: [grasp-1d]\n    variation: [foggy]\n"))


def test_bench_runs_each_level_and_every_table_row_names_it(tmp_path):
    plan = load_plan(_write(tmp_path, """
episodes: 1
seed: 4
save_frames: false
groups:
  - tasks: [target-reach]
    policies: [reference]
    variation: [clean, hard]
"""))
    run_bench(plan, tmp_path / "out", BenchOptions())
    hard = json.loads((tmp_path / "out" / "target-reach__reference__-__-__hard" / "summary.json")
                      .read_text())
    clean = json.loads((tmp_path / "out" / "target-reach__reference__-__-" / "summary.json")
                       .read_text())
    assert (hard["variation"], clean["variation"]) == ("hard", "clean")
    t1 = table_one(load_cells(tmp_path / "out"))
    col = t1.header.index("variation")
    levels = {r[0]: r[col] for r in t1.rows}
    assert levels["reference"] == "clean" and levels["reference [hard]"] == "hard"
    assert all(r[col] for r in t1.rows)
    assert "| variation |" in (tmp_path / "out" / "table_I.md").read_text()


def test_lego_success_trials_under_mild_are_not_the_reference_photo(tmp_path):
    from recovlm.tasklevel.trials import generate_trial

    clean = generate_trial("lego-pick", "single", "none", 0, root=tmp_path)
    mild = generate_trial("lego-pick", "single", "none", 0, root=tmp_path, variation="mild")
    assert mild.variation == "mild" and "variation-mild" in mild.folder
    assert mild.scene["variation"]["observation_reshoot"]["cameras"]

    def pixels(t):
        return [np.asarray(Image.open(p)) for p in t.image_paths()]

    ref, obs = pixels(clean)
    assert np.array_equal(ref, obs)  # clean: the paper's protocol, one world, one photo
    ref, obs = pixels(mild)
    assert (ref != obs).any(axis=-1).mean() > 0.05
    # the ground truth is the same world: only the photos differ
    assert mild.state == clean.state and mild.reference == clean.reference


@pytest.mark.parametrize("suite,structure_set,failure", [("lego-pick", "staircase", "none"),
                                                         ("lego-place", "stack", "collapse")])
def test_varied_lego_trials_hold_an_object_of_the_target_colour(tmp_path, suite, structure_set,
                                                                 failure):
    """A varied trial adds one non-brick object (``mild``; two at ``hard``) painted the target
    brick's colour, in both photos at one place, in view and clear of every brick; clean
    trials get none."""
    from recovlm.sim.variation import DISTRACTOR_GROUP
    from recovlm.tasklevel.scenes import PALETTE
    from recovlm.tasklevel.trials import _world, generate_trial

    clean = generate_trial(suite, structure_set, failure, 3, root=tmp_path)
    assert "distractors" not in clean.scene.get("variation", {})
    for level, count in (("mild", 1), ("hard", 2)):
        t = generate_trial(suite, structure_set, failure, 3, root=tmp_path, variation=level)
        placed = t.scene["variation"]["distractors"]
        assert len(placed) == count, placed
        assert all(d["shares"] == "colour of the target brick" for d in placed)
        assert all(d["name"].startswith(t.phase) for d in placed)  # this view's own
        lw = _world(level)  # as generation left it: the observation's scene
        m = lw.world.model
        cam = t.camera
        ids = [m.geom(f"distractor_{d['name']}").id for d in placed]
        for d, gid in zip(placed, ids):  # painted the trial's target colour, drawn
            assert np.allclose(m.geom_rgba[gid], PALETTE[t.target_color])
            assert m.geom_group[gid] == DISTRACTOR_GROUP
        seg = lw.world.render_geom_ids(cam)
        assert all((seg == gid).sum() > 20 for gid in ids)  # in the picture
        bricks = [g for gs in lw.brick_geoms for g in gs]
        seen = np.isin(seg, bricks).sum()
        saved = m.geom_group[ids].copy()
        m.geom_group[ids] = 3
        try:  # and hiding nothing: every brick pixel is there without them too
            assert np.isin(lw.world.render_geom_ids(cam), bricks).sum() == seen
        finally:
            m.geom_group[ids] = saved


def test_suite_records_and_tables_carry_the_level(tmp_path):
    from recovlm.tasklevel.reference_recoverer import ReferencePolicy
    from recovlm.tasklevel.kind import run_suite

    out = tmp_path / "lego-pick__reference__-__-__mild"
    s = run_suite("lego-pick", ReferencePolicy(), seeds=1, out=out, structure_sets=["single"],
                  failures=["fail_to_pick", "none"], variation="mild", trials_root=tmp_path / "t")
    assert s["variation"] == "mild"
    recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert {r["variation"] for r in recs} == {"mild"}
    t3 = table_three(load_cells(tmp_path))
    col = t3.header.index("variation")
    assert {r[col] for r in t3.rows if "reference" in r[2]} == {"mild"}
    with pytest.raises(ValueError, match="unknown variation level"):
        run_suite("lego-pick", ReferencePolicy(), seeds=1, out=tmp_path / "x", variation="dusk")
