"""Two-axis raster scan: x (fast axis) tracks a modified triangle (§2.11), y (slow axis) a ramp or
a staircase synchronised to the lines; each axis is its own `SimulatedStage` and control-law
chain in a `ClosedLoop` kernel, and both loops are stepped frame by frame together so that a
fraction of the x displacement can be coupled into y (the y stage's output disturbance d_w).

A *line* is one period of the triangle: the trace (x rising) then the retrace (x falling), so
the line rate equals the triangle's fundamental frequency (the 80 Hz of §3.5 is 80 lines/s).
Line 0 of the image starts at the first x minimum after `settle_lines` lead-in lines that let
the loops (and the RC internal model) settle; during the lead-in y moves smoothly from rest to
the first line.

Control schemes (one chain per axis; x tunings are those of the Table 3.1 stage, y of Table 4.1):

- `feedforward`: open-loop linear feed-forward u = r / G_w(0) (the DC-gain inverse, §1.3.1, (2.9));
- `hysteresis`: the Coleman–Hodgdon inverse u_h of (2.11) with the stage's hysteresis parameters
  (known model, adaptation off) on top of the linear feed-forward;
- `di`: x damping-integral control with Table 3.6 (3.44)–(3.45); y the modified PI of Table 4.2;
- `mrc`: x model reference control with Table 3.7 (3.49)–(3.52); y PI of Table 4.2;
- `di_rc`: x DI with the plug-in repetitive controller (4.6) at the line period; y PI of Table 4.2.

Both stages carry Coleman–Hodgdon hysteresis (2.1) as the input disturbance (2.34) with the
shape of a Table 2.1 row; its displacement scale is that of the stage it sits on (`stage_hysteresis`),
so the hysteretic nonlinearity has the relative size it has in ch. 2 at a comparable voltage swing.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_control import schemes
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation, HysteresisCompensationParams
from nanopos_control.laws.linear_feedforward import LinearFeedforward, LinearFeedforwardParams
from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams
from nanopos_control.laws.proportional_integral import TABLE_4_2, ProportionalIntegral
from nanopos_control.laws.repetitive import RepetitiveControl, RepetitiveParams, q_filter
from nanopos_plant.loop import ClosedLoop, LoopFrame
from nanopos_plant.models.hysteresis import ColemanHodgdon, ColemanHodgdonParams, table_2_1_params
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples_surface import Surface
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import Frame, ModifiedTriangle, Trajectory

FloatArray = NDArray[np.float64]

# The scan chains: x's laws by registry scheme (nanopos_control.schemes), "di_rc" the rc scheme around di
SCHEMES = ("feedforward", "hysteresis", "di", "mrc", "di_rc")
_REGISTRY_OF = {"feedforward": ("feedforward",), "hysteresis": ("feedforward", "hysteresis"), "di": ("di",),
                "mrc": ("mrc",), "di_rc": ("rc", "di")}
if not (set(_REGISTRY_OF) == set(SCHEMES) and schemes.get("di").inner_law
        and all(schemes.get(name) for chain in _REGISTRY_OF.values() for name in chain)):
    raise ImportError("imaging.scan: its chains must be schemes of nanopos_control.schemes")


def _tuned_label(name: str) -> str:
    entry = schemes.get(name)
    return f"{entry.label} ({entry.thesis_tuning.replace('Table ', 'Tab. ')})"


SCHEME_LABELS = {
    "feedforward": "open-loop FF r/G(0)",
    "hysteresis": "FF + hyst. comp.",
    "di": _tuned_label("di"),  # DI (Tab. 3.6)
    "mrc": _tuned_label("mrc"),  # MRC (Tab. 3.7)
    "di_rc": f"{schemes.get('di').label} + {schemes.get('rc').label}",
}
TABLE_3_6 = DampingIntegralParams(integral_gain=6.68e10, filter_cutoff_hz=2150.0)  # k_i 6.68e4 V/(µm s)
Y_MODES = ("ramp", "staircase")


@dataclass(frozen=True)
class ScanConfig:
    """A two-axis raster scan (SI units). `lines` × `pixels` is the image size."""

    scheme: str = "di"
    line_rate_hz: float = 80.0  # triangle fundamental = lines per second (trace + retrace)
    lines: int = 64  # image rows
    pixels: int = 64  # image columns
    scan_range: float = 1.8e-6  # 2λ: the imaged (linear) part of the x triangle, m
    y_range: float | None = None  # distance between the first and last line, m (None: = scan_range)
    linear_fraction: float = 0.9  # h of the modified triangle (§2.11)
    settle_lines: int = 8  # lead-in lines before image row 0
    y_mode: str = "ramp"  # "ramp" (continuous) or "staircase" (steps in the turnarounds)
    coupling: float = 0.0  # fraction of the x displacement that appears in y (cross-coupling)
    x_preset: str = "table_3_1"
    y_preset: str = "table_4_1"
    hysteresis_set: str | None = "5um_5hz"  # Table 2.1 row for both stages; None: no hysteresis
    seed: int = 1
    frame_size: int = 100
    sample_rate_hz: float | None = None  # None: the x preset's

    def validated(self) -> ScanConfig:
        """Return self or raise ValueError naming the field."""
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")
        if not (math.isfinite(self.line_rate_hz) and self.line_rate_hz > 0):
            raise ValueError(f"line_rate_hz must be > 0, got {self.line_rate_hz!r}")
        for name in ("lines", "pixels"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 2:
                raise ValueError(f"{name} must be an integer >= 2, got {value!r}")
        if not isinstance(self.settle_lines, int) or self.settle_lines < 1:
            raise ValueError(f"settle_lines must be an integer >= 1, got {self.settle_lines!r}")
        if not (math.isfinite(self.scan_range) and self.scan_range > 0):
            raise ValueError(f"scan_range must be > 0 m, got {self.scan_range!r}")
        if self.y_range is not None and not (math.isfinite(self.y_range) and self.y_range > 0):
            raise ValueError(f"y_range must be > 0 m, got {self.y_range!r}")
        if not 0.0 < self.linear_fraction < 1.0:
            raise ValueError(f"linear_fraction must lie in (0, 1) (§2.11 h), got {self.linear_fraction!r}")
        if self.y_mode not in Y_MODES:
            raise ValueError(f"y_mode must be one of {', '.join(Y_MODES)}, got {self.y_mode!r}")
        if not (math.isfinite(self.coupling) and abs(self.coupling) < 0.5):
            raise ValueError(f"coupling must be a small fraction (|c| < 0.5), got {self.coupling!r}")
        if not isinstance(self.frame_size, int) or self.frame_size < 1:
            raise ValueError(f"frame_size must be an integer >= 1, got {self.frame_size!r}")
        return self

    @property
    def fs(self) -> float:
        """Sample rate of both loops, Hz."""
        return float(self.sample_rate_hz or get_preset(self.x_preset).sample_rate_hz)

    @property
    def linear_amplitude(self) -> float:
        """λ: the image spans x ∈ [−λ, λ], m."""
        return 0.5 * self.scan_range

    @property
    def line_pitch(self) -> float:
        """y distance between successive lines, m."""
        return (self.y_range if self.y_range is not None else self.scan_range) / (self.lines - 1)

    @property
    def first_line_s(self) -> float:
        """Start of image row 0 (an x minimum), s."""
        return (0.75 + self.settle_lines) / self.line_rate_hz

    @property
    def duration_s(self) -> float:
        return self.first_line_s + self.lines / self.line_rate_hz

    @property
    def n_samples(self) -> int:
        return int(math.ceil(self.duration_s * self.fs))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- trajectories ------------------------------------------------------------------------------
def fast_axis_trajectory(config: ScanConfig) -> ModifiedTriangle:
    """x: modified triangle with linear part ±λ, rising from 0 at t = 0 (first minimum at 3τ/4)."""
    return ModifiedTriangle.from_linear_range(config.linear_amplitude, config.linear_fraction,
                                              config.line_rate_hz, config.fs)


def _smoothstep(p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Quintic 0 → 1 on p ∈ [0, 1] with zero slope and curvature at both ends, and its derivatives."""
    p = np.clip(p, 0.0, 1.0)
    s = p**3 * (10.0 - 15.0 * p + 6.0 * p**2)
    ds = 30.0 * p**2 * (1.0 - p) ** 2
    dds = 60.0 * p * (1.0 - p) * (1.0 - 2.0 * p)
    return s, ds, dds


