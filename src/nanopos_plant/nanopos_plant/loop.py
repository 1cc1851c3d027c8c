"""Loop executor kernel: steps the sample cycle of ARCHITECTURE.md sample by sample.

For sample k:  1. y_k = stage.measure();  2. r_k from the trajectory frame (generated a frame
ahead);  3. u_ff,k = sum of the feed-forward laws;  4. u_k = u_ff,k + sum of the feedback laws
(each law gets the ReferenceSample and the StageSample); with `computational_delay=1` the DAC
gets u_{k-1};  5.–6. stage.advance(u) (DAC, ZOH, integration to t_{k+1});  7. at every frame
boundary the scheduled parameter changes run. With no feedback laws the loop is open
(feed-forward only).

`run_frame()` returns a LoopFrame of numpy arrays; `run(n_samples)` concatenates frames.

When every element has a compiled form (SimulatedStage with Coleman–Hodgdon hysteresis, linear
laws), `run_frame` steps the frame in one numba function (`nanopos_plant.fast_loop`) with the
same numbers; otherwise, or with `compiled=False`, it runs the Python per-sample loop below.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_plant.models.samples import ReferenceSample
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import Trajectory

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LoopFrame:
    """N consecutive samples of one loop (SI units), plus the frame's saturation counts."""

    k0: int  # index of the first sample
    t: FloatArray  # t_k = k / fs, s
    r: FloatArray  # reference, m
    rdot: FloatArray  # m/s
    rddot: FloatArray  # m/s²
    u_ff: FloatArray  # feed-forward part of u_k, V (u_a scale)
    u: FloatArray  # u_k computed at sample k, V (u_a scale)
    u_dac: FloatArray  # command given to the DAC at sample k (u_{k-1} with a computational delay), V
    applied_voltage: FloatArray  # u_a at t_k, V
    displacement: FloatArray  # measured y_k, m
    true_displacement: FloatArray  # w(t_k), m
    force_voltage: FloatArray  # v_f after W_a, V (3.4)
    charge: FloatArray  # q, C (3.3)
    shunt_voltage: FloatArray  # V (fig. 3.10)
    dac_saturations: int = 0
    amplifier_saturations: int = 0
    adc_saturations: int = 0

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def error(self) -> FloatArray:
        """r - w (tracking error against the true displacement), m."""
        return self.r - self.true_displacement

    @classmethod
    def concatenate(cls, frames: Sequence[LoopFrame]) -> LoopFrame:
        """One frame holding `frames` back to back (counts summed)."""
        if not frames:
            raise ValueError("concatenate needs at least one frame")
        values: dict[str, Any] = {}
        for f in fields(cls):
            first = getattr(frames[0], f.name)
            if f.name == "k0":
                values[f.name] = first
            elif isinstance(first, np.ndarray):
                values[f.name] = np.concatenate([getattr(fr, f.name) for fr in frames])
            else:
                values[f.name] = sum(getattr(fr, f.name) for fr in frames)
        return cls(**values)


LoopRecord = LoopFrame
"""A whole run: the frames of `ClosedLoop.run` back to back."""

# the arrays of a record besides t, in the order the fused runner writes them (fast_loop.ROWS after r)
_RECORD_ROWS = ("r", "rdot", "rddot", "u_ff", "u", "u_dac", "applied_voltage", "displacement",
                "true_displacement", "force_voltage", "charge", "shunt_voltage")


