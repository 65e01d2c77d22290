"""The Ray executor on a real single-node Ray (``ray.init(num_cpus=2)``): the same records as
the local executor, a sweep folder that ``--resume`` continues whichever executor wrote it,
a worker SIGKILLed mid-episode that loses nothing, the cluster-wide cap on model calls in
flight and the cluster's response cache (replayed with no server), measured against a real
HTTP server; and the one-line errors (no Ray installed, Ctrl-C, a killed driver)."""

from __future__ import annotations

import copy
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from recovlm.eval.bench import run_bench
from recovlm.eval.config import load_plan
from recovlm.eval.executors import EpisodeJob, Executor, InlineExecutor
from recovlm.eval.options import BenchOptions
from recovlm.eval.records import read_episodes
from recovlm.eval.runner import episode_seeds
from tests.conftest_servers import Reply, chat_reply, make_openai_server

ray = pytest.importorskip("ray", reason="the Ray executor needs the [ray] extra")

from recovlm.eval.executors.ray import RayExecutor, connect  # noqa: E402

pytestmark = pytest.mark.slow
STOP = '{"action": "stop"}'  # ends a recovlm_relative target-reach episode after one call
#: what differs between two runs of the same episode: how long things took
TIMING = {"wall_s", "latency_s"}
ENV = {"OPENAI_API_KEY": "sk-test-RAYKEY", "RECOVLM_RETRY_ATTEMPTS": "2",
       "RECOVLM_RETRY_BASE_S": "0.01", "RECOVLM_RETRY_BUDGET_S": "5"}


@pytest.fixture(scope="module")
def local_ray():
    """One small Ray for the module (its workers inherit this environment: the key, and
    PYTHONPATH so they import this checkout)."""
    old = {k: os.environ.get(k) for k in ENV}
    os.environ.update(ENV)
    # started as the executor starts one (so that its actors get the idle workers Ray
    # prestarts, as a user's local sweep does)
    connect(ray, None, {"num_cpus": 2})
    try:
        yield
    finally:
        ray.shutdown()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def strip(obj):
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def answered(records: dict) -> dict:
    """Records without what says where an answer came from (the server or the cache)."""
    def clean(obj):
        if isinstance(obj, dict):
            return {k: clean(v) for k, v in obj.items() if k not in ("cached", "http_attempts")}
        if isinstance(obj, list):
            return [clean(v) for v in obj]
        return obj
    return clean(records)


def reference_jobs(out: Path, n: int, task: str = "target-reach") -> list[EpisodeJob]:
    return [EpisodeJob(f"{task}__reference__-__-", task, "reference", {"task": task}, i, s,
                       str(out), False) for i, s in enumerate(episode_seeds(3, n))]


def model_jobs(out: Path, n: int, server, **options) -> list[EpisodeJob]:
    opts = {"task": "target-reach", "strategy": "recovlm_relative", "vlm": "openai:fake",
            "base_url": server.url + "/v1", **options}
    return [EpisodeJob("target-reach__vlm__recovlm_relative__openai:fake", "target-reach",
                       "vlm", opts, i, s, str(out), False)
            for i, s in enumerate(episode_seeds(5, n))]


def run_all(executor, jobs):
    with executor:
        executor.submit(jobs)
        results = list(executor.results())
    assert all(r.ok for r in results), [r.error for r in results]
    return {r.job.index: strip(r.record) for r in results}


#: the inline executor's records of the reference episodes the Ray tests compare with, by
#: everything a record depends on but the cell folder (no frames are saved)
_LOCAL_RECORDS: dict[tuple, dict] = {}


def _job_key(job: EpisodeJob) -> tuple:
    return (job.cell, job.task, job.policy, json.dumps(job.policy_options, sort_keys=True),
            job.index, job.seed, job.save_frames, job.variation)


def local_records(jobs: list[EpisodeJob]) -> dict[int, dict]:
    """``run_all(InlineExecutor(), jobs)`` for reference jobs, each episode run inline once
    for the session (the Ray tests of both modules compare with the same seeds' episodes)."""
    assert not any(j.save_frames or j.uses_model for j in jobs)
    missing = [j for j in jobs if _job_key(j) not in _LOCAL_RECORDS]
    if missing:
        got = run_all(InlineExecutor(), missing)
        _LOCAL_RECORDS.update({_job_key(j): got[j.index] for j in missing})
    return {j.index: copy.deepcopy(_LOCAL_RECORDS[_job_key(j)]) for j in jobs}


