"""A real Ray cluster of two nodes on this machine, for the multi-node tests and benchmarks:
``ray start --head --block`` and a second ``ray start --address --block`` (its own raylet,
its own node id), each in its own session on free ports, so that stopping it kills its
processes only (never ``ray stop``, which would stop every Ray on the machine).

Every wait has a deadline that holds on a loaded 2-core machine (:data:`START_DEADLINE_S`,
``RECOVLM_TEST_RAY_START_S`` overrides it) and watches the ``ray start`` process too: a node
whose ``ray start`` exits (a port taken between :func:`free_port` and its bind, say) fails at
once, and the head is started again once on fresh ports; a failure says what did not come up,
how long it waited, the machine's load, and the last lines ``ray start`` printed."""

from __future__ import annotations

import importlib.util
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: seconds a node may take to come up: generous, because two busy loops beside the suite on
#: 2 cores slow Ray's many processes' start several times
START_DEADLINE_S = float(os.environ.get("RECOVLM_TEST_RAY_START_S", "240"))


class ClusterStartError(RuntimeError):
    """A node of the test cluster did not come up (the message says which part and why)."""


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


def _tail(path: Path | None, lines: int = 8) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace") if path else ""
    except OSError:
        return ""
    return " | ".join(text.strip().splitlines()[-lines:])


def _wait(ok: Any, what: str, timeout: float | None = None,
          procs: list[subprocess.Popen] | None = None) -> None:
    """Poll ``ok()`` until it holds; fail at once if one of ``procs`` (``ray start --block``
    processes) has exited, and after ``timeout`` seconds otherwise, naming ``what``."""
    timeout = START_DEADLINE_S if timeout is None else timeout
    t0 = time.monotonic()
    while True:
        if ok():
            return
        for proc in procs or []:
            if not getattr(proc, "stopped", False) and proc.poll() is not None:
                raise ClusterStartError(
                    f"{what} did not come up: `ray start` exited with {proc.returncode} after "
                    f"{time.monotonic() - t0:.1f} s; it said: "
                    f"{_tail(getattr(proc, 'log_path', None)) or '(nothing)'}")
        if time.monotonic() - t0 > timeout:
            load = " ".join(f"{x:.1f}" for x in os.getloadavg())
            logs = "; ".join(f"`ray start` said: {_tail(getattr(p, 'log_path', None))}"
                             for p in procs or [] if _tail(getattr(p, 'log_path', None)))
            raise ClusterStartError(f"{what} did not come up in {timeout:.0f} s (load average "
                                    f"{load})" + (f"; {logs}" if logs else ""))
        time.sleep(0.2)


def ensure_auth_token() -> None:
    """Ray 2.61 and later start clusters with token authentication: every node and the driver
    need one token. Make sure the default one exists, as a bare ``ray.init()`` and Ray's own
    throwaway test clusters do (``~/.ray/auth_token``, or ``RAY_AUTH_TOKEN_PATH``); `ray start`
    refuses to start without it."""
    try:
        from ray._raylet import (AuthenticationMode, AuthenticationTokenLoader,
                                 get_authentication_mode)
    except ImportError:  # a Ray from before token authentication
        return
    if get_authentication_mode() == AuthenticationMode.TOKEN:
        AuthenticationTokenLoader.instance().create_token_if_missing()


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
        log = tempfile.NamedTemporaryFile(prefix="ray-start-", suffix=".log", delete=False)
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        log.close()
        proc.log_path = Path(log.name)  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def start_node(self) -> subprocess.Popen:
        """One more raylet joining the head (on the same machine: its own node id)."""
        return self._start(f"--address={self.address}", "--node-ip-address=127.0.0.1")

    def _start_head(self) -> subprocess.Popen:
        client = ([f"--ray-client-server-port={free_port()}"]  # not Ray's fixed 10001
                  if importlib.util.find_spec("grpc") else [])  # (ray[client] only)
        head = self._start("--head", f"--port={self.port}", "--node-ip-address=127.0.0.1",
                           "--include-dashboard=false", *client)
        _wait(lambda: _accepts(self.port), f"the head node's GCS (port {self.port})",
              procs=[head])
        return head

    def __enter__(self) -> "TwoNodeCluster":
        ensure_auth_token()
        try:
            try:
                self._start_head()
            except ClusterStartError as first:
                if self.procs[-1].poll() is None:
                    raise  # still starting after the deadline: another try would not help
                # it exited: most often a port taken since free_port(); once more, new ports
                self.stop()
                self.procs.clear()
                self.port = free_port()
                self.address = f"127.0.0.1:{self.port}"
                try:
                    self._start_head()
                except ClusterStartError as second:
                    raise ClusterStartError(f"{second} (and before, on other ports: {first})") \
                        from None
            self.start_node()
        except BaseException:
            self.stop()
            raise
        return self

    def connect(self, nodes: int = 2) -> None:
        """``ray.init`` this process into the cluster, once ``nodes`` nodes are alive."""
        import ray

        ray.init(address=self.address, log_to_driver=False, configure_logging=False)
        self.wait_for_nodes(nodes)

    def wait_for_nodes(self, nodes: int = 2) -> None:
        """Until ``nodes`` nodes are alive (this process is connected), or a clear error."""
        try:
            _wait(lambda: alive_nodes() >= nodes, f"{nodes} alive nodes of the cluster at "
                  f"{self.address}", procs=self.procs)
        except ClusterStartError as err:
            raise ClusterStartError(f"{err} (alive: {alive_nodes()})") from None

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
        proc.stopped = True  # type: ignore[attr-defined]  (on purpose: no wait watches it)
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
                proc.log_path.unlink()  # type: ignore[attr-defined]
            except (AttributeError, OSError):
                pass
        try:
            if self.previous is not None:
                self.current.write_text(self.previous)
            elif self.current.exists() and str(self.port) in self.current.read_text():
                self.current.unlink()
        except OSError:
            pass

    def __exit__(self, *exc: Any) -> None:
        self.stop()
