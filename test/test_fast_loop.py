"""Fused compiled frame: same numbers as the Python per-sample path, state handed back, fallbacks."""
from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import control
import numpy as np
import pytest

from nanopos_control.laws.base import LinearControlLaw
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_plant.loop import ClosedLoop, LoopFrame
from nanopos_plant.models.disturbances import ConstantDisturbance, SinusoidalDisturbance
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples import ReferenceSample, StageSample
from nanopos_plant.models.signal_chain import (
    AmplifierConfig,
    Converter,
    ConverterConfig,
    ForceChannelConfig,
    NoiseStream,
)
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import ModifiedTriangle

UM = 1e-6
FS = 100e3
ARRAYS = ("u_ff", "u", "u_dac", "applied_voltage", "displacement", "true_displacement", "force_voltage",
          "charge", "shunt_voltage")


class LowPassFeedforward(LinearControlLaw):
    """u_ff = (r / K) through a first-order low-pass at 2 kHz: an LTI feed-forward with no channels."""

    measurement_channels: tuple[str, ...] = ()

    def __init__(self, gain: float, sample_rate_hz: float) -> None:
        self.gain = gain
        super().__init__(sample_rate_hz)

    def controller_lti(self) -> control.StateSpace:
        wc = 2 * math.pi * 2e3
        return control.ss([[-wc]], [[wc / self.gain]], [[1.0]], [[0.0]])


class ForceDamping(LinearControlLaw):
    """A small LTI feedback on two other channels (force voltage, charge), to exercise channel mapping."""

    measurement_channels = ("force_voltage", "charge")

    def controller_lti(self) -> control.StateSpace:
        wc = 2 * math.pi * 500.0
        return control.ss([[-wc]], [[0.0, -wc * 2.0, -wc * 1e3]], [[1.0]], [[0.0, 0.0, 0.0]])


class PythonGain:
    """A hand-written law (no compiled form): u = 1e6 (r - y)."""

    measurement_channels = ("displacement",)
    sample_rate_hz = FS

    def reset(self) -> None:
        return None

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        return 1e6 * (reference.position - measurement.displacement)


class SteppedIntegral(DampingIntegral):
    """A LinearControlLaw subclass with its own step and no compiled_form of its own: must not be
    fused (the base's LTI form would not be what its step does)."""

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        return super().step(reference, measurement)


class Dead:
    """An input non-linearity without a compiled form."""

    def reset(self) -> None:
        return None

    def step(self, u_a: float, dt: float) -> float:
        return 0.0


def _stage(seed: int = 4) -> SimulatedStage:
    """Table 3.1 stage whose DAC (±30 V at u_a scale) and amplifier (±25 V) saturate on the
    triangle's peaks; quantised noisy force channel; CH hysteresis scaled to the stage (§2.9)."""
    preset = get_preset("table_3_1")
    chain = replace(
        preset.config.chain,
        dac=ConverterConfig(range_v=3.0, bits=16, effective_bits=14.0),
        amplifier=AmplifierConfig(gain=20.0, limit_v=25.0),
        force_channel=ForceChannelConfig(noise_density=1e-6, adc=ConverterConfig(20.0, 16, 13.0)),
    )
    stage = SimulatedStage(replace(preset.config, chain=chain), FS, seed=seed,
                           input_disturbance=SinusoidalDisturbance(0.3, 700.0, FS),
                           output_disturbance=ConstantDisturbance(2e-9, start=1500))
    k = stage.model.dc_gain()
    p = table_2_1_params("5um_5hz")
    scale = k / p.gain  # keep a = alpha, express beta, gamma against this stage's gain K (2.34)
    stage.set_input_nonlinearities([ColemanHodgdon(replace(p, beta=p.beta * scale, gamma=p.gamma * scale,
                                                           linear_gain=k))])
    return stage


def _loop(compiled: bool, delay: int = 0, frame_size: int = 128) -> ClosedLoop:
    stage = _stage()
    di = DampingIntegral(DampingIntegralParams(6.68e4 / UM, 2150.0), FS)  # Table 3.6, SI
    ff = LowPassFeedforward(stage.model.dc_gain(), FS)
    traj = ModifiedTriangle(1.3 * UM, 100.0, FS)
    return ClosedLoop(stage, traj, feedforward=[ff], feedback=[di, ForceDamping(FS)],
                      computational_delay=delay, frame_size=frame_size, compiled=compiled)