def test_ray_speaks_the_protocol_and_gives_the_local_records(local_ray, tmp_path):
    jobs = reference_jobs(tmp_path, 3)
    ex = RayExecutor(workers=2)
    assert isinstance(ex, Executor)
    got = run_all(ex, jobs)
    assert sorted(got) == [0, 1, 2]
    assert got == local_records(jobs)
    assert ray.is_initialized()  # it used the Ray it found and left it running


TWO_TASKS = """
name: t
episodes: 2
seed: 4
save_frames: false
groups:
  - tasks: [target-reach, rotation]
    policies: [reference]
"""


def _folder(out: Path) -> dict:
    got = {}
    for log in sorted(out.glob("*/episodes.jsonl")):
        eps = read_episodes(log)
        idx = [e["episode"] for e in eps]
        assert len(idx) == len(set(idx)), f"an episode twice in {log}"
        got[log.parent.name] = {e["episode"]: strip(e) for e in eps}
    return got


def test_bench_ray_equals_local_and_resume_crosses_executors(local_ray, tmp_path):
    cfg = tmp_path / "two.yaml"
    cfg.write_text(TWO_TASKS)
    plan = load_plan(str(cfg))
    run_bench(plan, tmp_path / "local", BenchOptions())
    res = run_bench(plan, tmp_path / "ray", BenchOptions(executor="ray"))
    assert res.ran == 4 and not res.errors
    local = _folder(tmp_path / "local")
    assert _folder(tmp_path / "ray") == local and len(local) == 2
    for key in local:  # the same summaries, timing aside
        a, b = (json.loads((tmp_path / d / key / "summary.json").read_text())
                for d in ("local", "ray"))
        assert a["metrics"] == b["metrics"] and a["seeds"] == b["seeds"]
    # a folder the Ray executor wrote, cut short (as a killed driver leaves it), is finished
    # by the local executor, and the other way round: each episode once, the same episodes
    # (a copy of each sweep's folder above: what a second sweep would write again)
    for first, then in (("ray", "local"), ("local", "ray")):
        out = tmp_path / f"{first}-then-{then}"
        shutil.copytree(tmp_path / first, out)
        for log in out.glob("*/episodes.jsonl"):
            log.write_text(log.read_text().splitlines(keepends=True)[0])
            (log.parent / "summary.json").unlink()
        again = run_bench(plan, out, BenchOptions(executor=then, resume=True))
        assert again.ran == 2, (first, then)
        assert _folder(out) == local


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["sigkill", "sigterm"])
def test_a_worker_killed_mid_episode_loses_nothing(local_ray, tmp_path, sig):
    """A worker that dies (SIGKILL) or is told to stop (SIGTERM, as a node shutting down tells
    its workers: Ray raises SystemExit in the episode it was running) loses no episode."""
    jobs = reference_jobs(tmp_path, 6)
    ex = RayExecutor(workers=2)
    got, killed = {}, []
    with ex:
        ex.submit(jobs)
        for r in ex.results():
            assert r.ok, r.error
            assert r.job.index not in got  # never twice
            got[r.job.index] = strip(r.record)
            if not killed:  # the other actor is in the middle of an episode: kill it
                busy = [s for s in ex.slots if s.alive and s.in_flight and s.pid]
                assert busy
                os.kill(busy[0].pid, sig)
                killed.append(busy[0].pid)
    assert ex.retried >= 1 and killed
    assert sorted(got) == list(range(6))
    assert got == local_records(jobs)


def test_cancel_starts_no_new_job(local_ray, tmp_path):
    ex = RayExecutor(workers=1)
    results = []
    with ex:
        ex.submit(reference_jobs(tmp_path, 4))
        for r in ex.results():
            results.append(r)
            ex.cancel()
    assert len(results) == 1 and results[0].ok


def _timed_server(delay_s: float):
    server = make_openai_server()
    server.arrivals = []

    def answer(req):
        server.arrivals.append(time.monotonic())
        return Reply(body=chat_reply(STOP).body, delay_s=delay_s)
    server.default = answer
    return server


def _peak_overlap(starts: list[float], length: float) -> int:
    events = sorted([(t, 1) for t in starts] + [(t + length, -1) for t in starts],
                    key=lambda e: (e[0], e[1]))
    now = peak = 0
    for _, d in events:
        now += d
        peak = max(peak, now)
    return peak


