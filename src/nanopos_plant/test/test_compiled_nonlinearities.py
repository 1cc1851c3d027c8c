"""The compiled forms of the stage input non-linearities (nanopos_plant.compiled, role "nonlinearity")
equal their Python `step`: the same d_u and the same state after N samples, from a non-zero state,
and the Python step continues identically from the state the compiled run stored back."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from nanopos_plant.compiled import CompiledForm, no_compiled_form_reason, run_nonlinearity
from nanopos_plant.models.creep import Creep, CreepParams
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
from nanopos_plant.models.preisach import Preisach, fit_to_coleman_hodgdon

FS = 100e3
DT = 1.0 / FS


def voltage(n: int, seed: int, amplitude: float = 60.0) -> np.ndarray:
    """A voltage with reversals of every size: a sinusoid plus a random walk (minor loops, held samples)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    u = amplitude * np.sin(2 * np.pi * k / 97.0) + np.cumsum(rng.normal(scale=2.0, size=n))
    u[rng.random(n) < 0.05] = np.nan  # held samples: repeat the previous voltage (delta = 0 branch)
    for i in range(1, n):
        if np.isnan(u[i]):
            u[i] = u[i - 1]
    u[0] = 0.0 if np.isnan(u[0]) else u[0]
    return np.clip(u, -1.2 * amplitude, 1.2 * amplitude)


def state_of(model: Any) -> np.ndarray:
    """Everything `step` reads of the model, as one vector."""
    if isinstance(model, ColemanHodgdon):
        return np.array(model.kernel_state())
    if isinstance(model, Preisach):
        return np.concatenate([[model._u, model._relay_sum], model.relays])
    assert isinstance(model, Creep)
    return np.array([model._dt, *model._phi, *model._mean, *model._x])


def compare(make: Callable[[], Any], n: int = 3000, dts: tuple[float, ...] = (DT,)) -> None:
    py, co = make(), make()
    for u in voltage(200, 1):  # the same non-zero state in both
        py.step(float(u), DT)
        co.step(float(u), DT)
    np.testing.assert_array_equal(state_of(py), state_of(co))
    for run, dt in enumerate(dts):
        u = voltage(n, 2 + run)
        d_py = np.array([py.step(float(v), dt) for v in u])
        form = co.compiled_form(n)
        assert isinstance(form, CompiledForm) and form.role == "nonlinearity"
        d_co = run_nonlinearity(form, u, dt)
        scale = max(float(np.max(np.abs(d_py))), 1e-300)
        # the same equations in the same order; a sum of weights (Preisach) and libm's exp may round
        # differently in the last bits: 1e-12 of the largest d_u is ~1e4 ulps of margin, far below any signal
        np.testing.assert_allclose(d_co, d_py, rtol=0, atol=1e-12 * scale)
        s_py, s_co = state_of(py), state_of(co)
        np.testing.assert_allclose(s_co, s_py, rtol=1e-12, atol=1e-12 * max(float(np.max(np.abs(s_py))), 1e-300))
        # the Python step continues from the stored state
        for v in voltage(50, 99 + run):
            assert co.step(float(v), dt) == pytest.approx(py.step(float(v), dt), rel=0, abs=1e-12 * scale)


def test_coleman_hodgdon_compiled_equals_python() -> None:
    params = table_2_1_params("5um_5hz")
    compare(lambda: ColemanHodgdon(params))


def test_coleman_hodgdon_compiled_picks_up_new_params() -> None:
    """A parameter change between two compiled runs: the next form carries the new (b/a, a, c, K)."""
    model = ColemanHodgdon(table_2_1_params("5um_5hz"))
    run_nonlinearity(model.compiled_form(100), voltage(100, 3, amplitude=10.0), DT)
    new = table_2_1_params("7.5um_5hz")  # a wider invariant set: the state stays admissible (2.25)
    changed, reference = model.with_params(new), model.with_params(new)
    assert changed.kernel_constants() != model.kernel_constants()
    u = voltage(500, 4)
    d_co = run_nonlinearity(changed.compiled_form(500), u, DT)
    d_py = np.array([reference.step(float(v), DT) for v in u])
    np.testing.assert_allclose(d_co, d_py, rtol=0, atol=1e-12 * np.max(np.abs(d_py)))  # as in compare()
    np.testing.assert_allclose(changed.kernel_state(), reference.kernel_state(), rtol=1e-12, atol=1e-18)


def test_preisach_compiled_equals_python() -> None:
    params = fit_to_coleman_hodgdon(table_2_1_params("5um_5hz"), 60.0, levels=25, cycles=4, samples=200)
    compare(lambda: Preisach(params))


def test_preisach_compiled_switches_relays() -> None:
    """The run must move relays both ways, or the comparison above would not test the switching."""
    params = fit_to_coleman_hodgdon(table_2_1_params("5um_5hz"), 60.0, levels=25, cycles=4, samples=200)
    model = Preisach(params)
    before = model.relays
    u = voltage(3000, 5)
    run_nonlinearity(model.compiled_form(3000), u, DT)
    after_up = model.relays
    assert np.any(before != after_up)
    run_nonlinearity(model.compiled_form(10), np.array([-70.0, 70.0, -70.0]), DT)
    assert np.all(model.relays[model._down >= -70.0] == -1.0)  # a large reversal wipes every cell above it
    assert model.relays.tolist() != after_up.tolist()


def test_creep_compiled_equals_python() -> None:
    params = CreepParams.from_fractions((0.02, 0.05, 0.01), (0.01, 0.5, 3.0))
    # two compiled runs at different sample periods: the dt-cached coefficients are recomputed and stored
    compare(lambda: Creep(params), dts=(DT, 2.5 * DT))


def test_creep_compiled_from_fresh_model() -> None:
    """A model that never stepped (no cached coefficients) computes them in the compiled step."""
    params = CreepParams.from_fractions((0.03,), (0.2,))
    py, co = Creep(params), Creep(params)
    u = voltage(400, 6)
    d_py = np.array([py.step(float(v), DT) for v in u])
    d_co = run_nonlinearity(co.compiled_form(400), u, DT)
    np.testing.assert_allclose(d_co, d_py, rtol=0, atol=1e-12 * np.max(np.abs(d_py)))  # as in compare()
    assert co._dt == DT


@pytest.mark.parametrize("make", [
    lambda: ColemanHodgdon(table_2_1_params("5um_5hz")),
    lambda: Creep(CreepParams.from_fractions((0.02,), (0.1,))),
])
def test_nonlinearities_offer_a_form(make: Callable[[], Any]) -> None:
    assert no_compiled_form_reason(make()) is None
