"""The stages of the thesis as presets: modal model, sample rate and default signal chain.

Values are the identified parameters of Tables 3.1, 4.1, 5.1 and 6.1 (converted from µm to m)
and the ch. 2 stage of §2.4/§2.9. Each preset's chain follows the experimental set-up described
in its chapter; where the thesis gives no number the choice is a named default below with a
`source:` comment ("assumed, not in the thesis" and why, or where it is borrowed from), listed
in `STATED_DEFAULTS` and in the preset's `notes`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from nanopos_plant.models.modal import ChargeModel, ForceSensorModel, ModalModel, Mode
from nanopos_plant.models.signal_chain import (
    UM,
    AmplifierConfig,
    ConverterConfig,
    FilterConfig,
    SensorConfig,
    SignalChainConfig,
    StageConfig,
)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class StagePreset:
    """A named stage of the thesis."""

    name: str
    description: str
    config: StageConfig
    sample_rate_hz: float  # fs of the chapter's experiments
    source: str  # where the numbers come from
    notes: str = ""  # choices made where the thesis is silent

    @property
    def model(self) -> ModalModel:
        """The initially active modal model."""
        return self.config.active_model()


@dataclass(frozen=True)
class StatedDefault:
    """A value the simulation needs where the thesis prints none (issue 24 item 6)."""

    name: str  # the constant's name in this module (or `module.NAME` elsewhere)
    value: float | str | None
    unit: str
    source: str  # the thesis section it is borrowed from, or "assumed, not in the thesis: <why>"


# -- values the thesis does not give for a stage (each also in STATED_DEFAULTS) --------------------
# source: §4.5.1 gives "13–15 effective bits" for the DS1103; the best case is assumed for all its uses
DS1103_EFFECTIVE_BITS = 15.0
# source: assumed, not in the thesis: no effective-bit figure for the PCI-6221 (ch. 6): ideal 16 bits
PCI6221_EFFECTIVE_BITS: float | None = None
# source: §5.4.1 measured 10 kHz for the PDL200 with C_p ≈ 700 nF; borrowed for chs. 2, 4 and 6 (same
# amplifier and stage; ch. 4's analysis neglects it)
PDL200_BANDWIDTH_HZ = 10e3
# source: §3.2.1 says only "in excess of 100 kHz" for the PDX200 of ch. 3: assumed ideal (no pole)
PDX200_BANDWIDTH_HZ: float | None = None
# source: assumed, not in the thesis: ch. 2 gives no damping ratio; ζ as identified for the same EasyLab
# stage in Tables 5.1/6.1 (0.0140–0.0149)
CH2_DAMPING = 0.015
# source: assumed, not in the thesis: ch. 2 gives no anti-aliasing / reconstruction filter; 2nd-order
# Butterworth as in chs. 3–6, at fs/5 = 10 kHz, well above the 535 Hz mode
CH2_FILTER_ORDER = 2
CH2_FILTER_CUTOFF_HZ = 10e3
# source: §2.9, fig. 2.8: the dominant mode read off the plot (no table value)
CH2_MODE_HZ = 535.0
# source: assumed, not in the thesis: zero I/O latency (the DAC gets u_k at sample k); one sample is
# available as ClosedLoop(computational_delay=1) and the stage node's `computational_delay`
COMPUTATIONAL_DELAY_SAMPLES = 0
# source: assumed, not in the thesis: App. C.4 gives the creep model but no numbers for these stages;
# one element, 5 % final creep with a 1 s time constant (the stage node's creep_* defaults)
CREEP_FRACTIONS = (0.05,)
CREEP_TIME_CONSTANTS_S = (1.0,)

STATED_DEFAULTS: tuple[StatedDefault, ...] = (
    StatedDefault("DS1103_EFFECTIVE_BITS", DS1103_EFFECTIVE_BITS, "bit", "§4.5.1 (best case of 13–15)"),
    StatedDefault("PCI6221_EFFECTIVE_BITS", PCI6221_EFFECTIVE_BITS, "bit",
                  "assumed, not in the thesis: no figure for the PCI-6221, ideal 16 bits"),
    StatedDefault("PDL200_BANDWIDTH_HZ", PDL200_BANDWIDTH_HZ, "Hz",
                  "§5.4.1, borrowed for chs. 2, 4 and 6 (same amplifier and stage)"),
    StatedDefault("PDX200_BANDWIDTH_HZ", PDX200_BANDWIDTH_HZ, "Hz",
                  "§3.2.1 'in excess of 100 kHz': assumed ideal"),
    StatedDefault("CH2_DAMPING", CH2_DAMPING, "",
                  "assumed, not in the thesis: ζ of the same stage in Tables 5.1/6.1"),
    StatedDefault("CH2_FILTER_ORDER", CH2_FILTER_ORDER, "",
                  "assumed, not in the thesis: 2nd-order Butterworth as in chs. 3–6"),
    StatedDefault("CH2_FILTER_CUTOFF_HZ", CH2_FILTER_CUTOFF_HZ, "Hz", "assumed, not in the thesis: fs/5"),
    StatedDefault("CH2_MODE_HZ", CH2_MODE_HZ, "Hz", "§2.9, fig. 2.8 (read off the plot)"),
    StatedDefault("COMPUTATIONAL_DELAY_SAMPLES", COMPUTATIONAL_DELAY_SAMPLES, "samples",
                  "assumed, not in the thesis: zero I/O latency (1 sample is an option)"),
    StatedDefault("CREEP_FRACTIONS", ",".join(f"{f:g}" for f in CREEP_FRACTIONS), "-",
                  "assumed, not in the thesis: App. C.4 has the model, no numbers"),
    StatedDefault("CREEP_TIME_CONSTANTS_S", ",".join(f"{t:g}" for t in CREEP_TIME_CONSTANTS_S), "s",
                  "assumed, not in the thesis: App. C.4 has the model, no numbers"),
    StatedDefault("analysis_ch4.OverboundingWeight", "δ₀ 0.8, 250 Hz, 2 kHz, ρ 10", "",
                  "assumed, not in the thesis: fig. 4.3 is drawn, not given (Table 4.3 depends on it)"),
    StatedDefault("tuning.optimise.cost_frequencies_hz", "300 log points, 1 Hz–fs/2", "",
                  "assumed, not in the thesis: the frequency grid of J (3.14)"),
    StatedDefault("reproductions.chapter3.FLAT_J", 1e-3, "",
                  "assumed, not in the thesis: the resolution of the thesis' optimum in J"),
    StatedDefault("reproductions.chapter6.START_FACTORS", "0.7, 0.5, 0.8", "",
                  "assumed, not in the thesis: ch. 6 gives no θ₀ for the MRAC"),
    StatedDefault("reproductions.chapter3_tracking.TRACKING_HYSTERESIS_SET", "5um_5hz", "",
                  "assumed, not in the thesis: ch. 3 identifies no hysteresis; a Table 2.1 row moved on"),
    StatedDefault("reproductions.chapter2.PREISACH_LEVELS", 30, "",
                  "assumed, not in the thesis: App. C.3 gives the model, not a discretisation"),
    StatedDefault("reproductions.chapter5.TRIANGLE_LINEAR_FRACTION", 0.99, "",
                  "assumed, not in the thesis: §5.4.2 says 'smoothed triangle'; 1 % keeps the resonance's harmonics"),
    StatedDefault("reproductions.chapter5.DAC_EFFECTIVE_BITS", None, "bit",
                  "assumed, not in the thesis: §4.5.1's effective bits are the ADC's; the ch. 5 DAC is quantised only"),
    StatedDefault("laws.mrac.MracParams.prefilter_order", 3, "",
                  "assumed, not in the thesis: the band-pass order of (6.6) is not printed"),
)

# DS1103: ±10 V, 16 bit (§4.5.1)
_DS1103 = ConverterConfig(range_v=20.0, bits=16, effective_bits=DS1103_EFFECTIVE_BITS)
# PCI-6221 (ch. 6): ±10 V, 16 bit
_PCI6221 = ConverterConfig(range_v=20.0, bits=16, effective_bits=PCI6221_EFFECTIVE_BITS)
_PDL200 = AmplifierConfig(gain=20.0, limit_v=110.0, bandwidth_hz=PDL200_BANDWIDTH_HZ)
_PROBE = SensorConfig(gain=0.2e6, bandwidth_hz=100e3, noise_density=7.9e-12)  # 1/5 V/µm, 100 kHz, §4.4.1


def _table_3_1() -> StagePreset:
    model = ModalModel(
        modes=(
            Mode(gain=1.80e4 * UM, damping=0.0726, natural_frequency=TWO_PI * 490),  # Table 3.1, mode 1
            Mode(gain=2.54e6 * UM, damping=0.0196, natural_frequency=TWO_PI * 1660),  # mode 2 (piston)
            Mode(gain=4.83e6 * UM, damping=0.0312, natural_frequency=TWO_PI * 3400),  # mode 3
        ),
        residual=0.0,  # D_r = 0 for this system (§3.2.2)
        charge=ChargeModel(capacitance=195e-9, coupling=3.95 / UM),  # C_p 195 nF, alpha 3.95 V/µm (3.3)
        force=ForceSensorModel(sensor_gain=2.52e-7 / UM, feedthrough=0.0451 * UM),  # k_s, k_f (3.4)
    ).validated()
    chain = SignalChainConfig(
        dac=_DS1103,
        adc=_DS1103,
        reconstruction=FilterConfig(2, 20e3),  # §3.4.1–3.4.5: 2nd-order Butterworth at 20 kHz
        anti_aliasing=FilterConfig(2, 20e3),
        amplifier=AmplifierConfig(gain=20.0, limit_v=110.0, bandwidth_hz=PDX200_BANDWIDTH_HZ),  # > 100 kHz
        sensor=_PROBE,
    )
    return StagePreset(
        name="table_3_1",
        description="Ch. 3 stage: three modes (490, 1660, 3400 Hz) with charge and force-sensor outputs",
        config=StageConfig(model=model, chain=chain).validated(),
        sample_rate_hz=100e3,
        source="Table 3.1, §3.2.1",
        notes=(
            "amplifier bandwidth 'in excess of 100 kHz' is taken as ideal; k_s is used as printed in "
            "Table 3.1 (2.52e-7 V/µm), so the force channel is not quantised by default."
        ),
    )


def _table_4_1() -> StagePreset:
    model = ModalModel(
        modes=(Mode(gain=2.17e6 * UM, damping=16.3e-3, natural_frequency=TWO_PI * 704),),  # Table 4.1, (4.3)
    ).validated()
    chain = SignalChainConfig(
        dac=_DS1103,
        adc=_DS1103,
        reconstruction=FilterConfig(2, 737.0),  # Table 4.2: omega_c = 2 pi 737
        anti_aliasing=FilterConfig(2, 737.0),
        amplifier=_PDL200,
        sensor=replace(_PROBE, gain=3.25 / 5 / UM),  # §4.5.1: scaling amplifier, 3.25/5 V/µm
    )
    return StagePreset(
        name="table_4_1",
        description="Ch. 4 stage: one mode at 704 Hz (x-axis of the EasyLab stage)",
        config=StageConfig(model=model, chain=chain).validated(),
        sample_rate_hz=100e3,
        source="Table 4.1, Table 4.2, §4.5.1",
        notes=(
            "amplifier 10 kHz first-order as measured in §5.4.1 for the same amplifier and stage "
            "(ch. 4 neglects it in the analysis: use plant_lti(..., include_instrumentation=False))."
        ),
    )


def _two_config(table: str, payload: Mode, no_payload: Mode, on: bool, fs: float, cutoff_hz: float,
                adc: ConverterConfig, description: str, source: str, notes: str) -> StagePreset:
    chain = SignalChainConfig(
        dac=adc,
        adc=adc,
        reconstruction=FilterConfig(2, cutoff_hz),
        anti_aliasing=FilterConfig(2, cutoff_hz),
        amplifier=_PDL200,
        sensor=_PROBE,
    )
    config = StageConfig(
        model=ModalModel(modes=(no_payload,)),
        chain=chain,
        payload_model=ModalModel(modes=(payload,)),
        payload_on=on,
    ).validated()
    return StagePreset(
        name=f"{table}_{'payload' if on else 'no_payload'}",
        description=description + (" — payload attached" if on else " — payload removed"),
        config=config,
        sample_rate_hz=fs,
        source=source,
        notes=notes,
    )


def _table_5_1(on: bool) -> StagePreset:
    return _two_config(
        "table_5_1",
        payload=Mode.from_polynomial(b0=0.808e6 * UM, a0=7.06e6, a1=77.6),  # Table 5.1 (1), (5.2)
        no_payload=Mode.from_polynomial(b0=1.07e6 * UM, a0=9.21e6, a1=86.8),  # Table 5.1 (2)
        on=on,
        fs=10e3,  # §5.2.2
        cutoff_hz=1e3,  # §5.2.2: "conservative cut-off frequencies at 1 kHz"
        adc=_DS1103,
        description="Ch. 5 stage (y-axis), one mode, 24.75 g payload",
        source="Table 5.1, §5.2.2, §5.4.1",
        notes="converters' effective bits: the best case of §4.5.1 (DS1103_EFFECTIVE_BITS).",
    )


def _table_6_1(on: bool) -> StagePreset:
    return _two_config(
        "table_6_1",
        payload=Mode.from_polynomial(b0=1.97e6 * UM, a0=18.1e6, a1=127.0),  # Table 6.1 (1), (6.1)
        no_payload=Mode.from_polynomial(b0=2.33e6 * UM, a0=21.9e6, a1=131.0),  # Table 6.1 (2)
        on=on,
        fs=40e3,  # §6.5.1
        cutoff_hz=1100.0,  # Table 6.2: omega_c = 2 pi 1100
        adc=_PCI6221,
        description="Ch. 6 stage (x-axis), one mode, 15.7 g payload",
        source="Table 6.1, Table 6.2, §6.5.1",
        notes=("amplifier 10 kHz first-order taken from §5.4.1 (same PDL200 amplifier and stage); the PCI-6221 "
               "has no effective-bit figure in the thesis: ideal 16 bits (PCI6221_EFFECTIVE_BITS)."),
    )


def _table_2_1() -> StagePreset:
    gain_k = 0.155 * UM  # K, m/V: Table 2.1, 5.0 µm @ 5.0 Hz row (2.7)
    omega = TWO_PI * CH2_MODE_HZ  # dominant mode of fig. 2.8 (§2.9)
    mode = Mode(gain=gain_k * omega**2, damping=CH2_DAMPING, natural_frequency=omega)
    model = ModalModel(modes=(mode,)).validated()
    chain = SignalChainConfig(
        dac=_DS1103,
        adc=_DS1103,
        reconstruction=FilterConfig(CH2_FILTER_ORDER, CH2_FILTER_CUTOFF_HZ),
        anti_aliasing=FilterConfig(CH2_FILTER_ORDER, CH2_FILTER_CUTOFF_HZ),
        amplifier=_PDL200,
        sensor=_PROBE,
    )
    return StagePreset(
        name="table_2_1",
        description="Ch. 2 stage: K = 0.155 µm/V, one mode at 535 Hz; hysteresis enters as d_u (2.34)",
        config=StageConfig(model=model, chain=chain).validated(),
        sample_rate_hz=50e3,  # §2.4.1
        source="Table 2.1, §2.4.1, §2.9 (fig. 2.8)",
        notes=(
            "ch. 2 gives no damping ratio nor filter cut-off: zeta = 0.015 as identified for the same "
            "EasyLab stage in Tables 5.1/6.1, W_r = W_a = 2nd-order Butterworth at 10 kHz (fs/5); "
            "amplifier 10 kHz as in §5.4.1."
        ),
    )


_BUILDERS = {
    "table_2_1": _table_2_1,
    "table_3_1": _table_3_1,
    "table_4_1": _table_4_1,
    "table_5_1_payload": lambda: _table_5_1(True),
    "table_5_1_no_payload": lambda: _table_5_1(False),
    "table_6_1_payload": lambda: _table_6_1(True),
    "table_6_1_no_payload": lambda: _table_6_1(False),
}


def preset_names() -> tuple[str, ...]:
    """Names accepted by get_preset."""
    return tuple(_BUILDERS)


def get_preset(name: str) -> StagePreset:
    """The preset called `name` (see preset_names()), or a user's stage YAML file when `name` is a
    path ending .yaml/.yml (nanopos_plant.models.stage_file), so a file works wherever a name does."""
    if name not in _BUILDERS and str(name).endswith((".yaml", ".yml")):
        from nanopos_plant.models.stage_file import load_stage_file  # stage_file imports this module

        return load_stage_file(name).preset
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise ValueError(f"unknown stage preset {name!r}; choose from {', '.join(_BUILDERS)}, "
                         "or give a stage YAML file") from None
    return builder()


def as_preset(source: StagePreset | str) -> StagePreset:
    """The StagePreset named by `source` (a preset name or stage file), or `source` itself."""
    return get_preset(source) if isinstance(source, str) else source
