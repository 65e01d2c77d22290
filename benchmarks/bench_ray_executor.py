"""Throughput of ``recovlm bench --executor ray`` on a two-node Ray cluster on this machine
against the local executor, in the same run; results go into docs/benchmarks.md (sweep
harness section, "Ray executor").

    .venv/bin/python benchmarks/bench_ray_executor.py [--episodes 32] [--repeats 3]

The workload is model-bound by design: ``target-reach`` with the ``vlm`` policy
(``recovlm_relative``, one query a step, 20 steps) against the tests' OpenAI-compatible
server in its own process, answering every request after 500 ms ("up": the episode runs to its
step limit), at ``--max-concurrency 32``. Local: ``--workers 2`` (2 processes x 16 episode
threads). Ray: a two-node cluster (``ray start --head`` + ``ray start --address``, 1 CPU each,
``--include-log-monitor=false`` unless ``--log-monitor``;
2 simulator actors x 16 threads, model calls capped at 32 by the cluster's limit actor). The
two are run alternately, ``repeats`` times each; the figure is model calls per second of the
sweep's wall time (``BenchResult.wall_s``: actors or worker processes started, episodes, the
tables), its median, and the ratio Ray / local. The cluster's own start (about 20 s here) is
not counted: a cluster is started once for many sweeps.

Printed besides: the load average before and after each run, the paired ratios (each Ray run
over the local run just before it), and the CPU seconds per model call of every process the
benchmark started (this one, the server, the local workers, the cluster's raylets, actors and
agents: sampled from /proc every 0.2 s), which depends much less on what else the machine
runs than the wall does. On Linux with autogroup scheduling (``/proc/sys/kernel/
sched_autogroup_enabled``), a loaded machine shares its CPUs by session: the cluster's two
nodes are two sessions and the local executor's workers share this one, so under load the
wall favours Ray; compare walls on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_SERVER = """
import sys
sys.path.insert(0, {root!r})
from tests.conftest_servers import Reply, chat_reply, make_openai_server
server = make_openai_server()
server.counted = 0
reply = chat_reply('{{"action": "up"}}')
server.default = Reply(status=reply.status, body=reply.body, delay_s={latency})
print(server.url, flush=True)
sys.stdin.read()
"""

CONFIG = """
name: ray-throughput
episodes: {episodes}
seed: 0
save_frames: false
base_url: {url}/v1
groups:
  - tasks: [target-reach]
    policies: [vlm]
    strategies: [recovlm_relative]
    models: ["openai:fake"]