class ClosedLoop:
    """Composes a stage, a trajectory and control laws into the per-sample loop.

    Laws follow `nanopos_control.laws.base.ControlLaw` (reset(), step(reference, measurement)
    -> u_a in V); a law's optional `stage_requirements()` (e.g. {"filter_cutoff_hz": 2150}) is
    applied to the stage here, once. Parameter changes go through `schedule(fn)`: fn runs at the
    next frame boundary, so a frame never mixes parameter sets.

    `compiled` (attribute, may be changed between frames): use the fused compiled frame when
    `compiled_unsupported_reason()` is None; False forces the Python per-sample path (debugging,
    and the test that both paths agree). `last_frame_compiled` tells which path ran last.
    """

    def __init__(
        self,
        stage: SimulatedStage,
        trajectory: Trajectory,
        feedforward: Sequence[Any] = (),
        feedback: Sequence[Any] = (),
        computational_delay: int = 0,  # source: assumed, not in the thesis: zero I/O latency
        frame_size: int = 100,
        compiled: bool = True,
    ) -> None:
        if computational_delay not in (0, 1):
            raise ValueError(f"computational_delay must be 0 or 1 sample, got {computational_delay!r}")
        if not isinstance(frame_size, int) or frame_size < 1:
            raise ValueError(f"frame_size must be an integer >= 1, got {frame_size!r}")
        fs = stage.sample_rate_hz
        if abs(trajectory.sample_rate_hz - fs) > 1e-9 * fs:
            raise ValueError(
                f"trajectory sample_rate_hz {trajectory.sample_rate_hz} differs from the stage's {fs}"
            )
        self.stage = stage
        self.trajectory = trajectory
        self.feedforward = list(feedforward)
        self.feedback = list(feedback)
        for law in self.feedforward + self.feedback:
            if not (callable(getattr(law, "step", None)) and callable(getattr(law, "reset", None))):
                raise ValueError(f"{type(law).__name__} is not a ControlLaw: it needs reset() and step()")
            law_fs = getattr(law, "sample_rate_hz", fs)
            if abs(float(law_fs) - fs) > 1e-9 * fs:
                raise ValueError(f"{type(law).__name__} runs at {law_fs} Hz but the stage at {fs} Hz")
        self.computational_delay = computational_delay
        self.frame_size = frame_size
        self._pending: list[Callable[[], None]] = []
        self._u_prev = 0.0
        self.compiled = bool(compiled)
        self.last_frame_compiled = False
        self._fused: Any = None
        self._apply_requirements()

    def _apply_requirements(self) -> None:
        merged: dict[str, Any] = {}
        for law in self.feedforward + self.feedback:
            get = getattr(law, "stage_requirements", None)
            if get is None:
                continue
            for key, value in dict(get()).items():
                if key in merged and merged[key] != value:
                    raise ValueError(
                        f"laws disagree on stage requirement {key!r}: {merged[key]!r} vs {value!r}"
                    )
                merged[key] = value
        if merged:
            self.stage.apply_requirements(merged)

    @property
    def k(self) -> int:
        """Index of the next sample."""
        return self.stage.k

    @property
    def delayed_command(self) -> float:
        """The command computed last, V, which computational_delay 1 applies at the next sample
        (the compiled frame, fast_loop, carries it into and out of its kernel)."""
        return self._u_prev

    @delayed_command.setter
    def delayed_command(self, value: float) -> None:
        self._u_prev = float(value)

    def schedule(self, change: Callable[[], None]) -> None:
        """Run `change()` at the next frame boundary (before the next frame's first sample)."""
        self._pending.append(change)

    def reset(self) -> None:
        """Reset the stage and every law; the delayed command restarts at 0."""
        self.stage.reset()
        for law in self.feedforward + self.feedback:
            law.reset()
        self._u_prev = 0.0

    def compiled_unsupported_reason(self) -> str | None:
        """None when the fused compiled frame can run this loop as it is now, else the reason."""
        try:
            from nanopos_plant import fast_loop
        except ImportError as err:  # numba missing: the Python path still works
            return f"the compiled loop is unavailable: {err}"
        return fast_loop.unsupported_reason(self)

    def _start_frame(self, n: int | None) -> int:
        """Run the pending changes; the frame's length."""
        pending, self._pending = self._pending, []
        for change in pending:
            change()
        n = self.frame_size if n is None else int(n)
        if n < 1:
            raise ValueError(f"a frame needs n >= 1 samples, got {n}")
        return n

    def _runner(self) -> Any:
        """The fused frame runner, or None (compiled=False, or numba missing)."""
        if not self.compiled:
            return None
        if self._fused is None:
            try:
                from nanopos_plant.fast_loop import FusedRunner
            except ImportError:  # numba missing: stay on the Python path
                self._fused = False
            else:
                self._fused = FusedRunner()
        return self._fused or None

    def run_frame(self, n: int | None = None) -> LoopFrame:
        """Step `n` (default frame_size) samples and return them."""
        n = self._start_frame(n)
        runner = self._runner()
        if runner is not None:
            frame: LoopFrame | None = runner.run_frame(self, n)  # None: no compiled form
            if frame is not None:
                self.last_frame_compiled = True
                return frame
        self.last_frame_compiled = False
        return self._run_frame_python(n)

    def _run_frame_into(self, record: FloatArray, at: int, n: int) -> tuple[int, tuple[int, int, int]]:
        """run_frame(n) written into columns at .. at + n - 1 of `record` (rows _RECORD_ROWS);
        (k0, (DAC, amplifier, ADC saturations))."""
        n = self._start_frame(n)
        runner = self._runner()
        if runner is not None:
            done: tuple[int, tuple[int, int, int]] | None = runner.run_into(self, n, record, at)
            if done is not None:
                self.last_frame_compiled = True
                return done
        self.last_frame_compiled = False
        frame = self._run_frame_python(n)
        for j, name in enumerate(_RECORD_ROWS):
            record[j, at:at + n] = getattr(frame, name)
        return frame.k0, (frame.dac_saturations, frame.amplifier_saturations, frame.adc_saturations)

    def _run_frame_python(self, n: int) -> LoopFrame:
        stage = self.stage
        k0 = stage.k
        before = stage.counters()
        r_arr, v_arr, a_arr = self.trajectory.frame(k0, n)
        r_l, v_l, a_l = r_arr.tolist(), v_arr.tolist(), a_arr.tolist()
        ff, fb = self.feedforward, self.feedback
        delay = self.computational_delay == 1
        u_prev = self._u_prev
        rows: list[tuple[float, ...]] = []
        keep = rows.append
        measure, advance = stage.measure, stage.advance
        for i in range(n):
            y = measure()  # 1.
            ref = ReferenceSample(r_l[i], v_l[i], a_l[i])  # 2.
            u_ff = 0.0
            for law in ff:  # 3.
                u_ff += law.step(ref, y)
            u = u_ff
            for law in fb:  # 4.
                u += law.step(ref, y)
            if delay:
                u_dac, u_prev = u_prev, u
            else:
                u_dac = u
            advance(u_dac)  # 5.–6.
            keep((u_ff, u, u_dac, y.applied_voltage, y.displacement, y.true_displacement,
                  y.force_voltage, y.charge, y.shunt_voltage))
        self._u_prev = u_prev
        out = np.array(rows, dtype=float).T.copy()
        after = stage.counters()
        return LoopFrame(
            k0=k0,
            t=np.arange(k0, k0 + n) / stage.sample_rate_hz,
            r=r_arr,
            rdot=v_arr,
            rddot=a_arr,
            u_ff=out[0],
            u=out[1],
            u_dac=out[2],
            applied_voltage=out[3],
            displacement=out[4],
            true_displacement=out[5],
            force_voltage=out[6],
            charge=out[7],
            shunt_voltage=out[8],
            dac_saturations=after.dac_saturations - before.dac_saturations,
            amplifier_saturations=after.amplifier_saturations - before.amplifier_saturations,
            adc_saturations=after.adc_saturations - before.adc_saturations,
        )

    def run(self, n_samples: int) -> LoopRecord:
        """Run whole frames (the last one shorter if needed) for `n_samples` samples.

        The frames are written straight into the record's arrays (the same numbers as
        `LoopFrame.concatenate` of the `run_frame` frames, without a LoopFrame per frame)."""
        if n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {n_samples}")
        record = np.empty((len(_RECORD_ROWS), n_samples))
        starts: list[tuple[int, int, int]] = []  # (at, n, k0) per frame
        dac = amp = adc = 0
        at = 0
        while at < n_samples:
            m = min(self.frame_size, n_samples - at)
            k0, (d, a, c) = self._run_frame_into(record, at, m)
            starts.append((at, m, k0))
            dac, amp, adc = dac + d, amp + a, adc + c
            at += m
        fs = self.stage.sample_rate_hz
        k_first = starts[0][2]
        if all(k0 == k_first + at for at, _, k0 in starts):
            t = np.arange(k_first, k_first + n_samples) / fs
        else:  # a change reset the sample counter between frames
            t = np.empty(n_samples)
            for at, m, k0 in starts:
                t[at:at + m] = np.arange(k0, k0 + m) / fs
        values = dict(zip(_RECORD_ROWS, record, strict=True))
        return LoopFrame(k0=k_first, t=t, dac_saturations=dac, amplifier_saturations=amp,
                         adc_saturations=adc, **values)
