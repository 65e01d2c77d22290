"""Only a real answer becomes a result: run identity on resume, one writer per folder, corrupt
caches, sweep configs that would drop or explode cells, and inputs that must be refused with
one line (no traceback). Each test here failed before the fix it names (issue 10)."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.bench import BenchOptions, run_bench
from recovlm.eval.config import ConfigError, load_plan
from recovlm.eval.outdir import OutputDirError, lock_output
from recovlm.eval.records import RECORD_SCHEMA, EpisodeLogError, read_episodes
from tests.conftest_servers import Reply, chat_reply

runner = CliRunner()
REF = ["run", "target-reach", "--episodes", "1", "--no-frames"]


def _one_error_line(result) -> str:
    assert result.exit_code != 0, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    return lines[0]


def _ref_run(out: Path, *extra: str):
    return runner.invoke(app, [*REF, "--out", str(out), *extra])


# --------------------------------------------------------------------- 1. run identity
def test_resume_with_another_policy_is_refused(tmp_path, openai_server):
    out = tmp_path / "run"
    assert _ref_run(out).exit_code == 0
    ident = json.loads((out / "run.json").read_text())
    assert ident["record_schema"] == RECORD_SCHEMA
    assert ident["identity"]["policy"] == "reference" and ident["identity"]["task"] == "target-reach"
    before = len(openai_server.requests)
    result = runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--strategy", "original",
                                 "--vlm", "openai:fake", "--base-url", openai_server.url + "/v1",
                                 "--episodes", "2", "--no-frames", "--resume", "--out", str(out)],
                           env={"OPENAI_API_KEY": "sk-x"})
    line = _one_error_line(result)
    assert "policy" in line and "reference" in line and "vlm" in line
    assert len(openai_server.requests) == before  # refused before any model call
    assert len(read_episodes(out / "episodes.jsonl")) == 1
    assert json.loads((out / "summary.json").read_text())["policy"] == "reference"


def test_resume_with_another_task_is_refused(tmp_path):
    out = tmp_path / "run"
    assert _ref_run(out).exit_code == 0
    result = runner.invoke(app, ["run", "rotation", "--episodes", "1", "--no-frames", "--resume",
                                 "--out", str(out)])
    line = _one_error_line(result)
    assert "task" in line and "target-reach" in line and "rotation" in line
    # a task-level suite resumed into a motion folder: refused too, not a KeyError
    result = runner.invoke(app, ["run", "lego-pick", "--episodes", "1", "--resume", "--out", str(out)])
    assert "task" in _one_error_line(result)


def test_resume_of_a_folder_without_run_json_is_refused(tmp_path):
    """Records alone cannot say which model, strategy parts and options made them (issue 26:
    such a folder resumed under another model mixed both in one summary)."""
    out = tmp_path / "run"
    assert _ref_run(out).exit_code == 0
    (out / "run.json").unlink()  # a folder written before run.json existed
    for args in (["run", "rotation"], ["run", "target-reach"]):  # another run, and the same
        result = runner.invoke(app, [*args, "--episodes", "2", "--no-frames", "--resume",
                                     "--out", str(out)])
        assert "no run.json" in _one_error_line(result)
    assert not (out / "run.json").exists() and len(read_episodes(out / "episodes.jsonl")) == 1


def test_records_of_another_schema_are_refused(tmp_path):
    out = tmp_path / "run"
    assert _ref_run(out).exit_code == 0
    log = out / "episodes.jsonl"
    rec = json.loads(log.read_text())
    assert rec["record_schema"] == RECORD_SCHEMA
    rec["record_schema"] = RECORD_SCHEMA + 1
    log.write_text(json.dumps(rec) + "\n")
    assert "record_schema" in _one_error_line(_ref_run(out, "--resume"))


BENCH = """
episodes: 2
save_frames: false
groups:
  - tasks: [target-reach]
    policies: [reference]
    options: {{scale: {scale}}}
