"""Tuning of the chapter-3 schemes, thesis §3.3.3 and (3.48).

`tune(scheme, plant)` solves (3.15): minimise the flatness cost J = ‖1 − |T(jω)|‖₂ of (3.14)
subject to closed-loop stability (and γ_s < 1 when uncertainty weights are given), by a coarse
grid search over the scheme's bounds followed by Nelder–Mead (scipy) in log-parameters from
the best grid point. Constraint violations are penalised (J_pen = 1e3 + …), so the simplex is
pushed back into the feasible set. `minmax_real_cutoff` solves (3.48).

The frequency grid of J is not stated in the thesis; ours is `cost_frequencies_hz()`:
300 log-spaced points from 1 Hz to the Nyquist frequency of the stage's sample rate.
"""
from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from nanopos_control.analysis.closed_loop import LoopPlant, close_loop
from nanopos_control.analysis.measures import (
    LoopMeasures,
    flatness_cost,
    frequency_response,
    loop_measures,
    robust_stability_gamma,
)
from nanopos_control.analysis.stage import loop_plant
from nanopos_control.tuning.registry import Scheme, SchemeSpace, Tunable, get_scheme
from nanopos_plant.models.presets import as_preset

FloatArray = NDArray[np.float64]
INFEASIBLE = 1e3  # penalty floor: far above any J on a 300-point grid (J ≤ √300 ≈ 17 for |T| ≤ 2)


# source: assumed, not in the thesis — the frequency grid of J (3.14): 300 log points, 1 Hz to fs/2
def cost_frequencies_hz(sample_rate_hz: float, points: int = 300) -> FloatArray:
    """The grid of J (3.14): log-spaced, 1 Hz to fs/2 (our choice; the thesis states none)."""
    return np.logspace(0.0, math.log10(sample_rate_hz / 2.0), points)


@dataclass(frozen=True)
class TuningResult:
    """The optimum of one tuning run (all values in SI, as in the params dataclass)."""

    scheme: str
    plant: str
    params: Any  # the validated params dataclass
    values: dict[str, float]  # tuned fields by name
    cost: float  # J (3.14) at the optimum
    measures: LoopMeasures
    seconds: float
    evaluations: int
    method: str
    history: tuple[tuple[dict[str, float], float], ...] = field(default=(), repr=False)
    law: Any = field(default=None, repr=False)         # the tuned law object
    plant_model: Any = field(default=None, repr=False)  # the LoopPlant it was tuned and measured on

    def as_json(self) -> dict[str, Any]:
        """Plain-JSON summary (for `nanopos tune --json`)."""
        m = self.measures
        return {
            "scheme": self.scheme,
            "plant": self.plant,
            "values": self.values,
            "params": {k: float(v) for k, v in (self.params if isinstance(self.params, Mapping)
                                                 else vars(self.params)).items()},
            "cost": self.cost,
            "seconds": self.seconds,
            "evaluations": self.evaluations,
            "method": self.method,
            "measures": m.as_json(),
        }


