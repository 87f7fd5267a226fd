"""Open a report page in headless Chromium (Debian's): it must load from disk with no console
messages, every image (the grid and the plot) must be displayed, and its text must hold no raw
Markdown (``**`` or a backtick). Takes a screenshot.

    .venv/bin/python scripts/check_report_page.py out/report.html --screenshot out/report_page.png

Exit 0 when the page passes; 1 with the reasons when not; 2 when no Chromium is installed.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
         "--hide-scrollbars", "--virtual-time-budget=8000"]


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def check(page: Path, screenshot: Path | None = None) -> tuple[bool, list[str], str]:
    exe = chromium()
    if exe is None:
        raise FileNotFoundError("Chromium is not installed (apt-get install chromium)")
    url = page.resolve().as_uri()
    p = subprocess.run([exe, *FLAGS, "--enable-logging=stderr", "--v=0", "--dump-dom", url],
                       capture_output=True, text=True, timeout=180)
    problems = []
    console = [ln for ln in p.stderr.splitlines() if "CONSOLE" in ln]
    problems += [f"console: {ln.strip()}" for ln in console]
    m = re.search(r'<body[^>]*data-images="(\d+)/(\d+)"', p.stdout)
    if not m:
        problems.append("the page's image check did not run (no data-images on <body>)")
    else:
        ok, n = int(m.group(1)), int(m.group(2))
        if n == 0 or ok != n:
            problems.append(f"{n - ok} of {n} images not displayed")
    if 'speed_vs_error.png' not in p.stdout:
        problems.append("the plot is not on the page")
    text = re.sub(r"<(script|style)\b.*?</\1>", " ", p.stdout, flags=re.S | re.I)
    text = re.sub(r"<[^>]+>", " ", text)
    for mark in ("**", "`"):
        if mark in text:
            at = text.index(mark)
            problems.append(f"raw Markdown {mark!r} in the page's text: ...{' '.join(text[max(0, at - 60):at + 40].split())}...")
    if screenshot is not None:
        screenshot.parent.mkdir(parents=True, exist_ok=True)
        s = subprocess.run([exe, *FLAGS, f"--screenshot={screenshot.resolve()}", "--window-size=1400,2400", url],
                           capture_output=True, text=True, timeout=180)
        if not screenshot.is_file() or screenshot.stat().st_size == 0:
            problems.append(f"no screenshot written ({s.stderr.strip()[-300:]})")
    return not problems, problems, m.group(0) if m else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("page", type=Path)
    ap.add_argument("--screenshot", type=Path)
    a = ap.parse_args()
    try:
        ok, problems, images = check(a.page, a.screenshot)
    except FileNotFoundError as e:
        print(f"check_report_page: {e}", file=sys.stderr)
        return 2
    if ok:
        print(f"check_report_page: {a.page} OK ({images.split('data-images=')[-1]} images displayed, no console messages)")
        return 0
    print(f"check_report_page: {a.page} FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
