"""A headless-Chromium screenshot through the DevTools protocol over a pipe (no websocket library needed).

``chromium --remote-debugging-pipe`` reads JSON commands from fd 3 and writes replies to fd 4, each message
ended by a NUL byte. The Rerun web viewer needs real time to compile its WebAssembly and draw with
software WebGL (~40 s here), which ``--screenshot`` with or without ``--virtual-time-budget`` does not wait
for; this waits wall-clock seconds, then captures.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HEADLESS_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_binary() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


class _Pipe:
    def __init__(self, proc: subprocess.Popen[bytes], to_chrome: int, from_chrome: int):
        self.proc, self.to_chrome, self.from_chrome = proc, to_chrome, from_chrome
        self.next_id = 0
        self.buffer = b""

    def call(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        session: str | None = None,
        timeout_s: float = 60,
    ) -> dict[str, Any]:
        self.next_id += 1
        msg: dict[str, Any] = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.to_chrome, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while b"\0" in self.buffer:
                raw, self.buffer = self.buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self.next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return dict(reply.get("result", {}))
            chunk = os.read(self.from_chrome, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium closed the pipe during {method}")
            self.buffer += chunk
        raise TimeoutError(method)


def screenshot(
    url: str,
    out: Path,
    *,
    wait_s: float = 60,
    width: int = 1600,
    height: int = 1000,
    ready: Callable[[Path], bool] | None = None,
    every_s: float = 10,
    timeout_s: float = 240,
) -> Path:
    """Open ``url`` in headless Chromium, wait ``wait_s`` wall-clock seconds, save a PNG to ``out``.

    With ``ready``, keep capturing every ``every_s`` seconds after that until ``ready(out)`` is true or
    ``timeout_s`` has passed since navigation; the last capture stays in ``out``.
    """
    exe = chromium_binary()
    if exe is None:
        raise FileNotFoundError("chromium is not installed")
    in_r, in_w = os.pipe()  # we write, chromium reads on fd 3
    out_r, out_w = os.pipe()  # chromium writes on fd 4, we read

    def child_fds() -> None:
        os.dup2(in_r, 3)
        os.dup2(out_w, 4)

    with tempfile.TemporaryDirectory(prefix="ciskit-chromium-") as profile:
        cmd = [
            exe,
            *HEADLESS_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        # subprocess closes fds not in pass_fds after preexec_fn runs: keep the two chromium expects.
        proc = subprocess.Popen(
            cmd, pass_fds=(3, 4), preexec_fn=child_fds, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        os.close(in_r)
        os.close(out_w)
        pipe = _Pipe(proc, in_w, out_r)
        try:
            targets = pipe.call("Target.getTargets")["targetInfos"]
            page = next(t["targetId"] for t in targets if t["type"] == "page")
            session = pipe.call("Target.attachToTarget", {"targetId": page, "flatten": True})["sessionId"]
            pipe.call(
                "Emulation.setDeviceMetricsOverride",
                {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
                session,
            )
            pipe.call("Page.navigate", {"url": url}, session)
            start = time.monotonic()
            time.sleep(wait_s)
            out.parent.mkdir(parents=True, exist_ok=True)
            while True:
                shot = pipe.call("Page.captureScreenshot", {"format": "png"}, session, timeout_s=120)
                out.write_bytes(base64.b64decode(shot["data"]))
                if ready is None or ready(out) or time.monotonic() - start > timeout_s:
                    break
                time.sleep(every_s)
        finally:
            with contextlib.suppress(RuntimeError, TimeoutError, OSError):
                pipe.call("Browser.close", timeout_s=10)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            os.close(in_w)
            os.close(out_r)
    return out