"""


def test_bench_cell_with_other_options_is_refused_on_resume(tmp_path):
    out = tmp_path / "b"
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(BENCH.format(scale=1.0))
    run_bench(load_plan(cfg), out, BenchOptions())
    cfg.write_text(BENCH.format(scale=2.0))  # same folder name, another run
    with pytest.raises(OutputDirError, match="options.scale"):
        run_bench(load_plan(cfg), out, BenchOptions(resume=True))
    cfg.write_text(BENCH.format(scale=1.0))
    assert run_bench(load_plan(cfg), out, BenchOptions(resume=True)).ran == 0


def test_task_level_suite_identity_is_checked(tmp_path, trials_root):
    from recovlm.skills.failures import FailureType
    from recovlm.skills.grading import CaseSummary
    from recovlm.tasklevel.kind import run_suite
    from recovlm.tasklevel.suite import TrialOutcome

    class Stub:
        name, model = "stub", None

        def __init__(self, strategy):
            self.strategy = strategy

        def run_trial(self, trial):
            return TrialOutcome(summary=CaseSummary(detected=False, failure_type="none",
                                                    reason="r", plan=[]))

    kw = dict(seeds=1, out=tmp_path, structure_sets=["single"], failures=[FailureType.NONE],
              trials_root=trials_root)
    run_suite("lego-pick", Stub("original"), **kw)
    with pytest.raises(OutputDirError, match="strategy"):
        run_suite("lego-pick", Stub("decomposed"), resume=True, **kw)
    with pytest.raises(OutputDirError, match="task"):
        run_suite("lego-place", Stub("original"), resume=True, **kw)
    assert run_suite("lego-pick", Stub("original"), resume=True, **kw)["episodes"] == 1


def test_task_level_outage_stops_the_suite_unrecorded(tmp_path, trials_root):
    from recovlm.skills.failures import FailureType
    from recovlm.tasklevel.kind import run_suite
    from recovlm.vlm.base import VLMError

    class Down:
        name, strategy, model = "vlm", "decomposed", "openai:x"

        def run_trial(self, trial):
            raise VLMError("openai:x request to http://127.0.0.1:9/v1 failed after 6 attempts")

    with pytest.raises(VLMError):
        run_suite("lego-pick", Down(), seeds=1, out=tmp_path, structure_sets=["single"],
                  failures=[FailureType.NONE], trials_root=trials_root)
    assert read_episodes(tmp_path / "episodes.jsonl") == []  # not a trial with an error


# --------------------------------------------------------------------- 4. one writer
def test_second_writer_is_refused(tmp_path):
    out = tmp_path / "run"
    with lock_output(out):
        line = _one_error_line(_ref_run(out))
        assert "in use by another recovlm run" in line and str(os.getpid()) in line
        cfg = tmp_path / "cfg.yaml"
        cfg.write_text(BENCH.format(scale=1.0))
        with pytest.raises(OutputDirError, match="in use"):
            run_bench(load_plan(cfg), out, BenchOptions())
    assert _ref_run(out).exit_code == 0  # released: the next run takes it


def test_stale_lock_of_a_killed_process_is_taken_over(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from recovlm.eval.outdir import lock_output\n"
        f"l = lock_output({str(out)!r}); print('locked', flush=True); time.sleep(60)")],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert holder.stdout.readline().strip() == "locked"
    assert "in use" in _one_error_line(_ref_run(out))
    holder.kill()
    holder.wait()
    assert (out / ".recovlm.lock").exists()  # the file stays; its lock died with the process
    result = _ref_run(out)
    assert result.exit_code == 0, result.output


GATED_CELL = """
episodes: 8
save_frames: false
base_url: {url}/v1
groups:
  - tasks: [target-reach]
    policies: [vlm]
    strategies: [original]
    models: ["openai:fake"]
