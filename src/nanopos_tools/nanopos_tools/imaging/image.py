"""SPM image formation from a recorded scan, and the distortion figures against the ground truth.

Image formation (what an SPM controller does): the time of a sample gives its line (row j) and
whether it is on the trace (first half of the line, x rising) or the retrace; its x position gives
the column — by default the *reference* x (the pixel grid the scan was asked to visit, as an
uncalibrated open-loop SPM does), with `position="measured"` the sensor's x. Only samples on the
linear part of the triangle, x ∈ [−λ, λ], form pixels; a pixel is the mean height of its samples.

Ground truth: the surface at the position each pixel stands for, i.e. the mean of the same position
signal over the pixel's samples (the regular grid for a staircase y; for a ramp y the row's y
advances along the line, as it does in the scan). The heights themselves were read by the probe at
the *true* lateral position, so every difference is distortion by the positioning.

Distortion figures (per image): RMS height error against the truth (absolute, and relative to the
truth's RMS height variation); grating pitch along x and y (the fundamental's frequency found by
fitting an offset plus fundamental and third harmonic to all rows/columns, a least-squares
periodogram) and its relative error; the lateral shift of trace and retrace against the truth by
cross-correlation along x refined to sub-pixel by least squares (modulo the pitch for a grating: within
± pitch/2), and the trace–retrace offset as the difference of the two shifts.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

FloatArray = NDArray[np.float64]
POSITIONS = ("reference", "measured")


@dataclass(frozen=True)
class ScanSignals:
    """What image formation needs from a run (SI units), from a ScanRecord or a bag."""

    t: FloatArray  # s
    r_x: FloatArray  # reference x, m
    r_y: FloatArray
    measured_x: FloatArray  # sensor x, m
    measured_y: FloatArray
    height: FloatArray  # probe height at the true position, m
    line_rate_hz: float
    first_line_s: float
    lines: int
    pixels: int
    linear_amplitude: float  # λ, m
    line_pitch: float  # Δy between rows, m

    @classmethod
    def from_record(cls, record: Any) -> ScanSignals:
        """From a `scan.ScanRecord`."""
        c = record.config
        return cls(record.x.t, record.x.r, record.y.r, record.x.displacement, record.y.displacement,
                   record.height, c.line_rate_hz, c.first_line_s, c.lines, c.pixels, c.linear_amplitude,
                   c.line_pitch)


@dataclass(frozen=True)
class ScanImage:
    """One image (trace or retrace): heights and the positions the pixels stand for, rows × columns."""

    direction: str  # "trace" | "retrace"
    height: FloatArray  # mean probe height per pixel, m (NaN: no sample)
    x: FloatArray  # mean position signal per pixel, m
    y: FloatArray
    counts: NDArray[np.int64]
    x_centres: FloatArray  # nominal column centres, m
    y_centres: FloatArray  # nominal row positions, m

    @property
    def pixel_size(self) -> float:
        return float(self.x_centres[1] - self.x_centres[0])

    def truth(self, height: Callable[[FloatArray, FloatArray], FloatArray]) -> FloatArray:
        """The surface at the pixels' positions (NaN where the pixel is empty)."""
        out = np.asarray(height(np.nan_to_num(self.x), np.nan_to_num(self.y)), dtype=float)
        return np.where(self.counts > 0, out, np.nan)


@dataclass(frozen=True)
class ScanImages:
    trace: ScanImage
    retrace: ScanImage
    position: str


