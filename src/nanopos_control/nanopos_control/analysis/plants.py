"""One conversion of every plant form the analysis and tuning take (issue 23 item 1).

A plant is given as

- a stage preset name ("table_3_1") or a `StagePreset`;
- a stage YAML file (`nanopos_plant.models.stage_file`, e.g. written by `nanopos ident --write-stage`);
- a python-control `TransferFunction`/`StateSpace`, SISO and continuous, from the actuator voltage u
  (what a law outputs) to the displacement, in the units the caller states (`lti_plant(sys,
  input_unit="V", output_unit="um")`); a bare system passed anywhere else is read as V → m (SI);
- a python-control plant file: YAML with `transfer_function: {num, den}` or `state_space: {A, B, C, D}`,
  `input_unit`, `output_unit`, `sample_rate_hz` (docs/cli.md, "A python-control plant");
- `module:attribute`, a Python reference to a python-control system (read as V → m) or a LoopPlant
  (built by `lti_plant` with its units and loop rate);
- a `LoopPlant` (the generalised plant the analysis works on).

`plant_source(plant)` turns each into what it is — a `StagePreset` (the stage model the simulator and
the nodes run) or a `LoopPlant` (a python-control plant, which no stage node runs) — and
`closed_loop.resolve_plant` into the LoopPlant. Every entry point goes through these two.

A python-control plant is the structure G(s) from the voltage at the piezo to the displacement w (3.2);
the law reads it as the `displacement` channel through W_a, with the sensor noise n_displacement (m)
added before W_a and the input disturbance d_u (V) after W_r, as for a preset (fig. 3.3). W_r = W_a
(3.45) are identity unless given (`filter_cutoff_hz`, `filter_order`) or set by a law's
`stage_requirements()` (DI, MRC, PI of ch. 4): they are then the stage's Butterworth filters. It has no
amplifier or sensor bandwidth, no force or charge output (IFF and PSD need a stage model).
"""
from __future__ import annotations

import importlib
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import control
import numpy as np

from nanopos_control.analysis.closed_loop import TRUE_DISPLACEMENT, LoopPlant

# units a python-control plant may be stated in, with their factor to SI (V, m)
INPUT_UNITS: dict[str, float] = {"V": 1.0, "mV": 1e-3, "kV": 1e3}
OUTPUT_UNITS: dict[str, float] = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9}
FILTER_REQUIREMENTS = ("filter_cutoff_hz", "filter_order")
PLANT_FILE_KEYS = ("transfer_function", "state_space", "input_unit", "output_unit", "sample_rate_hz", "name",
                   "filters")
_REFERENCE = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def _unit_scale(unit: str, table: Mapping[str, float], what: str) -> float:
    if unit not in table:
        raise ValueError(f"{what} {unit!r} is not a unit this plant can be in; use one of {', '.join(table)}")
    return table[unit]


def lti_plant(
    system: control.TransferFunction | control.StateSpace,
    *,
    input_unit: str = "V",
    output_unit: str = "m",
    sample_rate_hz: float | None = None,
    name: str = "",
    filter_cutoff_hz: float | None = None,
    filter_order: int = 2,
) -> LoopPlant:
    """A LoopPlant from a python-control system G(s): SISO, continuous, stable or not, strictly proper,
    from the actuator voltage u (in `input_unit`: V, mV or kV) to the displacement w (in `output_unit`:
    m, mm, um/µm or nm). It is scaled to SI (V → m) here, so every measure comes out in SI.

    `sample_rate_hz` is the loop rate laws run at (Hz); it sets the default frequency grid (1 Hz to fs/2)
    and is needed to tune. `filter_cutoff_hz` (Hz) / `filter_order` install the stage's W_r = W_a
    Butterworth filters (3.45) around G; a law's filter requirements (DI, MRC) replace them. ValueError
    names what is wrong (not SISO, discrete, not strictly proper, an unknown unit)."""
    from nanopos_plant.models.signal_chain import FilterConfig

    if not isinstance(system, (control.TransferFunction, control.StateSpace)):
        raise ValueError(f"a python-control plant must be a TransferFunction or StateSpace, "
                         f"got {type(system).__name__}")
    scale = _unit_scale(output_unit, OUTPUT_UNITS, "output_unit") / _unit_scale(input_unit, INPUT_UNITS, "input_unit")
    sys_ = control.ss(system)
    if sys_.ninputs != 1 or sys_.noutputs != 1:
        raise ValueError(f"a python-control plant must be SISO (u in V -> displacement in m), got "
                         f"{sys_.ninputs} inputs and {sys_.noutputs} outputs")
    if not sys_.isctime():
        raise ValueError("a python-control plant must be continuous-time (the law is discretised at the loop rate)")
    if np.any(np.asarray(sys_.D) != 0):
        raise ValueError("a python-control plant must be strictly proper (D = 0): the ADC samples a filtered signal")
    if sample_rate_hz is not None and not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ValueError(f"sample_rate_hz must be > 0 Hz, got {sample_rate_hz!r}")
    structure = control.ss(sys_.A, sys_.B, np.asarray(sys_.C) * scale, sys_.D)  # SI: V → m
    requirements: dict[str, Any] = {}
    if filter_cutoff_hz is not None:
        FilterConfig(int(filter_order), float(filter_cutoff_hz)).validated()  # names a bad order or cut-off
        requirements = {"filter_cutoff_hz": float(filter_cutoff_hz), "filter_order": int(filter_order)}
    return _from_structure(structure, requirements, name or "python-control plant", sample_rate_hz)