"""


def test_two_concurrent_writers_one_is_refused(tmp_path, openai_server):
    """A second ``bench --resume``, and a ``run --resume`` into one of its cell folders, while a
    sweep is writing: both refused, and every episode is in the log exactly once.

    The sweep's model is a server that holds its first answer until the other two writers have
    been refused, so the overlap does not depend on how fast a machine imports Python (CI once
    finished an 8-episode reference sweep before they had started)."""
    release = threading.Event()

    def gated(req):
        release.wait(timeout=240)
        return chat_reply('{"action": "stop"}')

    openai_server.default = gated
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(GATED_CELL.format(url=openai_server.url))
    out = tmp_path / "b"
    log = out / "target-reach__vlm__original__openai-fake" / "episodes.jsonl"
    env = {**os.environ, "OPENAI_API_KEY": "sk-x"}
    cmd = [sys.executable, "-m", "recovlm.cli", "bench", str(cfg), "--out", str(out),
           "--workers", "1"]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and first.poll() is None and not openai_server.requests:
            time.sleep(0.02)  # the first query is sent: the sweep holds its folders' locks
        assert first.poll() is None, first.stderr.read()
        assert openai_server.requests, "the sweep sent no query in 120 s"
        second = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120,
                                env=env)
        third = subprocess.run([sys.executable, "-m", "recovlm.cli", "run", "target-reach",
                                "--episodes", "8", "--no-frames", "--resume", "--out",
                                str(log.parent)], capture_output=True, text=True, timeout=120)
        assert first.poll() is None  # held by the server: the writers really overlapped
    finally:
        release.set()
    assert first.wait(timeout=300) == 0, first.stderr.read()
    for other in (second, third):
        assert other.returncode == 2 and "in use by another recovlm run" in other.stderr
        assert "Traceback" not in other.stderr
    eps = read_episodes(log)
    assert sorted(e["episode"] for e in eps) == list(range(8))  # each once, none interleaved


# --------------------------------------------------------------------- 3. corrupt caches
def _vlm_run(server, out: Path, cache: Path, *extra: str):
    return runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--strategy", "relative",
                               "--vlm", "openai:fake", "--base-url", server.url + "/v1",
                               "--episodes", "2", "--no-frames", "--cache", str(cache),
                               "--out", str(out), *extra], env={"OPENAI_API_KEY": "sk-x"})


@pytest.mark.parametrize("kind", ["text", "directory", "garbage-pages", "newer-schema",
                                  "foreign-table"])
def test_unusable_cache_is_one_line(kind, tmp_path, openai_server):
    cache = tmp_path / "cache.sqlite"
    if kind == "text":
        cache.write_text("this is not a database\n")
    elif kind == "directory":
        cache.mkdir()
    elif kind in ("garbage-pages", "newer-schema"):
        openai_server.default = chat_reply('{"action": "stop"}')
        assert _vlm_run(openai_server, tmp_path / "rec", cache).exit_code == 0
        con = sqlite3.connect(cache)
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        if kind == "newer-schema":
            con.execute("PRAGMA user_version = 99")
        con.close()
        if kind == "garbage-pages":
            data = bytearray(cache.read_bytes())
            for i in range(len(data) // 2, len(data)):
                data[i] = (i * 7919) % 251
            cache.write_bytes(bytes(data))
    else:
        con = sqlite3.connect(cache)
        con.execute("CREATE TABLE responses (a TEXT)")
        con.close()
    before = len(openai_server.requests)
    line = _one_error_line(_vlm_run(openai_server, tmp_path / "out", cache))
    assert str(cache) in line
    assert len(openai_server.requests) == before
    assert not (tmp_path / "out" / "episodes.jsonl").exists()


def test_damaged_cache_entry_stops_the_run_and_is_not_an_answer(tmp_path, openai_server):
    cache = tmp_path / "cache.sqlite"
    openai_server.default = chat_reply('{"action": "stop"}')
    assert _vlm_run(openai_server, tmp_path / "rec", cache).exit_code == 0
    con = sqlite3.connect(cache)  # a response that is not a record (bit rot inside a row)
    con.execute("UPDATE responses SET response = ?", ('{"text": "\\udcff\\udcfe", '
                                                       '"input_tokens": 1, "output_tokens": 1}',))
    con.commit()
    con.close()
    before = len(openai_server.requests)
    result = _vlm_run(openai_server, tmp_path / "out", cache, "--cache-mode", "replay")
    line = _one_error_line(result)
    assert "damaged" in line and len(openai_server.requests) == before
    assert read_episodes(tmp_path / "out" / "episodes.jsonl") == []  # not a policy error


# --------------------------------------------------------------------- 5. sweep configs
def test_two_groups_naming_one_cell_differently_are_refused(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("groups:\n  - tasks: [target-reach]\n    episodes: 3\n"
                   "  - tasks: [target-reach, rotation]\n    episodes: 5\n")
    with pytest.raises(ConfigError, match=r"groups\[0\] and groups\[1\] both name the cell "
                                          r"target-reach__reference__-__- but differ \(episodes"):
        load_plan(cfg)
    cfg.write_text("groups:\n  - tasks: [target-reach, target-reach]\n")
    with pytest.raises(ConfigError, match="twice"):
        load_plan(cfg)


def test_two_groups_naming_one_cell_alike_are_merged_and_said(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("groups:\n  - name: a\n    table: I\n    tasks: [target-reach]\n"
                   "  - name: b\n    table: II\n    tasks: [target-reach, rotation]\n")
    plan = load_plan(cfg)
    cell = next(c for c in plan.cells if c.task == "target-reach")
    assert len(plan.cells) == 2 and cell.group == "a+b" and cell.table == "I+II"
    assert plan.merged and "groups[0] and groups[1]" in plan.merged[0]
    result = runner.invoke(app, ["bench", str(cfg), "--dry-run", "--out", str(tmp_path / "o")])
    assert result.exit_code == 0 and "merged" in result.output


# --------------------------------------------------------------------- 6. hostile inputs
BOMB = """groups:
  - tasks: [target-reach]
    options:
      params: &a ["x","x","x","x","x","x","x","x","x"]
      p2: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
      p3: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
      p4: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
      p5: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
      p6: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
      p7: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
      p8: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
