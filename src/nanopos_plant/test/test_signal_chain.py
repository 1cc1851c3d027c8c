"""Signal chain: exact ZOH against closed forms of (3.2), G_p of fig. 3.3, (4.23), shunt (3.36)."""
from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest
import scipy.signal

from nanopos_plant.models.modal import ModalModel
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.signal_chain import (
    IN_DAC,
    OUT,
    AmplifierConfig,
    Converter,
    ConverterConfig,
    FilterConfig,
    SensorConfig,
    ShuntConfig,
    SignalChainConfig,
    StageConfig,
    butterworth_lti,
    plant_lti,
)
from nanopos_plant.models.stage import SimulatedStage

UM = 1e-6


def _ideal_chain(**kw: object) -> SignalChainConfig:
    base = SignalChainConfig(
        reconstruction=None,
        anti_aliasing=None,
        amplifier=AmplifierConfig(bandwidth_hz=None),
        sensor=SensorConfig(bandwidth_hz=None, noise_density=0.0),
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def _fresp(sys: control.StateSpace, omega: np.ndarray) -> np.ndarray:
    """C (jwI - A)^-1 B + D by a direct solve, shape (outputs, inputs, len(omega)).

    (control's frequency_response balances through slycot and keeps only ~6 digits on these
    stiff realisations; the direct solve is exact to rounding.)
    """
    a, b, c, d = (np.asarray(x) for x in (sys.A, sys.B, sys.C, sys.D))
    eye = np.eye(a.shape[0])
    return np.stack([c @ np.linalg.solve(1j * w * eye - a, b) + d for w in omega], axis=-1)


def _zoh_modal_closed_form(model: ModalModel, z: np.ndarray, dt: float) -> np.ndarray:
    """Step-invariant equivalent of (3.2) from the z-transform of the closed-form step response."""
    zi = 1.0 / z
    h = np.zeros_like(z)
    for m in model.modes:
        sigma = m.damping * m.natural_frequency
        wd = m.natural_frequency * math.sqrt(1 - m.damping**2)
        e, c, s = math.exp(-sigma * dt), math.cos(wd * dt), math.sin(wd * dt)
        den = 1 - 2 * e * c * zi + e * e * zi * zi
        zc = (1 - e * c * zi) / den  # Z{e^{-sigma kT} cos(wd kT)}
        zs = e * s * zi / den  # Z{e^{-sigma kT} sin(wd kT)}
        # step response K (1 - e^{-sigma t}(cos + sigma/wd sin)); H = (1 - z^-1) Z{step}
        h = h + m.static_gain * (1 - (1 - zi) * (zc + sigma / wd * zs))
    return h


def test_discrete_response_equals_zoh_of_analytic_3_2_at_100_frequencies() -> None:
    preset = get_preset("table_3_1")
    config = replace(preset.config, chain=_ideal_chain())
    stage = SimulatedStage(config, preset.sample_rate_hz)
    disc = stage.discrete()
    dt = stage.dt
    f = np.logspace(1, math.log10(0.45 * preset.sample_rate_hz), 100)
    z = np.exp(1j * 2 * np.pi * f * dt)
    c = disc.c[OUT["true_displacement"]]
    b = disc.bd[:, IN_DAC] / config.chain.amplifier.gain  # u at the u_a scale
    n = disc.ad.shape[0]
    h = np.array([c @ np.linalg.solve(zz * np.eye(n) - disc.ad, b) for zz in z])
    expected = _zoh_modal_closed_form(preset.model, z, dt)
    # both are exact: the matrix exponential vs the closed-form z-transform; rounding only
    np.testing.assert_allclose(h, expected, rtol=1e-7)
    # and, well below Nyquist, the ZOH equivalent is G(jw) delayed by half a sample (3.2)
    low = f < 5e3
    g = preset.model.frequency_response(2 * np.pi * f[low]) * np.exp(-1j * np.pi * f[low] * dt)
    # ZOH-equivalent error is O((wT)^2): (2 pi 5 kHz / 100 kHz)^2 / 12 < 1 %; resonances shift it < 2 %
    np.testing.assert_allclose(h[low], g, rtol=0.02)


def test_step_response_at_samples_equals_closed_form() -> None:
    preset = get_preset("table_3_1")
    config = replace(preset.config, chain=_ideal_chain(dac=ConverterConfig(bits=32)))
    stage = SimulatedStage(config, preset.sample_rate_hz)
    w = []
    for _ in range(400):
        w.append(stage.measure().true_displacement)
        stage.advance(1.0)
    t = np.arange(400) * stage.dt
    expected = preset.model.step_response(t)  # u = 1 V applied from t_0 on, measured at t_k
    # a 32-bit DAC quantises 1/20 V with a relative error < 1e-8
    np.testing.assert_allclose(w, expected, atol=1e-8 * preset.model.dc_gain())


def test_plant_lti_is_wr_gw_sensor_wa_product() -> None:
    preset = get_preset("table_3_1")
    g = plant_lti(preset, channels=("displacement", "force_voltage"), filter_cutoff_hz=2150.0)
    omega = 2 * np.pi * np.logspace(1, 4.3, 40)
    wf = butterworth_lti(2, 2150.0).frequency_response(omega).complex.ravel()
    sensor = 1 / (1j * omega / (2 * np.pi * 100e3) + 1)
    gw = preset.model.frequency_response(omega)
    model = preset.model
    assert model.force is not None
    gf = model.force.sensor_gain * (gw - model.force.feedthrough)  # (3.4)
    resp = _fresp(g, omega)
    # direct solves of the same rational functions: rounding only
    np.testing.assert_allclose(resp[0, 0], wf * gw * sensor * wf, rtol=1e-9)  # fig. 3.3: W_a G_w W_r
    # G_f = k_s (G_w - k_f) cancels near its zeros: compare against the channel's peak there
    ref_f = wf * gf * wf
    np.testing.assert_allclose(resp[1, 0], ref_f, rtol=1e-9, atol=1e-12 * np.abs(ref_f).max())  # (3.34)


def test_butterworth_order_2_is_3_45() -> None:
    wc = 2 * np.pi * 737.0
    w = np.array([10.0, wc, 5 * wc])
    expected = wc**2 / ((1j * w) ** 2 + math.sqrt(2) * wc * 1j * w + wc**2)  # (3.45)
    np.testing.assert_allclose(butterworth_lti(2, 737.0).frequency_response(w).complex.ravel(), expected,
                               rtol=1e-10)


def test_shunt_plant_matches_source_voltage_filter_of_3_4_5() -> None:
    preset = get_preset("table_3_1")
    model = preset.model
    assert model.charge is not None
    shunt = ShuntConfig(inductance=49.5e-3, resistance=613.0)  # Table 3.5
    chain = _ideal_chain(shunt=shunt)
    g = plant_lti(replace(preset.config, chain=chain), channels=("true_displacement", "charge"))
    omega = 2 * np.pi * np.logspace(1, 4, 60)
    s = 1j * omega
    gw = model.frequency_response(omega)
    gq = model.charge.capacitance * (1 + model.charge.coupling * gw)  # (3.3)
    z = s * shunt.inductance + shunt.resistance  # (3.36)
    ws = 1 / (1 + s * gq * z)  # W_s(s) = u_a / u_s of §3.4.5
    resp = _fresp(g, omega)
    # direct solves of the same rational functions: rounding only
    np.testing.assert_allclose(resp[0, 0], ws * gw, rtol=1e-9)  # G_bar_w = W_s G_w
    np.testing.assert_allclose(resp[1, 0], ws * gq, rtol=1e-9)


def test_plant_lti_input_disturbance_enters_after_the_filters() -> None:
    g = plant_lti("table_4_1", channels=("true_displacement",), inputs=("u", "d_u"))
    omega = 2 * np.pi * np.array([5.0, 704.0, 3000.0])
    gw = get_preset("table_4_1").model.frequency_response(omega)
    np.testing.assert_allclose(_fresp(g, omega)[0, 1], gw, rtol=1e-9)  # (3.12): d_u at u_a


def test_plant_lti_rejects_unknown_channel() -> None:
    with pytest.raises(ValueError, match="unknown channel"):
        plant_lti("table_4_1", channels=("speed",))
    with pytest.raises(ValueError, match="force"):
        plant_lti("table_4_1", channels=("force_voltage",))


@pytest.mark.parametrize("k_s_v_per_um, thesis_db", [(3.25 / 5, -118.0), (6.5 / 5, -124.0)])
def test_adc_quantisation_floor_matches_4_23(k_s_v_per_um: float, thesis_db: float) -> None:
    preset = get_preset("table_4_1")
    chain = _ideal_chain(
        adc=ConverterConfig(range_v=20.0, bits=16, effective_bits=15.0),  # §4.5.1, best case ENOB
        sensor=SensorConfig(gain=k_s_v_per_um / UM, bandwidth_hz=None, noise_density=0.0),
    )
    stage = SimulatedStage(replace(preset.config, chain=chain), preset.sample_rate_hz, seed=4)
    rng = np.random.default_rng(0)
    n = 2**15
    drive = rng.uniform(-20.0, 20.0, n)  # busy signal over thousands of LSB: white quantisation error
    err = np.empty(n)
    for k in range(n):
        y = stage.measure()
        err[k] = y.displacement - y.true_displacement
        stage.advance(float(drive[k]))
    f, p = scipy.signal.welch(err / UM, fs=preset.sample_rate_hz, nperseg=1024)  # µm²/Hz one-sided
    ours_db = 10 * math.log10(np.mean(p[1:-1]))
    predicted = 10 * math.log10(chain.adc.noise_floor(preset.sample_rate_hz) / k_s_v_per_um**2)  # (4.23)
    print(f"(4.23) floor k_s={k_s_v_per_um:.2f} V/µm: ours {ours_db:.1f} dB, formula {predicted:.1f}, "
          f"thesis {thesis_db:.0f} dB")
    # 64 Welch segments: estimate sd ~ 0.55 dB per bin, mean over 500 bins << 0.1 dB
    assert ours_db == pytest.approx(predicted, abs=0.2)
    # the thesis rounds to whole dB
    assert ours_db == pytest.approx(thesis_db, abs=0.6)


def test_converter_saturates_and_counts() -> None:
    conv = Converter(ConverterConfig(range_v=20.0, bits=16), np.random.default_rng(0))
    assert conv.convert(12.0) == pytest.approx(10.0 - 20.0 / 2**16)
    assert conv.convert(-12.0) == -10.0
    assert conv.convert(3.0) == pytest.approx(round(3.0 / (20 / 2**16)) * 20 / 2**16)
    assert conv.saturations == 2


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: ConverterConfig(bits=0), "bits"),
        (lambda: ConverterConfig(effective_bits=17), "effective_bits"),
        (lambda: FilterConfig(order=2, cutoff_hz=-1.0), "cutoff_hz"),
        (lambda: ShuntConfig(0.0, 0.0), "shunt"),
        (lambda: SensorConfig(noise_density=-1.0), "noise_density"),
    ],
)
def test_invalid_chain_settings_name_the_field(make: object, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make().validated()  # type: ignore[operator]


def test_shunt_without_charge_model_is_rejected() -> None:
    cfg = get_preset("table_4_1").config
    with pytest.raises(ValueError, match="charge"):
        StageConfig(model=cfg.model, chain=replace(cfg.chain, shunt=ShuntConfig(0.05, 600.0))).validated()


def test_plant_without_instrumentation_drops_amplifier_and_sensor_poles() -> None:
    full = plant_lti("table_4_1")
    bare = plant_lti("table_4_1", include_instrumentation=False)
    assert full.nstates == bare.nstates + 2  # the 10 kHz amplifier and the 100 kHz sensor poles
    assert control.dcgain(bare) == pytest.approx(control.dcgain(full))
