"""A real Ray cluster of two nodes on this machine, for the multi-node tests and benchmarks:
``ray start --head --block`` and a second ``ray start --address --block`` (its own raylet,
its own node id), each in its own session on free ports, so that stopping it kills its
processes only (never ``ray stop``, which would stop every Ray on the machine)."""

from __future__ import annotations

import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(sid: int) -> list[int]:
    """The live processes of session ``sid`` (from /proc)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            pids.append(int(entry))
    return pids


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def _wait(ok: Any, what: str, timeout: float = 90.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if ok():
            return
        time.sleep(0.2)
    raise RuntimeError(f"timed out waiting for {what}")


def alive_nodes() -> int:
    import ray

    return sum(1 for n in ray.nodes() if n["Alive"])


def _ray_cli() -> str:
    return str(Path(sys.executable).with_name("ray"))


class TwoNodeCluster:
    """``with TwoNodeCluster(cpus_per_node=1) as c: ray.init(address=c.address)``.
    ``env`` is the environment of both raylets (and so of their workers)."""

    def __init__(self, cpus_per_node: int = 1, object_store_mb: int = 100,
                 env: dict[str, str] | None = None, log_monitor: bool = True):
        self.cpus, self.store = cpus_per_node, object_store_mb * 1024 * 1024
        #: False: no log monitor on either node (nothing streams workers' output to a driver;
        #: recovlm connects with log_to_driver=False, so a sweep needs none)
        self.log_monitor = log_monitor
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", **(env or {})}
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        # `ray start --head` records its address for a later bare ray.init(); put back what
        # was there, so no process on this machine is pointed at a cluster that is gone
        self.current = Path(os.environ.get("RAY_TMPDIR", "/tmp")) / "ray" / "ray_current_cluster"
        self.previous = self.current.read_text() if self.current.exists() else None

    def _start(self, *args: str) -> subprocess.Popen:
        cmd = [_ray_cli(), "start", "--block", f"--num-cpus={self.cpus}",
               f"--object-store-memory={self.store}", "--disable-usage-stats",
               f"--dashboard-agent-listen-port={free_port()}",
               f"--dashboard-agent-grpc-port={free_port()}",
               f"--runtime-env-agent-port={free_port()}",
               f"--metrics-export-port={free_port()}",
               f"--node-manager-port={free_port()}",  # fixed: kill_node_id finds it by port
               *([] if self.log_monitor else ["--include-log-monitor=false"]),
               *args]
        proc = subprocess.Popen(cmd, env=self.env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        self.procs.append(proc)
        return proc

    def start_node(self) -> None:
        """One more raylet joining the head (on the same machine: its own node id)."""
        self._start(f"--address={self.address}", "--node-ip-address=127.0.0.1")

    def __enter__(self) -> "TwoNodeCluster":
        try:
            client = ([f"--ray-client-server-port={free_port()}"]  # not Ray's fixed 10001
                      if importlib.util.find_spec("grpc") else [])  # (ray[client] only)
            self._start("--head", f"--port={self.port}", "--node-ip-address=127.0.0.1",
                        "--include-dashboard=false", *client)
            _wait(lambda: _accepts(self.port), "the head node's GCS")
            self.start_node()
        except BaseException:
            self.stop()
            raise
        return self

    def connect(self, nodes: int = 2) -> None:
        """``ray.init`` this process into the cluster, once ``nodes`` nodes are alive."""
        import ray

        ray.init(address=self.address, log_to_driver=False, configure_logging=False)
        _wait(lambda: alive_nodes() >= nodes, f"{nodes} alive nodes")

    def kill_node_id(self, node_id: str) -> None:
        """Stop the node ``node_id`` (its raylet and workers: as a lost machine goes); never
        the head, whose loss is the cluster's."""
        import ray

        port = next(n["NodeManagerPort"] for n in ray.nodes() if n["NodeID"] == node_id)
        for i, proc in enumerate(self.procs):
            for pid in _session(proc.pid):
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                if cmd and cmd[0].endswith(b"raylet") and \
                        f"--node_manager_port={port}".encode() in cmd:
                    if i == 0:
                        raise RuntimeError("that node is the head")
                    self._stop(proc)
                    return
        raise RuntimeError(f"no raylet of this cluster has node id {node_id}")

    @staticmethod
    def _stop(proc: subprocess.Popen) -> None:
        """Every process of the node's session (Ray's workers set their own process group,
        so a group kill would miss them): SIGTERM, then SIGKILL for what is left."""
        for sig, pause in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 0.0)):
            left = _session(proc.pid)
            for pid in left:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            t0 = time.monotonic()
            while pause and _session(proc.pid) and time.monotonic() - t0 < pause:
                time.sleep(0.1)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass

    def stop(self) -> None:
        for proc in reversed(self.procs):
            self._stop(proc)
        try:
            if self.previous is not None:
                self.current.write_text(self.previous)
            elif self.current.exists() and str(self.port) in self.current.read_text():
                self.current.unlink()
        except OSError:
            pass

    def __exit__(self, *exc: Any) -> None:
        self.stop()
