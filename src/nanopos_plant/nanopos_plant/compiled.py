"""The compiled-form contract: how a law, an input non-linearity or an estimator says it can run
inside a compiled (numba) loop, and the per-sample drivers that run one form on its own.

An object that has a compiled form provides `compiled_form(samples)`; nothing else is inspected.
`samples` is the number of samples the compiled run will take (a form that records a per-sample
trace sizes its buffer with it). It returns a `CompiledForm` (or None while it cannot run
compiled, e.g. in a state only its Python code handles):

- `step`: a numba function compiled with exactly one signature, the one of its role:
  LAW_SIGNATURE          u = step(data, index, w)          control law; w = LAW_INPUTS at sample k
  NONLINEARITY_SIGNATURE d_u = step(data, index, u_a, dt)  stage input non-linearity (2.1)
  ESTIMATOR_SIGNATURE    code = step(data, index, w)       recursive estimator; w = its inputs
- `data` (float64) and `index` (int64): contiguous arrays holding everything the step reads and
  writes (parameters, state, scratch). The step changes them in place; a law keeps no state
  anywhere else while it runs compiled.
- `store()`: writes the state held in `data`/`index` back into the Python object after the
  compiled samples ran (None when `data`/`index` are the object's own storage).

`compiled_form(samples)` is called before every compiled frame and `store()` after it, so a
parameter change between frames is picked up (a law may cache the parameter part of `data` and
refresh only the state). The Python `step` stays the reference: a test runs both from
the same state and compares outputs and states.

The steps are called through numba's first-class function type, one indirect call per law per
sample: the loop kernel gets each step's addresses as integers (`function_addresses`, looked up
once per step) and rebuilds the function value inside (`law_function`), so one kernel serves every
combination of laws and stays in numba's on-disk cache. (Handing numba the dispatchers themselves
costs ~0.4 ms per kernel call in their conversion, and typed lists of them compile for seconds in
every new process.)
"""
from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.core.errors import NumbaExperimentalFeatureWarning
from numba.experimental import function_type as numba_function_type
from numba.extending import intrinsic
from numpy.typing import NDArray

from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, ReferenceSample, StageSample

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# the first-class function type is "experimental" in numba 0.68; it is what keeps one cached kernel
warnings.filterwarnings("ignore", category=NumbaExperimentalFeatureWarning)

# w of a law's step: the reference sample, then the stage sample's channels
LAW_INPUTS = ("r", "rdot", "rddot", *MEASUREMENT_CHANNELS)
W_R, W_RDOT, W_RDDOT = 0, 1, 2
_W_CHANNEL = {name: 3 + i for i, name in enumerate(MEASUREMENT_CHANNELS)}

_F = types.float64[::1]
_I = types.int64[::1]
LAW_SIGNATURE = types.float64(_F, _I, _F)
NONLINEARITY_SIGNATURE = types.float64(_F, _I, types.float64, types.float64)
ESTIMATOR_SIGNATURE = types.int64(_F, _I, _F)
LAW_FUNCTION = types.FunctionType(LAW_SIGNATURE)
NONLINEARITY_FUNCTION = types.FunctionType(NONLINEARITY_SIGNATURE)
ESTIMATOR_FUNCTION = types.FunctionType(ESTIMATOR_SIGNATURE)
_ROLES = {"law": LAW_SIGNATURE, "nonlinearity": NONLINEARITY_SIGNATURE, "estimator": ESTIMATOR_SIGNATURE}


_ADDRESSES: dict[tuple[int, str], tuple[int, int]] = {}


def function_addresses(step: Any, role: str = "law") -> tuple[int, int]:
    """(C wrapper, numba entry) addresses of a compiled step with its role's signature, for
    `law_function`/`nonlinearity_function` inside a kernel (kept per step; the dispatcher must stay
    alive, as module-level functions do)."""
    key = (id(step), role)
    found = _ADDRESSES.get(key)
    if found is None:
        signature = _ROLES[role]
        found = _ADDRESSES[key] = (int(numba_function_type._get_wrapper_address(step, signature)),
                                        int(numba_function_type._get_jit_address(step, signature)))
        _KEEP.append(step)
    return found


_KEEP: list[Any] = []  # the steps whose addresses were handed out


def _function_from_addresses(function_type: Any) -> Any:
    def make(typingctx: Any, c_address: Any, jit_address: Any) -> Any:
        signature = function_type(types.int64, types.int64)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            value = cgutils.create_struct_proxy(function_type)(context, builder)
            void_ptr = context.get_value_type(types.voidptr)
            value.c_addr = builder.inttoptr(args[0], void_ptr)
            value.py_addr = cgutils.get_null_value(void_ptr)  # never boxed back to Python
            value.jit_addr = builder.inttoptr(args[1], void_ptr)
            return value._getvalue()

        return signature, codegen

    return make


