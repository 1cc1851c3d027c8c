"""The imaging experiment: scan the same calibration grating with each control scheme at a slow
line rate (10 lines/s) and near the 80 Hz of §3.5, form the images, and put them side by side
with their distortion figures (one PNG), recording every run as a bag.

`QUICK` is the size the tests use (few lines, small image); `FULL` the size of the command.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from nanopos_plant.models.samples_surface import Surface
from nanopos_tools.imaging.image import ScanSignals, distortion, form_images
from nanopos_tools.imaging.record import write_scan_bag
from nanopos_tools.imaging.render import Panel, render_comparison, render_scan
from nanopos_tools.imaging.scan import SCHEME_LABELS, SCHEMES, ScanConfig, ideal_record, run_scan, with_scheme

QUICK = ScanConfig(lines=16, pixels=32, settle_lines=8)
FULL = ScanConfig(lines=64, pixels=128, settle_lines=16)
LINE_RATES_HZ = (10.0, 80.0)
IDEAL = "ideal"  # the panel of a perfect positioner (w = r): the pixelisation floor of the figures


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run_comparison(
    out_dir: str | Path,
    surface: Surface,
    base: ScanConfig = FULL,
    schemes: Sequence[str] = SCHEMES,
    line_rates_hz: Sequence[float] = LINE_RATES_HZ,
    position: str = "reference",
    write_bags: bool = True,
    log: Callable[[str], None] = _log,
) -> dict[str, Any]:
    """Scan `surface` with every scheme at every line rate (plus the ideal scan per rate).

    Writes `out_dir/<scheme>_<rate>hz/` (bag, unless write_bags is False, and `image.png`) and
    `out_dir/comparison.png`; returns the summary (figures per run, paths, timing) as a dict.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    panels: list[Panel] = []
    runs: list[dict[str, Any]] = []
    for rate in line_rates_hz:
        group = f"{rate:g} lines/s"
        for scheme in (IDEAL, *schemes):
            config = replace(base, line_rate_hz=float(rate)).validated() if scheme == IDEAL else \
                with_scheme(base, scheme, rate)
            t0 = time.perf_counter()
            record = ideal_record(config, surface) if scheme == IDEAL else run_scan(config, surface)
            elapsed = time.perf_counter() - t0
            images = form_images(ScanSignals.from_record(record), position)
            figures = distortion(images, surface)
            name = f"{scheme}_{rate:g}hz"
            run_dir = out / name
            run_dir.mkdir(exist_ok=True)
            bag = None
            if write_bags and scheme != IDEAL:
                bag_path = run_dir / "bag"
                if bag_path.exists():
                    raise ValueError(f"{bag_path} exists: choose a new output directory")
                bag = str(write_scan_bag(bag_path, record))
            label = "ideal w = r" if scheme == IDEAL else SCHEME_LABELS[scheme]
            png = render_scan(run_dir / "image.png", images, figures, surface, f"{label} @ {group}")
            panels.append(Panel(label, group, images, figures))
            runs.append({"scheme": scheme, "line_rate_hz": float(rate), "figures": figures.to_dict(),
                         "simulated_s": config.duration_s, "run_s": elapsed, "bag": bag, "image": str(png),
                         "amplifier_saturations": 0 if scheme == IDEAL else
                         record.x.amplifier_saturations + record.y.amplifier_saturations})
            log(f"{name}: RMS error {figures.trace.rms_height_error * 1e9:.2f} nm, trace-retrace "
                f"{figures.trace_retrace_offset * 1e9:+.0f} nm ({elapsed:.1f} s)")
    figure = render_comparison(out / "comparison.png", panels, surface,
                               f"{surface.kind}: {base.lines}×{base.pixels} px, {base.scan_range * 1e6:g} µm "
                               f"({position} positions)")
    return {"figure": str(figure), "surface": surface.spec(), "config": base.to_dict(), "position": position,
            "runs": runs}


def make_surface(kind: str = "grating", pitch: float = 0.5e-6, step_height: float = 20e-9, seed: int = 0) -> Surface:
    """A sample by name: `grating` (pitch in x and y, pillar height), `steps` (terraces `pitch` wide,
    steps of `step_height`, pits twice as deep), `rough` (RMS `step_height`/4, correlation length
    `pitch`/4)."""
    from nanopos_plant.models.samples_surface import RoughSurface, StepsAndPits, default_grating

    if kind == "grating":
        return default_grating(pitch, step_height)
    if kind == "steps":
        return StepsAndPits(step_height, pitch, 2.0 * step_height, 0.2 * pitch, pit_count=6,
                            edge_width=0.1 * pitch, seed=seed).validated()
    if kind == "rough":
        return RoughSurface(0.25 * step_height, 0.25 * pitch, seed=seed).validated()
    raise ValueError(f"sample must be grating, steps or rough, got {kind!r}")