def _run_with_changes(loop: ClosedLoop, n_frames: int) -> LoopFrame:
    frames = []
    for i in range(n_frames):
        if i == 10:  # a gain change and a filter change at a frame boundary (schedule)
            loop.schedule(partial(loop.feedback[0].set_params, DampingIntegralParams(4e4 / UM, 2150.0)))
            loop.schedule(lambda: loop.stage.set_filter(2, 3000.0, which="reconstruction"))
        frames.append(loop.run_frame())
    return LoopFrame.concatenate(frames)


def _assert_same(a: LoopFrame, b: LoopFrame) -> None:
    for name in ARRAYS + ("r", "t"):
        x, y = getattr(a, name), getattr(b, name)
        scale = float(np.max(np.abs(y))) or 1.0
        # the fused loop sums a few products in another order: rounding ~1e-16 relative that stays
        # far below 1e-12 over thousands of samples (and never flips a converter code here)
        assert np.max(np.abs(x - y)) <= 1e-12 * scale, name
    assert (a.dac_saturations, a.amplifier_saturations, a.adc_saturations) == (
        b.dac_saturations, b.amplifier_saturations, b.adc_saturations)


@pytest.mark.parametrize("delay", [0, 1])
def test_fused_frame_equals_the_python_path(delay: int) -> None:
    fused, python = _loop(True, delay), _loop(False, delay)
    a = _run_with_changes(fused, 24)
    assert fused.last_frame_compiled and fused.compiled_unsupported_reason() is None
    b = _run_with_changes(python, 24)
    assert not python.last_frame_compiled
    assert a.n == 24 * 128
    _assert_same(a, b)
    # the scenario exercises what it claims: saturation, hysteresis, noise, the schedule
    assert a.amplifier_saturations > 0 and a.dac_saturations > 0
    assert python.feedback[0].params.integral_gain == pytest.approx(4e4 / UM)
    ch_f, ch_p = fused.stage.kernel_view().nonlinearities[0], python.stage.kernel_view().nonlinearities[0]
    assert isinstance(ch_f, ColemanHodgdon) and isinstance(ch_p, ColemanHodgdon)
    assert ch_f.eta_h != 0.0 and ch_f.eta_h == pytest.approx(ch_p.eta_h, rel=1e-12)  # rounding only
    np.testing.assert_allclose(fused.stage.state, python.stage.state, rtol=1e-9, atol=1e-12 * np.max(
        np.abs(python.stage.state)))  # same end state (states of very different scales: absolute bound)
    if delay:
        np.testing.assert_array_equal(a.u_dac[1:], a.u[:-1])


def test_switching_paths_between_frames_continues_the_same_run() -> None:
    mixed, python = _loop(True), _loop(False)
    frames = []
    for i in range(16):
        mixed.compiled = i % 2 == 0  # hand the state back and forth every frame
        if i == 5:
            mixed.stage.measure()  # a y_k read before the frame (the frame must reuse it)
            python.stage.measure()
        frames.append(mixed.run_frame())
        assert mixed.last_frame_compiled == (i % 2 == 0)
    b = python.run(16 * 128)
    _assert_same(LoopFrame.concatenate(frames), b)
    assert mixed.stage.counters() == python.stage.counters()


def test_reset_reproduces_a_fused_run() -> None:
    loop = _loop(True)
    a = loop.run(1000)
    loop.reset()
    b = loop.run(1000)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_elements_without_a_compiled_form_fall_back_to_python() -> None:
    stage = SimulatedStage("table_3_1", seed=0)
    traj = ModifiedTriangle(1 * UM, 10.0, FS)
    loop = ClosedLoop(stage, traj, feedback=[PythonGain()])
    reason = loop.compiled_unsupported_reason()
    assert reason is not None and "PythonGain" in reason
    loop.run_frame()
    assert not loop.last_frame_compiled

    stepped = ClosedLoop(SimulatedStage("table_3_1"), traj,
                         feedback=[SteppedIntegral(DampingIntegralParams(6.68e4 / UM, 2150.0), FS)])
    assert "SteppedIntegral" in (stepped.compiled_unsupported_reason() or "")

    di = ClosedLoop(SimulatedStage("table_3_1", input_nonlinearities=[Dead()]), traj,
                    feedback=[DampingIntegral(DampingIntegralParams(6.68e4 / UM, 2150.0), FS)])
    assert "Dead" in (di.compiled_unsupported_reason() or "")
    di.run_frame()
    assert not di.last_frame_compiled
    di.stage.set_nonlinearity_enabled(False)  # switched off: nothing left without a compiled form
    di.run_frame()
    assert di.last_frame_compiled


