"""recovlm bench: configs, sweeps, crash safety (SIGKILL + resume), rate limits, dry run."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.prompting.strategy import strategy_label
from recovlm.eval.bench import BenchOptions, run_bench
from recovlm.eval.estimate import estimate_plan
from recovlm.eval.config import ConfigError, load_config, load_plan, resolve_config
from recovlm.eval.ratelimit import RateLimiter, RateLimitedClient
from recovlm.eval.records import read_episodes

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]


def write(tmp_path: Path, text: str, name: str = "cfg.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


TR = """
name: t
episodes: {episodes}
seed: 5
save_frames: false
groups:
  - tasks: [target-reach]
    policies: [reference]
"""


# ------------------------------------------------------------------------------ configs
@pytest.mark.parametrize("body, field", [
    ("groups:\n  - tasks: [no-such-task]\n", "groups[0].tasks[0]"),
    ("groups:\n  - tasks: [target-reach]\n    policies: [magic]\n", "groups[0].policies[0]"),
    ("groups:\n  - tasks: [target-reach]\n    policies: [vlm]\n    strategies: [bogus]\n"
     "    models: ['openai:gpt-4o']\n", "groups[0].strategies[0]"),
    ("groups:\n  - tasks: [target-reach]\n    episdes: 3\n", "groups[0].episdes"),
    ("episodes: -1\ngroups:\n  - tasks: [target-reach]\n", "episodes"),
    ("groups: []\n", "groups"),
    ("groups:\n  - tasks: [target-reach]\n    policies: [vlm]\n    models: ['nobackend']\n",
     "groups[0].models[0]"),
])
def test_bad_config_names_the_field(tmp_path, body, field):
    with pytest.raises(ConfigError) as err:
        load_plan(write(tmp_path, body))
    assert field in str(err.value)


def test_malformed_yaml_is_a_clear_cli_error(tmp_path):
    cfg = write(tmp_path, "groups: [tasks: [\n")
    result = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "not valid YAML" in result.output


def test_shipped_configs_resolve_by_name_and_match_package_copies():
    for name in ("smoke", "paper", "variation"):
        path = resolve_config(name)
        assert path.name == f"{name}.yaml"
        load_config(path)
        packaged = REPO / "src" / "recovlm" / "report" / f"{name}.yaml"
        assert packaged.read_text() == (REPO / "configs" / f"{name}.yaml").read_text()


def test_paper_config_covers_the_protocol():
    plan = load_plan("paper")
    keys = {c.key for c in plan.cells}
    for task in ("lego-assembly", "rotation", "target-reach", "grasp-1d", "grasp-2d", "grasp-3d"):
        assert f"{task}__vlm__full__openai-gpt-4o" in keys
        assert f"{task}__openvla__-__-" in keys
        assert f"{task}__reference__-__-" in keys
    for s in ("original", "relative", "decomposed", "full"):
        assert f"target-reach__vlm__{s}__openai-gpt-4o" in keys
    for suite in ("lego-pick", "lego-place"):
        for s in ("original", "decomposed"):
            assert f"{suite}__vlm__{s}__openai-gpt-4o" in keys
    assert len(keys) == len(plan.cells)  # each cell once
    for c in plan.skipped:
        assert c.skip  # a reason for every skipped cell


# ------------------------------------------------------------------------------ sweeps
def _by_episode(path: Path) -> dict[int, dict]:
    eps = read_episodes(path)
    idx = [e["episode"] for e in eps]
    assert len(idx) == len(set(idx)), f"an episode appears twice in {path}"
    return {e["episode"]: e for e in eps}


def _fingerprint(ep: dict) -> tuple:
    return (ep["seed"], json.dumps(ep["metrics"], sort_keys=True),
            tuple(s["action"] for s in ep["steps"]))


def test_bench_writes_cells_summaries_and_tables(tmp_path):
    plan = load_plan(write(tmp_path, TR.format(episodes=2)))
    res = run_bench(plan, tmp_path / "out", BenchOptions())
    cell = tmp_path / "out" / "target-reach__reference__-__-"
    summary = json.loads((cell / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["task"] == "target-reach"
    assert set(summary["metrics"]["coverage"]) >= {"mean", "ci95"}
    assert len(_by_episode(cell / "episodes.jsonl")) == 2
    for name in ("table_I.md", "table_I.csv", "table_II.md", "table_III.md", "tables.md", "bench.json"):
        assert (tmp_path / "out" / name).exists()
    assert "65.78%" in (tmp_path / "out" / "table_I.md").read_text()
    assert res.ran == 2
    # a second run without --resume refuses; with --resume it runs nothing new
    with pytest.raises(Exception, match="--resume"):
        run_bench(plan, tmp_path / "out", BenchOptions())
    again = run_bench(plan, tmp_path / "out", BenchOptions(resume=True))
    assert again.ran == 0 and again.cells[cell.name]["episodes"] == 2


def test_resume_after_torn_line_and_duplicate(tmp_path):
    plan = load_plan(write(tmp_path, TR.format(episodes=2)))
    out = tmp_path / "crash"
    ref = run_bench(plan, out, BenchOptions())
    log = out / "target-reach__reference__-__-" / "episodes.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    # keep episode 0 twice (a double append) and half of episode 1 (a crash mid-write)
    log.write_text(lines[0] + lines[0] + lines[1][: len(lines[1]) // 2])
    run_bench(plan, out, BenchOptions(resume=True))
    key = "target-reach__reference__-__-"
    assert ref.cells[key]["metrics"] == json.loads((out / key / "summary.json").read_text())["metrics"]
    eps = read_episodes(log)
    assert sorted({e["episode"] for e in eps}) == [0, 1]


def _bench_cmd(cfg: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "recovlm.cli", "bench", str(cfg), "--workers", str(workers)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The 6-episode sweep run once without interruption (inline executor, in this process:
    the killed runs below are the ones that need a process of their own)."""
    root = tmp_path_factory.mktemp("straight")
    cfg = write(root, TR.format(episodes=6))
    done = run_bench(load_plan(cfg), root / "out", BenchOptions(workers=1))
    assert not done.errors and done.ran == 6
    return root / "out" / "target-reach__reference__-__-"


