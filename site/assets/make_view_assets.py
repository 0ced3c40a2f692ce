#!/usr/bin/env python3
"""The live view's assets: the Foxglove layout (foxglove_layout.json, made by foxglove-sdk's layout API from the
topics slamkit publishes) and a picture of Rerun's web viewer on a finished live run (rerun_view.png), taken with
headless Chromium through its DevTools protocol, after the viewer's WebAssembly has loaded.

    python docs/assets/make_view_assets.py [RECORDING]      # default: ../shared/data/tum_fr1_xyz_head150
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect

from slamkit.view.foxglove_view import layout_json

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def screenshot(url: str, png: Path, wait_s: float, size: str = "1280,800", port: int = 9333) -> None:
    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        sys.exit("no Chromium here: apt-get install chromium")
    proc = subprocess.Popen([browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                             "--enable-unsafe-swiftshader", f"--window-size={size}", f"--remote-debugging-port={port}",
                             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        tabs: list[dict[str, str]] = []
        for _ in range(100):
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
                break
            except OSError:
                time.sleep(0.2)
        page = next(t for t in tabs if t["type"] == "page")
        with connect(page["webSocketDebuggerUrl"], max_size=None) as ws:
            calls = 0

            def call(method: str, **params: object) -> dict[str, str]:
                nonlocal calls
                calls += 1
                ws.send(json.dumps({"id": calls, "method": method, "params": params}))
                while True:
                    reply = json.loads(ws.recv())
                    if reply.get("id") == calls:
                        return dict(reply.get("result", {}))

            call("Page.enable")
            call("Page.navigate", url=url)
            time.sleep(wait_s)  # the viewer compiles its WebAssembly and draws in real time
            png.write_bytes(base64.b64decode(call("Page.captureScreenshot", format="png")["data"]))
    finally:
        proc.terminate()
    print(f"wrote {png}")


def main() -> None:
    (HERE / "foxglove_layout.json").write_text(json.dumps(json.loads(layout_json()), indent=1) + "\n")
    print(f"wrote {HERE / 'foxglove_layout.json'}")
    rec = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "tum_fr1_xyz_head150"
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "slamkit.cli", "run", *([str(rec)] if rec.exists() else []), "-o",
               f"{tmp}/run", "-q", "--view", "rerun", "--serve", "--linger", "120"]
        run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert run.stdout is not None
        url = ""
        for line in run.stdout:
            if line.startswith("view: Rerun web viewer on "):
                url = line.split(" on ", 1)[1].strip()
            if "serving the final state" in line:
                break
        try:
            screenshot(url, HERE / "rerun_view.png", 35)
        finally:
            run.terminate()
            run.wait(timeout=30)


if __name__ == "__main__":
    main()