"""


class CPUSampler:
    """CPU seconds of the processes under ``roots`` (and their descendants) while open, by
    kind (a Ray worker by its title, ``ray::SimulatorWorker``; others by command)."""

    TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def __init__(self, roots: list[int], period: float = 0.2):
        self.roots, self.period = set(roots), period
        self.seen: dict[tuple[int, int], list] = {}  # (pid, start) -> [kind, first, last]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    @staticmethod
    def _procs() -> dict[int, tuple[int, str, float, int]]:
        out = {}
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                head, tail = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)
            except (OSError, ValueError):
                continue
            f = tail.split()
            out[int(entry)] = (int(f[1]), head.split("(", 1)[1],
                               (int(f[11]) + int(f[12])) / CPUSampler.TICK, int(f[19]))
        return out

    @staticmethod
    def _kind(pid: int, comm: str) -> str:
        if comm.startswith("ray::"):
            return comm
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, UnicodeDecodeError):
            return comm
        for kind in ("raylet", "gcs_server", "dashboard_agent", "runtime_env_agent",
                     "log_monitor", "monitor.py", "dashboard.py", "ray start", "spawn_main",
                     "make_openai_server", "default_worker"):
            if kind in cmd:
                return {"spawn_main": "local worker", "make_openai_server": "server"}.get(
                    kind, kind)
        return "driver" if pid == os.getpid() else comm

    def _sample(self, first: bool = False) -> None:
        procs = self._procs()
        keep: set[int] = set()
        for pid in procs:
            chain, p = [], pid
            while p and p not in keep and p not in self.roots and p in procs:
                chain.append(p)
                p = procs[p][0]
            if p in keep or p in self.roots:
                keep.update(chain)
        for pid in keep | (self.roots & set(procs)):
            _, comm, cpu, start = procs[pid]
            entry = self.seen.get((pid, start))
            if entry is None:
                self.seen[(pid, start)] = [self._kind(pid, comm), cpu if first else 0.0, cpu]
            else:
                entry[2] = cpu
                if comm.startswith("ray::") and comm != "ray::IDLE":
                    entry[0] = comm

    def _loop(self) -> None:
        while not self.stop.wait(self.period):
            self._sample()

    def __enter__(self) -> "CPUSampler":
        self._sample(first=True)
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()
        self._sample()

    def by_kind(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for kind, first, last in self.seen.values():
            out[kind] = out.get(kind, 0.0) + last - first
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def sweep(cfg: Path, out: Path, executor: str) -> tuple[float, int]:
    """(wall seconds, model calls) of one sweep into a fresh ``out``."""
    from recovlm.eval.bench import run_bench
    from recovlm.eval.config import load_plan
    from recovlm.eval.options import BenchOptions

    shutil.rmtree(out, ignore_errors=True)
    opts = BenchOptions(workers=2, max_concurrency=32, executor=executor)
    res = run_bench(load_plan(str(cfg)), out, opts)
    assert not res.errors, res.errors
    calls = sum(s.get("queries", 0) for s in res.cells.values())
    if not calls:  # older summaries: count the steps' queries
        import json
        calls = sum(len(st["queries"]) for log in out.glob("*/episodes.jsonl")
                    for line in log.read_text().splitlines()
                    for st in json.loads(line)["steps"])
    return res.wall_s, calls


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--latency", type=float, default=0.5)
    ap.add_argument("--log-monitor", action="store_true",
                    help="run Ray's log monitor on both nodes (by default none: recovlm "
                         "connects with log_to_driver=False, so it streams nothing)")
    args = ap.parse_args()
    os.environ.setdefault("OPENAI_API_KEY", "sk-bench-not-a-key")
    os.environ.setdefault("PYTHONPATH", str(ROOT / "src"))
    proc = subprocess.Popen([sys.executable, "-c", _SERVER.format(root=str(ROOT),
                                                                  latency=args.latency)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()
    tmp = Path(tempfile.mkdtemp(prefix="bench-ray-"))
    cfg = tmp / "cfg.yaml"
    cfg.write_text(CONFIG.format(episodes=args.episodes, url=url))
    import ray

    from tests.raycluster import TwoNodeCluster

    rates: dict[str, list[float]] = {"local": [], "ray": []}
    cpu: dict[str, list[float]] = {"local": [], "ray": []}
    print(f"load average (1/5/15 min) at the start: {load()}", flush=True)
    try:
        print(f"cluster: 2 nodes x 1 CPU, log monitor {'on' if args.log_monitor else 'off'}",
              flush=True)
        with TwoNodeCluster(cpus_per_node=1, log_monitor=args.log_monitor) as cluster:
            cluster.connect(nodes=2)
            roots = [os.getpid()] + [p.pid for p in cluster.procs]
            try:
                for r in range(args.repeats):
                    for name in ("local", "ray"):
                        before = load()
                        with CPUSampler(roots) as sampler:
                            wall, calls = sweep(cfg, tmp / f"{name}{r}", name)
                        rates[name].append(calls / wall)
                        kinds = sampler.by_kind()
                        cpu[name].append(sum(kinds.values()) / calls * 1000)
                        top = ", ".join(f"{k} {v:.1f}" for k, v in list(kinds.items())[:6])
                        print(f"{name} #{r}: {calls} calls in {wall:.1f} s = "
                              f"{calls / wall:.1f} calls/s; load {before} -> {load()}; "
                              f"CPU {cpu[name][-1]:.0f} ms a call ({top} s)", flush=True)
            finally:
                ray.shutdown()
    finally:
        proc.stdin.close()
        proc.wait(timeout=10)
        shutil.rmtree(tmp, ignore_errors=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}")
    print("| executor | runs | calls/s (median) | range |\n|---|---|---|---|")
    for k, v in rates.items():
        print(f"| {k} | {len(v)} | {med[k]:.1f} | {min(v):.1f}-{max(v):.1f} |")
    paired = [b / a for a, b in zip(rates["local"], rates["ray"])]
    print(f"\nratio of the medians ray / local: {med['ray'] / med['local']:.2f}; paired "
          f"(each ray run over the local run before it): "
          f"{' / '.join(f'{x:.2f}' for x in paired)}, median {statistics.median(paired):.2f}")
    print("CPU ms a model call (median; every process started for the run, the idle "
          "cluster's included): "
          + ", ".join(f"{k} {statistics.median(v):.0f}" for k, v in cpu.items()))
    print(f"load average at the end: {load()}")


if __name__ == "__main__":
    main()