class SlowAxisTrajectory(Trajectory):
    """y synchronised to the lines of `fast_axis_trajectory`.

    Image row j is intended at y_j = y_0 + j·Δy (y_0 = −y_range/2). `ramp`: y rises at Δy per
    line, passing y_j in the middle of the trace of row j. `staircase`: y holds y_j over the whole
    line and steps to y_{j+1} in the turnaround around the x minimum (quintic, within the
    non-linear part of the triangle), so trace and retrace of a row see the same y. During the
    lead-in y moves from 0 to its start value (quintic) in the first half of the lead-in.
    """

    def __init__(self, config: ScanConfig) -> None:
        self.config = config.validated()
        self.sample_rate_hz = config.fs
        self.f = config.line_rate_hz
        self.pitch = config.line_pitch
        self.y0 = -0.5 * self.pitch * (config.lines - 1)
        self.start = self.y0 - (0.25 * self.pitch if config.y_mode == "ramp" else 0.0)
        self.approach_s = 0.5 * config.first_line_s
        self.turn = 0.5 * (1.0 - config.linear_fraction)  # fraction of a line around the x minimum

    def frame(self, k0: int, n: int) -> Frame:
        c = self.config
        t = self.times(k0, n)
        # lead-in approach 0 → start
        s, ds, dds = _smoothstep(t / self.approach_s)
        r = self.start * s
        v = self.start * ds / self.approach_s
        a = self.start * dds / self.approach_s**2
        t_line = (t - c.first_line_s) * self.f  # row index + phase within the line
        after = t_line >= 0.0
        if c.y_mode == "ramp":
            m = np.clip(t_line, 0.0, float(c.lines))
            moving = after & (t_line <= c.lines)
            r = np.where(after, self.start + self.pitch * m, r)
            v = np.where(after, np.where(moving, self.pitch * self.f, 0.0), v)
            a = np.where(after, 0.0, a)
            return r, v, a
        u = t_line + 0.5 * self.turn
        step = np.floor(u)
        s, ds, dds = _smoothstep((u - step) / self.turn)
        base = np.clip(step - 1.0, 0.0, c.lines - 1.0)
        moving = (step >= 1.0) & (step <= c.lines - 1.0)
        level = base + np.where(moving, s, 0.0)
        rate = self.f / self.turn  # d p / dt
        r = np.where(after, self.y0 + self.pitch * level, r)
        v = np.where(after, np.where(moving, self.pitch * ds * rate, 0.0), v)
        a = np.where(after, np.where(moving, self.pitch * dds * rate**2, 0.0), a)
        return r, v, a


