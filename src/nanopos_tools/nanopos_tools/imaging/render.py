"""PNG rendering of scan images (matplotlib Agg): heights in nm, a lateral scale bar, and the
distortion figures in the titles."""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from nanopos_tools.imaging.image import DistortionFigures, ScanImage, ScanImages  # noqa: E402

NM = 1e9


def _nice_length(span: float) -> float:
    """A 1-2-5 length near a fifth of `span` (m)."""
    target = span / 5.0
    exp = math.floor(math.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * 10**exp <= target:
            return m * 10**exp
    return 10**exp


def _length_label(length: float) -> str:
    return f"{length * 1e6:g} µm" if length >= 1e-6 else f"{length * 1e9:g} nm"


def draw_image(ax: Axes, image: ScanImage, values: Any = None, title: str = "", vmin: float | None = None,
               vmax: float | None = None, cmap: str = "afmhot") -> Any:
    """Draw `values` (default the image heights, m) on the nominal grid with a scale bar; returns the artist."""
    data = (image.height if values is None else values) * NM
    dx = image.pixel_size
    dy = float(image.y_centres[1] - image.y_centres[0]) if image.y_centres.size > 1 else dx
    extent = (image.x_centres[0] - dx / 2, image.x_centres[-1] + dx / 2,
              image.y_centres[0] - dy / 2, image.y_centres[-1] + dy / 2)
    artist = ax.imshow(data, origin="lower", extent=extent, cmap=cmap, vmin=vmin, vmax=vmax,
                       interpolation="nearest", aspect="equal")
    width = extent[1] - extent[0]
    bar = _nice_length(width)
    x0 = extent[0] + 0.05 * width
    y0 = extent[2] + 0.06 * (extent[3] - extent[2])
    ax.plot([x0, x0 + bar], [y0, y0], color="cyan", linewidth=3, solid_capstyle="butt")
    ax.text(x0 + bar / 2, y0 + 0.03 * (extent[3] - extent[2]), _length_label(bar), color="cyan",
            ha="center", va="bottom", fontsize=7)
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)
    return artist


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:+.1f}%"


def figures_caption(fig: DistortionFigures) -> str:
    """A short multi-line caption of the distortion figures (trace image)."""
    t = fig.trace
    return (f"RMS err {t.rms_height_error * NM:.2f} nm ({100 * t.rms_height_error_rel:.0f}%)\n"
            f"pitch x {_pct(t.pitch_x_error_rel)}, y {_pct(t.pitch_y_error_rel)}\n"
            f"shift {t.shift_x * NM:+.0f} nm, T–R {fig.trace_retrace_offset * NM:+.0f} nm")


def render_scan(path: str | Path, images: ScanImages, figures: DistortionFigures, surface: Any,
                title: str = "") -> Path:
    """One PNG: trace, retrace, ground truth and trace error, with a shared height scale (nm)."""
    path = Path(path)
    truth = images.trace.truth(surface.height)
    lo, hi = float(np.nanmin(truth)), float(np.nanmax(truth))
    pad = 0.1 * (hi - lo if hi > lo else 1e-9)
    vmin, vmax = (lo - pad) * NM, (hi + pad) * NM
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.8), layout="constrained")
    draw_image(axes[0], images.trace, title=f"trace ({images.position} x)", vmin=vmin, vmax=vmax)
    draw_image(axes[1], images.retrace, title="retrace", vmin=vmin, vmax=vmax)
    art = draw_image(axes[2], images.trace, values=truth, title="ground truth", vmin=vmin, vmax=vmax)
    err = images.trace.height - truth
    lim = float(np.nanmax(np.abs(err))) * NM if np.any(np.isfinite(err)) else 1.0
    art_err = draw_image(axes[3], images.trace, values=err, title="trace − truth", vmin=-lim, vmax=lim,
                         cmap="RdBu_r")
    fig.colorbar(art, ax=axes[:3], shrink=0.8, label="height (nm)")
    fig.colorbar(art_err, ax=axes[3], shrink=0.8, label="error (nm)")
    fig.suptitle((title + "\n" if title else "") + figures_caption(figures).replace("\n", "; "), fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class Panel:
    """One scanned image for the comparison figure."""

    label: str  # e.g. the scheme
    group: str  # e.g. "10 lines/s"
    images: ScanImages
    figures: DistortionFigures


def render_comparison(path: str | Path, panels: Sequence[Panel], surface: Any, title: str = "") -> Path:
    """The trace images side by side: one row per group (line rate), one column per label (scheme),
    each titled with its distortion figures; one height scale for all."""
    if not panels:
        raise ValueError("render_comparison needs at least one panel")
    path = Path(path)
    groups = list(dict.fromkeys(p.group for p in panels))
    labels = list(dict.fromkeys(p.label for p in panels))
    truth = panels[0].images.trace.truth(surface.height)
    lo, hi = float(np.nanmin(truth)), float(np.nanmax(truth))
    pad = 0.15 * (hi - lo if hi > lo else 1e-9)
    vmin, vmax = (lo - pad) * NM, (hi + pad) * NM
    fig, axes = plt.subplots(len(groups), len(labels), figsize=(2.4 * len(labels) + 1.0, 3.2 * len(groups)),
                             squeeze=False, layout="constrained")
    art = None
    for ax in axes.ravel():
        ax.axis("off")
    for p in panels:
        ax = axes[groups.index(p.group), labels.index(p.label)]
        ax.axis("on")
        art = draw_image(ax, p.images.trace, title=f"{p.label}, {p.group}\n{figures_caption(p.figures)}",
                         vmin=vmin, vmax=vmax)
    if art is not None:
        fig.colorbar(art, ax=axes.ravel().tolist(), shrink=0.6, label="height (nm)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
