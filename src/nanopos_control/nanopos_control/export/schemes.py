"""The exportable schemes by name, and a law built from a scheme name, parameter values and a stage.

The chapter-3 schemes come from the tuning registry (`nanopos_control.tuning.registry`: law class,
params class and the fields computed from the stage, e.g. IFF's λ (3.30), MRC's truncated model
(3.49)), so `nanopos export` builds exactly the law `nanopos tune` tuned. The modified PI law of
chapter 4 (§4.3.2), PI² (§3.6), the linear feed-forward (2.9) and the plug-in repetitive control
around PI or DI (§4.3.1, the rc_controller node's parameter names), the hysteresis compensation of
chapter 2 (the hysteresis_compensator node's names; exported with its estimators off) and the MRAC of
chapter 6 (the mrac_controller node's `MracSettings`), which the tuner does not cover, are added here.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from nanopos_control import schemes
from nanopos_control.export.names import EXPORT_SCHEMES
from nanopos_plant.models.presets import StagePreset, as_preset


@dataclass(frozen=True)
class ExportScheme:
    """One exportable scheme: how to build its law on a stage."""

    name: str
    title: str
    thesis_section: str
    law_class: type
    params_class: type
    fixed: Callable[[StagePreset], dict[str, Any]]  # fields computed from the stage (not in a params file)
    # a stable starting tuning (tests, bench), not an optimum: the tuner's starting point, Table 3.7's
    # cut-offs for MRC, Table 4.2 for PI
    defaults: Callable[[StagePreset], dict[str, Any]]
    default_preset: str
    node_name: str  # the controller node whose parameter file `--params` reads (`nanopos tune --write-params`)
    # node-level parameters (not params fields) that the tuning relies on, stated in the header as stage
    # settings, with the node's defaults (PI²'s filter: the law itself states no stage requirement)
    extras: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class ExportInfo:
    """What the generated header states about the law."""

    scheme: str
    title: str
    thesis_section: str
    preset: str
    sample_rate_hz: float
    params: dict[str, Any]
    stage_requirements: dict[str, Any] = field(default_factory=dict)
    command: str = ""  # the command line that made the export, for the header
    notes: tuple[str, ...] = ()  # what of the parameter values the export does not use, and why


def _registry_scheme(name: str) -> ExportScheme:
    from nanopos_control.tuning.registry import get_scheme

    scheme = get_scheme(name)

    def fixed(preset: StagePreset) -> dict[str, Any]:
        return dict(scheme.space(preset).fixed)

    def defaults(preset: StagePreset) -> dict[str, Any]:
        space = scheme.space(preset)
        values = {**space.fixed, **{t.name: t.initial for t in space.tunables}}
        if name == "mrc":  # the tuner's start makes an unstable loop with the instrumentation: Table 3.7's
            from nanopos_control.laws.model_reference import ModelReferenceParams

            thesis = ModelReferenceParams.table_3_7()
            values.update({k: getattr(thesis, k) for k in
                           ("filter_cutoff_hz", "reference_model_cutoff_hz", "observer_cutoff_hz")})
        return values

    return ExportScheme(name, scheme.title, scheme.thesis_section, scheme.law_class, scheme.params_class,
                        fixed, defaults, "table_3_1", f"{name}_controller")


def _pi_scheme() -> ExportScheme:
    from nanopos_control.laws.proportional_integral import (
        TABLE_4_2,
        ProportionalIntegral,
        ProportionalIntegralParams,
    )

    return ExportScheme("pi", "Modified proportional-integral control", "§4.3.2", ProportionalIntegral,
                        ProportionalIntegralParams, lambda preset: {},
                        lambda preset: dataclasses.asdict(TABLE_4_2), "table_4_1", "pi_controller")


def _feedforward_scheme() -> ExportScheme:
    from nanopos_control.laws.linear_feedforward import LinearFeedforward, LinearFeedforwardParams

    # K = G_w(0) of the stage by default, as the feedforward_controller node's
    return ExportScheme("feedforward", "Linear feed-forward u = r/K", "(2.9)", LinearFeedforward,
                        LinearFeedforwardParams, lambda preset: {},
                        lambda preset: {"linear_gain": float(preset.model.dc_gain())}, "table_3_1",
                        "feedforward_controller")


def _rc_scheme() -> ExportScheme:
    from nanopos_control.laws.proportional_integral import TABLE_4_2
    from nanopos_control.laws.repetitive import RepetitiveControl, RepetitiveParams

    # around the PI of Table 4.2, Table 4.3's Q and W_T (RepetitiveParams' defaults) at 25 Hz with
    # Table 4.4's τ_δ, as the rc_controller node's defaults
    return ExportScheme("rc", "Plug-in repetitive control around its inner law", "§4.3.1", RepetitiveControl,
                        RepetitiveParams, lambda preset: {},
                        lambda preset: {"inner": "pi", **dataclasses.asdict(TABLE_4_2), "reference_period_s": 0.04,
                                        "delay_advance_s": 3.07709e-4},
                        "table_4_1", "rc_controller")


def _build_rc(values: Mapping[str, Any], stage: StagePreset, sample_rate_hz: float | None,
              command: str) -> tuple[Any, ExportInfo]:
    """RC around its inner law from the rc_controller node's parameter names: `inner` (pi | di), the
    inner law's fields, and the RC block's with `reference_period_s` for RepetitiveParams.period_s."""
    from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
    from nanopos_control.laws.proportional_integral import ProportionalIntegral, ProportionalIntegralParams
    from nanopos_control.laws.repetitive import RepetitiveControl, RepetitiveParams

    inners = {"pi": (ProportionalIntegral, ProportionalIntegralParams),
              "di": (DampingIntegral, DampingIntegralParams)}
    inner_name = values.get("inner", "pi")
    if inner_name not in inners:
        raise ValueError(f"inner must be one of {', '.join(inners)}, got {inner_name!r}")
    law_class, params_class = inners[inner_name]
    inner_fields = [f.name for f in dataclasses.fields(params_class)]
    rc_fields = ["reference_period_s" if f.name == "period_s" else f.name for f in dataclasses.fields(RepetitiveParams)]
    unknown = [k for k in values if k != "inner" and k not in inner_fields and k not in rc_fields]
    if unknown:
        raise ValueError(f"rc (inner {inner_name}) has no parameter {', '.join(map(repr, unknown))} (its "
                         f"parameters: inner, {', '.join(rc_fields)}, {', '.join(inner_fields)})")
    # the node's defaults of the period and τ_δ are for 25 Hz (Table 4.4): an export must state them
    required = [k for k in ("reference_period_s", "delay_advance_s") if k not in values]
    required += [f.name for f in dataclasses.fields(params_class)
                 if f.default is dataclasses.MISSING and f.name not in values]
    if required:
        raise ValueError(f"rc needs {', '.join(required)} (not in the parameter values)")
    inner_params = params_class(**{k: _coerce(params_class, k, values[k]) for k in inner_fields if k in values})
    rc_values = {("period_s" if k == "reference_period_s" else k): values[k] for k in rc_fields if k in values}
    if "delay_filter" in rc_values and not isinstance(rc_values["delay_filter"], str):
        raise ValueError(f"delay_filter must be a name, got {rc_values['delay_filter']!r}")
    rc_params = RepetitiveParams(**{k: (v if k == "delay_filter" else _coerce(RepetitiveParams, k, v))
                                    for k, v in rc_values.items()}).validated()
    fs = float(stage.sample_rate_hz if sample_rate_hz is None else sample_rate_hz)
    inner = law_class(inner_params.validated(), fs)
    law = RepetitiveControl(rc_params, fs, inner)
    scheme = _rc_scheme()
    params = {"inner": inner_name, **dataclasses.asdict(inner_params),
              **{("reference_period_s" if k == "period_s" else k): v for k, v in dataclasses.asdict(rc_params).items()}}
    info = ExportInfo("rc", f"{scheme.title} ({inner_name})", scheme.thesis_section, stage.name, fs, params,
                      dict(law.stage_requirements()), command)
    return law, info


def _pi2_scheme() -> ExportScheme:
    from nanopos_control.laws.pi_squared import PISquared, PISquaredParams
    from nanopos_control.reproductions.chapter3_tracking import pi2_params

    # §3.6's gains with the anti-windup (β_c = μ = 1 V) and 1/K of Table 3.1; the DI filters of Table 3.6,
    # as the pi2_controller node's defaults
    return ExportScheme("pi2", "PI^2 control with conditional-integrator anti-windup", "§3.6", PISquared,
                        PISquaredParams, lambda preset: {}, lambda preset: dataclasses.asdict(pi2_params(True)),
                        "table_3_1", "pi2_controller", (("filter_cutoff_hz", 2150.0), ("filter_order", 2)))


def _hysteresis_scheme() -> ExportScheme:
    from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation, HysteresisCompensationParams

    def defaults(preset: StagePreset) -> dict[str, Any]:
        # the hysteresis_compensator node's defaults: Table 2.1's 5 µm, 5 Hz row placed on the stage
        # (nodes/hysteresis_compensator_node.py _defaults; that module imports rclpy), estimators off here
        from nanopos_plant.models.hysteresis import table_2_1_params

        start = table_2_1_params("5um_5hz").on_stage(float(preset.model.dc_gain()))
        params = HysteresisCompensationParams.from_hysteresis(start, adapt_hysteresis=False, adapt_gain=False)
        return dataclasses.asdict(params)

    return ExportScheme("hysteresis", "Hysteresis compensation (Coleman-Hodgdon inverse), fixed parameters",
                        "§2.3, (2.9), (2.11), (2.29)-(2.30), (2.37)", HysteresisCompensation,
                        HysteresisCompensationParams, lambda preset: {}, defaults, "table_2_1",
                        "hysteresis_compensator")


def _mrac_scheme() -> ExportScheme:
    # The MRAC kernel lives in nanopos_ident, which depends on this package: its export scheme is
    # nanopos_ident's (nanopos_ident.export_scheme), found by dotted path as the registry finds laws.
    built = schemes.load("nanopos_ident.export_scheme:mrac_export_scheme")()
    if not isinstance(built, ExportScheme):
        raise TypeError(f"nanopos_ident.export_scheme.mrac_export_scheme gave {type(built).__name__}")
    return built


# The online estimators of the hysteresis compensator are not exported: these fields only act on them
_HYSTERESIS_ESTIMATOR_FIELDS = ("adapt_hysteresis", "adapt_gain", "filter_cutoff_hz", "highpass_cutoff_hz",
                                "forgetting_rate", "initial_covariance", "covariance_limit", "gain_forgetting_rate",
                                "gain_initial_covariance", "voltage_derivative", "parameter_smoothing_s",
                                "error_dead_zone", "ratio_min", "ratio_max")


_LTI_REGISTRY = ("integral", "ppf", "irc", "iff", "psd", "di", "mrc")
if EXPORT_SCHEMES[:len(_LTI_REGISTRY)] != _LTI_REGISTRY:  # the light list must not drift
    raise ImportError(f"nanopos_control.export.names.EXPORT_SCHEMES {EXPORT_SCHEMES} lacks {_LTI_REGISTRY}")


def export_scheme(name: str) -> ExportScheme:
    """The scheme called `name` (one of EXPORT_SCHEMES); ValueError naming the choices otherwise."""
    if name == "pi":
        return _pi_scheme()
    if name == "pi2":
        return _pi2_scheme()
    if name == "feedforward":
        return _feedforward_scheme()
    if name == "rc":
        return _rc_scheme()
    if name == "hysteresis":
        return _hysteresis_scheme()
    if name == "mrac":
        return _mrac_scheme()
    if name in _LTI_REGISTRY:
        return _registry_scheme(name)
    raise ValueError(f"scheme {name!r} cannot be exported (yet); exportable: {', '.join(EXPORT_SCHEMES)}")


def _coerce(params_class: type, name: str, value: Any) -> Any:
    """A parameter-file value as the dataclass field's type (YAML and ROS write 2.0 for an int field)."""
    kinds = {f.name: str(f.type) for f in dataclasses.fields(params_class)}
    kind = kinds[name]
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if kind.startswith("tuple"):  # a list parameter (MRAC's theta0, bounds, Γ)
        if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                                        for v in value):
            raise ValueError(f"{name} must be a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if kind == "str":  # a choice (measurement_channel, voltage_derivative): validated() checks it
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a name, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if kind == "int":
        if not (math.isfinite(value) and float(value).is_integer()):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        return int(value)
    return float(value)


def default_values(name: str, preset: StagePreset | str | None = None) -> dict[str, Any]:
    """A starting tuning of scheme `name` on `preset` (the tuner's starting point; Table 3.7's cut-offs
    for MRC, Table 4.2 for PI): what the tests and the benchmark export. Not an optimum."""
    scheme = export_scheme(name)
    return scheme.defaults(as_preset(preset or scheme.default_preset))


def build_law(name: str, values: Mapping[str, Any], preset: StagePreset | str | None = None,
              sample_rate_hz: float | None = None, command: str = "") -> tuple[Any, ExportInfo]:
    """The law of scheme `name` with the params `values` (fields of its params dataclass; the fields
    computed from the stage are filled in from `preset`) at `sample_rate_hz` (default: the preset's).

    Raises ValueError naming the reason: an unknown or missing field, a value of the wrong type, or a
    value the params' `validated()` (the node's own validation) rejects."""
    scheme = export_scheme(name)
    stage = as_preset(preset or scheme.default_preset)
    if name == "rc":
        return _build_rc(values, stage, sample_rate_hz, command)
    fields = [f.name for f in dataclasses.fields(scheme.params_class)]
    extras = dict(scheme.extras)
    for key, value in values.items():
        if key in extras:
            default = extras[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or (isinstance(default, int) and not float(value).is_integer()):
                raise ValueError(f"{key} must be a{'n integer' if isinstance(default, int) else ' number'}, "
                                 f"got {value!r}")
            extras[key] = type(default)(value)
    values = {k: v for k, v in values.items() if k not in extras}
    unknown = [k for k in values if k not in fields]
    if unknown:
        raise ValueError(f"{name} has no parameter {', '.join(map(repr, unknown))} (its parameters: "
                         f"{', '.join(fields)})")
    given = {k: _coerce(scheme.params_class, k, v) for k, v in values.items()}
    merged = {**scheme.fixed(stage), **given}
    required = [f.name for f in dataclasses.fields(scheme.params_class)
                if f.default is dataclasses.MISSING and f.name not in merged]
    if required:
        raise ValueError(f"{name} needs {', '.join(required)} (not in the parameter values)")
    if name == "mrac":  # the node's MracSettings → MracParams (validated: the node's rules)
        settings = scheme.params_class(**merged)
        fs = float(stage.sample_rate_hz if sample_rate_hz is None else sample_rate_hz)
        law = scheme.law_class(settings.mrac_params(), fs)
        info = ExportInfo(name, scheme.title, scheme.thesis_section, stage.name, fs, dataclasses.asdict(settings),
                          dict(law.stage_requirements()), command)
        return law, info
    params = scheme.params_class(**merged).validated()
    notes: tuple[str, ...] = ()
    if name == "hysteresis":
        params, notes = _fixed_hysteresis(params, given)
    fs = float(stage.sample_rate_hz if sample_rate_hz is None else sample_rate_hz)
    law = scheme.law_class(params, fs)
    requirements = dict(law.stage_requirements()) if hasattr(law, "stage_requirements") else {}
    requirements.update(extras)
    info = ExportInfo(name, scheme.title, scheme.thesis_section, stage.name, fs, dataclasses.asdict(params),
                      requirements, command, notes)
    return law, info


def _fixed_hysteresis(params: Any, given: Mapping[str, Any]) -> tuple[Any, tuple[str, ...]]:
    """The hysteresis compensation with its estimators off (they are not exported), and the note naming
    the values given that the export therefore does not use."""
    notes = []
    if params.adapt_hysteresis or params.adapt_gain:
        on = [k for k in ("adapt_hysteresis", "adapt_gain") if getattr(params, k)]
        notes.append(f"{' and '.join(on)} true: the online estimators (RLS, sec. 2.5) are not exported; the "
                     "initial estimates are the compensator's fixed parameters")
    ignored = sorted(k for k in given if k in _HYSTERESIS_ESTIMATOR_FIELDS and k not in ("adapt_hysteresis",
                                                                                          "adapt_gain"))
    if ignored:
        notes.append(f"not used (they act on the estimators only): {', '.join(ignored)}")
    return dataclasses.replace(params, adapt_hysteresis=False, adapt_gain=False).validated(), tuple(notes)