@pytest.mark.parametrize("workers", [1, 2], ids=["inline", "pool"])
def test_random_sigkills_then_resume_equal_uninterrupted(tmp_path, workers, uninterrupted):
    """Property: killed (SIGKILL) at random moments, twice, then resumed, a sweep ends with
    the episodes of an uninterrupted run: none lost, none twice, the same results. The kill
    points are drawn from a seeded RNG: after 0-2 more episodes have landed, plus a random
    delay, so a kill may hit start-up, an episode in flight or an append in progress."""
    rng = random.Random(20260 + workers)
    cfg = write(tmp_path, TR.format(episodes=6))
    env = dict(os.environ, COLUMNS="200")
    cmd = _bench_cmd(cfg, workers) + ["--out", str(tmp_path / "killed")]
    log = tmp_path / "killed" / uninterrupted.name / "episodes.jsonl"
    kills = []
    for round_ in range(2):
        target = len(read_episodes(log)) + rng.randint(0, 2)
        delay = rng.uniform(0.0, 0.6)
        proc = subprocess.Popen(cmd + (["--resume"] if round_ else []), env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 240  # worker start-up is slow on a loaded 2-core machine
        while time.time() < deadline and len(read_episodes(log)) < target and proc.poll() is None:
            time.sleep(0.02)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills.append((target, round(delay, 2), len(read_episodes(log))))
        time.sleep(0.3)  # the workers die with the parent (PR_SET_PDEATHSIG)
    resumed = subprocess.run(cmd + ["--resume"], env=env, capture_output=True, text=True,
                             timeout=240)
    assert resumed.returncode == 0, (kills, resumed.stderr)
    a = _by_episode(log)
    b = _by_episode(uninterrupted / "episodes.jsonl")
    assert sorted(a) == sorted(b) == list(range(6)), kills
    for i in range(6):
        assert _fingerprint(a[i]) == _fingerprint(b[i]), f"episode {i} differs after kills {kills}"
    sa = json.loads((log.parent / "summary.json").read_text())
    sb = json.loads((uninterrupted / "summary.json").read_text())
    assert sa["metrics"] == sb["metrics"] and sa["seeds"] == sb["seeds"] and sa["episodes"] == 6
    assert len(log.read_text().splitlines()) == 6  # no torn line or duplicate kept


# ------------------------------------------------------------------------------ dry run
@pytest.fixture(scope="module")
def paper_rows():
    """The paper config's dry-run estimate, made once for the dry-run tests (which only read
    it): each builds every motion cell's first-step queries, grasp's alignment solve included.
    A module fixture, so those tests share a worker (tests/conftest.py)."""
    return estimate_plan(load_plan("paper"))


def test_dry_run_prints_queries_and_cost_and_sends_nothing(tmp_path, paper_rows):
    result = runner.invoke(app, ["bench", "paper", "--out", str(tmp_path / "o"), "--dry-run"],
                           env={"COLUMNS": "250"})
    assert result.exit_code == 0, result.output
    assert "queries" in result.output and "cost" in result.output
    assert "nothing was sent" in result.output
    assert not (tmp_path / "o").exists()
    tr = {r.cell: r for r in paper_rows}
    full = tr["target-reach__vlm__full__openai-gpt-4o"]
    orig = tr["target-reach__vlm__original__openai-gpt-4o"]
    assert full.queries > orig.queries == 20 * 10  # one query a step; full decomposes
    assert full.cost_usd and full.cost_usd > 0
    # every query of a decomposed step attaches its camera image(s), corrections included
    from recovlm.eval.estimate import first_step_queries
    shapes = first_step_queries("target-reach", "decomposed")
    assert shapes and len(shapes) > 1 and all(x.images >= 1 for x in shapes)
    dec = tr["target-reach__vlm__decomposed__openai-gpt-4o"]
    assert dec.images == sum(x.images for x in shapes) * 20 * 10 > dec.episodes * dec.steps
    # task-level cells are estimated: 5 types (with success) x 3 sets x 5 seeds = 75 trials
    lo = tr["lego-pick__vlm__original__openai-gpt-4o"]
    ld = tr["lego-pick__vlm__decomposed__openai-gpt-4o"]
    pd = tr["lego-place__vlm__decomposed__openai-gpt-4o"]
    assert lo.episodes == ld.episodes == pd.episodes == 75
    # question, summary, closed-set branch, 2 replanning rounds, the judge (gpt-4o by default)
    assert lo.queries == 75 * (1 + 1 + 1 + 2 + 1) and lo.judge_queries == 75
    assert ld.queries == 75 * (3 + 2 + 1 + 1 + 2 + 1)  # 3 pick criteria, analysis, plan, ...
    assert pd.queries == 75 * (4 + 2 + 1 + 1 + 2 + 1)  # 4 place criteria
    assert lo.repeats == 1 and lo.steps == 6
    assert lo.images == ld.images == 2 * 75  # reference + observation, first turn
    assert ld.input_tokens > lo.input_tokens > lo.queries * 500  # images resent with the history
    assert ld.cost_usd and ld.cost_usd > lo.cost_usd > 0
    assert re.search(r"^ ?lego-pick +decomposed +75 ", result.output, re.M)
    assert "model openai:gpt-4o" in result.output and "judge" in result.output


def test_dry_run_tables_are_readable_at_80_columns(tmp_path, paper_rows):
    """As a user sees it in an 80-column terminal: no line wider, nothing cut (no ellipsis),
    and every row's task, strategy and model whole. (In process, as the test above: the
    terminal's width is read from COLUMNS when the command prints, and the first-step
    queries it estimates are the ones already built.)"""
    result = runner.invoke(app, ["bench", "paper", "--out", str(tmp_path / "o"), "--dry-run"],
                           env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output[-2000:]
    out = result.stdout
    lines = out.splitlines()
    assert all(len(line) <= 80 for line in lines), max(lines, key=len)
    assert "\u2026" not in out and "..." not in out
    rows = paper_rows
    assert len(rows) > 20
    for r in rows:
        assert f"model {r.model}" in out
        strategy = re.escape((r.strategy or "-").replace("+wording=paper", ""))
        if "wording=paper" in (r.strategy or ""):
            assert f"model {r.model}, the paper's words" in out
        row = re.compile(rf"^ ?{re.escape(r.task)} +{strategy} +{r.episodes} +{r.steps} ", re.M)
        assert row.search(out), (r.task, r.strategy, r.model)
    for task, strategy in {(r.task, r.strategy) for r in rows if r.model == "openai:gpt-4o"
                           and r.task not in ("lego-pick", "lego-place")}:
        label = re.escape(strategy_label(strategy))
        assert re.search(rf"^ ?{task} +{label} +\d+ +1 ", out, re.M), (task, strategy)


def test_dry_run_counts_repeats_and_the_judge(tmp_path):
    """Repeats multiply every call; a rule judge costs nothing, another model's judge calls
    are priced at that model's rate."""
    def plan(options: str):
        cfg = tmp_path / f"c{abs(hash(options))}.yaml"
        cfg.write_text("name: t\ngroups:\n  - tasks: [lego-pick]\n    policies: [vlm]\n"
                       "    strategies: [original]\n    models: ['openai:gpt-4o']\n"
                       f"    episodes: 1\n    options: {options}\n")
        (row,) = estimate_plan(load_plan(cfg))
        return row
    one = plan("{}")
    three = plan("{repeats: 3}")
    rule = plan("{judge: rule}")
    mini = plan("{judge: 'openai:gpt-4o-mini'}")
    assert one.episodes == 15 and three.episodes == 45 and three.repeats == 3
    assert three.queries == 3 * one.queries and three.judge_queries == 3 * one.judge_queries
    assert three.input_tokens == 3 * one.input_tokens
    assert rule.judge_queries == 0 and rule.queries == one.queries - one.judge_queries
    assert rule.cost_usd < mini.cost_usd < one.cost_usd
    assert mini.judge_queries == one.judge_queries == 15


# ------------------------------------------------------------------------------ rate limits
def test_token_bucket_limits_requests_and_tokens():
    now = [0.0]
    slept = []

    def sleep(s):
        slept.append(s)
        now[0] += s

    lim = RateLimiter(rpm=60, tpm=600, clock=lambda: now[0], sleep=sleep)
    for _ in range(60):
        lim.acquire()  # the bucket starts full: a burst of 60 passes
    assert now[0] == 0
    lim.acquire()
    assert now[0] == pytest.approx(1.0, abs=0.01)  # then 1 request per second
    lim2 = RateLimiter(tpm=600, clock=lambda: now[0], sleep=sleep)
    t = now[0]
    lim2.acquire(600)
    lim2.acquire(300)  # needs 300 tokens at 10/s
    assert now[0] - t == pytest.approx(30, abs=0.5)


def test_rate_limiter_waited_s_counts_the_time_slept():
    now = [0.0]

    def sleep(s):
        now[0] += s

    lim = RateLimiter(tpm=600, clock=lambda: now[0], sleep=sleep)
    lim.acquire(600)
    lim.acquire(300)  # 30 s at 10 tokens/s, slept in slices of at most 1 s
    assert now[0] == pytest.approx(30, abs=0.5)
    assert lim.waited_s == pytest.approx(now[0])


def test_rate_limited_client_against_fake_server(openai_server):
    from recovlm.vlm.base import Message
    from recovlm.vlm.openai_backend import OpenAIClient

    inner = OpenAIClient("fake-model", base_url=openai_server.url + "/v1", api_key="k")
    client = RateLimitedClient(inner, rpm=1000, tpm=10**6)
    r = client.complete([Message.user("hello")])
    assert client.name == inner.name and client.calls == 1
    assert isinstance(r.text, str)


def test_vlm_policy_client_is_wrapped_by_the_limiter(openai_server):
    from recovlm.eval.wiring import wrap_policy_client
    from recovlm.policies.factory import make_policy

    pol = make_policy("vlm", strategy="full", vlm="openai:gpt-4o", task="target-reach",
                      base_url=openai_server.url + "/v1")
    assert wrap_policy_client(pol, RateLimiter(rpm=10))
    assert isinstance(pol.client, RateLimitedClient)


def test_tables_and_report_say_the_detector_is_an_oracle(tmp_path):
    cfg = write(tmp_path, TR.replace("[target-reach]", "[grasp-1d]").format(episodes=1))
    out = tmp_path / "out"
    from typer.testing import CliRunner

    from recovlm.cli import app

    assert CliRunner().invoke(app, ["bench", str(cfg), "--out", str(out)]).exit_code == 0
    assert "oracle detector" in (out / "table_I.md").read_text()
    assert CliRunner().invoke(app, ["report", str(out)]).exit_code == 0
    assert "oracle detector" in (out / "report.html").read_text()