def test_model_calls_in_flight_are_capped_for_the_whole_cluster(local_ray, tmp_path):
    """Six episodes in flight (2 actors x 3 threads), a cap of 2 model calls: the server
    never has more than 2 requests open at once, and it does get 2 at once."""
    server = _timed_server(0.4)
    try:
        ex = RayExecutor(workers=2, threads=3, max_concurrency=2, limit_models=True)
        got = run_all(ex, model_jobs(tmp_path, 6, server))
    finally:
        server.close()
    assert sorted(got) == list(range(6)) and len(server.arrivals) == 6
    assert _peak_overlap(server.arrivals, 0.35) == 2


def test_a_settlement_goes_with_the_next_acquire_or_on_its_own(local_ray):
    """One slot for the cluster: a settled call's slot is free for the next acquire (which
    carries the settlement: one call to the service, not two), and a settlement that no
    acquire follows reaches the service on its own; the slot is never granted twice."""
    import threading

    from recovlm.eval.executors.ray_services import ClusterRateLimiter, RateLimitService

    actor = ray.remote(RateLimitService).options(num_cpus=0, max_concurrency=100).remote(
        None, None, 1)
    limiter = ClusterRateLimiter(actor, flush_s=1.0)
    limiter.acquire(10)
    granted, go = threading.Event(), threading.Event()

    def other():
        limiter.acquire(10)
        granted.set()
        go.wait(timeout=10)
        limiter.settle(10, 10)  # and acquire at once: that call carries the settlement
        limiter.acquire(10)
        limiter.settle(10, 10)  # no acquire after it: it goes on its own

    thread = threading.Thread(target=other)
    thread.start()
    time.sleep(0.5)
    assert not granted.is_set()  # the one slot is held
    limiter.settle(10, 10)  # queued; its flush gives the waiting thread the slot
    assert granted.wait(timeout=10)
    stats = ray.get(actor.stats.remote())
    assert stats["granted"] == 2 and stats["in_flight"] == 1 and stats["peak"] == 1
    go.set()
    thread.join(timeout=10)
    for _ in range(100):
        stats = ray.get(actor.stats.remote())
        if stats["in_flight"] == 0:
            break
        time.sleep(0.05)
    assert stats["in_flight"] == 0 and stats["granted"] == stats["settled"] == 3
    assert stats["peak"] == 1
    assert stats["calls"] == 5  # 3 acquires, 2 settlements on their own, 1 carried
    ray.kill(actor)


def test_a_process_keeps_its_slot_between_calls_and_gives_it_back_when_idle(local_ray):
    """A cap of one slot and no rpm/tpm: the process that holds the slot takes it again for
    its next call without asking the service; another process waits until the slot has been
    unused for keep_s, then gets it; the service never grants more than the one."""
    import threading

    from recovlm.eval.executors.ray_services import ClusterRateLimiter, RateLimitService

    actor = ray.remote(RateLimitService).options(num_cpus=0, max_concurrency=100).remote(
        None, None, 1)
    one, two = (ClusterRateLimiter(actor, keep_s=0.3) for _ in range(2))
    for _ in range(3):
        one.acquire(10)
        one.settle(10, 10)
    assert (one.asked, one.reused) == (1, 2)
    t0 = time.monotonic()
    got = threading.Event()
    waiter = threading.Thread(target=lambda: (two.acquire(10), got.set()))
    waiter.start()
    assert got.wait(timeout=10)
    assert time.monotonic() - t0 >= 0.25  # not before the kept slot went back
    stats = ray.get(actor.stats.remote())
    assert stats["granted"] == 2 and stats["peak"] == 1 and stats["in_flight"] == 1
    ray.kill(actor)


def test_the_cluster_cache_replays_with_no_server(local_ray, tmp_path):
    cache = tmp_path / "cache.sqlite"
    server = _timed_server(0.0)
    try:
        recorded = run_all(RayExecutor(workers=2),
                           model_jobs(tmp_path, 4, server, cache=str(cache), cache_mode="use"))
        assert len(server.requests) == 4
        again = run_all(RayExecutor(workers=1),  # one actor: each call is a hit
                        model_jobs(tmp_path, 4, server, cache=str(cache), cache_mode="use"))
        assert len(server.requests) == 4  # every answer came from the cache
    finally:
        server.close()
    replayed = run_all(RayExecutor(workers=2),
                       model_jobs(tmp_path, 4, server, cache=str(cache), cache_mode="replay"))
    queries = [q for r in (again, replayed) for e in r.values() for st in e["steps"]
               for q in st["queries"]]
    assert queries and all(q["cached"] and q["http_attempts"] == 0 for q in queries)
    assert answered(recorded) == answered(again) == answered(replayed)
    assert b"sk-test-RAYKEY" not in cache.read_bytes()


