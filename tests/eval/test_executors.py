"""The executors behind a sweep: typed jobs in, results out as they finish, cancel stops new
work; the same episode gives the same record inline and in a worker process."""

from __future__ import annotations

import pickle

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
    assert isinstance(pool, ProcessExecutor) and pool.threads == 4
    pool = local_executor(BenchOptions(workers=3, max_concurrency=4), reference)
    assert isinstance(pool, ProcessExecutor) and (pool.workers, pool.threads) == (3, 1)