# -- coupling and the stages ------------------------------------------------------------------
class CrossCoupling:
    """d_w of the y stage: `fraction` × the x stage's true displacement of the same sample.

    A `Disturbance` (value(k), reset()); `feed(k0, w_x)` hands it the x frame just computed, so the
    y frame over the same samples sees it (one frame is kept; earlier k give the last value fed).
    """

    def __init__(self, fraction: float) -> None:
        self.fraction = float(fraction)
        self._k0 = 0
        self._values: FloatArray = np.zeros(0)

    def feed(self, k0: int, w_x: FloatArray) -> None:
        self._k0, self._values = int(k0), self.fraction * np.asarray(w_x, dtype=float)

    def value(self, k: int) -> float:
        i = k - self._k0
        if self._values.size == 0:
            return 0.0
        return float(self._values[min(max(i, 0), self._values.size - 1)])

    def reset(self) -> None:
        self._values = np.zeros(0)


def stage_hysteresis(set_name: str, dc_gain: float) -> ColemanHodgdonParams:
    """A Table 2.1 hysteresis row re-expressed on a stage of linear gain `dc_gain` (m/V).

    The row was identified on the ch. 2 stage (K of the row, (2.7)); multiplying β and γ by
    dc_gain/K (α stays: it acts on the voltage) keeps the loop's shape against the voltage and
    makes its mean slope the stage's own DC gain, so u = r/G(0) is the right linear feed-forward
    and the hysteresis error has the relative size of ch. 2 at the same voltage swing (2.1), (2.34).
    """
    row = table_2_1_params(set_name)
    scale = dc_gain / row.gain
    return ColemanHodgdonParams(row.alpha, row.beta * scale, row.gamma * scale, linear_gain=dc_gain).validated()