def _default_sigint() -> None:
    # as in a terminal: a pytest started in the background (SIGINT ignored, which its
    # children inherit) still sees the driver take Ctrl-C
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli(*args: str, env: dict | None = None, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "recovlm.cli", *args],
                            env={**os.environ, "COLUMNS": "200", **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=_default_sigint, **kw)


def test_executor_ray_without_ray_is_one_line(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from recovlm.cli import main; "
            f"sys.argv = ['recovlm', 'bench', 'smoke', '--executor', 'ray', '--out', "
            f"{str(tmp_path / 'o')!r}]; main()")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "200"}, timeout=120)
    assert done.returncode != 0
    assert "Traceback" not in done.stdout + done.stderr
    errors = [line for line in (done.stdout + done.stderr).splitlines() if "error" in line]
    assert len(errors) == 1 and "pip install 'recovlm[ray]'" in errors[0], errors
    assert not (tmp_path / "o").exists()


def test_address_without_ray_executor_is_refused(tmp_path):
    done = subprocess.run([sys.executable, "-m", "recovlm.cli", "bench", "smoke", "--address",
                           "auto", "--out", str(tmp_path / "o")], capture_output=True,
                          text=True, env={**os.environ, "COLUMNS": "200"}, timeout=120)
    assert done.returncode != 0 and "needs --executor ray" in done.stdout + done.stderr


#: Ray's processes that must not outlive the driver (its dashboard and runtime-env agents,
#: which ray[default] adds, ignore a dead driver for minutes: Ray's own limitation)
CORE = ("gcs_server", "raylet", "SimulatorWorker", "RateLimitService", "CacheService")


def _session_alive(sid: int) -> list[str]:
    from tests.raycluster import _session

    names = []
    for pid in _session(sid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if any(name in cmd for name in CORE):
            names.append(cmd[:80])
    return names


def _kill_session(proc: subprocess.Popen) -> None:
    """SIGKILL what is left of the driver's session (what outlives it past the core
    processes checked above: Ray's agents, which would sit out a SIGTERM's grace period)."""
    from tests.raycluster import _session

    for _ in range(50):
        left = _session(proc.pid)
        if not left:
            break
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.1)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        pass


SIX = """
name: six
episodes: 6
seed: 2
save_frames: false
executor: ray
groups:
  - tasks: [target-reach]
    policies: [reference]
"""


@pytest.mark.parametrize("how", ["ctrl-c", "sigkill"])
def test_driver_interrupted_then_resume_finishes(local_ray, tmp_path, monkeypatch, how):
    """Ctrl-C (SIGINT) or SIGKILL of the driver (a ``recovlm bench`` that started a Ray of
    its own) after its first episode: it leaves no Ray process behind, keeps the episodes it
    wrote, and a resumed sweep finishes it with each episode once (the executor named by the
    config, ``executor: ray``; run here on the module's Ray, so that it starts no other)."""
    cfg = tmp_path / "six.yaml"
    cfg.write_text(SIX)
    out = tmp_path / "out"
    log = out / "target-reach__reference__-__-" / "episodes.jsonl"
    proc = _cli("bench", str(cfg), "--out", str(out), "--workers", "2")
    try:
        deadline = time.time() + 180
        while time.time() < deadline and proc.poll() is None and not (
                log.exists() and read_episodes(log)):
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()[0]
        proc.send_signal(signal.SIGINT if how == "ctrl-c" else signal.SIGKILL)
        output = proc.communicate(timeout=60)[0]
        if how == "ctrl-c":
            assert proc.returncode != 0 and "Traceback" not in output, output
        deadline = time.time() + 30  # Ray's own processes share the driver's fate
        while time.time() < deadline and _session_alive(proc.pid):
            time.sleep(0.2)
        assert not _session_alive(proc.pid)
    finally:
        _kill_session(proc)
    kept = len(read_episodes(log))
    assert 1 <= kept < 6
    import recovlm.eval.executors.ray as ray_mod

    made = []
    real = ray_mod.RayExecutor
    monkeypatch.setattr(ray_mod, "RayExecutor", lambda *a, **k: made.append(real(*a, **k))
                        or made[-1])
    again = run_bench(load_plan(str(cfg)), out, BenchOptions(resume=True))
    assert not again.errors and again.ran == 6 - kept
    assert len(made) == 1  # the config's executor
    assert sorted(e["episode"] for e in read_episodes(log)) == list(range(6))


