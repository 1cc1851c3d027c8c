"""Tuning of the chapter-3 damping and tracking schemes, thesis §3.3.3, (3.14)–(3.15), (3.48).

    from nanopos_control.tuning import tune, scheme_names
    result = tune("di", "table_3_1")     # TuningResult: params, values, cost, measures, seconds
    result = tune_law(make_law, [Tunable("gain", 1e9, 1e12, 1e10)], plant, sample_rate_hz=1e5)  # a user's law
"""
# Attributes are imported on first use (PEP 562): `nanopos tune --help` needs the scheme names
# only, not python-control and the laws behind the registry (seconds of imports).
from importlib import import_module
from typing import Any

from nanopos_control.tuning.names import TUNABLE_SCHEMES

_WHERE = {
    **dict.fromkeys(("INFEASIBLE", "FlatnessObjective", "TuningResult", "cost_frequencies_hz", "grid_search",
                     "minmax_real_cutoff", "nelder_mead", "tune", "tune_law"), "optimise"),
    **dict.fromkeys(("SCHEMES", "Scheme", "SchemeSpace", "Tunable", "dominant_integral_limit", "dominant_mode",
                     "get_scheme", "iff_force_scale"), "registry"),
}


def scheme_names() -> tuple[str, ...]:
    """Names accepted by `get_scheme` and `tune`: the schemes of nanopos_control.schemes with a tuning
    space (a law registered after import included)."""
    from nanopos_control.schemes import tunable_names

    return tunable_names()


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(f"nanopos_control.tuning.{_WHERE[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'nanopos_control.tuning' has no attribute {name!r}")


__all__ = ["TUNABLE_SCHEMES", "scheme_names", *_WHERE]
