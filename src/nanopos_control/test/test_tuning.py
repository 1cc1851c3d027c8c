"""Tuning of the chapter-3 schemes: (3.15) by grid + Nelder–Mead, the registry, (3.48)."""
from __future__ import annotations

import warnings

import pytest

from nanopos_control.tuning import (
    FlatnessObjective,
    get_scheme,
    grid_search,
    minmax_real_cutoff,
    scheme_names,
    tune,
)
from nanopos_plant.models.presets import get_preset

warnings.simplefilter("ignore")


def test_registry_lists_every_chapter_3_scheme() -> None:
    assert {"integral", "ppf", "irc", "iff", "psd", "di", "mrc"} <= set(scheme_names())
    with pytest.raises(ValueError, match="unknown scheme 'pid'"):
        get_scheme("pid")


@pytest.mark.parametrize(
    "name", ["di", "iff", pytest.param("irc", marks=pytest.mark.slow), pytest.param("psd", marks=pytest.mark.slow)]
)
def test_tuned_loop_is_stable_flatter_than_start_within_budget(name: str) -> None:
    preset = get_preset("table_3_1")
    result = tune(name, preset)
    objective = FlatnessObjective(get_scheme(name), preset)
    start = {t.name: t.initial for t in objective.tunables}
    assert result.measures.stable
    assert result.cost <= objective(start)
    # grid (≤ 125 points) + ≤ 400 Nelder–Mead evaluations + start, at ~7 ms each unloaded: < 10 s;
    # wall time is not asserted because the CI machine is shared
    assert result.evaluations <= 125 + 1 + 401
    assert set(result.values) == {t.name for t in objective.tunables}


def test_grid_search_returns_grid_minimum() -> None:
    objective = FlatnessObjective(get_scheme("di"), get_preset("table_3_1"))
    best, cost = grid_search(objective, 4)
    assert cost == min(c for _, c in objective.history)
    assert objective(best) == cost


def test_fixed_fields_are_not_tuned() -> None:
    result = tune("di", "table_3_1", fixed={"filter_cutoff_hz": 2150.0}, method="nelder-mead")
    assert result.params.filter_cutoff_hz == 2150.0
    assert set(result.values) == {"integral_gain"}


def test_unstable_points_are_penalised() -> None:
    objective = FlatnessObjective(get_scheme("di"), get_preset("table_3_1"))
    assert objective({"integral_gain": 1e12, "filter_cutoff_hz": 2000.0}) >= 1e3


def test_minmax_cutoff_moves_poles_left_of_neighbours() -> None:
    cutoff, worst = minmax_real_cutoff("table_3_1")
    assert worst < 0
    lo, _ = minmax_real_cutoff("table_3_1", bounds_hz=(0.8 * cutoff, 0.8 * cutoff * 1.0001))
    assert 0.8 * cutoff <= lo <= 0.8 * cutoff * 1.0001


@pytest.mark.slow
def test_ppf_tuning_stays_within_evaluation_budget() -> None:
    result = tune("ppf", "table_3_1")
    # 3⁴ grid points + ≤ 400 Nelder–Mead evaluations (+1 start): ≈ 3–5 s unloaded at ~7 ms each
    assert result.measures.stable and result.evaluations <= 81 + 1 + 401
