"""``ciskit inspect`` in-process, and ``--serve``'s bind address."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import psutil
import pytest
import rerun as rr
import yaml

from ciskit.cli import main
from inspection import read_rrd_rows, rrd_entity_paths, serve_command, serve_rrd
from tests.inspection.conftest import FRAMES, Fixture


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_inspect_a_session_with_its_work_dir(
    tiny: Fixture, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "s.rrd"
    t1 = tiny.take_ids[1]
    args = ["inspect", str(tiny.session_dir), "--work", str(tiny.work_dir), "--take", t1]
    rc = main([*args, "--frame-step", "4", "--out", str(out), "--verify", "--progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and f"{t1}: 3 selfie frames, {2 * FRAMES} eye crops" in printed
    frames = read_rrd_rows(out, f"takes/{rr.escape_entity_path_part(t1)}/frame")
    assert [r["frame"] for r in frames] == [0, 4, 8]


def test_inspect_a_work_dir_all_takes(tiny: Fixture, tmp_path: Path) -> None:
    out = tmp_path / "w.rrd"
    rc = main(["inspect", str(tiny.work_dir), "--all-takes", "--no-frames", "--out", str(out)])
    assert rc == 0
    paths = set(rrd_entity_paths(out))
    for tid in tiny.take_ids:
        esc = rr.escape_entity_path_part(tid)
        assert f"/takes/{esc}/eyes/right/crop" in paths and f"/takes/{esc}/frame" not in paths


def test_errors_are_messages_not_tracebacks(
    tiny: Fixture, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(["inspect", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "nowhere: no such file or folder" in capsys.readouterr().err
    info = yaml.safe_load((tiny.session_dir / "session.yaml").read_text())
    info["consent"]["recorded"] = False
    (tiny.session_dir / "session.yaml").write_text(yaml.safe_dump(info))
    assert main(["inspect", str(tiny.session_dir), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "consent" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


def test_serve_binds_localhost_only(tiny: Fixture, tmp_path: Path) -> None:
    out = tmp_path / "s.rrd"
    assert main(["inspect", str(tiny.session_dir), "--no-frames", "--out", str(out)]) == 0
    web, grpc = free_port(), free_port()
    cmd = serve_command(out, web_port=web, grpc_port=grpc)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    proc = serve_rrd(out, web_port=web, grpc_port=grpc)
    try:
        deadline = time.monotonic() + 30
        listening: set[tuple[str, int]] = set()
        while time.monotonic() < deadline and {web, grpc} - {p for _, p in listening}:
            time.sleep(0.3)
            listening = {
                (c.laddr.ip, c.laddr.port)
                for c in psutil.Process(proc.pid).net_connections(kind="inet")
                if c.status == psutil.CONN_LISTEN
            }
        assert {p for _, p in listening} >= {web, grpc}, listening
        assert {ip for ip, _ in listening} == {"127.0.0.1"}
    finally:
        proc.terminate()
        proc.wait(timeout=20)