def test_draw_noise_continues_the_per_sample_stream_across_blocks() -> None:
    cfg = ConverterConfig(range_v=20.0, bits=16, effective_bits=12.0)
    a, b = Converter(cfg, np.random.default_rng(7)), Converter(cfg, np.random.default_rng(7))
    for n in (100, 5000, 4096, 3):  # crosses the 4096-sample blocks
        per_sample = np.array([a.convert(0.0) for _ in range(n)])
        np.testing.assert_array_equal(b.draw_noise(n) + 0.0, per_sample)  # convert(0) = 0 code + noise
    assert a.convert(0.0) == b.convert(0.0)
    quiet = Converter(ConverterConfig(effective_bits=None), np.random.default_rng(1))
    np.testing.assert_array_equal(quiet.draw_noise(5), np.zeros(5))
    s1, s2 = NoiseStream(2.0, np.random.default_rng(3)), NoiseStream(2.0, np.random.default_rng(3))
    seq = [s1.next() for _ in range(4100)]
    np.testing.assert_array_equal(np.concatenate([s2.draw(4000), s2.draw(100)]), seq)
    assert s1.next() == s2.next()


def test_coleman_hodgdon_kernel_state_round_trip() -> None:
    model = ColemanHodgdon(table_2_1_params("5um_5hz"))
    model.step(30.0, 1e-5)
    u, eta_h = model.kernel_state()
    other = ColemanHodgdon(table_2_1_params("5um_5hz"))
    other.set_kernel_state(u, eta_h)
    assert other.step(12.0, 1e-5) == model.step(12.0, 1e-5)
    bound, decay, c, gain = model.kernel_constants()
    p = model.params
    assert (bound, decay, c, gain) == (p.b / p.a, p.a, p.c, p.gain)


class Port:
    """A node-style law port: `step`/`reset` bound to the current law (swappable)."""

    def __init__(self, law: LinearControlLaw) -> None:
        self.law, self.step, self.reset = law, law.step, law.reset
        self.compiled_form = law.compiled_form  # the contract: the port offers its law's form
        self.sample_rate_hz, self.measurement_channels = law.sample_rate_hz, law.measurement_channels


class Guard:
    """A stage wrapper whose advance may hold the command; `fused_stage()` offers the stage only
    while it passes commands through, and `fused_frame_done` gets the last DAC command."""

    def __init__(self, stage: SimulatedStage, hook: bool) -> None:
        self.kernel, self.hold, self.last = stage, False, 0.0
        self.measure, self.counters, self.sample_rate_hz = stage.measure, stage.counters, stage.sample_rate_hz
        self.apply_requirements = stage.apply_requirements
        if hook:
            self.fused_stage = lambda: None if self.hold else self.kernel
            self.fused_frame_done = lambda u: setattr(self, "last", u)

    @property
    def k(self) -> int:
        return self.kernel.k

    def advance(self, u: float) -> None:
        if not self.hold:
            self.last = u
        self.kernel.advance(self.last)

    def reset(self) -> None:
        self.kernel.reset()


@pytest.mark.parametrize("hook", [True, False])
def test_ports_and_hooked_stage_wrappers_run_fused_with_the_same_numbers(hook: bool) -> None:
    def build(compiled: bool) -> ClosedLoop:
        stage = _stage()
        law = DampingIntegral(DampingIntegralParams(6.68e4 / UM, 2150.0), FS)
        return ClosedLoop(Guard(stage, hook), ModifiedTriangle(1.3 * UM, 100.0, FS),  # type: ignore[arg-type]
                          feedback=[Port(law)], frame_size=100, compiled=compiled)

    fused, python = build(True), build(False)
    frames, expected = [], []
    for i in range(12):
        if i == 6:  # the wrapper starts holding its command: no compiled form while it does
            fused.stage.hold = python.stage.hold = True  # type: ignore[attr-defined]
        frames.append(fused.run_frame())
        expected.append(python.run_frame())
        assert fused.last_frame_compiled == (hook and i < 6)
    _assert_same(LoopFrame.concatenate(frames), LoopFrame.concatenate(expected))
    assert fused.stage.last == pytest.approx(python.stage.last, rel=1e-12)  # type: ignore[attr-defined]  # rounding
    if not hook:
        assert "Guard" in (fused.compiled_unsupported_reason() or "")


