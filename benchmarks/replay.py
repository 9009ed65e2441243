"""The screenshot of the 3-D replay in docs/replay.md (issue #32's acceptance).

``python -m benchmarks.replay --out docs/figures/replay.png``

Runs the paper's case for 60 s (the FMUs built into a temporary folder, or taken from
``--fmu-dir``), writes its ``replay.html`` (``auv-cosim view``), opens it in headless Chromium
(:mod:`benchmarks.browser`), moves the animation to the frame nearest ``--time`` (default 3 s:
the vehicle closing in on the target), checks that the page raised no error, that it holds a
WebGL scene and that the slider followed, and saves the viewport as a PNG. Prints what it
checked; exit status 1 if a check fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import List, Optional

ROOT = Path(__file__).resolve().parents[1]
SIZE = (1300, 1330)  # the viewport [CSS px]: the whole figure (1300 px high) and the slider


def frame_at(html: Path, t: float) -> int:
    """The index of the frame of ``html``'s run nearest the time ``t`` [s]."""
    from orchestrator.auv.view import frame_times, track_from_run

    times = frame_times([track_from_run(html.parent)])
    return min(range(len(times)), key=lambda k: abs(times[k] - t))


def screenshot_expression(frame: int) -> str:
    """JavaScript that animates the replay to ``frame`` and reports what a test checks."""
    return f"""(async () => {{
        const gd = document.getElementById('replay');
        await Plotly.animate(gd, ['{frame}'], {{frame: {{duration: 0, redraw: true}},
                             mode: 'immediate', transition: {{duration: 0}}}});
        await new Promise(r => requestAnimationFrame(() => setTimeout(r, 300)));
        return JSON.stringify({{
            frames: gd._transitionData._frames.length,
            canvases: document.querySelectorAll('.gl-container canvas').length,
            webgl: Array.from(document.querySelectorAll('.gl-container canvas')).some(
                c => !!(c.getContext('webgl') || c.getContext('experimental-webgl'))),
            slider: gd._fullLayout.sliders[0].active,
            scripts: Array.from(document.scripts).filter(s => s.src).length}});
    }})()"""


def main(argv: Optional[List[str]] = None) -> int:
    """Make the screenshot (module notes); 0 when every check held."""
    from benchmarks.browser import find_browser, open_page
    from orchestrator.cli import main as cli

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures" / "replay.png"),
                    help="the PNG (default docs/figures/replay.png)")
    ap.add_argument("--fmu-dir", help="built FMUs (default: built into a temporary folder)")
    ap.add_argument("--stop", type=float, default=60.0, help="the run's length [s]")
    ap.add_argument("--time", type=float, default=3.0, help="the frame shown [s]")
    ap.add_argument("--keep", help="also keep the run and its replay.html in this folder")
    args = ap.parse_args(argv)
    if find_browser() is None:
        print("no headless Chromium (apt-get install chromium-headless-shell)", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory(prefix="auv_cosim_replay_") as tmp:
        fmu_dir = Path(args.fmu_dir) if args.fmu_dir else Path(tmp) / "fmus"
        if not args.fmu_dir:
            from fmus.build import build_all

            build_all(fmu_dir)
        run = Path(args.keep) if args.keep else Path(tmp) / "paper"
        rc = cli(["run", "paper", "--stop", str(args.stop), "--fmu-dir", str(fmu_dir),
                  "--no-build", "--no-figures", "-q", "--force", "--out", str(run)])
        if rc not in (0, 3):  # 3: completed, its verdict not "tracked" (a short run)
            print(f"the run failed (exit status {rc})", file=sys.stderr)
            return 1
        if cli(["view", str(run)]) != 0:
            return 1
        html = run / "replay.html"
        frame = frame_at(html, args.time)
        page = open_page(html.resolve().as_uri(), screenshot_expression(frame),
                         screenshot=True, size=SIZE, timeout=120.0)
    got = json.loads(page.value) if isinstance(page.value, str) else {}
    checks = {"no console error": page.errors == [],
              "a WebGL scene": got.get("canvases", 0) >= 1 and bool(got.get("webgl")),
              "the frames": got.get("frames", 0) > 1,
              f"the slider at frame {frame}": got.get("slider") == frame,
              "no external script": got.get("scripts") == 0}
    for what, ok in checks.items():
        print(f"{'ok  ' if ok else 'FAIL'} {what}")
    if page.errors:
        print("\n".join(page.errors), file=sys.stderr)
    if not all(checks.values()) or not page.screenshot:
        return 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(page.screenshot)
    print(f"wrote {out} ({len(page.screenshot) // 1024} KB, {got.get('frames')} frames, "
          f"frame {frame})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