"""


def test_yaml_bomb_is_refused_at_once(tmp_path):
    cfg = tmp_path / "bomb.yaml"
    cfg.write_text(BOMB)
    t0 = time.perf_counter()
    result = runner.invoke(app, ["bench", str(cfg), "--dry-run", "--out", str(tmp_path / "o")])
    assert "anchors" in _one_error_line(result)
    assert time.perf_counter() - t0 < 5


@pytest.mark.parametrize("body, words", [
    ("groups:\n  - tasks: [target-reach]\n    options: {image_max_sid: 512}\n", "image_max_sid"),
    ("groups:\n  - tasks: [lego-pick]\n    options: {structure_set: [single]}\n", "structure_set"),
    ("seed: -1\ngroups:\n  - tasks: [target-reach]\n", "seed"),
    ("groups:\n  - tasks: [target-reach]\n    seeds: [0, -3]\n", "seeds[1]"),
    ("episodes: 100000000\ngroups:\n  - tasks: [target-reach]\n", "episodes"),
])
def test_bad_config_values_are_one_line(tmp_path, body, words):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(body)
    result = runner.invoke(app, ["bench", str(cfg), "--dry-run", "--out", str(tmp_path / "o")])
    assert words in _one_error_line(result)


def test_binary_and_huge_configs_are_one_line(tmp_path):
    binary = tmp_path / "b.yaml"
    binary.write_bytes(bytes(range(256)) * 4)
    assert "not a text file" in _one_error_line(runner.invoke(app, ["bench", str(binary), "--dry-run"]))
    nul = tmp_path / "n.yaml"
    nul.write_bytes(b"groups:\x00\n")
    assert "not a text file" in _one_error_line(runner.invoke(app, ["bench", str(nul), "--dry-run"]))
    huge = tmp_path / "h.yaml"
    huge.write_text("# " + "x" * 2_000_000 + "\ngroups:\n  - tasks: [target-reach]\n")
    assert "too large" in _one_error_line(runner.invoke(app, ["bench", str(huge), "--dry-run"]))


@pytest.mark.parametrize("args, words", [
    (["--seed", "-1"], "--seed must be 0 or more"),
    (["--episodes", "1000000000"], "--episodes must be at most"),
])
def test_bad_run_numbers_are_one_line(tmp_path, args, words):
    result = runner.invoke(app, ["run", "target-reach", "--out", str(tmp_path / "o"), *args])
    assert words in _one_error_line(result)
    result = runner.invoke(app, ["run", "lego-pick", "--out", str(tmp_path / "o"), *args])
    assert words in _one_error_line(result)


def test_unwritable_frames_folder_is_one_line(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "frames").write_text("a file where the frames folder should be")
    assert "cannot write frames" in _one_error_line(
        runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--out", str(out)]))
    if os.geteuid() != 0:  # root writes through a read-only mode; a file stands in for it above
        ro = tmp_path / "ro"
        (ro / "frames").mkdir(parents=True)
        (ro / "frames").chmod(0o555)
        try:
            assert "cannot write frames" in _one_error_line(
                runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--out", str(ro)]))
        finally:
            (ro / "frames").chmod(0o755)


def test_cache_that_is_not_a_database_is_one_line_for_every_command(tmp_path):
    cache = tmp_path / "notes.txt"
    cache.write_text("hello")
    common = ["--vlm", "openai:fake", "--base-url", "http://127.0.0.1:9/v1", "--cache", str(cache)]
    for cmd in (["run", "target-reach", "--policy", "vlm", "--out", str(tmp_path / "r")],
                ["run", "lego-pick", "--policy", "vlm", "--out", str(tmp_path / "p")],
                ["cases", str(tmp_path), "--out", str(tmp_path / "c")]):
        result = runner.invoke(app, cmd + common, env={"OPENAI_API_KEY": "sk-x"})
        assert "not a database" in _one_error_line(result), cmd
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("groups:\n  - tasks: [target-reach]\n    policies: [vlm]\n"
                   "    models: ['openai:fake']\n")
    result = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "b"), "--cache",
                                 str(cache), "--base-url", "http://127.0.0.1:9/v1"],
                           env={"OPENAI_API_KEY": "sk-x"})
    assert "not a database" in _one_error_line(result)


def test_log_line_that_is_json_but_not_an_episode_is_one_line(tmp_path):
    out = tmp_path / "run"
    assert _ref_run(out).exit_code == 0
    log = out / "episodes.jsonl"
    log.write_text('{"hello": "world"}\n' + log.read_text())
    line = _one_error_line(_ref_run(out, "--episodes", "2", "--resume"))
    assert "line 1" in line and "not an episode" in line
    with pytest.raises(EpisodeLogError):
        read_episodes(log)
    assert "not an episode" in _one_error_line(runner.invoke(app, ["report", str(out)]))


def test_torn_last_line_followed_by_a_newline_is_not_kept(tmp_path):
    out = tmp_path / "run"
    assert _ref_run(out, "--episodes", "2").exit_code == 0
    log = out / "episodes.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    log.write_text(lines[0] + lines[1][: len(lines[1]) // 2] + "\n")  # torn, then a newline
    assert [e["episode"] for e in read_episodes(log)] == [0]
    result = _ref_run(out, "--episodes", "2", "--resume")
    assert result.exit_code == 0, result.output
    text = log.read_text().splitlines()
    assert len(text) == 2 and all(json.loads(t)["episode"] == i for i, t in enumerate(text))
    # everything finished, then the tail torn: resume cuts the garbage though nothing is appended
    log.write_text("".join(log.read_text().splitlines(keepends=True)) + '{"episode": 2, "met\n')
    assert _ref_run(out, "--episodes", "2", "--resume").exit_code == 0
    assert len(log.read_text().splitlines()) == 2


def test_base_url_not_a_url_is_refused_at_once(tmp_path):
    t0 = time.perf_counter()
    for cmd in (["run", "target-reach", "--policy", "vlm", "--vlm", "openai:x",
                 "--out", str(tmp_path / "r")],
                ["run", "lego-pick", "--policy", "vlm", "--vlm", "openai:x",
                 "--out", str(tmp_path / "p")],
                ["cases", str(tmp_path), "--vlm", "openai:x", "--out", str(tmp_path / "c")],
                ["bench", "smoke", "--out", str(tmp_path / "b")]):
        result = runner.invoke(app, cmd + ["--base-url", "not-a-url"], env={"OPENAI_API_KEY": "sk-x"})
        assert "--base-url 'not-a-url' is not an http:// or https:// URL" in _one_error_line(result)
    assert time.perf_counter() - t0 < 10  # no retries
    result = runner.invoke(app, ["run", "grasp-2d", "--policy", "openvla", "--openvla-url",
                                 "localhost:8000", "--out", str(tmp_path / "v")])
    assert "--openvla-url" in _one_error_line(result)


def test_connection_error_names_the_url(tmp_path):
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    result = runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--vlm", "openai:x",
                                 "--base-url", f"http://127.0.0.1:{port}/v1", "--episodes", "1",
                                 "--no-frames", "--out", str(tmp_path / "r")],
                           env={"OPENAI_API_KEY": "sk-x", "RECOVLM_RETRY_ATTEMPTS": "2",
                                "RECOVLM_RETRY_BASE_S": "0.01"})
    line = _one_error_line(result)
    assert f"http://127.0.0.1:{port}/v1" in line and "onnection error" in line


def test_openvla_nan_action_lists_the_values(tmp_path, openvla_server):
    openvla_server.default = Reply(body=b"[NaN, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]",
                                   headers={"Content-Type": "application/json"})
    result = runner.invoke(app, ["run", "grasp-2d", "--policy", "openvla", "--openvla-url",
                                 openvla_server.url, "--episodes", "1", "--no-frames",
                                 "--out", str(tmp_path / "v")])
    line = _one_error_line(result)
    assert "dx=nan" in line and "gripper=1.0" in line