def _laws(config: ScanConfig, axis: str, stage: SimulatedStage,
          hysteresis: ColemanHodgdonParams | None) -> tuple[list[Any], list[Any]]:
    """(feed-forward, feedback) laws of `config.scheme` for one axis."""
    fs = config.fs
    g0 = stage.model.dc_gain()
    scheme = config.scheme
    if scheme == "feedforward":
        return [LinearFeedforward(LinearFeedforwardParams(g0), fs)], []
    if scheme == "hysteresis":
        if hysteresis is None:
            return [LinearFeedforward(LinearFeedforwardParams(g0), fs)], []
        params = HysteresisCompensationParams.from_hysteresis(
            hysteresis, adapt_hysteresis=False, adapt_gain=False, parameter_smoothing_s=0.0)
        return [HysteresisCompensation(params, fs)], []  # (2.11) with the known model
    if axis == "y":
        return [], [ProportionalIntegral(TABLE_4_2, fs)]  # (4.15), Table 4.2
    if scheme == "di":
        return [], [DampingIntegral(TABLE_3_6, fs)]  # (3.44)–(3.45), Table 3.6
    if scheme == "mrc":
        params = ModelReferenceParams.table_3_7(stage.model.modes)  # (3.49)–(3.52), Table 3.7
        return [], [ModelReferenceControl(params, fs)]
    return [], [RepetitiveControl(di_rc_params(config.line_rate_hz), fs, DampingIntegral(TABLE_3_6, fs))]


def di_rc_params(line_rate_hz: float) -> RepetitiveParams:
    """Plug-in RC (4.6) around DI (Table 3.6) on the Table 3.1 stage, period = one line.

    Table 4.3's filters were tuned for the PI loop of the Table 4.1 stage; around DI on the Table
    3.1 stage (|T̄| peaks at 1.6 near the 490 Hz mode) they break the RC stability condition
    |Q − T̄R| < 1 of (4.9). Fourth-order Butterworth Q and W_T at 1 kHz with k_T = 0.6 keep
    max|Q − T̄R| ≈ 0.55 (chosen on a grid by the harmonic error at 80 Hz); τ_δ is Q's DC group
    delay, the rule behind Table 4.4 (3.09e-4 s for Table 4.3's Q).
    """
    base = RepetitiveParams(period_s=1.0 / line_rate_hz, q_order=4, q_cutoff_hz=1000.0, wt_order=4,
                            wt_cutoff_hz=1000.0, wt_gain=0.6, max_period_s=max(0.05, 1.05 / line_rate_hz))
    q = q_filter(base)
    num, den = (np.asarray(c, dtype=float)[0][0] for c in (q.num, q.den))
    group_delay = den[-2] / den[-1] - (num[-2] / num[-1] if num.size > 1 else 0.0)  # −dφ/dω at ω = 0
    return replace(base, delay_advance_s=float(group_delay)).validated()


@dataclass(frozen=True)
class ScanRecord:
    """A two-axis scan: both loops' frames, the probe's height at the true position, the config."""

    config: ScanConfig
    x: LoopFrame
    y: LoopFrame
    height: FloatArray  # h(w_x, w_y) read by the probe at every sample, m
    surface_spec: dict[str, Any]

    @property
    def t(self) -> FloatArray:
        return self.x.t


