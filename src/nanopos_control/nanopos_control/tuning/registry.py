"""The tunable chapter-3 schemes by name: law class, params class, tunable fields and bounds.

Bounds and starting points are derived from the stage, not from the thesis' optima: the
dominant mode (largest resonance peak β/(2ζω²)) gives ω₂ and the integral-gain limit k_i* of
(3.16); the charge model gives the shunt inductance of (3.43). Fields that are not tuned are
computed from the stage (IFF's λ of (3.30), MRC's truncated model (3.49)) or kept at the
thesis' design choice (IFF's ω_f = 2π·50 rad/s).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nanopos_control import schemes
from nanopos_control.laws.integral import integral_gain_limit
from nanopos_control.laws.integral_force_feedback import SPLIT_FREQUENCY_HZ, force_scale
from nanopos_plant.models.presets import as_preset

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Tunable:
    """One tuned field: its bounds (SI, as in the params dataclass) and starting value."""

    name: str
    lower: float
    upper: float
    initial: float
    log_scale: bool = True  # search in log10 of the value (all chapter-3 parameters are > 0)

    def __post_init__(self) -> None:
        if not self.lower < self.upper:
            raise ValueError(f"{self.name}: lower bound {self.lower} must be below upper {self.upper}")
        if not self.lower <= self.initial <= self.upper:
            raise ValueError(f"{self.name}: initial {self.initial} outside [{self.lower}, {self.upper}]")


@dataclass(frozen=True)
class SchemeSpace:
    """The search space of a scheme on one stage."""

    tunables: tuple[Tunable, ...]
    fixed: dict[str, float]  # non-tuned params fields, computed from the stage


@dataclass(frozen=True)
class Scheme:
    """A tunable scheme: `space(preset)` gives bounds, starting point and fixed fields."""

    name: str
    title: str
    law_class: type
    params_class: type
    space: Callable[[Any], SchemeSpace]
    thesis_section: str
    tuned_by_flatness: bool = True  # False for MRC: (3.14) is met by any stable ω set (§3.4.7)

    def make_params(self, values: dict[str, float], preset: Any) -> Any:
        """A validated params object from tuned `values` plus the scheme's fixed fields."""
        return self.params_class(**{**self.space(preset).fixed, **values}).validated()


def dominant_mode(preset: Any) -> Any:
    """The mode with the largest resonance peak β_i/(2ζ_iω_i²) (§3.4.1: it limits k_i)."""
    modes = as_preset(preset).config.active_model().modes
    return max(modes, key=lambda m: m.gain / (2.0 * m.damping * m.natural_frequency**2))


def dominant_integral_limit(preset: Any) -> float:
    """k_i* of (3.16) for the dominant mode, V m⁻¹ s⁻¹."""
    m = dominant_mode(preset)
    return integral_gain_limit(m.gain, m.damping, m.natural_frequency)


def _nyquist_hz(preset: Any) -> float:
    return float(as_preset(preset).sample_rate_hz) / 2.0


def integral_space(preset: Any) -> SchemeSpace:
    """The tuning space of integral control: k_i between 1 % and 100 % of k_i* (3.16)."""
    k_star = dominant_integral_limit(preset)
    return SchemeSpace((Tunable("integral_gain", 0.01 * k_star, 1.0 * k_star, 0.5 * k_star),), {})


def di_space(preset: Any) -> SchemeSpace:
    """The tuning space of DI: k_i and the filter cut-off around the dominant mode (3.44)–(3.45)."""
    k_star = dominant_integral_limit(preset)
    f2 = dominant_mode(preset).natural_frequency / TWO_PI
    return SchemeSpace(
        (
            Tunable("integral_gain", 0.1 * k_star, 30.0 * k_star, 3.0 * k_star),
            Tunable("filter_cutoff_hz", 0.1 * f2, min(10.0 * f2, 0.9 * _nyquist_hz(preset)), f2),
        ),
        {},
    )


def psd_space(preset: Any) -> SchemeSpace:
    """The tuning space of PSD: k_i, and the shunt L, R around the LCR tuned to the dominant mode (3.43)."""
    p = as_preset(preset)
    charge = p.config.active_model().charge
    if charge is None:
        raise ValueError(f"stage {p.name} has no charge model (3.3): PSD needs C_p")
    k_star = dominant_integral_limit(p)
    w2 = dominant_mode(p).natural_frequency
    ind = 1.0 / (charge.capacitance * w2**2)  # (3.43): LCR tuned to the dominant mode
    res = math.sqrt(2.0) * math.sqrt(ind / charge.capacitance)  # ζ = 1/√2: a Butterworth LCR corner
    return SchemeSpace(
        (
            Tunable("integral_gain", 0.1 * k_star, 30.0 * k_star, 3.0 * k_star),
            Tunable("shunt_inductance_h", 0.1 * ind, 10.0 * ind, ind),
            Tunable("shunt_resistance_ohm", 0.05 * res, 20.0 * res, res),
        ),
        {},
    )


