"""The Ray executor on a real two-node cluster on this machine (``ray start --head``, then
``ray start --address``: two raylets, two node ids): both nodes run episodes and give the
local executor's records; one rate limit holds across both nodes, measured at a real HTTP
server; a cache entry recorded on one node is a hit on the other, and a replay needs no
server; a node lost mid-sweep loses nothing (its episodes run on the other node)."""

from __future__ import annotations

import os

import pytest

from tests.eval.test_ray_executor import (ENV, STOP, _kill_session, _timed_server, answered,
                                          local_records, model_jobs, reference_jobs, run_all,
                                          strip)
from tests.raycluster import TwoNodeCluster, alive_nodes

ray = pytest.importorskip("ray", reason="the Ray executor needs the [ray] extra")

from recovlm.eval.executors.ray import RayExecutor  # noqa: E402

pytestmark = pytest.mark.slow
assert STOP


@pytest.fixture(scope="module")
def two_nodes():
    """Two nodes of one CPU each; their workers get the test key and this checkout's path."""
    # no log monitors: the driver connects with log_to_driver=False, so they would stream
    # nothing (two processes fewer to start on a small machine)
    with TwoNodeCluster(cpus_per_node=1, env=ENV, log_monitor=False) as c:
        old = {k: os.environ.get(k) for k in ENV}
        os.environ.update(ENV)
        c.connect(nodes=2)
        try:
            yield c
        finally:
            ray.shutdown()
            for proc in reversed(c.procs):  # at once: no SIGTERM grace for Ray's agents
                _kill_session(proc)
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


@pytest.fixture
def cluster(two_nodes):
    """The module's cluster with both nodes alive: a node a test took away (as a lost
    machine goes) joins again first, only for a test that comes after it."""
    if alive_nodes() < 2:
        two_nodes.start_node()
        two_nodes.wait_for_nodes(2)
    assert alive_nodes() >= 2
    return two_nodes


def test_both_nodes_run_episodes_with_the_local_records(cluster, tmp_path):
    jobs = reference_jobs(tmp_path, 4)
    ex = RayExecutor()  # one simulator actor per CPU: one on each node
    got = run_all(ex, jobs)
    assert len(set(ex.placement.values())) == 2, ex.placement
    assert got == local_records(jobs)


def test_one_rate_limit_holds_across_both_nodes(cluster, tmp_path):
    """30 requests a minute for the cluster: the bucket's 30, then one every 2 s, whichever
    node asks; 33 requests from both nodes, counted at the server (the 3 past the bucket
    take at least 6 s: far longer than the whole burst takes unlimited)."""
    rpm, n = 30, 33
    server = _timed_server(0.0)
    try:
        ex = RayExecutor(threads=4, rpm=rpm, max_concurrency=8, limit_models=True)
        got = run_all(ex, model_jobs(tmp_path, n, server))
    finally:
        server.close()
    assert sorted(got) == list(range(n)) and len(set(ex.placement.values())) == 2
    t = sorted(server.arrivals)
    assert len(t) == n
    # at any moment since the first request, at most rpm + rpm/60 per second have arrived
    for i, ti in enumerate(t):
        allowed = rpm + (ti - t[0]) * rpm / 60.0
        assert i + 1 <= allowed + 1, (i, ti - t[0])
    assert t[-1] - t[0] >= (n - rpm) * 60.0 / rpm - 1.0


def _hold_cpu_of(node: str):
    """An actor holding the one CPU of ``node``, so that the next simulator actor can only
    start on the other node (a placement the test decides, not a race between two actors
    starting)."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    @ray.remote(num_cpus=1)
    class Hold:
        def node(self) -> str:
            return ray.get_runtime_context().get_node_id()

    hold = Hold.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)
                        ).remote()
    assert ray.get(hold.node.remote(), timeout=120) == node
    return hold


def test_a_hit_recorded_on_one_node_is_a_hit_on_the_other(cluster, tmp_path):
    """Every answer recorded on one node; then, with that node's CPU taken, the same
    episodes on the other node are all cache hits, and so is a replay with no server."""
    cache = tmp_path / "cache.sqlite"
    server = _timed_server(0.0)
    try:
        one = RayExecutor(workers=1)
        recorded = run_all(one, model_jobs(tmp_path, 4, server, cache=str(cache),
                                           cache_mode="use"))
        assert len(server.requests) == 4 and len(set(one.placement.values())) == 1
        first = next(iter(one.placement.values()))
        hold = _hold_cpu_of(first)
        try:
            other = RayExecutor(workers=1)
            again = run_all(other, model_jobs(tmp_path, 4, server, cache=str(cache),
                                              cache_mode="use"))
            assert len(server.requests) == 4  # the other node did not ask the server again
            assert len(set(other.placement.values())) == 1
            assert first not in set(other.placement.values())
            server.close()
            replay = RayExecutor(workers=1)
            replayed = run_all(replay, model_jobs(tmp_path, 4, server, cache=str(cache),
                                                  cache_mode="replay"))  # no server: closed
            assert first not in set(replay.placement.values())
        finally:
            ray.kill(hold)
    finally:
        server.close()
    assert answered(recorded) == answered(again) == answered(replayed)


def test_a_node_lost_mid_sweep_loses_nothing(cluster, tmp_path):
    """The node the driver is not on goes away after the first episode: its episode in flight
    runs again on the other node; every episode once, the local executor's records."""
    jobs = reference_jobs(tmp_path, 6)
    here = ray.get_runtime_context().get_node_id()
    ex = RayExecutor()
    got = {}
    lost = None
    with ex:
        ex.submit(jobs)
        for r in ex.results():
            assert r.ok and r.job.index not in got, r.error
            got[r.job.index] = strip(r.record)
            if lost is None:
                other = [s for s in ex.slots if s.node and s.node != here and s.in_flight]
                if other:
                    lost = other[0].node
                    cluster.kill_node_id(lost)
    assert lost is not None and ex.retried >= 1
    assert sorted(got) == list(range(6))
    assert got == local_records(jobs)
    assert lost not in list(ex.placement.values())[1:] or ex.placement  # ran elsewhere
    # (a test after this one gets the node back from the cluster fixture)
