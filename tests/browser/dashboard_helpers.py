"""Real-browser test helpers: Debian's chromium driven by Python playwright, a dashboard process, a fleet.

Chromium is ``$FLEET_CHROMIUM`` or ``/usr/bin/chromium`` (never a browser playwright downloads). Without
it, or without playwright, the browser tests fail under CI (``CI=true``) and are skipped elsewhere, each
with a message saying what to install. Everything listens on loopback, on free ports.
"""

from __future__ import annotations

import contextlib
import io
import os
import queue
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet.config import Config, load_config
from shoreside.colormap import palette_values
from shoreside.ui.camera import view_for_canvas
from shoreside.ui.drawing import scene_bounds
from shoreside.view import TopView
from vehicle_agent.workspace import Workspace

REPO = Path(__file__).resolve().parents[2]
TWO_VEHICLES = REPO / "configs" / "two_vehicles.toml"
ARTEFACTS = Path(os.environ.get("FLEET_TEST_ARTEFACTS", REPO / "runs" / "test-artefacts"))
VIEWPORT = {"width": 1600, "height": 900}
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
START_TIMEOUT_S = 60.0


def missing(what: str) -> None:
    msg = f"browser tests need {what}"
    if os.environ.get("CI") == "true":
        pytest.fail(msg, pytrace=False)
    pytest.skip(msg)


def chromium_path() -> str:
    path = os.environ.get("FLEET_CHROMIUM", "/usr/bin/chromium")
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        found = shutil.which("chromium")
        if found is None:
            missing(f"Debian's chromium at {path} (apt-get install -y chromium, or set FLEET_CHROMIUM)")
        assert found is not None
        path = found
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def dashboard_url(lines: queue.Queue[str], proc: subprocess.Popen[str], timeout_s: float) -> str | None:
    """The URL of the first ``dashboard: http://...`` line a process prints, or None (exited, timed out)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            if proc.poll() is not None:
                return None
            continue
        if line.startswith("dashboard: http"):
            return line.split(" ", 1)[1].strip()
    return None


class DashboardProcess:
    """``fleet dashboard`` as a child process; ``url`` once it printed its line."""

    def __init__(self, config: Path, router: str, port: int, extra: list[str] | None = None) -> None:
        from simulation.synthetic_fleet import credentials_of

        creds = credentials_of(router)  # the synthetic fleet's throwaway identities, the dashboard's among them
        cmd = [sys.executable, "-m", "commands.cli", "dashboard", "--config", str(config), "--router", router,
               "--port", str(port), *(["--credentials", str(creds)] if creds else []), *(extra or [])]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, cwd=REPO
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr = io.StringIO()
        threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines.put), daemon=True).start()
        threading.Thread(target=self._pump, args=(self.proc.stderr, self.stderr.write), daemon=True).start()
        self.url = self._wait_url()

    @staticmethod
    def _pump(stream: Any, sink: Callable[[str], Any]) -> None:
        for line in stream:
            sink(line)

    def _wait_url(self) -> str:
        url = dashboard_url(self.lines, self.proc, START_TIMEOUT_S)
        if url is not None:
            return url
        self.close()
        raise AssertionError(f"the dashboard printed no URL; stderr:\n{self.stderr.getvalue()[-3000:]}")

    def close(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        return self.proc.returncode


def workspaces(cfg: Config) -> dict[str, Workspace]:
    return {n: Workspace.from_polygon(v.polygon, cfg.coverage.cell_m) for n, v in cfg.vehicles.items()}


def dashboard_view(cfg: Config, viewport: dict[str, int] | None = None) -> TopView:
    """The camera the dashboard fits to a browser of ``viewport`` (default :data:`VIEWPORT`) when it connects."""
    vp = viewport or VIEWPORT
    return view_for_canvas(scene_bounds(workspaces(cfg)), vp["width"], vp["height"])


def workspace_pixels(shot: np.ndarray, view: TopView, ws: Workspace, inset_px: int = 4) -> np.ndarray:
    """The screenshot's pixels inside a workspace's box, ``(k, 3)`` uint8."""
    h, w = shot.shape[:2]
    e0, e1, n0, n1 = ws.bounds_m
    x0, y0 = view.project(e0, n1, w, h)
    x1, y1 = view.project(e1, n0, w, h)
    xa, xb = max(int(x0) + inset_px, 0), min(int(x1) - inset_px, w)
    ya, yb = max(int(y0) + inset_px, 0), min(int(y1) - inset_px, h)
    assert xb > xa and yb > ya, f"workspace box {ws.bounds_m} is off screen"
    return shot[ya:yb, xa:xb, :3].reshape(-1, 3)


def screenshot(page: Any, path: Path | None = None) -> np.ndarray:
    """The page as ``(h, w, 3)`` uint8 RGB (also saved as ``path``)."""
    from PIL import Image

    data = page.screenshot(path=str(path) if path else None)
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def slow_page_timeouts(page: Any) -> None:
    """Give the page's actions and screenshots :data:`START_TIMEOUT_S` (playwright's default is 30 s): a
    software-rendered page on a busy machine can take longer than that to answer."""
    page.set_default_timeout(START_TIMEOUT_S * 1000)


def hide_notifications(page: Any) -> None:
    """Hide the browser-side toasts (software WebGL) so they do not cover the scene."""
    page.add_style_tag(content=".mantine-Notification-root, .mantine-Notifications-root { display: none !important; }")


def load(path: Path = TWO_VEHICLES) -> Config:
    return load_config(path)


def wait_for(page: Any, what: str, pred: Callable[[], Any], timeout_s: float = 90.0) -> Any:
    """Poll ``pred`` every 250 ms (letting the page run) until it is truthy; fail after ``timeout_s``.

    On a time-out the page's screenshot is saved as ``timeout-<what>.png`` among the artefacts.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            ARTEFACTS.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(Exception):  # the artefact must not hide why the wait failed
                page.screenshot(path=str(ARTEFACTS / f"timeout-{'-'.join(what.split())}.png"))
            raise AssertionError(f"timed out waiting for {what}")
        page.wait_for_timeout(250)


