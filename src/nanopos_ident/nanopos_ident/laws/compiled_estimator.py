"""What the compiled forms of the recursive estimators share (nanopos_plant.compiled, role "estimator").

Every estimator form (RLS, integral adaptive law, continuous and hybrid EKF) has the layout

    data  = [law state (the estimator's `state`) | previous inputs (n_inputs) | parameters ...]
    index = [has_prev, linear hold, last code, last flagged code, codes seen,
             projected samples, rejected samples, frozen-covariance samples, law-specific ...]

`code = step(data, index, w)` with w = the inputs `update` takes ([φ₀, φ₁, φ₂, z] or [ũ, ỹ]) does
what `RecursiveEstimator._update` does: the law's kernel from the previous sample's inputs to w
(code 0 on the first sample after a reset or `restart_inputs`, which only stores its inputs), the
inputs kept, and the status counters of `_record` advanced with the code. `store()` writes the
state, the previous inputs, `has_prev` and the counters back, so `status`, `last_status`,
`theta`, `covariance` and the next Python `update` continue exactly.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.projection import CODE_COVARIANCE_FROZEN, CODE_LOWER, CODE_NONFINITE, CODE_UPPER
from nanopos_ident.laws.regressor import EstimatorBookkeeping
from nanopos_plant.compiled import CompiledForm

I_HAS_PREV, I_LINEAR, I_LAST_CODE, I_LAST_FLAG, I_CODES_SEEN, I_N_PROJ, I_N_REJ, I_N_FROZEN = range(8)
I_EXTRA = 8  # first law-specific entry of index (e.g. the hybrid EKF's sub-steps)
_PROJECTED = 7 * CODE_LOWER | 7 * CODE_UPPER  # as status_from_codes counts a projected sample


@numba.njit(cache=True, inline="always")
def end_sample(data: NDArray[np.float64], prev: int, n_inputs: int, index: NDArray[np.int64],
               w: NDArray[np.float64], code: int) -> None:
    """After the law's kernel: keep w as the previous inputs (at data[prev:]) and count `code` as
    `RecursiveEstimator._record` does for one sample."""
    for j in range(n_inputs):
        data[prev + j] = w[j]
    index[I_HAS_PREV] = 1
    index[I_CODES_SEEN] += 1
    index[I_LAST_CODE] = code
    if code & CODE_NONFINITE:
        index[I_N_REJ] += 1
    if code & _PROJECTED:
        index[I_N_PROJ] += 1
    if code & CODE_COVARIANCE_FROZEN:
        index[I_N_FROZEN] += 1
    if code & ~CODE_COVARIANCE_FROZEN:
        index[I_LAST_FLAG] = code


def estimator_form(est: Any, step: Any, parameters: Sequence[ArrayLike], extra_index: Sequence[int] = ()
                   ) -> CompiledForm:
    """The CompiledForm of a RecursiveEstimator `est`: data = [state | prev | parameters...] (the
    offsets the law's step uses are fixed by the law's state size and n_inputs), and its store."""
    n_state, n_inputs = int(est.state.size), int(est.n_inputs)
    kept = est.bookkeeping()
    data = np.ascontiguousarray(np.concatenate([
        np.asarray(est.state, dtype=float), np.asarray(kept.previous_inputs, dtype=float),
        *(np.atleast_1d(np.asarray(p, dtype=float)).ravel() for p in parameters)]), dtype=np.float64)
    index = np.array([int(kept.has_previous), int(est.linear_hold), kept.last_code, kept.last_flag,
                      kept.codes_seen, kept.projected, kept.rejected, kept.frozen, *extra_index], dtype=np.int64)
    return CompiledForm(step, data, index,
                        _store(est, data, index, n_state, n_inputs), role="estimator")


def _store(est: Any, data: NDArray[np.float64], index: NDArray[np.int64], n_state: int,
           n_inputs: int) -> Callable[[], None]:
    def store() -> None:
        est.state = data[:n_state].copy()
        est.restore_bookkeeping(EstimatorBookkeeping(
            data[n_state:n_state + n_inputs].copy(), bool(index[I_HAS_PREV]), int(index[I_LAST_CODE]),
            int(index[I_LAST_FLAG]), int(index[I_CODES_SEEN]), int(index[I_N_PROJ]), int(index[I_N_REJ]),
            int(index[I_N_FROZEN])))

    return store