def test_law_state_property_copies_and_checks_the_shape() -> None:
    law = DampingIntegral(DampingIntegralParams(6.68e4 / UM, 2150.0), FS)
    n = law.discrete_matrices()[0].shape[0]
    x = np.arange(1.0, n + 1.0)
    law.state = x
    x[0] = -7.0  # the law took a copy
    got = law.state
    np.testing.assert_array_equal(got, np.arange(1.0, n + 1.0))
    got[0] = 99.0  # and hands out a copy
    assert law.state[0] == 1.0
    with pytest.raises(ValueError, match=rf"state must have shape \({n},\)"):
        law.state = np.zeros(n + 1)
    law.reset()
    np.testing.assert_array_equal(law.state, np.zeros(n))


def test_run_writes_the_frames_of_run_frame() -> None:
    from nanopos_plant import fast_loop
    from nanopos_plant.loop import _RECORD_ROWS

    assert _RECORD_ROWS[3:] == fast_loop.ROWS  # the record rows the runner writes
    by_frame, whole = _loop(True, frame_size=100), _loop(True, frame_size=100)
    expected = LoopFrame.concatenate([by_frame.run_frame(n) for n in (100, 100, 100, 50)])
    got = whole.run(350)  # the last frame shorter
    assert whole.last_frame_compiled
    for name in ARRAYS + ("r", "rdot", "rddot", "t"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    assert (got.k0, got.dac_saturations, got.amplifier_saturations, got.adc_saturations) == (
        expected.k0, expected.dac_saturations, expected.amplifier_saturations, expected.adc_saturations)
    # inside one run: a reset and a Python frame before frame 1, fused again from frame 2
    mixed, python = _loop(True, frame_size=100), _loop(False, frame_size=100)

    def before_frame_1() -> None:
        mixed.reset()
        mixed.compiled = False
        mixed.schedule(lambda: setattr(mixed, "compiled", True))

    mixed.schedule(lambda: mixed.schedule(before_frame_1))  # runs before frame 0, schedules for frame 1
    rec = mixed.run(300)
    assert mixed.last_frame_compiled
    head = python.run(100)
    python.reset()
    expected = LoopFrame.concatenate([head, python.run(200)])
    _assert_same(rec, expected)
    np.testing.assert_array_equal(rec.t, np.concatenate([np.arange(100), np.arange(200)]) / FS)


def test_packed_matrices_are_reused_until_a_law_or_the_stage_changes() -> None:
    loop = _loop(True, frame_size=50)
    law = loop.feedback[0]
    loop.run_frame()
    runner = loop._fused
    form, stage = law.compiled_form(1), runner._stage
    loop.run_frame()
    assert law.compiled_form(1) is form and runner._stage is stage  # nothing changed: nothing re-packed
    loop.schedule(partial(law.set_params, DampingIntegralParams(4e4 / UM, 2150.0)))
    loop.run_frame()
    assert law.compiled_form(1) is not form and runner._stage is stage
    form = law.compiled_form(1)
    loop.schedule(lambda: loop.stage.set_filter(2, 3000.0, which="reconstruction"))
    loop.run_frame()
    assert law.compiled_form(1) is form and runner._stage is not stage


def _nonlinear_loop(compiled: bool) -> ClosedLoop:
    """Table 3.1 stage with a Preisach actuator and creep (both with compiled forms) under DI."""
    from nanopos_plant.models.creep import Creep, CreepParams
    from nanopos_plant.models.preisach import Preisach, fit_to_coleman_hodgdon

    preisach = Preisach(fit_to_coleman_hodgdon(table_2_1_params("5um_5hz"), 60.0, levels=12, cycles=2,
                                               samples=100))
    creep = Creep(CreepParams.from_fractions((0.02, 0.05), (0.002, 0.01)))
    stage = SimulatedStage("table_3_1", FS, seed=3, input_nonlinearities=[preisach, creep])
    di = DampingIntegral(DampingIntegralParams(6.68e4 / UM, 2150.0), FS)
    return ClosedLoop(stage, ModifiedTriangle(1.3 * UM, 200.0, FS), feedback=[di], frame_size=100, compiled=compiled)


def test_preisach_and_creep_stages_run_fused_with_the_same_numbers() -> None:
    fused, python = _nonlinear_loop(True), _nonlinear_loop(False)
    assert fused.compiled_unsupported_reason() is None
    a = LoopFrame.concatenate([fused.run_frame() for _ in range(30)])
    assert fused.last_frame_compiled
    b = LoopFrame.concatenate([python.run_frame() for _ in range(30)])
    _assert_same(a, b)
    # the models' states came back: the next Python-path frames go on identically
    fused.compiled = False
    _assert_same(fused.run_frame(), python.run_frame())