def form_images(signals: ScanSignals, position: str = "reference") -> ScanImages:
    """Trace and retrace images on the intended pixel grid (see the module docstring)."""
    if position not in POSITIONS:
        raise ValueError(f"position must be one of {', '.join(POSITIONS)}, got {position!r}")
    s = signals
    px_x = s.r_x if position == "reference" else s.measured_x
    px_y = s.r_y if position == "reference" else s.measured_y
    t_line = (s.t - s.first_line_s) * s.line_rate_hz
    row = np.floor(t_line).astype(np.int64)
    phase = t_line - row
    lam, n_px = s.linear_amplitude, s.pixels
    col = np.floor((px_x + lam) / (2.0 * lam) * n_px).astype(np.int64)
    inside = (row >= 0) & (row < s.lines) & (col >= 0) & (col < n_px) & (np.abs(s.r_x) <= lam)
    x_centres = np.asarray(-lam + (np.arange(n_px) + 0.5) * (2.0 * lam / n_px), dtype=np.float64)
    y_centres = np.asarray(-0.5 * s.line_pitch * (s.lines - 1) + s.line_pitch * np.arange(s.lines),
                           dtype=np.float64)
    images = []
    for direction, half in (("trace", phase < 0.5), ("retrace", phase >= 0.5)):
        keep = inside & half
        index = row[keep] * n_px + col[keep]
        size = s.lines * n_px
        counts = np.bincount(index, minlength=size)

        def mean(values: FloatArray, keep: NDArray[np.bool_] = keep, index: NDArray[np.int64] = index,
                 counts: NDArray[np.int64] = counts, size: int = size) -> FloatArray:
            sums = np.bincount(index, weights=values[keep], minlength=size)
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan).reshape(s.lines, n_px)

        images.append(ScanImage(direction, mean(s.height), mean(px_x), mean(px_y),
                                counts.reshape(s.lines, n_px), x_centres, y_centres))
    return ScanImages(images[0], images[1], position)


# -- distortion figures ---------------------------------------------------------------------------
def _filled(img: FloatArray) -> FloatArray:
    """NaNs replaced by the image mean, mean removed."""
    mean = float(np.nanmean(img)) if np.any(np.isfinite(img)) else 0.0
    out = np.where(np.isfinite(img), img, mean)
    return np.asarray(out - out.mean(), dtype=float)


