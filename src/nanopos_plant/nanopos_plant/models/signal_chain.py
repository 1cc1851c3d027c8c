"""The instrumentation around the stage and the linear analog system it forms, thesis fig. 3.3.

Signal path (fig. 3.3, fig. 3.10, fig. 5.3):

    u (V, u_a scale) --/g_amp--> DAC (range, bits) --ZOH--> W_r(s) --> amplifier g_amp (bandwidth,
    +-110 V) --u_s--> [shunt Z(s) = sL + R (3.36)] --u_a--> actuator + structure G_w (3.2), with the
    input disturbance d_u added to u_a (3.1)/(2.34) --w--> capacitive sensor k_s (first order,
    white noise n_y) --> W_a(s) --> ADC;  force transducer v_f (3.4) --> W_a(s) --> (ADC);  charge q (3.3).

This module holds the frozen configuration dataclasses, the converter (DAC/ADC) kernel, the
Butterworth filters (3.45), the continuous linear analog system assembled from a modal model and
a chain configuration (`build_analog_system`, used by the stage and by a compiled loop), its exact
ZOH discretisation, and `plant_lti` — the continuous G_p of fig. 3.3 from the controller output u
to the measurement channels that the chapter-3 analysis and tuning use.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import control
import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import NDArray

from nanopos_plant.models.modal import ModalModel

if TYPE_CHECKING:
    from nanopos_plant.models.presets import StagePreset

FloatArray = NDArray[np.float64]

UM = 1e-6  # 1 µm in m: the thesis tables are in µm


# ------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConverterConfig:
    """A DAC or ADC: full-scale span, word length and effective number of bits (4.23)."""

    range_v: float = 20.0  # R_adc, full span in V (±10 V on the DS1103)  (4.23)
    bits: int = 16  # n_b, word length  (4.23)
    effective_bits: float | None = None  # ENOB; extra white noise makes the floor Δ_eff²/(6 fs)  (4.23)

    def validated(self) -> ConverterConfig:
        """Return self, or raise ValueError naming the bad field."""
        if not self.range_v > 0 or not math.isfinite(self.range_v):
            raise ValueError(f"range_v must be > 0 V and finite, got {self.range_v!r} (4.23)")
        if not isinstance(self.bits, int) or not 1 <= self.bits <= 32:
            raise ValueError(f"bits must be an integer in [1, 32], got {self.bits!r} (4.23)")
        if self.effective_bits is not None and not 0 < self.effective_bits <= self.bits:
            raise ValueError(
                f"effective_bits must be in (0, bits={self.bits}], got {self.effective_bits!r} (4.23)"
            )
        return self

    @property
    def lsb(self) -> float:
        """Quantisation unit Δ_qr = R / 2^n_b, V (4.23)."""
        return self.range_v / 2.0**self.bits

    @property
    def effective_lsb(self) -> float:
        """R / 2^ENOB, V: the quantisation unit of an ideal converter with the same noise (4.23)."""
        return self.range_v / 2.0 ** (self.effective_bits if self.effective_bits is not None else self.bits)

    @property
    def limit_v(self) -> float:
        """Half span: inputs beyond ±limit_v saturate."""
        return 0.5 * self.range_v

    def noise_floor(self, sample_rate_hz: float) -> float:
        """One-sided quantisation-noise density S_q = Δ_eff² / (6 fs), V²/Hz (4.23)."""
        return self.effective_lsb**2 / (6.0 * sample_rate_hz)


@dataclass(frozen=True)
class FilterConfig:
    """A Butterworth low-pass W_r or W_a (3.45) with programmable order and cut-off (SIM 965)."""

    order: int = 2  # (3.45): second order in every experiment of the thesis
    cutoff_hz: float = 20e3  # f_c = omega_c / 2 pi, Hz

    def validated(self) -> FilterConfig:
        """Return self, or raise ValueError naming the bad field."""
        if not isinstance(self.order, int) or not 1 <= self.order <= 8:
            raise ValueError(f"order must be an integer in [1, 8], got {self.order!r} (3.45)")
        if not self.cutoff_hz > 0 or not math.isfinite(self.cutoff_hz):
            raise ValueError(f"cutoff_hz must be > 0 Hz and finite, got {self.cutoff_hz!r} (3.45)")
        return self


@dataclass(frozen=True)
class AmplifierConfig:
    """Voltage amplifier: gain 20 V/V, output limited to ±110 V, optional first-order bandwidth."""

    gain: float = 20.0  # V/V (§3.2.1, §2.4.1)
    limit_v: float = 110.0  # |u_s| <= limit_v, V
    bandwidth_hz: float | None = None  # first-order pole with the actuator load (§5.4.1: 10 kHz)

    def validated(self) -> AmplifierConfig:
        """Return self, or raise ValueError naming the bad field."""
        if not self.gain > 0 or not math.isfinite(self.gain):
            raise ValueError(f"amplifier gain must be > 0 V/V, got {self.gain!r}")
        if not self.limit_v > 0:
            raise ValueError(f"amplifier limit_v must be > 0 V, got {self.limit_v!r}")
        if self.bandwidth_hz is not None and not (self.bandwidth_hz > 0 and math.isfinite(self.bandwidth_hz)):
            raise ValueError(f"amplifier bandwidth_hz must be > 0 Hz or None, got {self.bandwidth_hz!r}")
        return self


@dataclass(frozen=True)
class SensorConfig:
    """Capacitive displacement sensor: gain, first-order bandwidth, white noise density."""

    gain: float = 0.2e6  # k_s, V/m: 1/5 V/µm (§3.2.1)
    bandwidth_hz: float | None = 100e3  # first-order, ADE 6810 (§3.2.1, §5.4.1)
    noise_density: float = 7.9e-12  # sqrt(S_nw), m/sqrt(Hz), one-sided (§4.4.1)

    def validated(self) -> SensorConfig:
        """Return self, or raise ValueError naming the bad field."""
        if not self.gain > 0 or not math.isfinite(self.gain):
            raise ValueError(f"sensor gain must be > 0 V/m, got {self.gain!r}")
        if self.bandwidth_hz is not None and not (self.bandwidth_hz > 0 and math.isfinite(self.bandwidth_hz)):
            raise ValueError(f"sensor bandwidth_hz must be > 0 Hz or None, got {self.bandwidth_hz!r}")
        if not self.noise_density >= 0 or not math.isfinite(self.noise_density):
            raise ValueError(f"sensor noise_density must be >= 0 m/sqrt(Hz), got {self.noise_density!r}")
        return self


@dataclass(frozen=True)
class ForceChannelConfig:
    """Read-out of the force transducer voltage v_f (3.4): noise and an optional ADC.

    The thesis integrates the transducer current numerically (§3.5), so by default the channel is
    not quantised (adc=None); give a ConverterConfig to quantise it like the displacement.
    """

    noise_density: float = 0.0  # V/sqrt(Hz), one-sided; "orders of magnitude lower" than the probe (§3.2.5)
    adc: ConverterConfig | None = None

    def validated(self) -> ForceChannelConfig:
        """Return self, or raise ValueError naming the bad field."""
        if not self.noise_density >= 0 or not math.isfinite(self.noise_density):
            raise ValueError(f"force noise_density must be >= 0 V/sqrt(Hz), got {self.noise_density!r}")
        if self.adc is not None:
            self.adc.validated()
        return self


@dataclass(frozen=True)
class ShuntConfig:
    """Series shunt Z(s) = sL + R between amplifier and actuator (fig. 3.10, (3.36))."""

    inductance: float  # L, H  (3.36); 0 gives a pure resistor
    resistance: float  # R, Ohm  (3.36)

    def validated(self) -> ShuntConfig:
        """Return self, or raise ValueError naming the bad field."""
        if not self.inductance >= 0 or not math.isfinite(self.inductance):
            raise ValueError(f"inductance must be >= 0 H, got {self.inductance!r} (3.36)")
        if not self.resistance >= 0 or not math.isfinite(self.resistance):
            raise ValueError(f"resistance must be >= 0 Ohm, got {self.resistance!r} (3.36)")
        if self.inductance == 0 and self.resistance == 0:
            raise ValueError("a shunt needs inductance > 0 or resistance > 0 (3.36); use shunt=None")
        return self


@dataclass(frozen=True)
class SignalChainConfig:
    """Everything between the controller's number u and the measured numbers y (fig. 3.3)."""

    dac: ConverterConfig = field(default_factory=ConverterConfig)
    adc: ConverterConfig = field(default_factory=ConverterConfig)
    reconstruction: FilterConfig | None = field(default_factory=FilterConfig)  # W_r; None = ideal
    anti_aliasing: FilterConfig | None = field(default_factory=FilterConfig)  # W_a; None = ideal
    amplifier: AmplifierConfig = field(default_factory=AmplifierConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    force_channel: ForceChannelConfig = field(default_factory=ForceChannelConfig)
    shunt: ShuntConfig | None = None

    def validated(self) -> SignalChainConfig:
        """Return self, or raise ValueError naming the bad field."""
        for name in ("dac", "adc", "amplifier", "sensor", "force_channel"):
            try:
                getattr(self, name).validated()
            except ValueError as err:
                raise ValueError(f"{name}: {err}") from None
        for name in ("reconstruction", "anti_aliasing", "shunt"):
            part = getattr(self, name)
            if part is not None:
                try:
                    part.validated()
                except ValueError as err:
                    raise ValueError(f"{name}: {err}") from None
        return self

    def with_filters(self, order: int, cutoff_hz: float) -> SignalChainConfig:
        """The same chain with W_r = W_a = Butterworth(order, cutoff_hz) (3.45)."""
        filt = FilterConfig(order=order, cutoff_hz=cutoff_hz).validated()
        return replace(self, reconstruction=filt, anti_aliasing=filt)


@dataclass(frozen=True)
class StageConfig:
    """A stage: its modal model(s) and signal chain. With `payload_model`, payload can be toggled."""

    model: ModalModel  # G_w without payload (or the only model)
    chain: SignalChainConfig = field(default_factory=SignalChainConfig)
    payload_model: ModalModel | None = None  # G_w with the payload attached (Tables 5.1, 6.1)
    payload_on: bool = False  # initial payload state

    def validated(self) -> StageConfig:
        """Return self, or raise ValueError naming the bad field."""
        try:
            self.model.validated()
        except ValueError as err:
            raise ValueError(f"model: {err}") from None
        if self.payload_model is not None:
            try:
                self.payload_model.validated()
            except ValueError as err:
                raise ValueError(f"payload_model: {err}") from None
        elif self.payload_on:
            raise ValueError("payload_on=True needs a payload_model (Tables 5.1, 6.1)")
        self.chain.validated()
        if self.chain.shunt is not None:
            for name, mdl in (("model", self.model), ("payload_model", self.payload_model)):
                if mdl is not None and mdl.charge is None:
                    raise ValueError(f"shunt needs {name}.charge (C_p, alpha) for (3.3)/(3.36)")
        return self

    def active_model(self, payload_on: bool | None = None) -> ModalModel:
        """The modal model for the given (default: initial) payload state."""
        on = self.payload_on if payload_on is None else payload_on
        if on:
            if self.payload_model is None:
                raise ValueError("this stage has no payload_model (Tables 5.1, 6.1)")
            return self.payload_model
        return self.model


# ------------------------------------------------------------------------------------------
# filters and converters
# ------------------------------------------------------------------------------------------
def butterworth_matrices(
    order: int, cutoff_hz: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(A, B, C, D) of the unity-DC-gain analog Butterworth low-pass (3.45), strictly proper."""
    wc = 2.0 * math.pi * cutoff_hz
    z, p, k = scipy.signal.butter(order, wc, btype="low", analog=True, output="zpk")
    a, b, c, d = scipy.signal.zpk2ss(z, p, k)
    return (np.asarray(a, float), np.asarray(b, float), np.asarray(c, float), np.asarray(d, float))


def butterworth_lti(order: int, cutoff_hz: float) -> control.StateSpace:
    """W(s) = omega_c^2 / (s^2 + sqrt(2) omega_c s + omega_c^2) for order 2 (3.45); any order."""
    return control.ss(*butterworth_matrices(order, cutoff_hz))


class Converter:
    """Per-sample DAC/ADC: clip to ±R/2, round to Δ = R/2^n_b, add ENOB noise (4.23).

    Counts saturation events. Noise comes from a numpy Generator in pre-drawn blocks, so the same
    seed gives the same sequence.
    """

    _BLOCK = 4096

    def __init__(self, config: ConverterConfig, rng: np.random.Generator) -> None:
        self.config = config.validated()
        self._rng = rng
        self._lsb = config.lsb
        self._lo = -config.limit_v
        self._hi = config.limit_v - config.lsb  # two's-complement top code
        extra = config.effective_lsb**2 - config.lsb**2
        self._sigma = math.sqrt(extra / 12.0) if extra > 0 else 0.0  # ENOB noise, V rms
        self._noise = np.zeros(0)
        self._i = 0
        self.saturations = 0

    def reset(self, rng: np.random.Generator) -> None:
        """Zero the counter and restart the noise stream from `rng`."""
        self._rng = rng
        self._noise = np.zeros(0)
        self._i = 0
        self.saturations = 0

    def convert(self, v: float) -> float:
        """The converted value of v, V."""
        if v > self._hi:
            if v > self.config.limit_v:
                self.saturations += 1
            v = self._hi
        elif v < self._lo:
            self.saturations += 1
            v = self._lo
        q = math.floor(v / self._lsb + 0.5) * self._lsb
        if self._sigma > 0.0:
            if self._i >= self._noise.shape[0]:
                self._noise = self._rng.standard_normal(self._BLOCK) * self._sigma
                self._i = 0
            q += float(self._noise[self._i])
            self._i += 1
        return q

    # -- the compiled form (nanopos_plant.fast_loop converts with the same numbers) ----------
    def kernel_constants(self) -> tuple[float, float, float, float]:
        """(Δ, lowest code, highest code, +limit) in V, as `convert` clips and rounds (4.23)."""
        return self._lsb, self._lo, self._hi, self.config.limit_v

    def draw_noise(self, n: int) -> FloatArray:
        """The ENOB noise (V) that the next `n` calls of `convert` would add, consumed from the stream.

        Same blocks, same order: `convert` after `draw_noise(n)` continues where n converts would.
        All zeros (and the generator untouched) when the converter has no ENOB noise. The result
        may be a read-only view of the stream's block: do not write to it.
        """
        if self._sigma <= 0.0:
            return np.zeros(n)
        self._noise, self._i, out = _take(self._rng, self._noise, self._i, n, self._sigma, self._BLOCK)
        return out


class NoiseStream:
    """White Gaussian samples of a given std, drawn in blocks from a numpy Generator."""

    _BLOCK = 4096

    def __init__(self, sigma: float, rng: np.random.Generator) -> None:
        self.sigma = float(sigma)
        self._rng = rng
        self._buf = np.zeros(0)
        self._i = 0

    def reset(self, rng: np.random.Generator) -> None:
        """Restart from a new generator."""
        self._rng = rng
        self._buf = np.zeros(0)
        self._i = 0

    def next(self) -> float:
        """The next sample (0.0 if sigma is 0, without consuming the generator)."""
        if self.sigma == 0.0:
            return 0.0
        if self._i >= self._buf.shape[0]:
            self._buf = self._rng.standard_normal(self._BLOCK) * self.sigma
            self._i = 0
        v = float(self._buf[self._i])
        self._i += 1
        return v

    def draw(self, n: int) -> FloatArray:
        """The next `n` samples at once, in the order `next()` would give them (zeros if sigma is 0).

        The result may be a view of the stream's block: do not write to it."""
        if self.sigma == 0.0:
            return np.zeros(n)
        self._buf, self._i, out = _take(self._rng, self._buf, self._i, n, self.sigma, self._BLOCK)
        return out


def _take(
    rng: np.random.Generator, buf: FloatArray, i: int, n: int, sigma: float, block: int
) -> tuple[FloatArray, int, FloatArray]:
    """n values from a block-buffered stream: the rest of `buf` from i, then fresh blocks of `block`
    samples drawn only when needed (as the per-sample draws do). Returns (buffer, index, values);
    values may be a view of a block (blocks are replaced, never written, once drawn)."""
    if i + n <= buf.shape[0]:  # the common case: a view of the current block
        return buf, i + n, buf[i:i + n]
    out = np.empty(n)
    filled = 0
    while filled < n:
        if i >= buf.shape[0]:
            buf = rng.standard_normal(block) * sigma
            i = 0
        m = min(n - filled, buf.shape[0] - i)
        out[filled:filled + m] = buf[i:i + m]
        filled += m
        i += m
    return buf, i, out


def white_noise_std(density: float, sample_rate_hz: float) -> float:
    """Std of a ZOH-held white sequence whose one-sided density is `density` (per sqrt(Hz))."""
    return density * math.sqrt(0.5 * sample_rate_hz)  # S_one-sided = 2 sigma^2 / fs


# ------------------------------------------------------------------------------------------
# the linear analog system
# ------------------------------------------------------------------------------------------
INPUTS = ("dac_voltage", "input_disturbance", "sensor_noise", "force_noise", "output_disturbance",
          "amplifier_clamp")
"""Inputs of the analog system, all held over a sample: v_dac (V), d_u (V, (2.34)), n_y (m),
n_f (V), d_w (m, environmental displacement), and the clamped amplifier output used when the
amplifier saturates (V)."""
IN_DAC, IN_DU, IN_NW, IN_NF, IN_DW, IN_CLAMP = range(6)

OUTPUTS = (
    "amplifier_unsaturated",  # amplifier output before the ±limit (V)
    "amplifier_output",  # u_s that drives the shunt/actuator (V)
    "applied_voltage",  # u_a at the actuator terminals (V)
    "effective_voltage",  # u_a + d_u, the force-generating voltage of (3.1) (V)
    "true_displacement",  # w + d_w (m)
    "velocity",  # dw/dt of the structure (m/s)
    "charge",  # q (3.3) (C)
    "shunt_voltage",  # u_s - u_a across Z(s) (V)
    "force_voltage_analog",  # v_f (3.4) before W_a (V)
    "sensor_voltage",  # capacitive sensor output before W_a (V)
    "adc_displacement",  # W_a output on the sensor voltage: the ADC input (V)
    "adc_force",  # W_a output on v_f (V)
)
OUT = {name: i for i, name in enumerate(OUTPUTS)}


@dataclass(frozen=True)
class AnalogSystem:
    """Continuous linear system of fig. 3.3 (inputs INPUTS, outputs OUTPUTS).

    `a, b, c, d` describe the unsaturated chain (the amplifier_clamp input is unused); `b_clamped`
    and `c_clamped`/`d_clamped` the same states when the downstream sees the clamp input instead
    of the amplifier output. `slices` names the state blocks: reconstruction, amplifier, modal,
    shunt, sensor, aa_displacement, aa_force.
    """

    a: FloatArray
    b: FloatArray
    c: FloatArray
    d: FloatArray
    a_clamped: FloatArray
    b_clamped: FloatArray
    c_clamped: FloatArray
    d_clamped: FloatArray
    slices: dict[str, slice]
    model: ModalModel
    chain: SignalChainConfig
    filter_outputs: dict[str, tuple[FloatArray, FloatArray]]  # name -> (c row, d row) of each filter's output

    @property
    def n_states(self) -> int:
        """Number of continuous states."""
        return int(self.a.shape[0])


class _Assembler:
    """Fill A, B of a system whose signals are linear in (x, inputs): signal = (c row, d row)."""

    def __init__(self, n: int, m: int) -> None:
        self.n, self.m = n, m
        self.a = np.zeros((n, n))
        self.b = np.zeros((n, m))
        self.next_state = 0

    def zero(self) -> tuple[FloatArray, FloatArray]:
        return np.zeros(self.n), np.zeros(self.m)

    def input(self, index: int, scale: float = 1.0) -> tuple[FloatArray, FloatArray]:
        c, d = self.zero()
        d[index] = scale
        return c, d

    def allocate(self, count: int) -> slice:
        sl = slice(self.next_state, self.next_state + count)
        self.next_state += count
        return sl

    def lti(
        self,
        sl: slice,
        mats: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
        signal: tuple[FloatArray, FloatArray],
    ) -> tuple[FloatArray, FloatArray]:
        """Place a SISO block (A_f, B_f, C_f, D_f) at states sl driven by `signal`; return its output."""
        af, bf, cf, df = mats
        cin, din = signal
        self.a[sl, sl] += af
        self.a[sl, :] += np.outer(bf[:, 0], cin)
        self.b[sl, :] += np.outer(bf[:, 0], din)
        cout = df[0, 0] * cin
        cout[sl] += cf[0]
        return cout, df[0, 0] * din


def _first_order(bandwidth_hz: float, gain: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    wc = 2.0 * math.pi * bandwidth_hz
    return np.array([[-wc]]), np.array([[wc * gain]]), np.array([[1.0]]), np.array([[0.0]])


def _assemble(model: ModalModel, chain: SignalChainConfig, clamped: bool) -> tuple[
    FloatArray, FloatArray, FloatArray, FloatArray, dict[str, slice], dict[str, tuple[FloatArray, FloatArray]]
]:
    rec, aaf, amp = chain.reconstruction, chain.anti_aliasing, chain.amplifier
    sen, shunt = chain.sensor, chain.shunt
    n_rec = rec.order if rec is not None else 0
    n_amp = 1 if amp.bandwidth_hz is not None else 0
    n_mod = model.n_states
    n_sh = 0 if shunt is None else (2 if shunt.inductance > 0 else 1)
    n_sen = 1 if sen.bandwidth_hz is not None else 0
    n_aa = aaf.order if aaf is not None else 0
    n_aaf = n_aa if model.force is not None else 0
    n = n_rec + n_amp + n_mod + n_sh + n_sen + n_aa + n_aaf
    m = len(INPUTS)
    asm = _Assembler(n, m)
    sl = {
        "reconstruction": asm.allocate(n_rec),
        "amplifier": asm.allocate(n_amp),
        "modal": asm.allocate(n_mod),
        "shunt": asm.allocate(n_sh),
        "sensor": asm.allocate(n_sen),
        "aa_displacement": asm.allocate(n_aa),
        "aa_force": asm.allocate(n_aaf),
    }
    outs: dict[str, tuple[FloatArray, FloatArray]] = {}
    filt_out: dict[str, tuple[FloatArray, FloatArray]] = {}

    # DAC -> W_r -> amplifier (upstream block)
    sig = asm.input(IN_DAC)
    if rec is not None:
        sig = asm.lti(sl["reconstruction"], butterworth_matrices(rec.order, rec.cutoff_hz), sig)  # (3.45)
    filt_out["reconstruction"] = sig
    if amp.bandwidth_hz is not None:
        sig = asm.lti(sl["amplifier"], _first_order(amp.bandwidth_hz, amp.gain), sig)
    else:
        sig = (amp.gain * sig[0], amp.gain * sig[1])
    outs["amplifier_unsaturated"] = sig
    u_s = asm.input(IN_CLAMP) if clamped else sig
    outs["amplifier_output"] = u_s
    d_u = asm.input(IN_DU)

    # actuator, shunt and structure
    am, bm, cm, dm = model.state_matrices()
    ms = sl["modal"]
    dr = float(dm[0, 0])
    if shunt is None:
        u_a = u_s
        u_e = (u_s[0] + d_u[0], u_s[1] + d_u[1])  # (3.1): f_a = e_a (u_a + d_u)
        w_c = dr * u_e[0]
        w_c[ms] += cm[0]
        w = (w_c, dr * u_e[1])
    else:
        assert model.charge is not None  # guaranteed by StageConfig.validated()
        cp, alpha = model.charge.capacitance, model.charge.coupling
        qs = sl["shunt"]
        q_idx = qs.start
        g = 1.0 / (1.0 + alpha * dr)
        # w = C_m x + D_r u_e and u_e = q/C_p - alpha w  (q = C_p (u_e + alpha w), (3.3))
        w_c = np.zeros(n)
        w_c[ms] = g * cm[0]
        w_c[q_idx] = g * dr / cp
        w = (w_c, np.zeros(m))
        ue_c = np.zeros(n)
        ue_c[ms] = -alpha * g * cm[0]
        ue_c[q_idx] = g / cp
        u_e = (ue_c, np.zeros(m))
        u_a = (u_e[0] - d_u[0], u_e[1] - d_u[1])
        # KVL of fig. 3.10: u_s = L qddot + R qdot + u_a  (3.36)
        if shunt.inductance > 0:
            i_idx = q_idx + 1
            asm.a[q_idx, i_idx] = 1.0
            row_c = (u_s[0] - u_a[0]) / shunt.inductance
            row_c[i_idx] -= shunt.resistance / shunt.inductance
            asm.a[i_idx, :] += row_c
            asm.b[i_idx, :] += (u_s[1] - u_a[1]) / shunt.inductance
        else:
            asm.a[q_idx, :] += (u_s[0] - u_a[0]) / shunt.resistance
            asm.b[q_idx, :] += (u_s[1] - u_a[1]) / shunt.resistance
    # modal dynamics driven by u_e (3.2)
    asm.a[ms, ms] += am
    asm.a[ms, :] += np.outer(bm[:, 0], u_e[0])
    asm.b[ms, :] += np.outer(bm[:, 0], u_e[1])
    outs["applied_voltage"] = u_a
    outs["effective_voltage"] = u_e
    vel_c = np.zeros(n)
    vel_c[ms] = model.velocity_row()
    outs["velocity"] = (vel_c, np.zeros(m))
    if model.charge is not None:
        cp, alpha = model.charge.capacitance, model.charge.coupling
        outs["charge"] = (cp * (u_e[0] + alpha * w[0]), cp * (u_e[1] + alpha * w[1]))  # (3.3)
    else:
        outs["charge"] = asm.zero()
    outs["shunt_voltage"] = (u_s[0] - u_a[0], u_s[1] - u_a[1]) if shunt is not None else asm.zero()
    w_true = (w[0], w[1] + asm.input(IN_DW)[1])
    outs["true_displacement"] = w_true

    # capacitive sensor -> W_a
    sig = (sen.gain * w_true[0], sen.gain * w_true[1])
    if sen.bandwidth_hz is not None:
        sig = asm.lti(sl["sensor"], _first_order(sen.bandwidth_hz, 1.0), sig)
    sig = (sig[0], sig[1] + asm.input(IN_NW, sen.gain)[1])  # sensor noise n_y, m -> V
    outs["sensor_voltage"] = sig
    if aaf is not None:
        sig = asm.lti(sl["aa_displacement"], butterworth_matrices(aaf.order, aaf.cutoff_hz), sig)
    outs["adc_displacement"] = sig
    filt_out["aa_displacement"] = sig

    # force transducer (3.4) -> W_a
    if model.force is not None:
        ks, kf = model.force.sensor_gain, model.force.feedthrough
        vf = (ks * (w[0] - kf * u_e[0]), ks * (w[1] - kf * u_e[1]) + asm.input(IN_NF)[1])  # (3.4)
        outs["force_voltage_analog"] = vf
        if aaf is not None:
            vf = asm.lti(sl["aa_force"], butterworth_matrices(aaf.order, aaf.cutoff_hz), vf)
        outs["adc_force"] = vf
    else:
        outs["force_voltage_analog"] = asm.zero()
        outs["adc_force"] = asm.zero()
    filt_out["aa_force"] = outs["adc_force"]

    c = np.vstack([outs[name][0] for name in OUTPUTS])
    d = np.vstack([outs[name][1] for name in OUTPUTS])
    return asm.a, asm.b, c, d, sl, filt_out


def build_analog_system(model: ModalModel, chain: SignalChainConfig) -> AnalogSystem:
    """Assemble the continuous analog system of fig. 3.3 for `model` and `chain`."""
    model.validated()
    chain.validated()
    if chain.shunt is not None and model.charge is None:
        raise ValueError("shunt needs model.charge (C_p, alpha) for (3.3)/(3.36)")
    a, b, c, d, sl, filt = _assemble(model, chain, clamped=False)
    ac, bc, cc, dc, _, _ = _assemble(model, chain, clamped=True)
    return AnalogSystem(a, b, c, d, ac, bc, cc, dc, sl, model, chain, filt)


def zoh(a: FloatArray, b: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation: [[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a * dt
    big[:n, n:] = b * dt
    e = scipy.linalg.expm(big)
    return e[:n, :n], e[:n, n:]


# ------------------------------------------------------------------------------------------
# analysis plant G_p (fig. 3.3)
# ------------------------------------------------------------------------------------------
CHANNEL_OUTPUTS = {
    "displacement": "adc_displacement",  # scaled back to m by 1/k_s
    "force_voltage": "adc_force",
    "charge": "charge",
    "shunt_voltage": "shunt_voltage",
    "applied_voltage": "applied_voltage",
    "true_displacement": "true_displacement",
}
PLANT_INPUTS = {"u": IN_DAC, "d_u": IN_DU, "n_y": IN_NW, "d_w": IN_DW}


def _resolve_config(source: StageConfig | StagePreset | str) -> StageConfig:
    if isinstance(source, StageConfig):
        return source
    if isinstance(source, str):
        from nanopos_plant.models.presets import get_preset

        return get_preset(source).config
    config = getattr(source, "config", None)
    if isinstance(config, StageConfig):
        return config
    raise ValueError(f"expected a StageConfig, StagePreset or preset name, got {type(source).__name__}")


def plant_lti(
    source: StageConfig | StagePreset | str,
    channels: Sequence[str] = ("displacement",),
    filter_cutoff_hz: float | None = None,
    filter_order: int | None = None,
    payload_on: bool | None = None,
    inputs: Sequence[str] = ("u",),
    chain: SignalChainConfig | None = None,
    include_instrumentation: bool = True,
) -> control.StateSpace:
    """Continuous G_p of fig. 3.3 from the controller output u (V, u_a scale) to `channels`.

    Includes W_r, the amplifier (gain and bandwidth; u is divided by the amplifier gain at the DAC,
    so the amplifier gain cancels), the shunt (3.36) if configured, the structure (3.2)–(3.4), the
    sensor bandwidth and W_a. The displacement channel is the ADC reading scaled back to metres
    (m/V); force_voltage is v_f after W_a (V/V); charge (C/V), shunt_voltage, applied_voltage and
    true_displacement are the unfiltered physical signals. Quantisation, saturation and the ZOH are
    not part of G_p. The realisation is diagonally balanced for accuracy, so its states are
    scaled copies of the stage's (use `build_analog_system` for the physical states).

    `filter_cutoff_hz` / `filter_order` override both W_r and W_a (DI sets the cut-off, (3.45));
    `payload_on` picks the model; `inputs` may add "d_u" (input disturbance at u_a, (3.12)), "n_y"
    (sensor noise, m) or "d_w" (output displacement disturbance, m) as further inputs.
    `chain` replaces the preset's chain; `include_instrumentation=False` drops the amplifier and
    sensor bandwidths, as the analyses of ch. 4 and ch. 6 do (§4.2, §6.2).
    """
    config = _resolve_config(source).validated()
    ch = chain if chain is not None else config.chain
    if filter_cutoff_hz is not None or filter_order is not None:
        base = ch.anti_aliasing or ch.reconstruction or FilterConfig()
        ch = ch.with_filters(
            filter_order if filter_order is not None else base.order,
            filter_cutoff_hz if filter_cutoff_hz is not None else base.cutoff_hz,
        )
    if not include_instrumentation:
        ch = replace(
            ch,
            amplifier=replace(ch.amplifier, bandwidth_hz=None),
            sensor=replace(ch.sensor, bandwidth_hz=None),
        )
    model = config.active_model(payload_on)
    system = build_analog_system(model, ch)
    rows = []
    for name in channels:
        if name not in CHANNEL_OUTPUTS:
            raise ValueError(f"unknown channel {name!r}; choose from {sorted(CHANNEL_OUTPUTS)}")
        if name == "force_voltage" and model.force is None:
            raise ValueError("channel 'force_voltage' needs a force-sensor model (3.4)")
        if name == "charge" and model.charge is None:
            raise ValueError("channel 'charge' needs a charge model (3.3)")
        scale = 1.0 / ch.sensor.gain if name == "displacement" else 1.0
        rows.append((OUT[CHANNEL_OUTPUTS[name]], scale))
    cols = []
    for name in inputs:
        if name not in PLANT_INPUTS:
            raise ValueError(f"unknown input {name!r}; choose from {sorted(PLANT_INPUTS)}")
        scale = 1.0 / ch.amplifier.gain if name == "u" else 1.0  # u is at the u_a scale
        cols.append((PLANT_INPUTS[name], scale))
    b = np.column_stack([system.b[:, j] * s for j, s in cols])
    c = np.vstack([system.c[i] * s for i, s in rows])
    d = np.array([[system.d[i, j] * si * sj for j, sj in cols] for i, si in rows])
    # diagonal similarity scaling: the states span 1e-8 m .. 1e2 V, and frequency responses of
    # the unscaled realisation lose ~9 digits in control/slycot; scaled they are exact to rounding
    a = system.a
    if a.shape[0] > 0:
        _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
        a = (a * scale[None, :]) / scale[:, None]
        b = b / scale[:, None]
        c = c * scale[None, :]
    return control.ss(a, b, c, d, inputs=list(inputs), outputs=list(channels))