def ppf_space(preset: Any) -> SchemeSpace:
    """The tuning space of PPF + integral: the damping filter around the dominant mode, SNI condition of §3.4.2."""
    p = as_preset(preset)
    g0 = p.config.active_model().dc_gain()
    w2 = dominant_mode(p).natural_frequency
    k_d0 = 0.5 * w2**2 / g0  # C̄(0) G_w(0) = 0.5 < 1, the SNI stability condition of §3.4.2
    k_t0 = (w2 / 5.0) / 0.5  # tracking crossover near ω₂/5 with C̄(0)G(0) = 0.5
    return SchemeSpace(
        (
            Tunable("damping_gain", 0.01 * k_d0, 10.0 * k_d0, k_d0),
            Tunable("damping_ratio", 0.05, 2.0, 0.5),
            Tunable("damping_frequency_hz", 0.2 * w2 / TWO_PI, 5.0 * w2 / TWO_PI, w2 / TWO_PI),
            Tunable("tracking_gain", 0.01 * k_t0, 100.0 * k_t0, k_t0),
        ),
        {},
    )


def irc_space(preset: Any) -> SchemeSpace:
    """The tuning space of IRC + integral: D_f, k_d, k_t (Remark 3.1)."""
    p = as_preset(preset)
    g0 = p.config.active_model().dc_gain()
    w2 = dominant_mode(p).natural_frequency
    d_f0 = 2.0 * g0  # C̄(0) G_w(0) = G_w(0)/D_f = 0.5 < 1 (Remark 3.1)
    k_d0 = w2 / d_f0  # damping-filter corner k_d D_f at ω₂
    k_t0 = (w2 / 5.0) / 0.5
    return SchemeSpace(
        (
            Tunable("feedthrough", 1.01 * g0, 100.0 * g0, d_f0),
            Tunable("damping_gain", 0.01 * k_d0, 100.0 * k_d0, k_d0),
            Tunable("tracking_gain", 0.01 * k_t0, 100.0 * k_t0, k_t0),
        ),
        {},
    )


def iff_force_scale(preset: Any) -> float:
    """λ of (3.30) from the stage's G_w(0) and G_f(0) = k_s (G_w(0) − k_f) (3.4), m/V."""
    model = as_preset(preset).config.active_model()
    if model.force is None:
        raise ValueError(f"stage {as_preset(preset).name} has no force-sensor model (3.4): IFF needs G_f")
    g0 = model.dc_gain()
    return force_scale(g0, model.force.sensor_gain * (g0 - model.force.feedthrough))  # (3.30), (3.4)


def iff_space(preset: Any) -> SchemeSpace:
    """The tuning space of IFF: k_i; λ (3.30) and ω_f fixed."""
    k_star = dominant_integral_limit(preset)
    return SchemeSpace(
        (Tunable("integral_gain", 0.1 * k_star, 100.0 * k_star, 3.0 * k_star),),
        {"force_scale": iff_force_scale(preset), "split_frequency_hz": SPLIT_FREQUENCY_HZ},
    )


def mrc_space(preset: Any) -> SchemeSpace:
    """The tuning space of MRC: the three cut-offs around the truncated dominant mode (3.49)."""
    from nanopos_control.laws.model_reference import truncated_dominant_mode

    p = as_preset(preset)
    modes = p.config.active_model().modes
    dominant = modes.index(dominant_mode(p))
    b0, a1, a0 = truncated_dominant_mode(modes, dominant)  # (3.49)
    f2 = math.sqrt(a0) / TWO_PI
    top = 0.45 * float(p.sample_rate_hz)
    return SchemeSpace(
        (
            Tunable("filter_cutoff_hz", 0.3 * f2, min(5.0 * f2, top), f2),
            Tunable("reference_model_cutoff_hz", 0.1 * f2, 3.0 * f2, 0.5 * f2),
            Tunable("observer_cutoff_hz", 0.1 * f2, 5.0 * f2, f2),
        ),
        {"plant_gain": b0, "plant_damping": a1, "plant_stiffness": a0},
    )


def scheme_of(entry: schemes.SchemeEntry) -> Scheme:
    """The tuner's view of a registry entry (nanopos_control.schemes) that has a tuning space."""
    return Scheme(entry.name, entry.title, entry.law_class(), entry.params_class(), entry.space_function(),
                  entry.thesis_section, entry.tuned_by_flatness)


# The tunable schemes by name, from the one registry (nanopos_control.schemes): the built-in ones now, a
# registered one (a new law, whose module may be importing this one) by get_scheme on first use.
SCHEMES: dict[str, Scheme] = {name: scheme_of(schemes.get(name)) for name in schemes.tunable_names()
                              if name in schemes.built_in_names()}
_REGISTERED: dict[str, tuple[schemes.SchemeEntry, Scheme]] = {}  # laws registered later, with their entry


def scheme_names() -> tuple[str, ...]:
    """Names accepted by `get_scheme` and `tune` (the registry's schemes with a tuning space)."""
    return schemes.tunable_names()


def get_scheme(name: str) -> Scheme:
    """The scheme called `name` (see `scheme_names()`)."""
    tunable = schemes.tunable_names()
    if name not in tunable:
        raise ValueError(f"unknown scheme {name!r}; choose from {', '.join(tunable)}")
    if name in SCHEMES:
        return SCHEMES[name]
    entry = schemes.get(name)
    if name not in _REGISTERED or _REGISTERED[name][0] is not entry:  # a new law (or registered again)
        _REGISTERED[name] = (entry, scheme_of(entry))
    return _REGISTERED[name][1]