law_function = intrinsic(_function_from_addresses(types.FunctionType(types.float64(
    types.float64[::1], types.int64[::1], types.float64[::1]))))
law_function.__doc__ = "Inside a kernel: the law step whose `function_addresses` are (c, jit)."
nonlinearity_function = intrinsic(_function_from_addresses(types.FunctionType(types.float64(
    types.float64[::1], types.int64[::1], types.float64, types.float64))))
nonlinearity_function.__doc__ = "Inside a kernel: the non-linearity step whose `function_addresses` are (c, jit)."


def w_index(name: str) -> int:
    """Index in w (LAW_INPUTS) of a measurement channel or of r, rdot, rddot."""
    if name in _W_CHANNEL:
        return _W_CHANNEL[name]
    if name in LAW_INPUTS:
        return LAW_INPUTS.index(name)
    raise ValueError(f"unknown law input {name!r}; known: {', '.join(LAW_INPUTS)}")


def law_inputs(reference: ReferenceSample, measurement: StageSample, out: FloatArray | None = None) -> FloatArray:
    """w = LAW_INPUTS of one sample (the vector a compiled law step reads)."""
    w = np.empty(len(LAW_INPUTS)) if out is None else out
    w[0], w[1], w[2] = reference.position, reference.velocity, reference.acceleration
    w[3], w[4], w[5] = measurement.displacement, measurement.force_voltage, measurement.charge
    w[6], w[7], w[8] = measurement.shunt_voltage, measurement.applied_voltage, measurement.true_displacement
    return w


@dataclass
class CompiledForm:
    """A step function and the arrays it runs on (see the module docstring)."""

    step: Any  # numba dispatcher with exactly one signature, that of `role`
    data: FloatArray
    index: IntArray
    store: Callable[[], None] | None = None
    role: str = "law"

    def __post_init__(self) -> None:
        signature = _ROLES.get(self.role)
        if signature is None:
            raise ValueError(f"role must be one of {sorted(_ROLES)}, got {self.role!r}")
        sigs = getattr(self.step, "signatures", None)
        if sigs is None or len(sigs) != 1 or tuple(sigs[0]) != tuple(signature.args):
            raise ValueError(f"a {self.role} step must be an njit function compiled with exactly "
                             f"{signature}, got {sigs!r}")
        if len(self.index) == 0:  # numba needs a real buffer
            self.index = np.zeros(1, dtype=np.int64)
        for name, dtype in (("data", np.float64), ("index", np.int64)):
            arr = getattr(self, name)
            if not (isinstance(arr, np.ndarray) and arr.dtype == dtype and arr.ndim == 1 and arr.flags.c_contiguous):
                raise ValueError(f"CompiledForm.{name} must be a contiguous 1-d {np.dtype(dtype).name} array")
        if len(self.data) == 0:
            self.data = np.zeros(1)

    def finish(self) -> None:
        """Hand the state back to the Python object (after compiled samples ran)."""
        if self.store is not None:
            self.store()


def compiled_form(obj: Any, samples: int) -> CompiledForm | None:
    """obj.compiled_form(samples) when obj offers one, else None."""
    get = getattr(obj, "compiled_form", None)
    if not callable(get):
        return None
    form = get(int(samples))
    if form is not None and not isinstance(form, CompiledForm):
        raise TypeError(f"{type(obj).__name__}.compiled_form() must return a CompiledForm or None, got {form!r}")
    return form


def no_compiled_form_reason(obj: Any, samples: int = 1) -> str | None:
    """Why obj runs on the Python path (None when it has a compiled form now)."""
    if not callable(getattr(obj, "compiled_form", None)):
        return f"{type(obj).__name__} has no compiled_form()"
    if compiled_form(obj, samples) is None:
        return f"{type(obj).__name__}.compiled_form() gives none in its present state"
    return None


# ------------------------------------------------------------------------------------------
# per-sample drivers: one form over many samples (tests and batch use)
# ------------------------------------------------------------------------------------------
# explicit signatures with the function types: the step is called by address, so the drivers compile
# once and stay cached (a dispatcher argument would recompile the whole step chain in every process)
@njit(types.void(LAW_FUNCTION, _F, _I, types.float64[:, ::1], _F), cache=True)
def _run_law(step: Any, data: FloatArray, index: IntArray, w: FloatArray, out: FloatArray) -> None:
    row = np.empty(w.shape[1])
    for k in range(w.shape[0]):
        for j in range(w.shape[1]):
            row[j] = w[k, j]
        out[k] = step(data, index, row)


@njit(types.void(NONLINEARITY_FUNCTION, _F, _I, _F, types.float64, _F), cache=True)
def _run_nonlinearity(step: Any, data: FloatArray, index: IntArray, u_a: FloatArray, dt: float,
                      out: FloatArray) -> None:
    for k in range(u_a.shape[0]):
        out[k] = step(data, index, u_a[k], dt)