class FlatnessObjective:
    """J(θ) of (3.14) with the constraints of (3.15) as penalties, for one scheme and stage.

    Call with a dict of tuned values; infeasible points (unstable, γ_s ≥ 1, outside the bounds,
    invalid params) cost ≥ INFEASIBLE, growing with the violation so a simplex can recover.
    """

    def __init__(
        self,
        scheme: Scheme,
        preset: Any,
        *,
        frequencies_hz: FloatArray | None = None,
        uncertainty: Mapping[str, Any] | None = None,
        fixed: Mapping[str, float] | None = None,
        include_instrumentation: bool = True,
        plant: LoopPlant | None = None,
    ) -> None:
        """`preset`: the StagePreset the scheme's space is read from; `plant`: the LoopPlant the loop is
        closed on (default: the preset's, with or without instrumentation)."""
        self.scheme: Scheme | None = scheme
        self.preset = preset
        self.space = scheme.space(preset)
        fs = float(preset.sample_rate_hz)

        def make(values: Mapping[str, float]) -> Any:
            return scheme.law_class(scheme.params_class(**values).validated(), fs)

        closed_on = plant if plant is not None else loop_plant(preset, include_instrumentation=include_instrumentation)
        self._setup(make, self.space.tunables, {**self.space.fixed, **(fixed or {})}, fixed, closed_on, fs,
                    frequencies_hz, uncertainty)

    @classmethod
    def for_law(
        cls,
        make_law: Callable[[Mapping[str, float]], Any],
        tunables: Sequence[Tunable],
        plant: LoopPlant,
        sample_rate_hz: float,
        *,
        fixed: Mapping[str, float] | None = None,
        frequencies_hz: FloatArray | None = None,
        uncertainty: Mapping[str, Any] | None = None,
    ) -> FlatnessObjective:
        """The objective of a user's law: `make_law(values)` builds it from every parameter by name
        (tuned ones and `fixed`), on `plant` at `sample_rate_hz` (Hz)."""
        objective = cls.__new__(cls)
        objective.scheme, objective.preset = None, None
        objective.space = SchemeSpace(tuple(tunables), dict(fixed or {}))
        objective._setup(make_law, tuple(tunables), dict(fixed or {}), fixed, plant, float(sample_rate_hz),
                         frequencies_hz, uncertainty)
        return objective

    def _setup(self, make_law: Callable[[Mapping[str, float]], Any], tunables: Sequence[Tunable],
               fixed: Mapping[str, float], pinned: Mapping[str, float] | None, plant: LoopPlant,
               sample_rate_hz: float, frequencies_hz: FloatArray | None,
               uncertainty: Mapping[str, Any] | None) -> None:
        self._make_law = make_law
        self.tunables = tuple(t for t in tunables if not pinned or t.name not in pinned)
        self.fixed = dict(fixed)
        self.sample_rate_hz = sample_rate_hz
        self.frequencies_hz = (
            frequencies_hz if frequencies_hz is not None else cost_frequencies_hz(self.sample_rate_hz)
        )
        self.uncertainty = uncertainty
        self._plant: LoopPlant = plant
        self.evaluations = 0
        self.history: list[tuple[dict[str, float], float]] = []

    def law(self, values: Mapping[str, float]) -> Any:
        return self._make_law({**self.fixed, **values})

    def __call__(self, values: Mapping[str, float]) -> float:
        self.evaluations += 1
        cost = self._evaluate(values)
        self.history.append((dict(values), cost))
        return cost

    def _evaluate(self, values: Mapping[str, float]) -> float:
        excess = 0.0
        for t in self.tunables:
            v = values[t.name]
            if v < t.lower:
                excess += math.log10(t.lower / v) if v > 0 else 10.0
            elif v > t.upper:
                excess += math.log10(v / t.upper)
        if excess > 0:
            return INFEASIBLE * (1.0 + excess)
        try:
            law = self.law(values)
            loop = close_loop(law, self._plant)
        except (ValueError, np.linalg.LinAlgError):
            return INFEASIBLE * 2.0
        poles = loop.poles()
        worst = float(np.max(poles.real))
        if not worst < 0:  # (3.15): Re{λ_i} < 0
            return INFEASIBLE * (1.0 + math.log1p(worst / (2.0 * math.pi)))
        if self.uncertainty:
            gamma = robust_stability_gamma(loop, self.uncertainty, self.frequencies_hz)
            if not gamma < 1.0:  # (3.15): γ_s < 1
                return INFEASIBLE * (1.0 + gamma)
        return flatness_cost(frequency_response(loop.T, self.frequencies_hz), self.frequencies_hz)  # (3.14)

    # -- log-parameter vector view for scipy -------------------------------------------------
    def to_vector(self, values: Mapping[str, float]) -> FloatArray:
        return np.array([math.log10(values[t.name]) if t.log_scale else values[t.name] for t in self.tunables])

    def from_vector(self, x: Sequence[float]) -> dict[str, float]:
        return {
            t.name: float(10.0**xi) if t.log_scale else float(xi) for t, xi in zip(self.tunables, x, strict=True)
        }


