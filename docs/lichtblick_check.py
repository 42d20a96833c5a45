"""Open a run's MCAP and the shipped layout in a Lichtblick web build, as a user would, and
take screenshots (issue 15: "the shipped Foxglove layout shows the arm in the 3D panel without
further clicks").

Not part of the test suite: it needs a Lichtblick web build (``yarn web:build:prod`` in
Lichtblick's source, served over HTTP), Chromium and Playwright for Python in an environment
of their own, e.g.::

    apt-get install -y chromium
    uv venv /work/pw && uv pip install --python /work/pw playwright
    python3 -m http.server 8765 --bind 127.0.0.1 --directory LICHTBLICK/web/.webpack &
    uv run arm-testbed run --duration 10 --out /tmp/lb --name lb --no-figure
    /work/pw/bin/python docs/lichtblick_check.py --app http://127.0.0.1:8765/ \
        --mcap /tmp/lb/lb.mcap --out /tmp/lb/shots --seek-end

What it does, in a fresh browser profile (no stored layouts): opens the app, opens the MCAP
through the app's "Open local file" input, opens the Layouts sidebar and presses "Import from
file…" (the browser's file picker answers with the layout file, as Lichtblick's own end-to-end
tests do), closes the sidebar, then makes no other click. It waits until the playback bar shows
the whole log loaded (at most ``--wait-s``), writes ``app.png`` (the whole window) and ``3d.png``
(the 3D panel alone); then, for the record, reads each panel's log count and the Alerts tab;
with ``--seek-end`` it clicks the playback bar's right end (playback, not layout) and writes
``app_end.png``; and it writes ``check.json``: whether the layout was imported, the panels on
screen and their titles, the fraction of the log loaded, the clock, panel logs, alerts,
notifications and the browser console's errors. Exit status 0 when the layout was imported,
every panel of the layout is on screen and the whole log was loaded in time; 1 otherwise.
Reading the pictures is the point: look at them.

``--via-url`` checks the other route, one link and no click at all: the script serves the MCAP
and the layout on 127.0.0.1 (byte ranges and CORS, which the app's remote-file source needs) and
opens ``APP/?ds=remote-file&ds.url=…/run.mcap&layoutUrl=…/foxglove_layout.json``; the app
installs a layout from ``layoutUrl`` with the same code as *Import from file…*.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import json
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlencode

from playwright.sync_api import Page, sync_playwright

ROOT = Path(__file__).resolve().parents[1]

#: Chromium flags for WebGL 2 without a GPU (the 3D panel needs it): ANGLE on SwiftShader.
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


#: The playback bar's track (the widest element whose class ends in "-track"): its box.
SCRUBBER_JS = """() => {
    let best = null;
    for (const e of document.querySelectorAll("[class$='-track']")) {
        const r = e.getBoundingClientRect();
        if (r.width > 0 && (!best || r.width > best.width)) best = r;
    }
    return best && {x: best.x, y: best.y, width: best.width, height: best.height};
}"""


#: How much of the log the app has loaded for the plots: the playback bar's loaded ranges (the
#: elements whose class ends in "-range" beside the track), as a fraction of the track's width.
LOADED_JS = """() => {
    let track = null;
    for (const e of document.querySelectorAll("[class$='-track']")) {
        if (!track || e.getBoundingClientRect().width > track.getBoundingClientRect().width) track = e;
    }
    if (!track) return null;
    const t = track.getBoundingClientRect();
    let loaded = 0;
    for (const e of track.parentElement.parentElement.querySelectorAll("[class$='-range']")) {
        loaded += e.getBoundingClientRect().width;
    }
    return t.width ? loaded / t.width : null;
}"""


class _RangeHandler(http.server.SimpleHTTPRequestHandler):
    """Files with CORS headers and byte ranges: what Lichtblick's remote-file source reads."""

    def log_message(self, *args) -> None:  # quiet
        pass

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Allow-Headers", "Range")
        self.send_header("Access-Control-Expose-Headers", "Content-Range, Content-Length, Accept-Ranges")
        self.send_header("Accept-Ranges", "bytes")
        super().end_headers()

    def do_OPTIONS(self) -> None:
        self.send_response(204)
        self.end_headers()

    def do_GET(self) -> None:
        m = re.fullmatch(r"bytes=(\d+)-(\d*)", self.headers.get("Range", ""))
        path = Path(self.translate_path(self.path))
        if not m or not path.is_file():
            super().do_GET()
            return
        size = path.stat().st_size
        a, b = int(m.group(1)), min(int(m.group(2) or size - 1), size - 1)
        self.send_response(206)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Range", f"bytes {a}-{b}/{size}")
        self.send_header("Content-Length", str(b - a + 1))
        self.end_headers()
        with open(path, "rb") as f:
            f.seek(a)
            self.wfile.write(f.read(b - a + 1))


