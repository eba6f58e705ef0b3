"""Screenshots of a session in the rerun viewer, as a person would see it (``make screenshots``).

Runs the demo (or takes a session folder), opens it in the session layout and saves a PNG of
the whole viewer at a few moments of session time:

- native (default): rerun's native viewer, headless (``--headless``: an offscreen window on
  Mesa's lavapipe Vulkan; Debian ``mesa-vulkan-drivers``), or under ``xvfb-run`` with
  ``--xvfb`` (Debian ``xvfb``); driven through ``rerun.experimental.ViewerClient``
  (set the time cursor, save a screenshot);
- ``--web``: ``kinlog view --web`` in headless Chromium (Debian ``chromium``, WebGL on
  SwiftShader), one screenshot after the page has loaded.

Usage: python scripts/screenshots.py [SESSION] [--out docs/screenshots] [--at 3,9,15] [--web]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "false")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stop_group(proc: subprocess.Popen) -> None:
    """Stop a process started with ``start_new_session=True`` and its children."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def shrink(src: Path, dst: Path, width: int) -> None:
    """Save a smaller copy (``width`` px wide, palette PNG) for the docs."""
    from PIL import Image

    im = Image.open(src).convert("RGB")
    if im.width > width:
        im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
    # an adaptive palette of the whole picture keeps the sensors' colours apart (median cut
    # on a mostly dark screen folds them into the dominant plot colour)
    im.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(dst, optimize=True)


def demo_session(tmp: Path) -> Path:
    from kinlog.pipeline.demo import run_demo

    return run_demo(tmp / "demo").session_dir


def native(session: Path, out: Path, moments: list[float], xvfb: bool, width: int, size: str,
           keep: Path | None = None) -> list[Path]:
    import rerun as rr
    from rerun.experimental import ViewerClient

    from kinlog.viz.rr import TIMELINE
    from kinlog.viz.view import send_session, session_recording

    port = free_port()
    rerun_exe = str(Path(sys.executable).with_name("rerun"))
    argv = [rerun_exe, "--port", str(port), "--renderer", "vulkan", "--window-size", size, "--hide-welcome-screen"]
    if xvfb:
        argv = ["xvfb-run", "-a", "-s", "-screen 0 2000x1300x24", *argv]
    else:
        argv.append("--headless")
    # its own process group: the ``rerun`` launcher starts the viewer binary as a child
    viewer = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    try:
        for _ in range(120):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        rec = session_recording(session)
        rec.connect_grpc(url)
        send_session(rec, session)
        client = ViewerClient.connect(url)
        time.sleep(5)  # let the viewer ingest the data and lay out the views
        shots = []
        with tempfile.TemporaryDirectory() as td:
            for t in moments:
                client.set_time(TIMELINE, duration=float(t), play_state="paused")
                time.sleep(2)
                full = (keep or Path(td)) / f"t{t:g}.png"
                client.save_screenshot(str(full))
                dst = out / f"session_t{t:g}s.png"
                shrink(full, dst, width)
                shots.append(dst)
        rr.disconnect(rec)
        return shots
    finally:
        stop_group(viewer)


def _slow_page(viewer_url: str, wait_s: float) -> tuple[str, object]:
    """A local page that frames the viewer and holds its load event ``wait_s`` seconds (headless
    Chromium takes its ``--screenshot`` at the load event; the web viewer needs time to start)."""
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    page = (f'<html style="height:100%"><body style="margin:0;height:100%;background:#000">'
            f'<iframe src="{viewer_url}" style="border:0;width:100%;height:100%;display:block"></iframe>'
            '<img src="/hold" style="display:none"></body></html>')

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            if self.path == "/hold":
                time.sleep(wait_s)
                body, kind = b"GIF89a\x01\x00\x01\x00\x00\x00\x00;", "image/gif"
            else:
                body, kind = page.encode(), "text/html"
            self.send_response(200)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    srv = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return f"http://127.0.0.1:{srv.server_address[1]}/", srv


def web(session: Path, out: Path, width: int, size: str, wait_s: float = 60.0) -> list[Path]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("error: chromium not found (apt-get install -y chromium)")
    wport, gport = free_port(), free_port()
    kinlog = str(Path(sys.executable).with_name("kinlog"))
    server = subprocess.Popen([kinlog, "view", "--web", "--web-port", str(wport), "--grpc-port", str(gport),
                               str(session)], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert server.stdout is not None
        url = server.stdout.readline().strip()
        if not url.startswith("http"):
            raise SystemExit(f"error: kinlog view --web printed {url!r}, not a URL")
        page, srv = _slow_page(url, wait_s)
        with tempfile.TemporaryDirectory() as td:
            full = Path(td) / "web.png"
            w, h = size.split("x")
            subprocess.run([chromium, "--headless", "--no-sandbox", "--use-angle=swiftshader",
                            "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", f"--window-size={w},{h}",
                            f"--user-data-dir={td}/profile", f"--screenshot={full}", page],
                           check=True, timeout=wait_s + 240, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            srv.shutdown()  # type: ignore[attr-defined]
            dst = out / "session_web.png"
            shrink(full, dst, width)
        return [dst]
    finally:
        os.killpg(server.pid, signal.SIGINT)  # kinlog view --web stops cleanly on Ctrl-C
        server.wait(timeout=30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", nargs="?", type=Path, help="session folder (default: run the demo)")
    ap.add_argument("--out", type=Path, default=Path("docs/screenshots"))
    ap.add_argument("--at", default="3,9,15", help="session times of the screenshots, s (native)")
    ap.add_argument("--web", action="store_true", help="the web viewer in headless Chromium instead")
    ap.add_argument("--web-wait", type=float, default=150.0, help="seconds the web viewer gets to load (--web)")
    ap.add_argument("--xvfb", action="store_true", help="native viewer under xvfb-run instead of --headless")
    ap.add_argument("--width", type=int, default=1400, help="width of the saved PNGs, px")
    ap.add_argument("--size", default="1800x1100", help="viewer window size (logical points)")
    ap.add_argument("--keep-full", type=Path, default=None, help="also keep the full-size PNGs in this folder")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as td:
        session = a.session or demo_session(Path(td))
        if a.web:
            shots = web(session, a.out, a.width, a.size, a.web_wait)
        else:
            shots = native(session, a.out, [float(x) for x in a.at.split(",")], a.xvfb, a.width, a.size, a.keep_full)
    for p in shots:
        print(f"{p}  ({p.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