def test_an_outage_stops_the_sweep_and_resume_redoes_only_what_was_not_written(local_ray,
                                                                                tmp_path):
    """The model server refuses the key after two answers: the sweep dispatches nothing new,
    records no episode of the outage, and ``--resume`` with a healthy server runs the rest."""
    from tests.conftest_servers import openai_error

    server = make_openai_server()
    try:
        server.push(STOP, STOP)
        server.default = openai_error(401, "invalid api key")
        cfg = tmp_path / "m.yaml"
        cfg.write_text(MODEL_CELL.format(url=server.url))
        plan = load_plan(str(cfg))
        out = tmp_path / "out"
        first = run_bench(plan, out, BenchOptions(executor="ray", max_concurrency=1))
        assert first.outage, first.errors
        log = next(out.glob("*/episodes.jsonl"))
        kept = sorted(e["episode"] for e in read_episodes(log))
        assert len(kept) == 2 and first.ran == 2  # the two answers, whichever episodes got them
        assert len(first.errors) >= 1  # the episode(s) that met the outage: not written
        server.default = chat_reply(STOP)
        again = run_bench(plan, out, BenchOptions(executor="ray", resume=True))
        assert not again.errors and again.ran == 4
        assert sorted(e["episode"] for e in read_episodes(log)) == list(range(6))
    finally:
        server.close()


MODEL_CELL = """
name: m
episodes: 6
seed: 1
save_frames: false
base_url: {url}/v1
groups:
  - tasks: [target-reach]
    policies: [vlm]
    strategies: [recovlm_relative]
    models: ["openai:fake"]
"""


from tests.eval.test_tasklevel_bench import SHARED_CFG as SUITES  # noqa: E402  (two suite cells)


def test_task_level_cells_run_on_the_cluster_and_give_the_local_records(local_ray, tmp_path,
                                                                         monkeypatch):
    """Under --executor ray the suites' trial samples are jobs of the simulator actors, like
    the motion episodes (rendered, answered and their plans executed there, not in the
    driver), and the records equal those of a sweep that did everything in one process."""
    import recovlm.eval.executors.ray as ray_mod

    sent = []
    real_run = ray_mod.SimulatorWorker.run

    class Watched(ray_mod.RayExecutor):
        def submit(self, jobs):
            jobs = list(jobs)
            sent.extend(job.kind for job in jobs)
            super().submit(jobs)

    monkeypatch.setattr(ray_mod, "RayExecutor", Watched)
    assert real_run  # the actors' entry point runs every kind
    cfg = tmp_path / "suites.yaml"
    cfg.write_text(SUITES)
    plan = load_plan(str(cfg))
    monkeypatch.setenv("RECOVLM_TRIALS_DIR", str(tmp_path / "trials-ray"))
    res = run_bench(plan, tmp_path / "ray", BenchOptions(executor="ray"))
    assert not res.errors and res.trials == 2
    assert sent == ["task-level", "task-level"]  # both cells' samples went to the cluster
    assert (tmp_path / "trials-ray" / "lego-place" / "stack" / "collapse" / "seed3" /
            "executions").is_dir()
    monkeypatch.setenv("RECOVLM_TRIALS_DIR", str(tmp_path / "trials-local"))
    run_bench(plan, tmp_path / "local", BenchOptions())
    for cell in ("lego-pick__reference__-__-", "lego-place__reference__-__-"):
        a, b = (read_episodes(tmp_path / d / cell / "episodes.jsonl") for d in ("ray", "local"))
        # the same records, timing aside (each sweep has its own trial folder)
        same = [{k: v for k, v in strip(json.loads(json.dumps(r).replace(f"trials-{d}", "t")))
                 .items() if k != "trial_generation_s"} for r, d in ((a[0], "ray"), (b[0], "local"))]
        assert same[0] == same[1] and len(a) == len(b) == 1
        assert a[0]["metrics"]["recovered"] == 1.0


def test_a_ray_started_here_is_sent_only_the_environment_it_lacks(local_ray, monkeypatch):
    """The module's Ray was started by this process (``connect``), so its workers have this
    process's ``MUJOCO_GL``: the actors get no ``runtime_env`` (and can start in the idle
    workers Ray prestarted); a value changed since goes to them."""
    from recovlm.eval.executors.ray import runtime_env

    assert os.environ.get("MUJOCO_GL")
    assert runtime_env() == {}
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert runtime_env() == {"env_vars": {"MUJOCO_GL": "osmesa"}}