def grid_search(
    objective: FlatnessObjective, points_per_axis: int | Mapping[str, Sequence[float]] = 7
) -> tuple[dict[str, float], float]:
    """Exhaustive search over a grid of the tunables (log-spaced within the bounds by default,
    or explicit values per field); returns (best values, best cost)."""
    axes: list[Sequence[float]] = []
    for t in objective.tunables:
        if isinstance(points_per_axis, Mapping):
            axes.append(list(points_per_axis[t.name]))
        elif t.log_scale:
            axes.append(list(np.logspace(math.log10(t.lower), math.log10(t.upper), points_per_axis)))
        else:
            axes.append(list(np.linspace(t.lower, t.upper, points_per_axis)))
    best: tuple[dict[str, float], float] = ({}, math.inf)
    for combo in itertools.product(*axes):
        values = {t.name: float(v) for t, v in zip(objective.tunables, combo, strict=True)}
        cost = objective(values)
        if cost < best[1]:
            best = (values, cost)
    return best


def nelder_mead(
    objective: FlatnessObjective,
    start: Mapping[str, float],
    *,
    max_evaluations: int = 600,
    xatol: float = 1e-4,
    fatol: float = 1e-6,
) -> tuple[dict[str, float], float]:
    """Nelder–Mead (scipy) in log10-parameters from `start`; returns (best values, best cost)."""
    x0 = objective.to_vector(start)
    res = scipy.optimize.minimize(
        lambda x: objective(objective.from_vector(x)),
        x0,
        method="Nelder-Mead",
        options={"maxfev": max_evaluations, "xatol": xatol, "fatol": fatol, "adaptive": len(x0) > 2},
    )
    return objective.from_vector(res.x), float(res.fun)


def _default_grid_points(n: int) -> int:
    return {1: 25, 2: 9, 3: 5, 4: 3}.get(n, 3)


def tune(
    scheme_name: str,
    plant: Any = "table_3_1",
    *,
    method: str = "grid+nelder-mead",
    grid_points: int | Mapping[str, Sequence[float]] | None = None,
    start: Mapping[str, float] | None = None,
    fixed: Mapping[str, float] | None = None,
    uncertainty: Mapping[str, Any] | None = None,
    frequencies_hz: FloatArray | None = None,
    max_evaluations: int = 400,
    include_instrumentation: bool = True,
    sample_rate_hz: float | None = None,
) -> TuningResult:
    """Tune `scheme_name` (a name of `scheme_names()`: "integral", "ppf", "irc", "iff", "psd", "di",
    "mrc" or a registered user law) on `plant`; for a user's law object without a registry entry use
    `tune_law`.

    `plant`: a stage preset name, a StagePreset, a stage YAML file, or a python-control plant (a
    TransferFunction/StateSpace read as u in V → displacement in m, a plant from
    `analysis.lti_plant(sys, input_unit=..., output_unit=..., sample_rate_hz=...)`, a python-control
    plant file or `module:attribute`; see `analysis.plants`). On a python-control plant the scheme's
    search bounds come from the modes read off G(s) (`analysis.modal_preset`) and the loop closes on G
    itself; `sample_rate_hz` (Hz) is its loop rate when the plant does not carry one. Schemes that need
    a force sensor (IFF) or a charge model (PSD) need a stage model.

    method: "grid+nelder-mead" (default: coarse grid over the bounds, then Nelder–Mead from the
    best point), "nelder-mead" (from `start` or the scheme's physics-based initial point) or
    "grid". `fixed` pins fields (e.g. {"filter_cutoff_hz": 2150.0}); `uncertainty` maps channels
    to multiplicative weights and adds γ_s < 1 to the constraints of (3.15).
    `include_instrumentation=False` drops the amplifier and sensor bandwidths from the stage
    (the thesis' chapter-3 analysis uses G_w with W_r, W_a only).
    """
    t0 = time.perf_counter()
    scheme = get_scheme(scheme_name)
    preset, closed_on = _space_and_plant(plant, sample_rate_hz)
    objective = FlatnessObjective(
        scheme, preset, frequencies_hz=frequencies_hz, uncertainty=uncertainty, fixed=fixed,
        include_instrumentation=include_instrumentation, plant=closed_on,
    )
    return _optimise(objective, scheme_name, preset.name, t0, method=method, grid_points=grid_points, start=start,
                     uncertainty=uncertainty, max_evaluations=max_evaluations)