def build_loops(config: ScanConfig) -> tuple[ClosedLoop, ClosedLoop, CrossCoupling | None]:
    """The two axis loops of `config` (stages, trajectories and laws) and the coupling, if any."""
    config = config.validated()
    fs = config.fs
    stages: dict[str, SimulatedStage] = {}
    coupling = CrossCoupling(config.coupling) if config.coupling else None
    hyst: dict[str, ColemanHodgdonParams | None] = {}
    for axis, preset, offset in (("x", config.x_preset, 0), ("y", config.y_preset, 1)):
        probe = SimulatedStage(preset, fs, seed=config.seed * 2 + offset)
        h = stage_hysteresis(config.hysteresis_set, probe.model.dc_gain()) if config.hysteresis_set else None
        hyst[axis] = h
        nonlinear = [ColemanHodgdon(h)] if h is not None else []
        stages[axis] = SimulatedStage(
            preset, fs, seed=config.seed * 2 + offset, input_nonlinearities=nonlinear,
            output_disturbance=coupling if axis == "y" else None)
    loops = []
    for axis, trajectory in (("x", fast_axis_trajectory(config)), ("y", SlowAxisTrajectory(config))):
        ff, fb = _laws(config, axis, stages[axis], hyst[axis])
        loops.append(ClosedLoop(stages[axis], trajectory, feedforward=ff, feedback=fb,
                                frame_size=config.frame_size))
    return loops[0], loops[1], coupling


def run_scan(config: ScanConfig, surface: Surface) -> ScanRecord:
    """Run both axes frame by frame (x first, so y's coupling sees the same samples) and let the
    probe read h at the true lateral position (w_x, w_y) of every sample."""
    config = config.validated()
    x_loop, y_loop, coupling = build_loops(config)
    xs: list[LoopFrame] = []
    ys: list[LoopFrame] = []
    left = config.n_samples
    while left > 0:
        m = min(config.frame_size, left)
        fx = x_loop.run_frame(m)
        if coupling is not None:
            coupling.feed(fx.k0, fx.true_displacement)
        ys.append(y_loop.run_frame(m))
        xs.append(fx)
        left -= m
    x, y = LoopFrame.concatenate(xs), LoopFrame.concatenate(ys)
    height = surface.height(x.true_displacement, y.true_displacement)
    return ScanRecord(config, x, y, np.asarray(height, dtype=float), surface.spec())


def ideal_record(config: ScanConfig, surface: Surface) -> ScanRecord:
    """The scan a perfect positioner would make: w = r on both axes (no stage, no controller)."""
    config = config.validated()
    n = config.n_samples
    rx, vx, ax = fast_axis_trajectory(config).frame(0, n)
    ry, vy, ay = SlowAxisTrajectory(config).frame(0, n)
    t = np.arange(n) / config.fs
    zeros = np.zeros(n)

    def frame(r: FloatArray, v: FloatArray, a: FloatArray) -> LoopFrame:
        return LoopFrame(0, t, r, v, a, zeros, zeros, zeros, zeros, r.copy(), r.copy(), zeros, zeros, zeros)

    x, y = frame(rx, vx, ax), frame(ry, vy, ay)
    return ScanRecord(config, x, y, np.asarray(surface.height(rx, ry), dtype=float), surface.spec())


def with_scheme(config: ScanConfig, scheme: str, line_rate_hz: float | None = None) -> ScanConfig:
    """`config` with another scheme (and line rate)."""
    changes: dict[str, Any] = {"scheme": scheme}
    if line_rate_hz is not None:
        changes["line_rate_hz"] = float(line_rate_hz)
    return replace(config, **changes).validated()


def schemes_from(names: Sequence[str]) -> list[str]:
    """Validate a list of scheme names."""
    bad = [n for n in names if n not in SCHEMES]
    if bad:
        raise ValueError(f"unknown scheme(s) {', '.join(bad)}; choose from {', '.join(SCHEMES)}")
    return list(names)