def estimate_pitch(img: FloatArray, spacing: float, guess: float, axis: int = 1) -> float:
    """Period (m) of the pattern along `axis` (1: along rows = x, 0: along columns = y), near `guess`.

    Least-squares periodogram: for a trial frequency f every line is fitted (jointly) by an
    offset plus the fundamental and third harmonic (cos and sin), and f maximises the explained
    sum of squares over all lines; a coarse grid over [0.6, 1.6]/guess, then a bounded scalar
    search around its best point. Fitting the offset and both quadratures avoids the bias of a
    plain Fourier peak over a non-integer number of periods.
    """
    data = _filled(img)
    if axis == 0:
        data = data.T
    n = data.shape[1]
    if n < 8:
        raise ValueError(f"need at least 8 samples along the axis to estimate a pitch, got {n}")
    u = (np.arange(n) - 0.5 * (n - 1)) * spacing
    lines = data.T  # n × lines

    def explained(f: float) -> float:
        arg = 2.0 * math.pi * f * u
        design = np.column_stack([np.ones(n), np.cos(arg), np.sin(arg), np.cos(3 * arg), np.sin(3 * arg)])
        coef, *_ = np.linalg.lstsq(design, lines, rcond=None)
        return float(np.sum((design @ coef) ** 2))

    grid = np.linspace(0.6 / guess, 1.6 / guess, 201)
    values = np.array([explained(f) for f in grid])
    i = int(np.argmax(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    best = minimize_scalar(lambda f: -explained(f), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-7 / guess})
    return float(1.0 / best.x)


def lateral_shift(a: FloatArray, b: FloatArray, spacing: float, max_shift: float | None = None) -> float:
    """x shift (m) of image b relative to a (b(x) ≈ a(x − shift)), by cross-correlation along rows.

    Integer lags up to `max_shift` (default a quarter of the width) by the plain correlation sum
    (not normalised by the overlap, so equal images peak at zero lag), then the sub-pixel shift
    that minimises the mean squared difference with `a` moved by linear interpolation.
    A periodic pattern determines a shift only modulo its period: pass max_shift = period/2.
    """
    fa, fb = _filled(a), _filled(b)
    n = fa.shape[1]
    max_lag = n // 4 if max_shift is None else max(1, min(n - 2, int(round(max_shift / spacing))))
    lags = np.arange(-max_lag, max_lag + 1)
    corr = np.empty(lags.size)
    for j, lag in enumerate(lags):
        if lag >= 0:
            corr[j] = np.sum(fa[:, : n - lag] * fb[:, lag:])
        else:
            corr[j] = np.sum(fa[:, -lag:] * fb[:, : n + lag])
    i = int(np.argmax(corr))
    cols = np.arange(n, dtype=float)

    def mismatch(shift_px: float) -> float:
        """Mean squared difference of b and a moved by shift_px (linear interpolation) on the overlap."""
        src = cols - shift_px
        valid = (src >= 0.0) & (src <= n - 1.0)
        moved = np.array([np.interp(src[valid], cols, row) for row in fa])
        return float(np.mean((fb[:, valid] - moved) ** 2))

    best = minimize_scalar(mismatch, bounds=(lags[i] - 1.0, lags[i] + 1.0), method="bounded",
                           options={"xatol": 1e-3})
    return float(best.x * spacing)


@dataclass(frozen=True)
class ImageFigures:
    """Distortion of one image against the ground truth (SI; relative values are fractions)."""

    rms_height_error: float  # m
    rms_height_error_rel: float  # ÷ RMS height variation of the truth
    shift_x: float  # lateral shift against the truth, m
    pitch_x: float | None  # m (grating only)
    pitch_y: float | None
    pitch_x_error_rel: float | None
    pitch_y_error_rel: float | None
    filled_fraction: float  # pixels with at least one sample

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class DistortionFigures:
    trace: ImageFigures
    retrace: ImageFigures
    trace_retrace_offset: float  # x shift of the retrace relative to the trace, m

    def to_dict(self) -> dict[str, Any]:
        return {"trace": self.trace.to_dict(), "retrace": self.retrace.to_dict(),
                "trace_retrace_offset": self.trace_retrace_offset}


def image_figures(image: ScanImage, surface: Any) -> ImageFigures:
    """The distortion figures of one image against `surface` (a samples_surface surface)."""
    truth = image.truth(surface.height)
    err = image.height - truth
    valid = np.isfinite(err)
    rms = float(np.sqrt(np.mean(err[valid] ** 2))) if np.any(valid) else math.nan
    spread = float(np.nanstd(truth))
    shift = lateral_shift(truth, image.height, image.pixel_size, _max_shift(surface))
    pitch_x = pitch_y = ex = ey = None
    if getattr(surface, "kind", "") == "grating":
        rows, cols = image.height.shape
        if cols >= 8:  # too few samples along an axis: no pitch figure for it
            pitch_x = estimate_pitch(image.height, image.pixel_size, surface.pitch_x, axis=1)
            ex = pitch_x / surface.pitch_x - 1.0
        if rows >= 8:
            dy = float(image.y_centres[1] - image.y_centres[0])
            pitch_y = estimate_pitch(image.height, dy, surface.pitch_y, axis=0)
            ey = pitch_y / surface.pitch_y - 1.0
    return ImageFigures(rms, rms / spread if spread > 0 else math.nan, shift, pitch_x, pitch_y, ex, ey,
                        float(np.mean(image.counts > 0)))


def _max_shift(surface: Any) -> float | None:
    """Half the x period of a grating (shifts are defined modulo the period), else None."""
    return 0.5 * float(surface.pitch_x) if getattr(surface, "kind", "") == "grating" else None


def distortion(images: ScanImages, surface: Any) -> DistortionFigures:
    """Figures of trace and retrace, and their mutual offset (retrace shift − trace shift, each
    measured against the truth, so a grating's offset is defined up to ± one pitch, not ± half)."""
    trace, retrace = image_figures(images.trace, surface), image_figures(images.retrace, surface)
    return DistortionFigures(trace, retrace, retrace.shift_x - trace.shift_x)
