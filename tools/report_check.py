"""``make report-check``: render a ``kbplan report`` page in headless Chromium and check it.

    python tools/report_check.py [RESULT.h5] [--shot docs/img/report.png]

Installs Debian's chromium when it is missing (apt-get, as root), writes the report of RESULT
(default: the demo's results/paper_static_obstacles/ddp.h5, planned first when missing), opens it
in headless Chromium (the DOM after the scripts ran and a screenshot, in one run) and fails unless
the page says it rendered its 3D scene(s) with a WebGL canvas and its tables, with no script or
console error (the page counts them itself, and Chromium's console log is read too). The
screenshot is written as a small palette PNG (--shot).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "results" / "paper_static_obstacles" / "ddp.h5"
#: virtual time the page gets to run its scripts, ms
BUDGET_MS = 10000
#: the flags of a headless run: WebGL by SwiftShader (no GPU), no sandbox (root in CI)
FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--hide-scrollbars", "--no-first-run",
         "--disable-extensions", "--enable-logging=stderr", "--v=0",
         f"--virtual-time-budget={BUDGET_MS}"]


@dataclass
class PageCheck:
    scenes: int = 0
    table_rows: int = 0
    charts: int = 0
    errors: list[str] = field(default_factory=list)


def chromium() -> str:
    """The Chromium binary; Debian's package installed first when there is none."""
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    if os.geteuid() != 0:
        sys.exit("report-check: chromium is not installed and this is not root; run "
                 "`sudo apt-get install -y chromium`")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    print("report-check: installing chromium (apt-get install -y chromium)", flush=True)
    if subprocess.run(["apt-get", "install", "-y", "chromium"], env=env).returncode != 0:
        subprocess.run(["apt-get", "update"], env=env, check=True)
        subprocess.run(["apt-get", "install", "-y", "chromium"], env=env, check=True)
    found = shutil.which("chromium")
    if not found:
        sys.exit("report-check: apt-get installed no chromium binary")
    return found


def _run(binary: str, args: list[str], profile: str) -> subprocess.CompletedProcess:
    return subprocess.run([binary, *FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=300)


#: Chromium's console log lines that are errors of the page (not of the browser itself)
_CONSOLE = re.compile(r':(ERROR|WARNING|INFO):CONSOLE\(\d+\)\] "(.*)", source: (\S+)')


def check_page(page: Path, shot: Path | None, binary: str | None = None,
               width: int = 1400, height: int = 1000) -> PageCheck:
    """Open ``page`` in headless Chromium: what it rendered and every error; a screenshot of
    the first ``width`` x ``height`` pixels to ``shot``."""
    binary = binary or chromium()
    url = page.resolve().as_uri()
    rep = PageCheck()
    with tempfile.TemporaryDirectory(prefix="kbplan-chromium-") as profile:
        raw = Path(profile) / "shot.png"
        args = ["--dump-dom", f"--window-size={width},{height}"]
        if shot is not None:
            args.append(f"--screenshot={raw}")
        dom = _run(binary, [*args, url], profile)  # one run: the DOM and the screenshot
        body = re.search(r"<body([^>]*)>", dom.stdout)
        attrs = body.group(1) if body else ""
        m = re.search(r'data-rendered="scenes=(\d+) tables=(\d+) charts=(\d+)"', attrs)
        if m:
            rep.scenes, rep.table_rows, rep.charts = (int(v) for v in m.groups())
        else:
            rep.errors.append("the page did not finish rendering (no data-rendered on <body>)")
        listed = re.search(r'<ul id="console-errors">(.*?)</ul>', dom.stdout, re.S)
        if listed is None:
            rep.errors.append("no #console-errors list in the rendered page")
        else:
            rep.errors += [re.sub(r"<[^>]+>", "", li)
                           for li in re.findall(r"<li>(.*?)</li>", listed.group(1), re.S)]
        for level, msg, src in _CONSOLE.findall(dom.stderr):
            if level == "ERROR" or "Uncaught" in msg or "Error" in msg:
                rep.errors.append(f"console {level.lower()}: {msg} ({src})")
        if dom.returncode != 0:
            rep.errors.append(f"chromium exited {dom.returncode}: {dom.stderr.strip()[-400:]}")
        if shot is not None:
            if raw.is_file():
                _small_png(raw, shot)
            else:
                rep.errors.append(f"chromium wrote no screenshot: {dom.stderr.strip()[-400:]}")
    return rep


def _small_png(src: Path, dst: Path, width: int = 1100) -> None:
    """The screenshot scaled to ``width`` and reduced to a 128-colour palette (small files)."""
    from PIL import Image

    im = Image.open(src).convert("RGB")
    if im.width > width:
        im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
    dst.parent.mkdir(parents=True, exist_ok=True)
    im.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(dst, optimize=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", nargs="?", type=Path, default=DEMO)
    ap.add_argument("--shot", type=Path, default=None, help="write the screenshot here")
    ap.add_argument("--page", type=Path, default=None, help="keep the report here")
    a = ap.parse_args()
    kbplan = [sys.executable, "-m", "kbplan"]
    binary = chromium()
    if not a.result.is_file():
        if a.result.resolve() != DEMO.resolve():
            sys.exit(f"report-check: {a.result}: no such file")
        print(f"report-check: {DEMO} is missing; planning it (as make demo does)", flush=True)
        subprocess.run([*kbplan, "solve", "paper_static_obstacles", "--no-plots", "--quiet",
                        "--out", str(DEMO)], check=False)
        if not DEMO.is_file():
            sys.exit(f"report-check: planning {DEMO} failed")
    with tempfile.TemporaryDirectory(prefix="kbplan-report-") as tmp:
        page = a.page or Path(tmp) / "report.html"
        subprocess.run([*kbplan, "report", str(a.result), "--out", str(page), "--force"],
                       check=True)
        shot = a.shot or Path(tmp) / "report.png"
        rep = check_page(page, shot, binary)
    print(f"report-check: {page}: {rep.scenes} 3D scene(s) with a WebGL canvas, "
          f"{rep.table_rows} table rows, {rep.charts} charts, {len(rep.errors)} error(s)")
    for e in rep.errors:
        print(f"  error: {e}")
    if a.shot:
        print(f"report-check: screenshot {a.shot} ({a.shot.stat().st_size / 1e3:.0f} kB)")
    ok = not rep.errors and rep.scenes >= 1 and rep.table_rows > 0 and rep.charts >= 2
    print("report-check: " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
