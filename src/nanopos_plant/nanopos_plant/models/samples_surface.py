"""Synthetic sample surfaces for imaging: the height h(x, y) (m) a probe reads at a lateral
position (x, y) (m), SI units throughout.

The thesis motivates lateral tracking by raster imaging in scanning probe microscopy (§1.1, §1.2:
the raster pattern is a triangle wave on the fast axis); it has no sample model, so these are the
usual test specimens of an SPM lab:

- `CalibrationGrating`: a square array of pillars of known pitch (x and y) and step height, the
  specimen used to calibrate an SPM's lateral scale (e.g. a TGQ/TGZ-type grating); the edges are
  smooth over `edge_width` so the surface is well defined at any sampling.
- `StepsAndPits`: terraces of equal height steps along x (an atomic-step-like staircase) with
  circular pits of given depth at seeded positions.
- `RoughSurface`: a stationary Gaussian random surface with Gaussian autocorrelation
  (RMS roughness, correlation length), built by spectral synthesis from a seed, so h(x, y) is an
  exact function of position that any scan can sample.

Every surface is a pure function of position: `height(x, y)` takes arrays and returns an array
of the broadcast shape. `spec()` gives a JSON-able dict, and `surface_from_spec(spec)` rebuilds
the same surface (the imaging tool stores the spec in the bag beside the run).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@runtime_checkable
class Surface(Protocol):
    """A sample: h(x, y) in m at lateral positions in m."""

    @property
    def kind(self) -> str: ...

    def height(self, x: ArrayLike, y: ArrayLike) -> FloatArray: ...

    def spec(self) -> dict[str, Any]: ...


def _require_positive(name: str, value: float, what: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0 ({what}), got {value!r}")


def _square_wave(u: FloatArray, pitch: float, duty: float, edge_width: float) -> FloatArray:
    """Smooth periodic square wave in [0, 1]: 1 on a fraction `duty` of each period, centred on
    u = 0 mod pitch, with tanh edges whose 10–90 % rise is about `edge_width` (m)."""
    c0 = math.cos(math.pi * duty)  # cos(2πu/p) = c0 at the edges u = ±duty·p/2
    slope = 2.0 * math.pi / pitch * math.sin(math.pi * duty)  # d cos/du at an edge
    k = 2.2 / (slope * edge_width)  # 10–90 % of tanh spans 2.2/k in its argument
    top, bottom = math.tanh(k * (1.0 - c0)), math.tanh(k * (-1.0 - c0))
    raw = np.tanh(k * (np.cos(2.0 * math.pi * u / pitch) - c0))
    return np.asarray((raw - bottom) / (top - bottom), dtype=float)


@dataclass(frozen=True)
class CalibrationGrating:
    """Square pillars of height `step_height` on a grid of pitch (pitch_x, pitch_y).

    h = H · s_x(x − x0) · s_y(y − y0), s a smooth square wave of the given duty cycle (the pillar
    width is duty·pitch), so the plateau is exactly H and the floor exactly 0.
    """

    pitch_x: float  # m
    pitch_y: float  # m
    step_height: float  # H, m
    duty: float = 0.5  # pillar width / pitch
    edge_width: float = 20e-9  # 10–90 % width of a side wall, m
    x0: float = 0.0  # centre of a pillar, m
    y0: float = 0.0  # m
    kind: str = field(default="grating", init=False)

    def validated(self) -> CalibrationGrating:
        _require_positive("pitch_x", self.pitch_x, "grating period along x")
        _require_positive("pitch_y", self.pitch_y, "grating period along y")
        _require_positive("step_height", self.step_height, "pillar height")
        _require_positive("edge_width", self.edge_width, "side-wall width")
        if not 0.0 < self.duty < 1.0:
            raise ValueError(f"duty must lie in (0, 1) (pillar width / pitch), got {self.duty!r}")
        if not self.edge_width < 0.5 * min(self.duty, 1.0 - self.duty) * min(self.pitch_x, self.pitch_y):
            raise ValueError(
                f"edge_width {self.edge_width!r} m must be below half the narrower of pillar and gap "
                f"({0.5 * min(self.duty, 1 - self.duty) * min(self.pitch_x, self.pitch_y):.3g} m)"
            )
        return self

    def height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        sx = _square_wave(xa - self.x0, self.pitch_x, self.duty, self.edge_width)
        sy = _square_wave(ya - self.y0, self.pitch_y, self.duty, self.edge_width)
        return np.asarray(self.step_height * sx * sy, dtype=float)

    def spec(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class StepsAndPits:
    """Terraces descending along x by `step_height` every `terrace_width`, with circular pits.

    Terrace n (x in [x_start + n·w, x_start + (n+1)·w)) sits at −n·H (tanh edges of
    `edge_width`); `pit_count` pits of depth `pit_depth` and radius `pit_radius` are placed by
    `seed` uniformly in the square [−half_extent, half_extent]².
    """

    step_height: float  # H, m
    terrace_width: float  # w, m
    pit_depth: float  # m
    pit_radius: float  # m
    pit_count: int = 6
    half_extent: float = 1e-6  # the region the steps and pits cover, m
    edge_width: float = 20e-9  # m
    seed: int = 0
    kind: str = field(default="steps", init=False)

    def validated(self) -> StepsAndPits:
        for name in ("step_height", "terrace_width", "pit_radius", "half_extent", "edge_width"):
            _require_positive(name, float(getattr(self, name)), "steps and pits")
        if not (math.isfinite(self.pit_depth) and self.pit_depth >= 0):
            raise ValueError(f"pit_depth must be finite and >= 0 m, got {self.pit_depth!r}")
        if not isinstance(self.pit_count, int) or self.pit_count < 0:
            raise ValueError(f"pit_count must be an integer >= 0, got {self.pit_count!r}")
        return self

    def pits(self) -> FloatArray:
        """Pit centres, shape (pit_count, 2), m."""
        rng = np.random.default_rng(self.seed)
        return rng.uniform(-self.half_extent, self.half_extent, size=(self.pit_count, 2))

    def height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        k = 2.2 / self.edge_width  # tanh(k·d/2) rises 10–90 % over edge_width
        n_steps = int(math.ceil(2.0 * self.half_extent / self.terrace_width))
        x_start = -self.half_extent
        h = np.zeros(xa.shape)
        for n in range(1, n_steps):
            edge = x_start + n * self.terrace_width
            h -= self.step_height * 0.5 * (1.0 + np.tanh(k * (xa - edge)))
        for cx, cy in self.pits():
            rho = np.hypot(xa - cx, ya - cy)
            h -= self.pit_depth * 0.5 * (1.0 - np.tanh(k * (rho - self.pit_radius)))
        return h

    def spec(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class RoughSurface:
    """Gaussian random surface, RMS `rms`, autocorrelation exp(−r²/ℓ²), from `seed`.

    Spectral synthesis: h = rms·√(2/N)·Σ cos(k_i·r + φ_i) with k_i drawn from the Gaussian power
    spectrum of that autocorrelation (k ~ N(0, 2/ℓ² I)) and φ_i uniform; for large N the field is
    Gaussian with exactly that covariance, and h is defined at any (x, y).
    """

    rms: float  # σ_h, m
    correlation_length: float  # ℓ, m
    seed: int = 0
    modes: int = 400  # N
    kind: str = field(default="rough", init=False)

    def validated(self) -> RoughSurface:
        _require_positive("rms", self.rms, "RMS roughness")
        _require_positive("correlation_length", self.correlation_length, "autocorrelation length")
        if not isinstance(self.modes, int) or self.modes < 16:
            raise ValueError(f"modes must be an integer >= 16 (spectral synthesis), got {self.modes!r}")
        return self

    def _modes(self) -> tuple[FloatArray, FloatArray]:
        rng = np.random.default_rng(self.seed)
        # C(r) = exp(-r²/ℓ²) ⇔ spectral density ∝ exp(-k²ℓ²/4): each k component ~ N(0, 2/ℓ²)
        k = rng.normal(0.0, math.sqrt(2.0) / self.correlation_length, size=(self.modes, 2))
        phase = rng.uniform(0.0, 2.0 * math.pi, size=self.modes)
        return k, phase

    def height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        k, phase = self._modes()
        flat_x, flat_y = xa.ravel(), ya.ravel()
        out = np.zeros(flat_x.shape)
        amp = self.rms * math.sqrt(2.0 / self.modes)
        for start in range(0, self.modes, 64):  # bounded memory for long scans
            ks, ps = k[start:start + 64], phase[start:start + 64]
            arg = np.outer(flat_x, ks[:, 0]) + np.outer(flat_y, ks[:, 1]) + ps
            out += amp * np.cos(arg).sum(axis=1)
        return out.reshape(xa.shape)

    def spec(self) -> dict[str, Any]:
        return asdict(self)


_KINDS: dict[str, Any] = {"grating": CalibrationGrating, "steps": StepsAndPits, "rough": RoughSurface}


def surface_kinds() -> tuple[str, ...]:
    """Names accepted by `surface_from_spec` (the `kind` field)."""
    return tuple(_KINDS)


def surface_from_spec(spec: dict[str, Any]) -> CalibrationGrating | StepsAndPits | RoughSurface:
    """Rebuild a surface from `spec()` output ({"kind": ..., fields...}); ValueError names the problem."""
    values = dict(spec)
    kind = values.pop("kind", None)
    if kind not in _KINDS:
        raise ValueError(f"surface kind must be one of {', '.join(_KINDS)}, got {kind!r}")
    try:
        surface = _KINDS[kind](**values)
    except TypeError as err:
        raise ValueError(f"bad {kind} surface spec {spec!r}: {err}") from None
    return surface.validated()  # type: ignore[no-any-return]


def default_grating(pitch: float = 0.5e-6, step_height: float = 20e-9) -> CalibrationGrating:
    """The grating the imaging experiment scans: 0.5 µm pitch in x and y, 20 nm pillars."""
    return CalibrationGrating(pitch, pitch, step_height, edge_width=0.1 * pitch).validated()
