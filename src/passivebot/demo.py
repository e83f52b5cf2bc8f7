"""The demo behind ``make demo``: the paper's experiment, both arrangements, every controller.

``python -m passivebot.demo --out results`` does what these commands would, in one process:

* ``passivebot compare paper --out results/paper`` and the same for ``paper-inline``
  (results, Figs. 10–12, ``metrics.md`` / ``metrics.json`` per arrangement);
* the PRP's feasible force polygons of Table I's motion types (``results/polygon_atlas.*``);
* an animation of the paper run with the distributed controller (``results/paper/animation.mp4``,
  a GIF if ffmpeg is missing);
* ``results/metrics.md`` with both arrangements' tables, also printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["SCENARIOS", "main", "run_demo"]

#: The two arrangements of the paper's experiment the demo compares.
SCENARIOS: tuple[str, ...] = ("paper", "paper-inline")


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m passivebot.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results"), help="output directory (default: results)")
    cores = os.cpu_count() or 2
    p.add_argument("--jobs", type=int, default=cores, help=f"simulations in parallel (default: {cores}, one per core)")
    p.add_argument("--frames", type=int, default=150, help="animation frames (default: 150)")
    p.add_argument("--fps", type=float, default=20.0, help="animation frames per second (default: 20)")
    p.add_argument("--duration", type=float, default=None, help="override every scenario's duration, s")
    p.add_argument("--controllers", default=None, help="comma-separated controllers (default: all)")
    p.add_argument("--formats", default="png,svg", help="figure formats (default: png,svg)")
    return p.parse_args(argv)


def run_demo(
    out: Path,
    *,
    jobs: int = 2,
    frames: int = 150,
    fps: float = 20.0,
    duration: float | None = None,
    controllers: str | None = None,
    formats: str = "png,svg",
) -> Path:
    """Run the demo into ``out``; return the path of the combined ``metrics.md``.

    All simulations (every controller on both arrangements) go to one pool of ``jobs``
    processes, so the cores stay busy until the last run; the figures follow.
    """
    from passivebot.cli import (
        load_with_overrides,
        metrics_markdown,
        metrics_table,
        parse_controllers,
        parse_formats,
        run_batch,
        stdout_console,
        write_outputs,
    )
    from passivebot.plotting import animate, polygon_atlas, robots_of

    names = parse_controllers(controllers)
    fmts = parse_formats(formats)
    scenarios = {s: load_with_overrides(s, duration) for s in SCENARIOS}
    # The cheap controller ("free", no brakes) last, so the long runs start first.
    order = sorted(names, key=lambda c: c == "free")
    runs = [(scenarios[s], c) for s in SCENARIOS for c in order]
    t0 = time.perf_counter()
    done = run_batch(runs, jobs=jobs)
    sys.stderr.write(f"{len(runs)} simulations in {time.perf_counter() - t0:.1f} s ({jobs} processes)\n")
    finished = dict(zip(((s, c) for s in SCENARIOS for c in order), done, strict=True))
    by_scenario = {s: {c: finished[s, c] for c in names} for s in SCENARIOS}

    console = stdout_console()
    sections = ["# passivebot demo: controllers compared on the paper's experiment\n"]
    for scen_name, results in by_scenario.items():
        t0 = time.perf_counter()
        write_outputs(results, out / scen_name, single=False, formats=fmts)
        sys.stderr.write(f"wrote {out / scen_name} in {time.perf_counter() - t0:.1f} s\n")
        metrics = {c: r.metrics for c, r in results.items()}
        description = scenarios[scen_name].description
        console.print(metrics_table(metrics, title=f"{scen_name}: {description}"))
        sections.append(f"## {scen_name}\n\n{description}\n\n{metrics_markdown(metrics)}")

    paper = by_scenario["paper"]
    atlas = polygon_atlas(robots_of(next(iter(paper.values())))[0], out / "polygon_atlas", fmts)
    sys.stderr.write(f"wrote {', '.join(str(p) for p in atlas)}\n")
    shown = "distributed" if "distributed" in paper else next(iter(paper))
    t0 = time.perf_counter()
    video = animate(paper[shown], out / "paper" / "animation.mp4", frames=frames, fps=fps)
    sys.stderr.write(f"wrote {video} ({frames} frames in {time.perf_counter() - t0:.1f} s)\n")

    combined = out / "metrics.md"
    combined.parent.mkdir(parents=True, exist_ok=True)
    combined.write_text("\n".join(sections), encoding="utf-8")
    sys.stderr.write(f"wrote {combined}\n")
    return combined


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: parse ``argv`` and run the demo; returns the exit status."""
    from passivebot.cli import CliError

    args = _parse(argv)
    t0 = time.perf_counter()
    try:
        run_demo(
            args.out,
            jobs=args.jobs,
            frames=args.frames,
            fps=args.fps,
            duration=args.duration,
            controllers=args.controllers,
            formats=args.formats,
        )
    except CliError as exc:
        for line in exc.problems:
            sys.stderr.write(f"error: {line}\n")
        return 2
    sys.stderr.write(f"demo finished in {time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