def _space_and_plant(plant: Any, sample_rate_hz: float | None = None) -> tuple[Any, LoopPlant | None]:
    """(the StagePreset a scheme's space and loop rate are read from, the LoopPlant to close the loop on
    or None for the preset's own) for any plant form (`analysis.plants.plant_source`)."""
    from dataclasses import replace

    from nanopos_control.analysis.plants import modal_preset, plant_source

    source = plant_source(plant)
    if not isinstance(source, LoopPlant):
        preset = as_preset(source)
        return (replace(preset, sample_rate_hz=float(sample_rate_hz)) if sample_rate_hz is not None else preset), None
    if sample_rate_hz is not None:
        source = replace(source, sample_rate_hz=float(sample_rate_hz))
    if source.structure is None:
        raise ValueError(f"plant {source.name or '(unnamed)'} is a LoopPlant without a python-control G(s): "
                         "tune a scheme on a stage preset, stage file or python-control plant")
    return modal_preset(source), source


def tune_law(
    make_law: Callable[[Mapping[str, float]], Any],
    space: Sequence[Tunable],
    plant: Any,
    *,
    sample_rate_hz: float | None = None,
    name: str = "",
    fixed: Mapping[str, float] | None = None,
    method: str = "grid+nelder-mead",
    grid_points: int | Mapping[str, Sequence[float]] | None = None,
    start: Mapping[str, float] | None = None,
    uncertainty: Mapping[str, Any] | None = None,
    frequencies_hz: FloatArray | None = None,
    max_evaluations: int = 400,
) -> TuningResult:
    """Tune a user's law as `tune` tunes a scheme: minimise J (3.14) under (3.15) over `space`.

    `make_law(values)` returns the law for every parameter by name (the tuned ones of `space`, SI,
    and `fixed`); the law follows the documented protocol — `controller_lti()` (a python-control
    system, inputs [r, *measurement_channels], output the actuator voltage u in V) and
    `measurement_channels` (StageSample field names), optionally `stage_requirements()` and
    `params`. `plant`: a stage preset name, a stage YAML file, a LoopPlant, or a python-control
    TransferFunction/StateSpace from u (V) to displacement (m) (see `analysis.lti_plant`); the loop
    rate `sample_rate_hz` (Hz) is the preset's unless given, and required for a python-control plant
    (it sets the cost's frequency grid to fs/2).
    """
    from nanopos_control.analysis.closed_loop import resolve_plant

    t0 = time.perf_counter()
    loop = resolve_plant(plant)
    fs = sample_rate_hz if sample_rate_hz is not None else loop.sample_rate_hz
    if fs is None:
        raise ValueError("tune_law: give sample_rate_hz (Hz) for a plant without a loop rate (a python-control system)")
    objective = FlatnessObjective.for_law(make_law, space, loop, float(fs), fixed=fixed,
                                          frequencies_hz=frequencies_hz, uncertainty=uncertainty)
    return _optimise(objective, name or "user law", loop.name or "(unnamed plant)", t0, method=method,
                     grid_points=grid_points, start=start, uncertainty=uncertainty, max_evaluations=max_evaluations)