def serve_files(files: list[Path]) -> tuple[http.server.ThreadingHTTPServer, str]:
    """Serve copies of ``files`` (by name) on 127.0.0.1 at a free port; the server and its URL."""
    folder = Path(tempfile.mkdtemp(prefix="lichtblick_check_"))
    for f in files:
        (folder / f.name).symlink_to(f.resolve())
    handler = functools.partial(_RangeHandler, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


def stub_file_picker(page: Page, layout: Path) -> None:
    """Answer the next ``window.showOpenFilePicker()`` with the layout file (what the user
    picks in the dialog; Lichtblick's e2e fixture ``load-from-file-picker.ts`` does the same)."""
    page.evaluate(
        """([name, text]) => {
            const file = new File([text], name, {type: "application/json"});
            window.showOpenFilePicker = async () => [{kind: "file", name, getFile: async () => file}];
        }""",
        [layout.name, layout.read_text()],
    )


def texts(page: Page, selector: str) -> list[str]:
    return [t.strip() for t in page.locator(selector).all_inner_texts() if t.strip()]


def playback_time(page: Page) -> str:
    """The playback bar's clock, as the app shows it."""
    box = page.get_by_test_id("PlaybackTime-text").locator("input")
    return box.first.input_value() if box.count() else ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--app", required=True, help="URL of a served Lichtblick web build")
    ap.add_argument("--mcap", required=True, type=Path, help="the run's MCAP log")
    ap.add_argument("--layout", type=Path, default=ROOT / "docs" / "foxglove_layout.json")
    ap.add_argument("--out", required=True, type=Path, help="folder for the screenshots")
    ap.add_argument("--chromium", default="/usr/bin/chromium", help="Chromium executable")
    ap.add_argument("--wait-s", type=float, default=120.0,
                    help="at most this many seconds for the app to load the whole log")
    ap.add_argument("--timeout-s", type=float, default=30.0,
                    help="Playwright's limit for each click and screenshot (raise it on a busy machine)")
    ap.add_argument("--width", type=int, default=1600)
    ap.add_argument("--height", type=int, default=1000)
    ap.add_argument("--seek-end", action="store_true",
                    help="also click the playback bar's right end and write app_end.png")
    ap.add_argument("--via-url", action="store_true",
                    help="open both through one link (?ds=remote-file&ds.url=…&layoutUrl=…), the "
                         "files served on 127.0.0.1 with byte ranges and CORS, instead of the "
                         "file input and Import from file…")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    layout = json.loads(args.layout.read_text())
    panel_ids = sorted(layout["configById"])
    report: dict = {"app": args.app, "mcap": str(args.mcap), "layout": str(args.layout),
                    "console_errors": [], "snackbars": []}

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=args.chromium, headless=True,
                                     args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": args.width, "height": args.height})
        page.set_default_timeout(args.timeout_s * 1000)
        page.on("console", lambda m: m.type == "error" and report["console_errors"].append(m.text))
        if args.via_url:  # one link: the app's remote-file source and its layoutUrl parameter
            server, base = serve_files([args.mcap, args.layout])
            query = urlencode({"ds": "remote-file", "ds.url": base + args.mcap.name,
                               "layoutUrl": base + args.layout.name})
            report["url"] = f"{args.app.rstrip('/')}/?{query}"
            page.goto(report["url"])
            page.wait_for_load_state("networkidle")
            page.wait_for_timeout(3000)
            page.get_by_test_id("layouts-left").click()  # only to read the list of layouts
        else:
            page.goto(args.app)
            page.wait_for_load_state("networkidle")
            # 1. the data: the app's "Open local file" input (the Open dialog's hidden <input>)
            page.locator("[data-puppeteer-file-upload]").set_input_files(str(args.mcap))
            page.wait_for_timeout(3000)
            # 2. the layout: Layouts sidebar -> "Import from file…"
            page.get_by_test_id("layouts-left").click()
            stub_file_picker(page, args.layout)
            page.get_by_role("button", name="Import from file…").click()
        page.wait_for_timeout(1000)
        report["layouts_listed"] = texts(page, "[data-testid=layout-list-item]")
        page.get_by_test_id("left-sidebar-button").click()  # close the sidebar again
        page.mouse.move(args.width / 2, 10)  # off the button: no tooltip in the pictures
        t0 = time.monotonic()
        loaded = 0.0
        while time.monotonic() - t0 < args.wait_s and loaded < 0.98:
            page.wait_for_timeout(1000)
            loaded = page.evaluate(LOADED_JS) or 0.0
        page.wait_for_timeout(2000)  # the panels draw what arrived last
        report["waited_s"] = round(time.monotonic() - t0, 1)
        report["loaded_fraction"] = round(loaded, 3)
        report["snackbars"] = texts(page, "#notistack-snackbar")
        report["time_shown"] = playback_time(page)
        page.screenshot(path=str(args.out / "app.png"))
        three_d = page.locator("[data-testid^='panel-mouseenter-container 3D']")
        if three_d.count():
            three_d.first.screenshot(path=str(args.out / "3d.png"))
        report["panels_on_screen"] = [
            pid for pid in panel_ids
            if page.locator(f"[data-testid^='panel-mouseenter-container {pid}']").count()
        ]
        report["panel_titles"] = texts(page, "[data-testid=mosaic-drag-handle]")
        # what the app says, read after the pictures (these clicks change nothing drawn above):
        # each panel's log count (the red dot on its list icon) and the Alerts tab
        report["panel_logs"] = {}
        for pid in panel_ids:
            button = page.locator(f"[data-testid^='panel-mouseenter-container {pid}'] "
                                  "button[title^='Show logs']")
            title = button.first.get_attribute("title") if button.count() else None
            if title and "(" in title:
                report["panel_logs"][pid] = int(title.split("(")[1].rstrip(")"))
        page.get_by_test_id("left-sidebar-button").click()
        page.get_by_test_id("alerts-left").click()
        page.wait_for_timeout(1000)
        lines = page.get_by_test_id("sidebar-left").inner_text().splitlines()
        report["alerts"] = [ln for ln in lines[lines.index("Layouts") + 1:] if ln.strip()] \
            if "Layouts" in lines else lines
        page.get_by_test_id("left-sidebar-button").click()
        page.mouse.move(args.width / 2, 10)
        if args.seek_end:  # a click on the playback bar's right end (playback, not layout)
            box = page.evaluate(SCRUBBER_JS)
            report["seek_bar_found"] = box is not None
            if box:
                page.mouse.click(box["x"] + box["width"] * 0.999, box["y"] + box["height"] / 2)
            page.wait_for_timeout(5000)
            report["time_after_seek"] = playback_time(page)
            page.screenshot(path=str(args.out / "app_end.png"))
        browser.close()
        if args.via_url:
            server.shutdown()

    report["imported"] = args.layout.stem in report.get("layouts_listed", [])
    report["ok"] = (report["imported"] and report["panels_on_screen"] == panel_ids
                    and report["loaded_fraction"] >= 0.98)
    (args.out / "check.json").write_text(json.dumps(report, indent=1, ensure_ascii=False))
    print(json.dumps(report, indent=1, ensure_ascii=False))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