def _from_structure(structure: control.StateSpace, requirements: Mapping[str, Any], name: str,
                    sample_rate_hz: float | None) -> LoopPlant:
    from nanopos_plant.models.signal_chain import butterworth_lti

    unknown = sorted(set(requirements) - set(FILTER_REQUIREMENTS))
    if unknown:
        raise ValueError(f"python-control plant {name} cannot apply stage requirements {unknown}: it models "
                         "only G(s) and the filters W_r = W_a (a shunt or a force sensor needs a stage preset or file)")
    one = control.ss([], [], [], [[1.0]])
    if "filter_cutoff_hz" in requirements:
        filt = butterworth_lti(int(requirements.get("filter_order", 2)), float(requirements["filter_cutoff_hz"]))
    else:
        filt = one

    def rebuild(new: Mapping[str, Any]) -> LoopPlant:
        return _from_structure(structure, new, name, sample_rate_hz)

    return LoopPlant.from_blocks(actuation=filt, physical={TRUE_DISPLACEMENT: structure},
                                 sensors={"displacement": (TRUE_DISPLACEMENT, filt)}, name=name,
                                 requirements=dict(requirements), rebuild=rebuild, sample_rate_hz=sample_rate_hz,
                                 structure=structure)


def is_python_control(plant: Any) -> bool:
    """True for a python-control TransferFunction/StateSpace."""
    return isinstance(plant, (control.TransferFunction, control.StateSpace))


def _matrix(value: Any, what: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers, got {value!r}") from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite numbers")
    return array


def plant_from_mapping(data: Mapping[str, Any], where: str = "plant file") -> LoopPlant:
    """The LoopPlant of a python-control plant file's content (see the module docstring; docs/cli.md)."""
    unknown = sorted(set(data) - set(PLANT_FILE_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; a python-control plant file has "
                         f"{', '.join(PLANT_FILE_KEYS)}")
    forms = [k for k in ("transfer_function", "state_space") if k in data]
    if len(forms) != 1:
        raise ValueError(f"{where}: give exactly one of transfer_function: {{num, den}} or state_space: {{A, B, C, D}}")
    missing = [k for k in ("input_unit", "output_unit", "sample_rate_hz") if k not in data]
    if missing:
        raise ValueError(f"{where}: missing {', '.join(missing)} (state the plant's units and the loop rate)")
    body = data[forms[0]]
    if not isinstance(body, Mapping):
        raise ValueError(f"{where}: {forms[0]} must be a mapping")
    keys = ("num", "den") if forms[0] == "transfer_function" else ("A", "B", "C", "D")
    if set(body) != set(keys):
        raise ValueError(f"{where}: {forms[0]} needs exactly the keys {', '.join(keys)}, got {sorted(body)}")
    try:
        if forms[0] == "transfer_function":
            num, den = (_matrix(body[k], f"{forms[0]}.{k}") for k in keys)
            if num.ndim != 1 or den.ndim != 1 or den.size == 0 or den[0] == 0:
                raise ValueError(f"{forms[0]}: num and den are lists of coefficients, highest power first, den[0] != 0")
            system: Any = control.tf(num, den)
        else:
            a, b, c, d = (np.atleast_2d(_matrix(body[k], f"{forms[0]}.{k}")) for k in keys)
            system = control.ss(a, b, c, d)
        rate = data["sample_rate_hz"]
        if isinstance(rate, bool) or not isinstance(rate, (int, float)):
            raise ValueError(f"sample_rate_hz must be a number (Hz), got {rate!r}")
        filters = data.get("filters") or {}
        if (not isinstance(filters, Mapping) or set(filters) - {"cutoff_hz", "order"}
                or (filters and "cutoff_hz" not in filters)):
            raise ValueError("filters must be {cutoff_hz: Hz, order: 1..8} (W_r = W_a, (3.45))")
        return lti_plant(system, input_unit=str(data["input_unit"]), output_unit=str(data["output_unit"]),
                         sample_rate_hz=float(rate), name=str(data.get("name") or Path(where).stem),
                         filter_cutoff_hz=filters.get("cutoff_hz"), filter_order=int(filters.get("order", 2)))
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None


def _from_reference(text: str) -> LoopPlant:
    module_name, _, attribute = text.partition(":")
    try:
        value: Any = importlib.import_module(module_name)
        for part in attribute.split("."):
            value = getattr(value, part)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"plant {text}: cannot import it ({error})") from None
    if isinstance(value, LoopPlant):
        return value
    if is_python_control(value):
        return lti_plant(value, name=text)  # no units given: SI (V → m), no loop rate
    raise ValueError(f"plant {text} is a {type(value).__name__}, not a python-control system or a LoopPlant")


