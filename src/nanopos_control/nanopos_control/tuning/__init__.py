"""Tuning of the chapter-3 damping and tracking schemes, thesis §3.3.3, (3.14)–(3.15), (3.48).

    from nanopos_control.tuning import tune, scheme_names
    result = tune("di", "table_3_1")     # TuningResult: params, values, cost, measures, seconds
"""
from nanopos_control.tuning.optimise import (
    INFEASIBLE,
    FlatnessObjective,
    TuningResult,
    cost_frequencies_hz,
    grid_search,
    minmax_real_cutoff,
    nelder_mead,
    tune,
)
from nanopos_control.tuning.registry import (
    SCHEMES,
    Scheme,
    SchemeSpace,
    Tunable,
    dominant_integral_limit,
    dominant_mode,
    get_scheme,
    iff_force_scale,
    scheme_names,
)

__all__ = [
    "INFEASIBLE",
    "SCHEMES",
    "FlatnessObjective",
    "Scheme",
    "SchemeSpace",
    "Tunable",
    "TuningResult",
    "cost_frequencies_hz",
    "dominant_integral_limit",
    "dominant_mode",
    "get_scheme",
    "grid_search",
    "iff_force_scale",
    "minmax_real_cutoff",
    "nelder_mead",
    "scheme_names",
    "tune",
]
