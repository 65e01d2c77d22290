"""The executors behind a sweep: typed jobs in, results out as they finish, cancel stops new
work; the same episode gives the same record inline and in a worker process."""

from __future__ import annotations

import pickle

import pytest

from recovlm.eval.executors import (EpisodeJob, Executor, InlineExecutor, ProcessExecutor,
                                    local_executor)
from recovlm.eval.options import BenchOptions
from recovlm.eval.runner import episode_seeds


def _jobs(tmp_path, n: int, policy_options: dict | None = None) -> list[EpisodeJob]:
    options = {"task": "target-reach", **(policy_options or {})}
    return [EpisodeJob("target-reach__reference__-__-", "target-reach", "reference", options,
                       i, s, str(tmp_path), False)
            for i, s in enumerate(episode_seeds(3, n))]


def _strip(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "wall_s"}


def test_both_executors_speak_the_protocol_and_jobs_pickle(tmp_path):
    assert isinstance(InlineExecutor(), Executor)
    assert isinstance(ProcessExecutor(1), Executor)
    job = _jobs(tmp_path, 1)[0]
    assert pickle.loads(pickle.dumps(job)) == job


def test_inline_and_process_give_the_same_records(tmp_path):
    jobs = _jobs(tmp_path, 2)
    got = {}
    for name, executor in (("inline", InlineExecutor()), ("process", ProcessExecutor(2))):
        with executor:
            executor.submit(jobs)
            results = list(executor.results())
        assert all(r.ok for r in results), [r.error for r in results]
        got[name] = {r.job.index: _strip(r.record) for r in results}
    assert sorted(got["inline"]) == [0, 1]
    assert got["inline"] == got["process"]


def test_cancel_starts_no_new_job_and_lets_the_one_in_flight_finish(tmp_path):
    for executor in (InlineExecutor(), ProcessExecutor(1)):
        jobs = _jobs(tmp_path, 5)
        with executor:
            executor.submit(jobs)
            results = []
            for r in executor.results():
                results.append(r)
                executor.cancel()
        assert 1 <= len(results) < len(jobs) and all(r.ok for r in results)


def test_a_bad_job_is_an_error_result_not_a_crash(tmp_path):
    job = _jobs(tmp_path, 1)[0]
    bad = EpisodeJob(job.cell, job.task, "no-such-policy", job.policy_options, 0, job.seed,
                     job.out, False)
    for executor in (InlineExecutor(), ProcessExecutor(1)):
        with executor:
            executor.submit([bad, job])
            results = sorted(executor.results(), key=lambda r: r.job.policy)
        assert [r.ok for r in results] == [False, True]
        assert not results[0].fatal
        assert results[0].error.startswith("UnknownPolicyError") and "no-such-policy" in results[0].error


def test_local_executor_uses_threads_only_for_model_cells(tmp_path):
    reference = _jobs(tmp_path, 2)
    model = _jobs(tmp_path, 2, {"vlm": "literal:"})
    assert isinstance(local_executor(BenchOptions(workers=1), reference), InlineExecutor)
    pool = local_executor(BenchOptions(workers=1, max_concurrency=4), model)
    assert isinstance(pool, InlineExecutor) and pool.threads == 4  # threads here
    pool = local_executor(BenchOptions(workers=3, max_concurrency=4), reference)
    assert isinstance(pool, ProcessExecutor) and (pool.workers, pool.threads) == (3, 1)


# ------------------------------------------------------------------ the worker processes

def test_workers_start_loaded_and_see_the_environment_of_now(monkeypatch):
    """Workers are forks of a fork server that imported MuJoCo (not spawned from scratch),
    and each executor's workers get the parent's environment as it is when they start, not
    as it was when the server started (probed by a job of the toy kind, which the workers
    know from the parent's table of kinds)."""
    import os
    import sys

    from recovlm.eval.executors.local import ProcessExecutor
    from recovlm.eval.kinds import KINDS
    from tests.eval.toy_kind import ToyJob

    if not sys.platform.startswith("linux"):
        pytest.skip("workers are forked from a fork server on Linux only (spawned elsewhere)")
    monkeypatch.setitem(KINDS, "toy", ("tests.eval.toy_kind:TOY", ("toy-count",)))
    monkeypatch.delenv("RECOVLM_PROBE", raising=False)

    def probe() -> dict:
        with ProcessExecutor(1) as ex:
            ex.submit([ToyJob("c", 0, 7)])
            (res,) = list(ex.results())
        assert res.ok, res.detail
        return res.record

    first = probe()
    monkeypatch.setenv("RECOVLM_PROBE", "set after the server started")
    second = probe()
    assert first["probe"] is None and second["probe"] == "set after the server started"
    assert first["mujoco_loaded"] and second["mujoco_loaded"]  # preloaded by the server
    assert os.getpid() not in (first["pid"], second["pid"])


def test_a_killed_sweep_leaves_no_worker_or_server_behind(tmp_path):
    """SIGKILL of a ``bench --workers 2`` mid-sweep: its worker processes and its fork server
    are gone within seconds (the server exits when its parent does; the workers die with the
    server, PR_SET_PDEATHSIG)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from recovlm.eval.records import read_episodes
    from tests.raycluster import _session

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("name: k\nepisodes: 8\nseed: 5\nsave_frames: false\ngroups:\n"
                   "  - tasks: [target-reach]\n    policies: [reference]\n")
    log = tmp_path / "out" / "target-reach__reference__-__-" / "episodes.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "recovlm.cli", "bench", str(cfg), "--out",
                             str(tmp_path / "out"), "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.time() + 180
        while time.time() < deadline and proc.poll() is None and not read_episodes(log):
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        assert len(_session(proc.pid)) >= 4  # the sweep, the server, two workers
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 15
        while time.time() < deadline and _session(proc.pid):
            time.sleep(0.1)
        assert not _session(proc.pid)
    finally:
        for pid in _session(proc.pid):
            os.kill(pid, signal.SIGKILL)
