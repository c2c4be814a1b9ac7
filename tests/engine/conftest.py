"""One real Ray head for the whole test session, on 127.0.0.1, always stopped afterwards.

Starting Ray costs about 10 s and 1 GB here, so every Ray test shares this head. It runs in its own
session (``setsid``); teardown kills that session's processes only, never another user's Ray.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
RAY = Path(sys.executable).with_name("ray")

# Token authentication with a token of this test session only, set before Ray is first imported (Ray
# reads the mode once, at import). Without it, Ray 2.60 turns token auth on for `ray start` whenever
# ~/.ray/auth_token exists, and the tests' scratch HOME would not have that token.
os.environ["RAY_AUTH_MODE"] = "token"
os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)


@dataclass(frozen=True)
class RayHead:
    address: str
    temp_dir: Path
    pid: int


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:
    # If pytest itself is killed, the kernel sends SIGTERM to `ray start --block`, which stops its children.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def session_pids(sid: int) -> list[int]:
    """Processes of one session (the head's), found through /proc."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                if os.getsid(int(entry.name)) == sid:
                    out.append(int(entry.name))
    return out


def ray_env() -> dict[str, str]:
    return {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # keep every server on 127.0.0.1
        "PYTHONPATH": str(REPO),  # workers import the test task module
    }


def _stop(proc: subprocess.Popen[bytes], sid: int) -> None:
    for sig, wait_s in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 10.0)):
        for pid in session_pids(sid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(0.1)
            if not [p for p in session_pids(sid) if p != proc.pid]:
                break
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(5)


@pytest.fixture(scope="session")
def ray_head() -> Iterator[RayHead]:
    """A Ray head with 2 CPUs on 127.0.0.1 for the session (skipped where Ray is not installed)."""
    pytest.importorskip("ray")
    assert os.environ.get("RAY_AUTH_TOKEN"), "RAY_AUTH_TOKEN was removed before the head started"
    temp_dir = Path(tempfile.mkdtemp(prefix="ciskit-ray-", dir="/tmp"))  # short: socket paths < 108 chars
    port = _free_port()
    cmd = [str(RAY), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port)]
    cmd += ["--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats"]
    cmd += ["--temp-dir", str(temp_dir)]
    for flag in (
        "--ray-client-server-port",
        "--dashboard-agent-listen-port",
        "--dashboard-agent-grpc-port",
        "--metrics-export-port",
        "--runtime-env-agent-port",
        "--dashboard-port",  # the minimal dashboard process still binds one (8265 unless told)
    ):
        cmd += [flag, str(_free_port())]
    log = open(temp_dir / "head.log", "wb")  # noqa: SIM115 (closed at teardown)
    proc = subprocess.Popen(
        cmd,
        env=ray_env(),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=_die_with_parent,
    )
    sid = proc.pid
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while b"Ray runtime started" not in (temp_dir / "head.log").read_bytes():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray head did not start: {(temp_dir / 'head.log').read_text()[-2000:]}")
            time.sleep(0.2)
        yield RayHead(address, temp_dir, proc.pid)
    finally:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        _stop(proc, sid)
        log.close()
        left = session_pids(sid)
        shutil.rmtree(temp_dir, ignore_errors=True)
        assert not left, f"Ray processes outlived the tests: {left}"