@njit(types.void(ESTIMATOR_FUNCTION, _F, _I, types.float64[:, ::1], _I), cache=True)
def _run_estimator(step: Any, data: FloatArray, index: IntArray, w: FloatArray, out: IntArray) -> None:
    row = np.empty(w.shape[1])
    for k in range(w.shape[0]):
        for j in range(w.shape[1]):
            row[j] = w[k, j]
        out[k] = step(data, index, row)


def run_law(form: CompiledForm, w: FloatArray) -> FloatArray:
    """u_k of a law form for each row of w[N, len(LAW_INPUTS)], then `form.finish()`."""
    w = np.ascontiguousarray(w, dtype=float)
    out = np.empty(w.shape[0])
    _run_law(form.step, form.data, form.index, w, out)
    form.finish()
    return out


def run_nonlinearity(form: CompiledForm, u_a: FloatArray, dt: float) -> FloatArray:
    """d_u of a non-linearity form for each u_a[k], then `form.finish()`."""
    u = np.ascontiguousarray(u_a, dtype=float)
    out = np.empty(u.shape[0])
    _run_nonlinearity(form.step, form.data, form.index, u, float(dt), out)
    form.finish()
    return out


def run_estimator(form: CompiledForm, w: FloatArray) -> IntArray:
    """Status code of an estimator form for each row of w[N, n_inputs], then `form.finish()`."""
    w = np.ascontiguousarray(w, dtype=float)
    out = np.empty(w.shape[0], dtype=np.int64)
    _run_estimator(form.step, form.data, form.index, w, out)
    form.finish()
    return out


# ------------------------------------------------------------------------------------------
# the dense LTI step every linear law (and any law with an LTI part) uses
# ------------------------------------------------------------------------------------------
def lti_data(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray, x: FloatArray) -> FloatArray:
    """data of `lti_step`: [A (n×n), B (n×m), C (n), D (m), x (n), scratch (n)] row-major."""
    n = int(a.shape[0])
    m = int(np.asarray(b).reshape(n, -1).shape[1]) if n else int(np.asarray(d).size)
    return np.concatenate([np.asarray(a, float).ravel(), np.asarray(b, float).reshape(n * m),
                           np.asarray(c, float).reshape(n), np.asarray(d, float).reshape(m),
                           np.asarray(x, float).reshape(n), np.zeros(n)]).astype(np.float64)


def lti_index(n: int, input_columns: list[int]) -> IntArray:
    """index of `lti_step`: [n, m, columns of w the m inputs read]."""
    return np.array([n, len(input_columns), *input_columns], dtype=np.int64)


def lti_state_slice(n: int, m: int, offset: int = 0) -> slice:
    """Where x lies in `lti_data`'s layout starting at data[offset]."""
    start = offset + n * n + n * m + n + m
    return slice(start, start + n)


@njit(cache=True, inline="always")
def lti_output_update(data: FloatArray, base: int, index: IntArray, ibase: int, w: FloatArray) -> float:
    """u = C x + D v; x <- A x + B v with v = w[columns]: the `lti_data` layout at data[base:] and
    the `lti_index` layout at index[ibase:] (a law with an LTI part embeds both in its own arrays)."""
    n = index[ibase]
    m = index[ibase + 1]
    cols = ibase + 2
    pa = base
    pb = pa + n * n
    pc = pb + n * m
    pd = pc + n
    px = pd + m
    ps = px + n
    u = 0.0
    for q in range(n):
        u += data[pc + q] * data[px + q]
    for j in range(m):
        u += data[pd + j] * w[index[cols + j]]
    for p in range(n):
        acc = 0.0
        for q in range(n):
            acc += data[pa + p * n + q] * data[px + q]
        for j in range(m):
            acc += data[pb + p * m + j] * w[index[cols + j]]
        data[ps + p] = acc
    for p in range(n):
        data[px + p] = data[ps + p]
    return u


@njit(LAW_SIGNATURE, cache=True)
def lti_step(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """x_{k+1} = A x_k + B v_k, u_k = C x_k + D v_k with v_k = w[index[2:2+m]] (`lti_data`, `lti_index`)."""
    return lti_output_update(data, 0, index, 0, w)


@njit(LAW_SIGNATURE, cache=True)
def zero_law_step(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """u = 0: fills an empty law slot of a compiled loop (numba needs a typed tuple)."""
    return 0.0


@njit(NONLINEARITY_SIGNATURE, cache=True)
def zero_nonlinearity_step(data: FloatArray, index: IntArray, u_a: float, dt: float) -> float:
    """d_u = 0: fills an empty non-linearity slot."""
    return 0.0
