"""A real two-node Ray cluster on this host (two raylets, loopback addresses, 127.0.0.2) runs ``generate`` and
``closed-loop`` with the same results as local processes; killing the worker node's raylet mid-run
costs retries, never results (docs/cluster.md).

The cluster is started the way docs/cluster.md tells a user: ``ray start --head`` then ``ray start
--address``, with ``RAY_AUTH_MODE=token`` and one token on every node. Every Ray process the test
started (found by its private temporary directory in the command line) is killed by its pid at the
end; ``ray stop`` is not used, as it stops every Ray process of this user on the machine.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="ray is not installed (optional extra parksim[ray])")

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
RAY_BIN = Path(sys.executable).with_name("ray")
CLI = [sys.executable, "-c", "import sys; from parksim.cli import main; sys.exit(main())"]
CLOSED_LOOP = ["closed-loop", "--checkpoint", "expert", "--slots", "0,H3", "--spawns", "0,16", "--seeds", "100",
               "--json", "--quiet"]
# The cluster lives on 127.0.0.2: Ray rewrites 127.0.0.1 (and "localhost") to the host's interface
# address when a node advertises itself, while any other loopback address is kept, so no traffic leaves lo.
NODE_IP = "127.0.0.2"
TIMING = re.compile(r"(^|_)ms(_|$)|^wall_s$|^plan_solve_s$")


def _free_ports(n: int) -> list[int]:
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def _procs_under(temp_dir: str) -> list[int]:
    """pids of this user's processes that belong to the cluster of ``temp_dir``: their command line names
    it, or their environment carries ``PARKSIM_TEST_CLUSTER=temp_dir`` (the agents and the client server
    that Ray starts rename themselves and do not name the temp dir)."""
    out, mark = [], f"PARKSIM_TEST_CLUSTER={temp_dir}".encode()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if d.stat().st_uid != os.getuid():
                continue
            if temp_dir in (d / "cmdline").read_bytes().decode(errors="replace") or \
                    mark in (d / "environ").read_bytes().split(b"\0"):
                out.append(int(d.name))
        except OSError:
            continue
    return out


class Cluster:
    """Head and one worker node, one CPU each, on 127.0.0.2 (NODE_IP) with their own ports and temp dir."""

    def __init__(self):
        self.temp = tempfile.mkdtemp(prefix="pkray", dir="/tmp")  # short: unix socket paths have a limit
        (self.gcs, self.client, self.head_nm, self.head_om, self.worker_nm, self.worker_om, self.a1, self.a2,
         self.a3, self.a4, self.m1, self.m2) = _free_ports(12)
        self.address = f"{NODE_IP}:{self.gcs}"
        self.env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32),
                    "PARKSIM_TEST_CLUSTER": str(self.temp),
                    "RAY_USAGE_STATS_ENABLED": "0", "RAY_ADDRESS": self.address,
                    # multi-node mode (Linux's default), whatever a local instance in this process set
                    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1",
                    "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}

    def _start(self, *args: str) -> None:
        r = subprocess.run([str(RAY_BIN), "start", f"--node-ip-address={NODE_IP}", "--num-cpus=1",
                            "--disable-usage-stats", f"--temp-dir={self.temp}", *args],
                           env=self.env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]

    def start(self) -> None:
        self._start("--head", f"--port={self.gcs}", f"--ray-client-server-port={self.client}",
                    "--include-dashboard=false", f"--node-manager-port={self.head_nm}",
                    f"--object-manager-port={self.head_om}", "--min-worker-port=0", "--max-worker-port=0",
                    f"--dashboard-agent-listen-port={self.a1}", f"--dashboard-agent-grpc-port={self.a2}",
                    f"--metrics-export-port={self.m1}")
        self._start(f"--address={self.address}", f"--node-manager-port={self.worker_nm}",
                    f"--object-manager-port={self.worker_om}", "--min-worker-port=0", "--max-worker-port=0",
                    f"--dashboard-agent-listen-port={self.a3}", f"--dashboard-agent-grpc-port={self.a4}",
                    f"--metrics-export-port={self.m2}")

    def alive_nodes(self) -> int:
        code = ("import ray; ray.init(address='auto', log_to_driver=False); "
                "print(sum(n['Alive'] for n in ray.nodes()))")
        r = subprocess.run([sys.executable, "-c", code], env=self.env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        return int(r.stdout.strip().splitlines()[-1])

    def worker_raylet(self) -> int:
        pids = [p for p in _procs_under(self.temp)
                if f"--node_manager_port={self.worker_nm}" in Path(f"/proc/{p}/cmdline").read_bytes().decode()
                and Path(f"/proc/{p}/comm").read_text().strip() == "raylet"]
        assert len(pids) == 1, pids
        return pids[0]

    def stop(self) -> None:
        for _ in range(3):
            pids = _procs_under(self.temp)
            if not pids:
                break
            for p in pids:
                try:
                    os.kill(p, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            time.sleep(0.5)
        shutil.rmtree(self.temp, ignore_errors=True)


# a hang guard, not a speed test: a loaded 2-core machine has taken more than 300 s for the generate run
def _cli(args: list[str], env: dict, timeout: float = 900) -> str:
    r = subprocess.run(CLI + args, env=env, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def _untimed(x):
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if not TIMING.search(k)}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _local_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


@pytest.fixture(scope="module")
def cluster():
    c = Cluster()
    try:
        c.start()
        assert c.alive_nodes() == 2
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def local_closed_loop():
    return _untimed(json.loads(_cli(CLOSED_LOOP + ["--workers", "2"], _local_env())))


def test_generate_on_cluster_is_byte_identical(cluster, tmp_path):
    common = ["generate", "--tasks", "2", "--no-render", "--seed", "11", "--quiet"]
    _cli(common + ["--out", str(tmp_path / "local"), "--workers", "2"], _local_env())
    _cli(common + ["--out", str(tmp_path / "ray"), "--workers", "ray:auto"], cluster.env)
    local = sorted((tmp_path / "local" / "episodes").glob("*.mcap"))
    remote = sorted((tmp_path / "ray" / "episodes").glob("*.mcap"))
    assert len(local) == 2 and [p.name for p in local] == [p.name for p in remote]
    for a, b in zip(local, remote):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_closed_loop_on_cluster_equals_local(cluster, local_closed_loop):
    remote = _untimed(json.loads(_cli(CLOSED_LOOP + ["--workers", "ray:auto"], cluster.env)))
    assert [t["outcome"] for t in remote["tasks"]] == [t["outcome"] for t in local_closed_loop["tasks"]]
    assert remote == local_closed_loop


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return ""


def test_killed_worker_node_costs_no_results(cluster, local_closed_loop):
    """Runs last on the module's cluster (it leaves the head alone). Once the worker node is running a
    task, its raylet and everything it started are SIGKILLed, as when a machine dies."""
    raylet = cluster.worker_raylet()
    proc = subprocess.Popen(CLI + CLOSED_LOOP + ["--workers", "ray:auto"], env=cluster.env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not any(_cmdline(c).startswith("ray::evaluate_task") for c in _children(raylet)):
        assert proc.poll() is None, "the run ended before the worker node ran a task"
        assert time.monotonic() < deadline, "the worker node never ran a task"
        time.sleep(0.05)
    for p in [raylet, *_children(raylet)]:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0 and out.strip(), err[-3000:]
    assert _untimed(json.loads(out)) == local_closed_loop