def mission_time(page: Any) -> float:
    v = page.evaluate("() => document.querySelector('.fleet-mission')?.dataset.missionT ?? null")
    return float(v) if v is not None else -1.0


def map_times(page: Any) -> dict[str, float]:
    rows = page.evaluate(
        "() => [...document.querySelectorAll('tr[data-vehicle]')].map(r => [r.dataset.vehicle, r.dataset.mapT])"
    )
    return {v: float(t) for v, t in rows if t not in (None, "-")}


def link_counters(page: Any) -> dict[str, tuple[int, int, int]]:
    """Per link: (delivered, not delivered whole, total) as the page shows them."""
    rows = page.evaluate(
        "() => [...document.querySelectorAll('tr.fleet-link')].map(r => [r.dataset.link, r.dataset.delivered,"
        " r.dataset.dropped, [...r.children].map(c => c.textContent)])"
    )
    out = {}
    for link, delivered, dropped, cells in rows:
        partial = int(cells[2])
        out[link] = (int(delivered), int(dropped) + partial, int(delivered) + int(dropped) + partial)
    return out


def covered_fractions(shot: np.ndarray, cfg: Any) -> dict[str, tuple[float, float]]:
    """Per vehicle, from the pixels of its workspace: (fraction on the colour scale, fraction >= 0.5)."""
    view = dashboard_view(cfg)
    out = {}
    for name, ws in workspaces(cfg).items():
        vals = palette_values(workspace_pixels(shot, view, ws))
        on = np.isfinite(vals)
        out[name] = (float(on.mean()), float((vals[on] >= 0.5).sum() / len(vals)))
    return out


def stop_fleet_at(fleet: Any, t_s: float, timeout_s: float = 90.0) -> None:
    """Let a synthetic fleet survey to mission time ``t_s``, then stop its vehicles (its router stays up)."""
    deadline = time.monotonic() + timeout_s
    while fleet.mission_t_s < t_s and fleet.failure is None:
        assert time.monotonic() < deadline, f"the synthetic fleet did not reach {t_s:.0f} s"
        time.sleep(0.2)
    fleet.stop_vehicles()
    assert fleet.failure is None, f"the synthetic fleet failed: {fleet.failure}"