def plant_source(plant: Any) -> Any:
    """What `plant` is: a `StagePreset` (preset name, stage file, StagePreset) or a `LoopPlant` (a
    python-control system, plant file, `module:attribute`, LoopPlant). ValueError names a bad one."""
    from nanopos_plant.models import safe_files
    from nanopos_plant.models.presets import StagePreset, as_preset

    if isinstance(plant, (LoopPlant, StagePreset)):
        return plant
    if is_python_control(plant):
        return lti_plant(plant)
    if isinstance(plant, Path):
        plant = str(plant)
    if not isinstance(plant, str):
        raise ValueError(f"a plant is a preset name, a stage or plant file, module:attribute, a StagePreset, a "
                         f"LoopPlant or a python-control system; got {type(plant).__name__}")
    if _REFERENCE.match(plant) and not Path(plant).exists():
        return _from_reference(plant)
    if plant.endswith((".yaml", ".yml")) and Path(plant).is_file():
        try:
            data = safe_files.load_yaml_file(Path(plant), "plant file")
        except safe_files.SafeFileError as error:
            raise ValueError(str(error)) from None
        if isinstance(data, Mapping) and ("transfer_function" in data or "state_space" in data):
            return plant_from_mapping(data, plant)
    from nanopos_plant.models.stage_file import StageFileError
    from nanopos_plant.models.stage_file import resolve_plant as resolve_stage_plant

    try:
        return as_preset(resolve_stage_plant(plant))
    except StageFileError as error:
        if "not a stage file" in str(error):
            raise StageFileError(f"{error}; nor a python-control plant file (no transfer_function or "
                                 "state_space key)") from None
        raise


def modal_preset(plant: LoopPlant) -> Any:
    """A StagePreset whose modal model (3.2) is read from a python-control plant's G(s): every stable
    complex pole pair λ, λ̄ is a mode with ω = |λ|, ζ = −Re λ/|λ| and β = ω² × its DC contribution; the
    DC of real poles is the residual. It gives a scheme's search bounds only (the dominant mode, G(0),
    the loop rate): the tuning itself closes the loop on G as given. ValueError when G has no resonant
    mode or no loop rate."""
    from nanopos_plant.models.modal import ModalModel, Mode
    from nanopos_plant.models.presets import StagePreset
    from nanopos_plant.models.signal_chain import SignalChainConfig, StageConfig

    if plant.structure is None:
        raise ValueError(f"plant {plant.name}: not a python-control plant")
    if plant.sample_rate_hz is None:
        raise ValueError(f"plant {plant.name} has no loop rate: give sample_rate_hz (Hz) to lti_plant or the tuner")
    g = plant.structure
    a, b, c = np.asarray(g.A, float), np.asarray(g.B, float), np.asarray(g.C, float)
    poles, vectors = np.linalg.eig(a)
    left = np.linalg.inv(vectors)
    residues = (c @ vectors).reshape(-1) * (left @ b).reshape(-1)  # G(s) = Σ r_i / (s − λ_i)
    modes, residual = [], 0.0
    for lam, r in zip(poles, residues, strict=True):
        dc = float(np.real(-r / lam)) if lam != 0 else 0.0
        if lam.imag > 0 and lam.real < 0:
            omega = abs(lam)
            beta = 2.0 * dc * omega**2  # the pair λ, λ̄ contributes twice Re(−r/λ) at DC
            if beta > 0:
                modes.append(Mode(float(beta), float(-lam.real / omega), float(omega)))
                continue
            residual += 2.0 * dc
        elif lam.imag == 0:
            residual += dc
    if not modes:
        raise ValueError(f"plant {plant.name}: no resonant mode (stable complex pole pair with positive DC gain) "
                         "to place a scheme's search bounds on; tune it with tune_law and your own space")
    chain = SignalChainConfig()
    if "filter_cutoff_hz" in plant.requirements:
        chain = chain.with_filters(int(plant.requirements.get("filter_order", 2)),
                                   float(plant.requirements["filter_cutoff_hz"]))
    config = StageConfig(model=ModalModel(tuple(modes), residual), chain=chain)
    return StagePreset(name=plant.name, description="modes read from a python-control plant (search bounds only)",
                       config=config, sample_rate_hz=float(plant.sample_rate_hz), source="python-control plant")
