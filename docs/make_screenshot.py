"""Take docs/report.png: the project's own HTML report of a short run, shot by headless Chromium.

    python docs/make_screenshot.py                  # needs the `chromium` (Debian) browser
    python docs/make_screenshot.py --chromium /path/to/chrome --t-end 20

Runs the paper's observer example in process (short horizon), writes its HTML report with
``cosim analyze --html``, opens it in a headless Chromium with a fresh profile and no network
features, and saves the screenshot (palette-reduced so the PNG stays small). No external site is
needed; the report is a self-contained file.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--chromium", default=None, help="browser executable (default: chromium on PATH)")
    ap.add_argument("--scenario", default=str(ROOT / "examples" / "paper_observer.toml"))
    ap.add_argument("--t-end", type=float, default=30.0)
    ap.add_argument("--size", default="1200,12000", help="window WIDTH,HEIGHT in pixels (the whole report)")
    ap.add_argument("--height", type=int, default=1500, help="height of the part kept, from the first figure")
    ap.add_argument("-o", "--out", default=str(ROOT / "docs" / "report.png"))
    a = ap.parse_args()
    browser = a.chromium or shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        sys.exit("make_screenshot: no chromium found (Debian: apt-get install chromium)")
    cosim = [sys.executable, "-m", "cosim"]
    with tempfile.TemporaryDirectory(prefix="cosim-shot-") as d:
        log, html, raw = Path(d) / "run.mcap", Path(d) / "report.html", Path(d) / "raw.png"
        subprocess.run(cosim + ["run", a.scenario, "--mode", "inprocess", "--t-end", str(a.t_end), "--out", str(log)],
                       check=True, cwd=ROOT)
        subprocess.run(cosim + ["analyze", str(log), "--html", str(html)], check=True, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
        profile = Path(d) / "profile"
        subprocess.run([browser, *FLAGS, f"--user-data-dir={profile}", f"--window-size={a.size}",
                        f"--screenshot={raw}", html.as_uri()], check=True, timeout=300,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        img = _figures_part(raw, a.height)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        img.save(a.out, optimize=True)
    print(f"wrote {a.out} ({Path(a.out).stat().st_size / 1024:.0f} KB)")


def _figures_part(png: Path, height: int):
    """The report from its first figure on: the first pixel row with a long dark run (a plot's axes
    spine; the report's tables have light borders), less a margin for the figure's title."""
    import numpy as np
    from PIL import Image

    img = Image.open(png).convert("RGB")
    a = np.asarray(img).astype(int)
    dark = a.max(axis=2) < 90
    top = 0
    for y in range(dark.shape[0]):
        row = dark[y]
        if row.sum() > 400:
            runs = np.diff(np.flatnonzero(np.diff(np.r_[0, row.astype(int), 0]))).max(initial=0)
            if runs > 400:
                top = max(0, y - 90)
                break
    bottom = min(img.height, top + height)
    used = np.flatnonzero((a[top:bottom].min(axis=2) < 245).any(axis=0))  # drop the blank right margin
    right = min(img.width, int(used.max()) + 40) if used.size else img.width
    return img.crop((0, top, right, bottom)).quantize(colors=64)


if __name__ == "__main__":
    main()