class SceneWire:
    """The scene as the dashboard sent it to one page: each node's latest properties, read off the websocket.

    What the test asserts is then what the dashboard drew, not how the browser's rasteriser anti-aliased
    it. viser (1.1.1) sends frames of ``[8 B msgpack size][8 B its zstd size][zstd msgpack][binary
    buffers, each at an 8-byte aligned offset]``; the msgpack holds ``messages`` and ``binaryBufferLengths``,
    each numpy array a ``{"__binary_index", "dtype"}`` placeholder. Attach before the page loads
    (:func:`open_page`): a node is known from the message that created it.
    """

    def __init__(self) -> None:
        self.nodes: dict[str, dict[str, Any]] = {}

    def attach(self, page: Any) -> None:
        page.on("websocket", lambda ws: ws.on("framereceived", self._on_frame))

    def _on_frame(self, payload: Any) -> None:
        if not isinstance(payload, bytes) or len(payload) < 16:
            return
        import msgspec
        import zstandard

        size, csize = int.from_bytes(payload[0:8], "little"), int.from_bytes(payload[8:16], "little")
        inner = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(payload[16 : 16 + csize], max_output_size=size))
        buffers, offset = [], 16 + csize
        for n in inner.get("binaryBufferLengths", ()):
            offset += (8 - offset % 8) % 8
            buffers.append(payload[offset : offset + n])
            offset += n
        for msg in inner.get("messages", ()):
            self._apply(_with_arrays(msg, buffers))

    def _apply(self, msg: dict[str, Any]) -> None:
        kind, name = msg.get("type", ""), msg.get("name")
        if not isinstance(name, str):
            return  # not a scene node (the panel's elements are read from the page)
        if kind == "RemoveSceneNodeMessage":
            self.nodes.pop(name, None)
        elif kind == "SetSceneNodeVisibilityMessage" and name in self.nodes:
            self.nodes[name]["visible"] = msg["visible"]
        elif kind == "SceneNodeUpdateMessage" and name in self.nodes:
            self.nodes[name].update(msg["updates"])
        elif isinstance(msg.get("props"), dict):
            self.nodes[name] = {"type": kind, "visible": True, **msg["props"]}

    def snapshot(self, exclude: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
        """Every node's properties now (arrays as bytes, so two snapshots compare with ``==``)."""
        return {
            name: {k: v.tobytes() if isinstance(v, np.ndarray) else v for k, v in node.items()}
            for name, node in self.nodes.items() if name not in exclude
        }

    def segments(self, name: str) -> np.ndarray:
        """The ``(k, 2, 3)`` segments a line-segments node shows now (none when hidden or absent)."""
        node = self.nodes.get(name)
        if node is None or not node.get("visible", True):
            return np.zeros((0, 2, 3), np.float32)
        return np.asarray(node["points"], np.float32).reshape(-1, 2, 3)


def _with_arrays(obj: Any, buffers: list[bytes]) -> Any:
    """``obj`` with every binary placeholder replaced by its numpy array (1-D, as sent)."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"]))
        return {k: _with_arrays(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_with_arrays(v, buffers) for v in obj]
    return obj


def open_page(
    browser: Any, url: str, timeout_s: float = 90.0, *, wire: SceneWire | None = None,
    viewport: dict[str, int] | None = None,
) -> tuple[Any, Any]:
    """A new browser context at the test viewport and its page on ``url`` (toasts hidden).

    Args:
        browser: The session's chromium.
        url: The dashboard's address.
        timeout_s: For the page to load.
        wire: Records the scene the dashboard sends to this page.
        viewport: Instead of :data:`VIEWPORT`.
    """
    ctx = browser.new_context(viewport=viewport or VIEWPORT)
    page = ctx.new_page()
    slow_page_timeouts(page)
    if wire is not None:
        wire.attach(page)
    page.goto(url, timeout=timeout_s * 1000)
    hide_notifications(page)
    return ctx, page


class StalledClient:
    """A browser that opens the dashboard's websocket and then never reads from it.

    It completes viser's websocket handshake (with viser's version as the subprotocol, as the page does)
    over a socket with a small receive buffer, so the server's sends to it soon stall in the kernel:
    a slow browser, or one on a link that went away without closing.
    """

    def __init__(self, url: str, rcvbuf_bytes: int = 4096, timeout_s: float = 10.0) -> None:
        import base64
        from urllib.parse import urlparse

        import viser

        u = urlparse(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        self.sock.settimeout(timeout_s)
        self.sock.connect((u.hostname or "127.0.0.1", u.port or 80))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:  # the answer's head only: nothing after it is ever read
            chunk = self.sock.recv(1)
            if not chunk:
                raise AssertionError(f"the dashboard closed the websocket handshake: {head!r}")
            head += chunk
        if not head.startswith(b"HTTP/1.1 101"):
            raise AssertionError(f"the dashboard refused the websocket: {head[:200]!r}")

    def unread_bytes(self) -> int:
        """Bytes the server sent that wait, unread, in this socket's receive buffer."""
        import fcntl
        import struct
        import termios

        n = fcntl.ioctl(self.sock.fileno(), termios.FIONREAD, struct.pack("i", 0))
        return int(struct.unpack("i", n)[0])

    def close(self) -> None:
        self.sock.close()
