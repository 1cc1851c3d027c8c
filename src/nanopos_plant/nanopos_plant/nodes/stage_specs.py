"""The stage node's parameter declarations: name, default, description, unit, range (ParameterSpec).

`base_specs` are the parameters whose defaults do not depend on the preset, `preset_specs` those
whose defaults come from the preset's (or stage file's) chapter set-up. What the values mean for
the kernel (StageConfig, hysteresis, creep) and their validation is in nanopos_plant.stage_parameters;
`nanopos param describe /stage` lists these with units and ranges.
"""
from __future__ import annotations

from nanopos_plant.models.creep import MAX_CREEP_ELEMENTS
from nanopos_plant.models.hysteresis import table_2_1_names
from nanopos_plant.models.presets import (
    COMPUTATIONAL_DELAY_SAMPLES,
    CREEP_FRACTIONS,
    CREEP_TIME_CONSTANTS_S,
    StagePreset,
)
from nanopos_plant.models.signal_chain import FilterConfig
from nanopos_plant.models.stage_file import StageDefinition
from nanopos_plant.parameter_spec import ParameterSpec
from nanopos_plant.stage_events import EVENTS
from nanopos_plant.stage_parameters import FILE_HYSTERESIS


def base_specs() -> list[ParameterSpec]:
    """Parameters whose defaults do not depend on the preset."""
    return [
        ParameterSpec("axis", "x", "axis namespace of the topics (/<axis>/measurement ...)", read_only=True,
                      true_text="y"),
        ParameterSpec("preset", "table_3_1", "thesis stage preset name (modal model, signal chain, fs), or the "
                      "path of a stage YAML file", read_only=True),
        ParameterSpec("seed", 0, "seed of every noise stream (converter ENOB noise, sensor, force)", "",
                      0, 2**31 - 1, read_only=True),
        ParameterSpec("frame_size", 100, "samples per published frame N", "samples", 1, 100000, read_only=True),
        # default: presets.COMPUTATIONAL_DELAY_SAMPLES (source: assumed, not in the thesis)
        ParameterSpec("computational_delay", COMPUTATIONAL_DELAY_SAMPLES, "the DAC gets u_{k-1} instead of u_k "
                      "(0 or 1 sample)",
                      "samples", 0, 1, read_only=True),
        ParameterSpec("duration_s", 0.0, "distributed mode: stop after this much simulated time (0 = run "
                      "until stopped)", "s", 0.0, 1e6),
        ParameterSpec("wait_for_subscriptions", 0, "start stepping only once /<axis>/measurement has this "
                      "many subscriptions (e.g. a recorder that must see sample 0)", "", 0, 100, read_only=True),
        ParameterSpec("actuation_timeout_s", 2.0, "distributed mode: watchdog on the wait for u_k",
                      "s", 1e-3, 600.0),
        ParameterSpec("reference_wait_s", 10.0, "distributed mode: before the lockstep starts, wait this long "
                      "at most for the node(s) publishing /<axis>/reference to be seen reading /clock (0 = "
                      "do not wait)", "s", 0.0, 600.0, read_only=True),
        ParameterSpec("safe_ramp_rate_v_per_s", 1000.0, "ramp rate of the actuator command to 0 V in the "
                      "safe state (and back to the controllers' output after it)", "V/s", 1.0, 1e9),
        ParameterSpec("lockstep_sources", 1, "distributed mode: number of controller processes whose u_k "
                      "are summed each sample", "", 1, 16, read_only=True),
        ParameterSpec("scheduled_events", [""], "stage events at simulated times, entries AT_S:EVENT[:VALUE] "
                      f"(events: {', '.join(EVENTS)})", read_only=True, max_length=10_000),
        ParameterSpec("stuck_window_s", 0.01, "stuck-sensor detection: time the displacement reading must stay "
                      "exactly constant", "s", 1e-6, 100.0),
        ParameterSpec("stuck_voltage_span_v", 1.0, "stuck-sensor detection: the applied voltage must move by more "
                      "than this within the window", "V", 1e-6, 1e4),
        ParameterSpec("creep_enabled", False, "linear creep model (C.4) as input disturbance d_u"),
        # defaults: presets.CREEP_FRACTIONS, CREEP_TIME_CONSTANTS_S (source: assumed, not in the thesis)
        ParameterSpec("creep_fractions", list(CREEP_FRACTIONS), "final relative creep k_0/k_i of each element (C.4); "
                      "choice, the thesis gives no numbers for these stages; 0: an element without creep", "-",
                      0.0, 10.0, max_length=MAX_CREEP_ELEMENTS),
        ParameterSpec("creep_time_constants_s", list(CREEP_TIME_CONSTANTS_S), "time constant d_i/k_i of each "
                      "creep element (C.4)",
                      "s", 1e-6, 1e6, max_length=MAX_CREEP_ELEMENTS),
    ]


def preset_specs(definition: StageDefinition | StagePreset) -> list[ParameterSpec]:
    """Parameters whose defaults come from the preset's (or stage file's) chapter set-up."""
    if isinstance(definition, StagePreset):
        definition = StageDefinition(preset=definition)
    preset = definition.preset
    chain = preset.config.chain
    filt = chain.anti_aliasing or chain.reconstruction or FilterConfig()
    sets = table_2_1_names() + ((FILE_HYSTERESIS,) if definition.hysteresis is not None else ())
    from_file = definition.hysteresis is not None
    return [
        ParameterSpec("sample_rate_hz", float(preset.sample_rate_hz), "loop sample rate fs (default: the "
                      "preset's chapter)", "Hz", 1.0, 10e6, read_only=True),
        ParameterSpec("filter_order", int(filt.order), "order of the Butterworth filters W_r = W_a (3.45)",
                      "", 1, 8),
        ParameterSpec("filter_cutoff_hz", float(filt.cutoff_hz), "cut-off of W_r = W_a (3.45)", "Hz",
                      1.0, 5e6),
        ParameterSpec("sensor_noise_density", float(chain.sensor.noise_density), "capacitive-sensor white "
                      "noise density (§4.4.1)", "m/sqrt(Hz)", 0.0, 1e-6),
        ParameterSpec("amplifier_limit_v", float(chain.amplifier.limit_v), "amplifier output limit +-",
                      "V", 1.0, 1e4, read_only=True),
        ParameterSpec("shunt_inductance_h", 0.0, "series shunt inductance L of Z(s) = sL + R (3.36); "
                      "L = R = 0: no shunt", "H", 0.0, 100.0),
        ParameterSpec("shunt_resistance_ohm", 0.0, "series shunt resistance R (3.36)", "Ohm", 0.0, 1e9),
        ParameterSpec("payload_on", bool(preset.config.payload_on), "payload attached (Tables 5.1, 6.1)"),
        ParameterSpec("hysteresis_enabled", from_file, "Coleman-Hodgdon hysteresis as input disturbance d_u "
                      "(2.1), (2.34)-(2.36)"),
        ParameterSpec("hysteresis_set", FILE_HYSTERESIS if from_file else "5um_5hz", "parameter set of the "
                      "hysteresis: a Table 2.1 row, or 'file' for the stage file's own", choices=sets),
    ]
