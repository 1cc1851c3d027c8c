"""Coleman–Hodgdon hysteresis, thesis §2.2.1, §2.6, §2.8–2.9 and appendix C.2.1.

The model (2.1) maps the actuator voltage u (V) to the displacement η (m):

    η̇ = β u̇ − α η |u̇| + γ |u̇| u,                                   (2.1)

equivalently η = c u + η_h with η̇_h = −b u̇ − a η_h |u̇|            (2.2)–(2.3)
and a = α, b = (γ − αβ)/α, c = γ/α                                    (2.4).

Units (SI): α in 1/V, β in m/V, γ in m/V². Table 2.1 prints β in µm/V and γ in µm/V²;
`ColemanHodgdonParams.from_thesis_units` converts.

The model is rate-independent: over one sample the output depends only on the voltage path,
not on its timing. With the voltage moving monotonically from u_k to u_{k+1} within a sample
(true for the held DAC value after the reconstruction filter, and for any monotone
interpolation), the branch solutions (2.23)–(2.24) give η_h at the end of the sample exactly,
so `ColemanHodgdon.step` is an exact ODE step that costs one exponential.

The stage sees hysteresis as an input disturbance d_u (V) added to u_a, (2.34)–(2.36):
w = K (u + d_u) with K the linear gain (m/V) of the modal model the disturbance enters, so
d_u = (c/K − 1) u + η_h / K. Set `linear_gain` to the DC gain of that modal model
(`params.with_linear_gain(K)`), so that the static displacement equals η.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from nanopos_plant.compiled import NONLINEARITY_SIGNATURE, CompiledForm

UM = 1e-6  # m per µm


@dataclass(frozen=True)
class ColemanHodgdonParams:
    """Parameters of the Coleman–Hodgdon model (2.1), SI units."""

    alpha: float  # α, 1/V (2.1)
    beta: float  # β, m/V (2.1)
    gamma: float  # γ, m/V² (2.1)
    linear_gain: float | None = None  # K, m/V, of the linear model d_u enters (2.34); None → β
    u0: float = 0.0  # u(0), V
    eta0: float = 0.0  # η(0), m (2.1)

    def validated(self) -> ColemanHodgdonParams:
        """Check the thermodynamic conditions of §2.2.1; raise ValueError naming the field."""
        for name in ("alpha", "beta", "gamma", "u0", "eta0"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value} (2.1)")
        if not self.alpha > 0:
            raise ValueError(f"alpha must be > 0 (§2.2.1, (2.1)), got {self.alpha}")
        if not self.beta > 0:
            raise ValueError(f"beta must be > 0 (§2.2.1, (2.1)), got {self.beta}")
        ratio = self.gamma / self.alpha
        if not ratio > self.beta:
            raise ValueError(
                f"gamma = {self.gamma} breaks gamma/alpha > beta (§2.2.1): gamma/alpha = {ratio:.6g} "
                f"<= beta = {self.beta:.6g}; then b = (gamma - alpha*beta)/alpha <= 0 in (2.4)"
            )
        if not ratio <= 2.0 * self.beta:
            raise ValueError(
                f"gamma = {self.gamma} breaks gamma/alpha <= 2*beta (§2.2.1): gamma/alpha = {ratio:.6g} "
                f"> 2*beta = {2.0 * self.beta:.6g}; the output would move against the input"
            )
        if self.linear_gain is not None and not (math.isfinite(self.linear_gain) and self.linear_gain > 0):
            raise ValueError(f"linear_gain must be > 0 m/V (2.34), got {self.linear_gain}")
        bound = self.b / self.a
        eta_h0 = self.eta0 - self.c * self.u0
        if abs(eta_h0) > bound:
            raise ValueError(
                f"eta0 = {self.eta0} puts eta_h(0) = eta0 - c*u0 = {eta_h0:.6g} m outside the "
                f"invariant set |eta_h| <= b/a = {bound:.6g} m (2.25)–(2.26)"
            )
        return self

    # -- parameters of the reformulation (2.4) ------------------------------------------
    @property
    def a(self) -> float:
        """a = α, 1/V (2.4)."""
        return self.alpha

    @property
    def b(self) -> float:
        """b = (γ − αβ)/α, m/V (2.4)."""
        return (self.gamma - self.alpha * self.beta) / self.alpha

    @property
    def c(self) -> float:
        """c = γ/α, m/V (2.4)."""
        return self.gamma / self.alpha

    @property
    def gain(self) -> float:
        """K (m/V) used to express η as an input disturbance (2.34); β when not set (§2.9)."""
        return self.beta if self.linear_gain is None else self.linear_gain

    def with_linear_gain(self, linear_gain: float) -> ColemanHodgdonParams:
        """The same hysteresis expressed against a stage whose linear gain is `linear_gain` (m/V)."""
        return replace(self, linear_gain=linear_gain).validated()

    def on_stage(self, dc_gain: float) -> ColemanHodgdonParams:
        """This loop moved to a stage of linear gain `dc_gain` (m/V): β and γ scale by dc_gain/K,
        α stays (it acts on the voltage), so the loop keeps its shape against the voltage and its
        mean slope becomes the stage's own gain — d_u (2.36) then has the relative size it had on
        the stage it was identified on (2.1), (2.34). Use this to put a Table 2.1 row on another stage."""
        if not (math.isfinite(dc_gain) and dc_gain > 0):
            raise ValueError(f"dc_gain must be > 0 m/V (2.34), got {dc_gain!r}")
        scale = dc_gain / self.gain
        return replace(self, beta=self.beta * scale, gamma=self.gamma * scale, linear_gain=dc_gain).validated()

    @classmethod
    def from_thesis_units(
        cls, alpha: float, beta_um_per_v: float, gamma_um_per_v2: float, gain_um_per_v: float | None = None
    ) -> ColemanHodgdonParams:
        """Parameters as printed in Table 2.1 (µm based) converted to SI."""
        return cls(
            alpha=alpha,
            beta=beta_um_per_v * UM,
            gamma=gamma_um_per_v2 * UM,
            linear_gain=None if gain_um_per_v is None else gain_um_per_v * UM,
        ).validated()


# Table 2.1: identified parameters for the stationary response (α, β µm/V, γ µm/V², K µm/V).
_TABLE_2_1: dict[str, tuple[float, float, float, float]] = {
    "2.5um_5hz": (3.26e-2, 1.36e-1, 5.96e-3, 0.141),
    "5um_2.5hz": (1.91e-2, 1.49e-1, 4.05e-3, 0.156),
    "5um_5hz": (2.10e-2, 1.47e-1, 4.29e-3, 0.155),
    "7.5um_5hz": (1.59e-2, 1.55e-1, 3.55e-3, 0.165),
    "filtered_prbs": (3.32e-2, 1.36e-1, 6.15e-3, 0.154),
}


def table_2_1_names() -> tuple[str, ...]:
    """Names of the Table 2.1 parameter sets (reference signal they were identified for)."""
    return tuple(_TABLE_2_1)


def table_2_1_params(name: str) -> ColemanHodgdonParams:
    """Table 2.1 parameter set `name` in SI; linear_gain is the K of the same row (2.7)."""
    if name not in _TABLE_2_1:
        raise ValueError(f"unknown Table 2.1 set {name!r}; known: {', '.join(_TABLE_2_1)}")
    return ColemanHodgdonParams.from_thesis_units(*_TABLE_2_1[name])


def table_2_1_thesis_gain(name: str) -> float:
    """K (m/V) printed in Table 2.1 for set `name` (the linear approximation (2.7))."""
    return table_2_1_params(name).gain


# -- closed-form solutions ------------------------------------------------------------------
def eta_h_after(params: ColemanHodgdonParams, eta_h: float, delta_u: float) -> float:
    """η_h after the input moves monotonically by delta_u (V) from a state η_h (m), (2.23)–(2.24).

    Increasing input: η_h → −b/a + (η_h + b/a) e^{−a Δu}; decreasing: η_h → b/a + (η_h − b/a) e^{a Δu}.
    """
    bound = params.b / params.a
    if delta_u >= 0.0:
        return -bound + (eta_h + bound) * math.exp(-params.a * delta_u)  # (2.23)
    return bound + (eta_h - bound) * math.exp(params.a * delta_u)  # (2.24)


def branch_increasing(
    params: ColemanHodgdonParams, u: ArrayLike, u0: float, eta0: float
) -> NDArray[np.float64]:
    """η⁺(u) of (2.18) through (u0, η0), for u ≥ u0."""
    alpha, beta, gamma = params.alpha, params.beta, params.gamma
    c1 = math.exp(alpha * u0) * (eta0 - (alpha * beta - gamma) / alpha**2 - gamma / alpha * u0)
    uu = np.asarray(u, dtype=float)
    return gamma / alpha * uu + (alpha * beta - gamma) / alpha**2 + c1 * np.exp(-alpha * uu)  # (2.18)


def branch_decreasing(
    params: ColemanHodgdonParams, u: ArrayLike, u0: float, eta0: float
) -> NDArray[np.float64]:
    """η⁻(u) of (2.19) through (u0, η0), for u ≤ u0."""
    alpha, beta, gamma = params.alpha, params.beta, params.gamma
    c2 = math.exp(-alpha * u0) * (eta0 - (gamma - alpha * beta) / alpha**2 - gamma / alpha * u0)
    uu = np.asarray(u, dtype=float)
    return gamma / alpha * uu + (gamma - alpha * beta) / alpha**2 + c2 * np.exp(alpha * uu)  # (2.19)


@dataclass(frozen=True)
class StationaryLoop:
    """The stationary loop for u cycling between u_min and u_max (§2.8)."""

    params: ColemanHodgdonParams
    u_min: float
    u_max: float

    @property
    def c3(self) -> float:
        """C₃ = b (e^{a u_m} − e^{a u_M}) csch a(u_M − u_m) (§2.8)."""
        a, b = self.params.a, self.params.b
        span = self.u_max - self.u_min
        return b * (math.exp(a * self.u_min) - math.exp(a * self.u_max)) / math.sinh(a * span)

    @property
    def c4(self) -> float:
        """C₄ = b (e^{−a u_m} − e^{−a u_M}) csch a(u_M − u_m) (§2.8)."""
        a, b = self.params.a, self.params.b
        return b * (math.exp(-a * self.u_min) - math.exp(-a * self.u_max)) / math.sinh(
            a * (self.u_max - self.u_min)
        )

    def eta_h_increasing(self, u: ArrayLike) -> NDArray[np.float64]:
        """η_h⁺(u) = (−b − C₃ e^{−a u})/a (2.23)."""
        a, b = self.params.a, self.params.b
        return (-b - self.c3 * np.exp(-a * np.asarray(u, dtype=float))) / a

    def eta_h_decreasing(self, u: ArrayLike) -> NDArray[np.float64]:
        """η_h⁻(u) = (b − C₄ e^{a u})/a (2.24)."""
        a, b = self.params.a, self.params.b
        return (b - self.c4 * np.exp(a * np.asarray(u, dtype=float))) / a

    def eta_increasing(self, u: ArrayLike) -> NDArray[np.float64]:
        """η on the increasing branch, c u + η_h⁺ (2.20)."""
        return self.params.c * np.asarray(u, dtype=float) + self.eta_h_increasing(u)

    def eta_decreasing(self, u: ArrayLike) -> NDArray[np.float64]:
        """η on the decreasing branch, c u + η_h⁻ (2.20)."""
        return self.params.c * np.asarray(u, dtype=float) + self.eta_h_decreasing(u)


def loop_work(params: ColemanHodgdonParams, u_min: float, u_max: float) -> float:
    """Work dissipated per traversal of the stationary loop, W = −∮ η du (2.32), in m·V."""
    a, b = params.a, params.b
    span = u_max - u_min
    return 2.0 * b / a**2 * (a * span - 2.0 * math.tanh(a * span / 2.0))  # (2.32)


def effective_gain(params: ColemanHodgdonParams, u_min: float, u_max: float) -> float:
    """Linearised sensitivity K (m/V) of the stationary loop between u_min and u_max (2.33)."""
    loop = StationaryLoop(params, u_min, u_max)
    w_max = float(loop.eta_increasing(u_max))
    w_min = float(loop.eta_increasing(u_min))
    return (w_max - w_min) / (u_max - u_min)  # (2.33)


# -- time-domain forms for checking ---------------------------------------------------------
def rhs_original(params: ColemanHodgdonParams, eta: float, u: float, udot: float) -> float:
    """η̇ of (2.1)."""
    return params.beta * udot - params.alpha * eta * abs(udot) + params.gamma * abs(udot) * u


def rhs_reformulated(params: ColemanHodgdonParams, eta_h: float, udot: float) -> float:
    """η̇_h of (2.3)."""
    return -params.b * udot - params.a * eta_h * abs(udot)


def integrate_time_domain(
    params: ColemanHodgdonParams,
    t_eval: ArrayLike,
    u: Callable[[float], float],
    udot: Callable[[float], float],
    form: str = "original",
    rtol: float = 1e-10,
    atol: float = 1e-16,
) -> NDArray[np.float64]:
    """η(t) at t_eval by integrating (2.1) (form="original") or (2.2)–(2.3) ("reformulated")
    in time with an adaptive Runge–Kutta scheme (scipy's RK45); u, udot are callables of t."""
    t = np.asarray(t_eval, dtype=float)
    eta_h0 = params.eta0 - params.c * params.u0
    if form == "original":
        sol = solve_ivp(
            lambda tt, y: [rhs_original(params, y[0], u(tt), udot(tt))],
            (t[0], t[-1]), [params.eta0], t_eval=t, rtol=rtol, atol=atol, method="RK45",
        )
        return np.asarray(sol.y[0], dtype=float)
    if form == "reformulated":
        sol = solve_ivp(
            lambda tt, y: [rhs_reformulated(params, y[0], udot(tt))],
            (t[0], t[-1]), [eta_h0], t_eval=t, rtol=rtol, atol=atol, method="RK45",
        )
        return params.c * np.array([u(tt) for tt in t]) + np.asarray(sol.y[0], dtype=float)  # (2.2)
    raise ValueError(f"form must be 'original' (2.1) or 'reformulated' (2.2)-(2.3), got {form!r}")


def simulate(params: ColemanHodgdonParams, u: ArrayLike) -> NDArray[np.float64]:
    """η (m) for the sampled voltage sequence u (V), u moving monotonically between samples."""
    model = ColemanHodgdon(params)
    uu = np.asarray(u, dtype=float)
    out = np.empty_like(uu)
    for k, value in enumerate(uu):
        model.step(float(value), 0.0)
        out[k] = model.eta
    return out


# data of `coleman_hodgdon_step`: [b/a, a, c, K, u, η_h]
_CH_BOUND, _CH_DECAY, _CH_C, _CH_GAIN, _CH_U, _CH_ETA_H = range(6)


@njit(NONLINEARITY_SIGNATURE, cache=True)
def coleman_hodgdon_step(data: NDArray[np.float64], index: NDArray[np.int64], u_a: float, dt: float) -> float:
    """`ColemanHodgdon.step` on data = [b/a, a, c, K, u, η_h]: (2.23)–(2.24) then d_u of (2.36)."""
    delta = u_a - data[_CH_U]
    bound = data[_CH_BOUND]
    if delta > 0.0:
        data[_CH_ETA_H] = -bound + (data[_CH_ETA_H] + bound) * math.exp(-data[_CH_DECAY] * delta)  # (2.23)
    elif delta < 0.0:
        data[_CH_ETA_H] = bound + (data[_CH_ETA_H] - bound) * math.exp(data[_CH_DECAY] * delta)  # (2.24)
    data[_CH_U] = u_a
    gain = data[_CH_GAIN]
    return (data[_CH_C] / gain - 1.0) * u_a + data[_CH_ETA_H] / gain  # (2.36)


class ColemanHodgdon:
    """The Coleman–Hodgdon model as an input non-linearity of the stage (2.34)–(2.36).

    `step(u_a, dt)` moves the voltage from its previous value to u_a, updates η_h exactly with
    (2.23)–(2.24) and returns d_u (V) for the interval; dt is accepted for the common
    interface of input non-linearities and unused because the model is rate-independent.
    """

    def __init__(self, params: ColemanHodgdonParams) -> None:
        self.params = params.validated()
        self.reset()

    def reset(self) -> None:
        """Back to u(0) = u0, η(0) = η0."""
        self._u = self.params.u0
        self._eta_h = self.params.eta0 - self.params.c * self.params.u0  # (2.2)
        self._bound = self.params.b / self.params.a
        self._decay = self.params.a
        self._c = self.params.c
        self._gain = self.params.gain

    def with_params(self, params: ColemanHodgdonParams) -> ColemanHodgdon:
        """A new model with `params`, starting from this model's current (u, η)."""
        model = ColemanHodgdon(replace(params, u0=self._u, eta0=self.eta))
        return model

    def step(self, u_a: float, dt: float) -> float:
        """Advance to the voltage u_a (V) and return the input disturbance d_u (V) of (2.36)."""
        delta = u_a - self._u
        if delta > 0.0:
            bound = self._bound
            self._eta_h = -bound + (self._eta_h + bound) * math.exp(-self._decay * delta)  # (2.23)
        elif delta < 0.0:
            self._eta_h = self._bound + (self._eta_h - self._bound) * math.exp(self._decay * delta)  # (2.24)
        self._u = u_a
        return (self._c / self._gain - 1.0) * u_a + self._eta_h / self._gain  # (2.36)

    # -- the compiled form (nanopos_plant.compiled) ----------------------------------------------
    def compiled_form(self, samples: int) -> CompiledForm:
        """`step` as a compiled non-linearity: `coleman_hodgdon_step` on [b/a, a, c, K, u, η_h];
        `store()` hands (u, η_h) back. Parameters are read from the model at each call."""
        data = np.array([self._bound, self._decay, self._c, self._gain, self._u, self._eta_h], dtype=np.float64)

        def store() -> None:
            self.set_kernel_state(data[_CH_U], data[_CH_ETA_H])

        return CompiledForm(coleman_hodgdon_step, data, np.zeros(1, dtype=np.int64), store, role="nonlinearity")

    # -- the inlined form (nanopos_plant.fast_loop steps the same equations) -----------------
    def kernel_constants(self) -> tuple[float, float, float, float]:
        """(b/a, a, c, K) as `step` uses them: bound of (2.23)–(2.24), decay a, c of (2.4), gain of (2.36)."""
        return self._bound, self._decay, self._c, self._gain

    def kernel_state(self) -> tuple[float, float]:
        """(u, η_h): the previous input voltage (V) and the hysteretic state (m) (2.2)."""
        return self._u, self._eta_h

    def set_kernel_state(self, u: float, eta_h: float) -> None:
        """Take (u, η_h) back from a compiled loop that stepped this model."""
        self._u = float(u)
        self._eta_h = float(eta_h)

    @property
    def u(self) -> float:
        """Current input voltage, V."""
        return self._u

    @property
    def eta_h(self) -> float:
        """Hysteretic part η_h, m (2.2)."""
        return self._eta_h

    @property
    def eta(self) -> float:
        """Output η = c u + η_h, m (2.2)."""
        return self._c * self._u + self._eta_h

    @property
    def disturbance(self) -> float:
        """d_u (V) at the current state (2.36)."""
        return (self._c / self._gain - 1.0) * self._u + self._eta_h / self._gain