def _optimise(objective: FlatnessObjective, law_name: str, plant_name: str, t0: float, *, method: str,
              grid_points: int | Mapping[str, Sequence[float]] | None, start: Mapping[str, float] | None,
              uncertainty: Mapping[str, Any] | None, max_evaluations: int) -> TuningResult:
    """The search of `tune` and `tune_law`: grid, then Nelder–Mead from the best point (or either)."""
    if not objective.tunables:
        raise ValueError(f"nothing to tune: every field of {law_name} is fixed")
    initial = {t.name: t.initial for t in objective.tunables}
    if start:
        initial.update({k: v for k, v in start.items() if k in initial})
    if method == "nelder-mead":
        values, cost = nelder_mead(objective, initial, max_evaluations=max_evaluations)
    elif method in ("grid", "grid+nelder-mead"):
        pts = grid_points if grid_points is not None else _default_grid_points(len(objective.tunables))
        values, cost = grid_search(objective, pts)
        init_cost = objective(initial)
        if init_cost < cost:
            values, cost = initial, init_cost
        if method == "grid+nelder-mead":
            values, cost = nelder_mead(objective, values, max_evaluations=max_evaluations)
    else:
        raise ValueError(f"unknown method {method!r}; use 'grid+nelder-mead', 'nelder-mead' or 'grid'")
    if cost >= INFEASIBLE:
        raise ValueError(f"no stable tuning of {law_name} found on {plant_name} within the bounds")
    law = objective.law(values)
    measures = loop_measures(law, objective._plant, uncertainty=uncertainty, frequencies_hz=None)
    return TuningResult(
        scheme=law_name,
        plant=plant_name,
        params=getattr(law, "params", None) or {**objective.fixed, **values},
        values=values,
        cost=cost,
        measures=measures,
        seconds=time.perf_counter() - t0,
        evaluations=objective.evaluations,
        method=method,
        history=tuple(objective.history),
        law=law,
        plant_model=objective._plant,
    )


def minmax_real_cutoff(
    plant: Any = "table_3_1",
    integral_gain: float | None = None,
    bounds_hz: tuple[float, float] | None = None,
    *,
    include_instrumentation: bool = False,
) -> tuple[float, float]:
    """(3.48): the W_r = W_a cut-off (Hz) minimising the largest real part of the closed-loop
    poles of DI control, with the integral gain fixed (default k_i* of (3.16), as in fig. 3.15).

    Returns (cut-off in Hz, the minimised max Re λ in rad/s). The thesis evaluates (3.48) on
    G_d with C(s), F(s) of (3.46)–(3.47) only, so the amplifier and sensor bandwidths are left
    out by default. A coarse scan locates the basin, a bounded scalar search refines it.

    `plant`: a preset name, StagePreset, stage file or python-control plant (see `tune`; its dominant mode
    is read off G(s), and `include_instrumentation` does not apply: it has none).
    """
    from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
    from nanopos_control.tuning.registry import dominant_integral_limit, dominant_mode

    preset, closed_on = _space_and_plant(plant)
    k_i = integral_gain if integral_gain is not None else dominant_integral_limit(preset)
    f2 = dominant_mode(preset).natural_frequency / (2.0 * math.pi)
    lo, hi = bounds_hz if bounds_hz is not None else (0.1 * f2, min(10.0 * f2, 0.45 * preset.sample_rate_hz))
    base = closed_on if closed_on is not None else loop_plant(preset, include_instrumentation=include_instrumentation)

    def max_real(cutoff_hz: float) -> float:
        law = DampingIntegral(DampingIntegralParams(k_i, float(cutoff_hz)), preset.sample_rate_hz)
        return float(np.max(close_loop(law, base).poles().real))  # max Re λ of A(ω_c), (3.48)

    scan = np.logspace(math.log10(lo), math.log10(hi), 80)
    vals = np.array([max_real(f) for f in scan])
    k = int(np.argmin(vals))
    a, b = scan[max(k - 1, 0)], scan[min(k + 1, len(scan) - 1)]
    res = scipy.optimize.minimize_scalar(max_real, bounds=(a, b), method="bounded", options={"xatol": 1e-3})
    return float(res.x), float(res.fun)
