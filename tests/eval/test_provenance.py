"""run.json records what a run's episodes depend on, and a resume on a setup that would give
other episodes is refused in one line unless the user accepts it (issue 24)."""

from __future__ import annotations

import json
from pathlib import Path

import recovlm  # noqa: F401  (GL backend before mujoco)
import mujoco  # noqa: E402 - after recovlm, which chooses the GL backend first
import numpy
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval import provenance
from recovlm.eval.records import read_episodes

runner = CliRunner()
REF = ["run", "target-reach", "--episodes", "1", "--no-frames"]


def _run(out: Path, *extra: str):
    return runner.invoke(app, [*REF, "--out", str(out), *extra])


def _edit_provenance(out: Path, **changes) -> None:
    path = out / "run.json"
    stored = json.loads(path.read_text())
    for dotted, value in changes.items():
        node = stored["provenance"]
        *parents, leaf = dotted.split("__")
        for key in parents:
            node = node[key]
        node[leaf] = value
    path.write_text(json.dumps(stored))


def test_run_json_records_what_episodes_depend_on(tmp_path):
    out = tmp_path / "run"
    assert _run(out).exit_code == 0
    prov = json.loads((out / "run.json").read_text())["provenance"]
    assert prov["mujoco"] == mujoco.__version__
    assert prov["numpy"]["version"] == numpy.__version__
    assert prov["recovlm"]["version"]
    assert prov["libc"] and prov["machine"]
    assert set(prov["cpu"]) >= {"model", "fma", "avx2", "avx512f"}
    assert prov["blas"]["name"] and "coretype" in prov["blas"]
    gl = prov["gl"]
    assert gl["backend"] in ("egl", "osmesa", "glfw")
    assert gl["renderer"] and gl["vendor"] and gl["version"]  # a real context answered
    assert "OPENAI_API_KEY" not in json.dumps(prov)


def test_a_resume_on_a_setup_that_changes_episodes_is_refused_in_one_line(tmp_path):
    out = tmp_path / "run"
    assert _run(out).exit_code == 0
    _edit_provenance(out, mujoco="3.1.0", gl__renderer="softpipe")
    result = _run(out, "--episodes", "2", "--resume")
    assert result.exit_code != 0
    lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert "mujoco: '3.1.0' there" in lines[0] and "gl.renderer: 'softpipe' there" in lines[0]
    assert "--accept-provenance" in lines[0]
    assert len(read_episodes(out / "episodes.jsonl")) == 1  # nothing added

    accepted = _run(out, "--episodes", "2", "--resume", "--accept-provenance")
    assert accepted.exit_code == 0, accepted.output
    assert len(read_episodes(out / "episodes.jsonl")) == 2
    stored = json.loads((out / "run.json").read_text())
    assert stored["provenance"]["mujoco"] == "3.1.0"  # the first part's setup is kept
    (resumed,) = stored["provenance_resumed"]
    assert resumed["provenance"]["mujoco"] == mujoco.__version__
    assert any(c.startswith("mujoco:") for c in resumed["episode_changes"])


def test_a_resume_under_another_blas_kernel_is_accepted_and_recorded(tmp_path):
    # the kernel does not change episodes (tests/eval/test_same_episodes_anywhere.py)
    out = tmp_path / "run"
    assert _run(out).exit_code == 0
    _edit_provenance(out, blas__coretype="AnotherKernel")  # not this machine's, whatever it is
    result = _run(out, "--episodes", "2", "--resume")
    assert result.exit_code == 0, result.output
    stored = json.loads((out / "run.json").read_text())
    (resumed,) = stored["provenance_resumed"]
    assert resumed["episode_changes"] == []
    assert resumed["provenance"]["blas"]["coretype"] != "AnotherKernel"
    # the same setup again adds no entry
    assert _run(out, "--episodes", "2", "--resume").exit_code == 0
    assert len(json.loads((out / "run.json").read_text())["provenance_resumed"]) == 1


def test_a_folder_from_before_provenance_resumes_and_starts_recording_it(tmp_path):
    out = tmp_path / "run"
    assert _run(out).exit_code == 0
    stored = json.loads((out / "run.json").read_text())
    del stored["provenance"]
    (out / "run.json").write_text(json.dumps(stored))
    assert _run(out, "--episodes", "2", "--resume").exit_code == 0
    assert json.loads((out / "run.json").read_text())["provenance"] == provenance.collect()


def test_episode_changes_names_only_the_fields_that_change_episodes():
    here = provenance.collect()
    other = json.loads(json.dumps(here))
    other["blas"]["coretype"] = "Sandybridge"
    other["numpy"]["cpu_features"] = "SSE SSE2"
    other["python"] = "3.12.0"
    assert provenance.episode_changes(here, other) == []
    other["cpu"]["fma"] = not here["cpu"]["fma"]
    other["opencv"] = "0.0"
    changes = provenance.episode_changes(here, other)
    assert [c.split(":")[0] for c in changes] == ["opencv", "cpu.fma"]
