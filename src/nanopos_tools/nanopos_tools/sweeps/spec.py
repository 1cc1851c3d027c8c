"""The sweep file: a base experiment and the parameters to vary over a grid and/or seeded Monte Carlo.

```yaml
name: mrc_payload_gain
description: MRC (Table 6.2) designed without payload, run with payload and actuator-gain drift
analysis: frequency            # frequency (loop measures, §3.3), time (ClosedLoop run) or both
stage:                         # the stage and its perturbation (all optional but preset)
  preset: table_6_1_no_payload # preset name or stage YAML file (relative to this file)
  payload_kg: 0.0              # added mass on the lumped-mass fit of the two identified models
  identified_payload_kg: null  # mass of the identified payload (default: 24.75 g Table 5.1, 15.7 g 6.1)
  payload: null                # true/false: switch to the identified payload / no-payload model
  gain_scale: 1.0              # actuator gain drift: every β_i (and D_r) × gain_scale (3.2)
  frequency_scale: 1.0         # every ω_i × frequency_scale (3.2)
  damping_scale: 1.0           # every ζ_i × damping_scale (3.2)
  seed: 0                      # noise seed of the simulated stage (time domain)
  instrumentation: true        # frequency domain: amplifier and sensor poles in G_p (fig. 3.3)
chain: {}                      # amplifier_bandwidth_hz, amplifier_limit_v, sensor_bandwidth_hz,
                               # sensor_gain, sensor_noise_density, adc_effective_bits, dac_effective_bits
reference: {trajectory: modified_triangle, frequency_hz: 50.0, amplitude_m: 3.0e-6,
            linear_fraction: 0.9, derivatives: 2}          # or trajectory: sinusoid
controller:
  scheme: mrc                  # a tuning scheme (integral, ppf, irc, iff, psd, di, mrc), pi, or rc
  design_stage: null           # stage the fixed fields are computed on (default: stage.preset)
  params: {filter_cutoff_hz: 1100.0, reference_model_cutoff_hz: 900.0, observer_cutoff_hz: 900.0}
  inner: {scheme: pi, params: {}}   # rc only: the inner law (default the Table 4.2 PI)
time: {periods: 8, window_periods: 2, error: true, compiled: true, computational_delay: 0}
grid:                          # cartesian product; a list or {start, stop, num[, log: true]}
  stage.payload_kg: {start: 0.0, stop: 0.04, num: 9}
  stage.gain_scale: [0.1, 0.55, 1.0, 1.45, 1.9]
monte_carlo:                   # optional; with a grid, every grid point gets every sample
  samples: 20
  seed: 1
  parameters:
    stage.frequency_scale: {distribution: normal, mean: 1.0, std: 0.03}
    stage.gain_scale: {distribution: uniform, low: 0.1, high: 1.9}   # also loguniform, integers, choice
plots:                         # optional; defaults are derived from the grid
  - {type: line, x: stage.payload_kg, y: bandwidth_hz, group: stage.gain_scale}
  - {type: region, x: stage.payload_kg, y: stage.gain_scale, metric: stable}
```

A parameter is a dotted path into the base: `stage.<key>`, `chain.<key>`, `reference.<key>`,
`time.<key>`, and `controller.<field>` for a field of the law's params (`controller.inner.<field>`
for the inner law of RC). Everything is SI. Each point is the whole resolved spec (a plain JSON
mapping), so it is cached under a hash of itself and evaluated anywhere (`point.evaluate_point`).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA_VERSION = 1
ANALYSES = ("frequency", "time", "both")
SECTIONS = ("stage", "chain", "reference", "controller", "time")
STAGE_KEYS = {
    "preset": "table_3_1",
    "payload_kg": None,
    "payload": None,
    "gain_scale": 1.0,
    "frequency_scale": 1.0,
    "damping_scale": 1.0,
    "seed": 0,
    "instrumentation": True,
    "identified_payload_kg": None,
}
CHAIN_KEYS = (
    "amplifier_bandwidth_hz",
    "amplifier_limit_v",
    "sensor_bandwidth_hz",
    "sensor_gain",
    "sensor_noise_density",
    "adc_effective_bits",
    "dac_effective_bits",
)
REFERENCE_KEYS = {
    "trajectory": "modified_triangle",
    "frequency_hz": 50.0,
    "amplitude_m": 1.0e-6,
    "linear_fraction": 0.9,
    "derivatives": 2,
    "offset_m": 0.0,
}
TRAJECTORIES = ("modified_triangle", "sinusoid")
CONTROLLER_KEYS = ("scheme", "design_stage", "params", "inner")
TIME_KEYS = {"periods": 8, "window_periods": 2, "error": "true", "compiled": True, "computational_delay": 0}
ERROR_KINDS = ("true", "measured")
DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "integers": ("low", "high"),
    "choice": ("values",),
}
PLOT_TYPES = ("line", "region", "scatter")


class SweepError(ValueError):
    """A sweep file that does not describe a sweep; the message names the field."""


@dataclass(frozen=True)
class Distribution:
    """A Monte Carlo parameter: `kind` with its arguments (see DISTRIBUTIONS)."""

    name: str
    kind: str
    args: Mapping[str, Any]

    def draw(self, rng: np.random.Generator) -> Any:
        """One seeded draw (a plain Python value)."""
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a["low"], a["high"]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a["low"]), math.log(a["high"]))))
        if self.kind == "normal":
            return float(rng.normal(a["mean"], a["std"]))
        if self.kind == "integers":
            return int(rng.integers(int(a["low"]), int(a["high"]), endpoint=True))
        values = list(a["values"])
        return values[int(rng.integers(len(values)))]


@dataclass(frozen=True)
class PlotSpec:
    """A summary plot: `line` (y against x, one line per `group` value), `scatter` (same, markers
    only: Monte Carlo) or `region` (the grid over x, y coloured by `metric`, e.g. stable)."""

    type: str
    x: str
    y: str
    group: str | None = None
    metric: str | None = None
    file: str = ""
    logx: bool = False
    logy: bool = False

    @property
    def filename(self) -> str:
        if self.file:
            return self.file if self.file.endswith(".png") else self.file + ".png"
        what = self.metric if self.type == "region" else self.y
        stem = f"{self.type}_{what}_vs_{self.x}" + (f"_{self.y}" if self.type == "region" else "")
        return stem.replace(".", "_") + ".png"


@dataclass(frozen=True)
class Point:
    """One point of the sweep: its index, the varied values and the full resolved spec."""

    index: int
    values: Mapping[str, Any]
    spec: Mapping[str, Any]

    @property
    def key(self) -> str:
        """Hash of the resolved spec: the name of the point's cache file."""
        return point_key(self.spec)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file."""

    name: str
    description: str
    analysis: str
    base: Mapping[str, Any]  # resolved sections stage/chain/reference/controller/time
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    samples: int = 0  # Monte Carlo samples per grid point (0: grid only)
    seed: int = 0
    distributions: tuple[Distribution, ...] = ()
    plots: tuple[PlotSpec, ...] = ()
    path: Path | None = None

    @property
    def parameters(self) -> tuple[str, ...]:
        """The varied parameters: grid axes first, then the Monte Carlo ones."""
        return tuple(name for name, _ in self.grid) + tuple(d.name for d in self.distributions)

    @property
    def n_points(self) -> int:
        n = 1
        for _, values in self.grid:
            n *= len(values)
        return n * max(self.samples, 1) if (self.grid or self.samples) else 1

    def points(self) -> list[Point]:
        """Every point: the grid's cartesian product × the seeded Monte Carlo samples.

        Sample j draws the same values at every grid point (common random numbers), so a
        difference along a grid axis is not masked by a different draw."""
        names = [name for name, _ in self.grid]
        combos = list(itertools.product(*(values for _, values in self.grid))) if self.grid else [()]
        rng = np.random.default_rng(self.seed)
        draws = [{d.name: d.draw(rng) for d in self.distributions} for _ in range(self.samples)] or [{}]
        out: list[Point] = []
        for combo in combos:
            for j, drawn in enumerate(draws):
                values: dict[str, Any] = dict(zip(names, combo, strict=True))
                values.update(drawn)
                spec = resolved_point(self, values)
                if self.samples:
                    spec["sample"] = j
                out.append(Point(len(out), values, spec))
        return out


def point_key(spec: Mapping[str, Any]) -> str:
    """sha256 (first 20 hex digits) of the canonical JSON of a resolved point spec."""
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def _plain(value: Any) -> Any:
    """numpy scalars → Python, so the spec is JSON and hashes the same everywhere."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def parameter_path(name: str) -> tuple[str, ...]:
    """Where a dotted parameter lives in the resolved base (`controller.k_i` → controller.params.k_i)."""
    parts = tuple(name.split("."))
    if len(parts) < 2 or parts[0] not in SECTIONS or not all(parts):
        from nanopos_tools.names import did_you_mean

        raise SweepError(
            f"parameter {name!r}: expected <section>.<key> with section one of {', '.join(SECTIONS)}"
            + did_you_mean(parts[0], SECTIONS)
        )
    if parts[0] == "controller":
        if parts[1] == "inner":
            if len(parts) != 3:
                raise SweepError(f"parameter {name!r}: expected controller.inner.<field>")
            return ("controller", "inner", "params", parts[2])
        if len(parts) != 2:
            raise SweepError(f"parameter {name!r}: expected controller.<field>")
        if parts[1] in ("scheme", "design_stage"):
            return parts
        return ("controller", "params", parts[1])
    if len(parts) != 2:
        raise SweepError(f"parameter {name!r}: expected {parts[0]}.<key>")
    known: Sequence[str] = {
        "stage": tuple(STAGE_KEYS),
        "chain": CHAIN_KEYS,
        "reference": tuple(REFERENCE_KEYS),
        "time": tuple(TIME_KEYS),
    }[parts[0]]
    if parts[1] not in known:
        from nanopos_tools.names import unknown_message

        raise SweepError(f"parameter {name!r}: " + unknown_message(f"unknown {parts[0]} key", parts[1], known))
    return parts


def resolved_point(sweep: SweepSpec, values: Mapping[str, Any]) -> dict[str, Any]:
    """The base with `values` put in place: the complete description of one point."""
    spec: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "analysis": sweep.analysis,
        **copy.deepcopy(dict(sweep.base)),
    }
    for name, value in values.items():
        node = spec
        path = parameter_path(name)
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = _plain(value)
    return spec


# -- parsing -------------------------------------------------------------------------------------


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise SweepError(f"{where}: expected a mapping, got {type(value).__name__}")
    return {str(k): v for k, v in value.items()}


def _check_keys(data: Mapping[str, Any], known: Sequence[str], where: str) -> None:
    from nanopos_tools.names import did_you_mean

    unknown = sorted(set(data) - set(known))
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {', '.join(unknown)}{did_you_mean(unknown[0], known)}; "
                         f"known: {', '.join(known)}")


def scheme_names() -> tuple[str, ...]:
    """The controller schemes a sweep evaluates (`point.build_law`): the tuning schemes, pi and rc."""
    from nanopos_control.tuning import scheme_names as tuning_schemes

    return (*tuning_schemes(), "pi", "rc")


def law_fields(scheme: str) -> tuple[str, ...]:
    """The fields `controller.params` may set for `scheme`: its law's params dataclass (as
    `point.linear_law` / `point.build_law` build it)."""
    import dataclasses

    from nanopos_tools.names import check_name

    check_name(scheme, scheme_names(), "no scheme")
    if scheme == "pi":
        from nanopos_control.laws.proportional_integral import ProportionalIntegralParams as params_class
    elif scheme == "rc":
        from nanopos_control.laws.repetitive import RepetitiveParams as params_class
    else:
        from nanopos_control.tuning import get_scheme

        params_class = get_scheme(scheme).params_class
    return tuple(f.name for f in dataclasses.fields(params_class))


def _check_controller(scheme: Any, fields: Sequence[str], where: str, inner: bool = False) -> None:
    """`scheme` a known scheme name (rc not as an inner law), `fields` fields of its law."""
    from nanopos_control.schemes import get
    from nanopos_tools.names import UnknownNameError, check_name, unknown_message

    known = [s for s in scheme_names() if not (inner and get(s).composition)]  # RC wraps an inner law
    if not isinstance(scheme, str):
        raise SweepError(f"{where}.scheme: expected a scheme name ({', '.join(known)}), got {scheme!r}")
    try:
        check_name(scheme, known, "no scheme")
        names = law_fields(scheme)
    except UnknownNameError as error:
        raise SweepError(f"{where}.scheme: {error}") from None
    for name in fields:
        if name not in names:
            raise SweepError(f"{where}.params: " + unknown_message(f"{scheme} has no parameter", name, names))


def _check_stage(value: Any, where: str) -> None:
    """A stage preset name or stage file that resolves (so --dry-run refuses what the run would)."""
    if value is None:
        return
    from nanopos_plant.models.stage_file import resolve_stage

    try:
        resolve_stage(str(value))
    except ValueError as error:
        from nanopos_plant.models.presets import preset_names
        from nanopos_tools.names import did_you_mean

        raise SweepError(f"{where}: {error}{did_you_mean(str(value), preset_names())}") from None


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise SweepError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _axis(name: str, data: Any) -> tuple[Any, ...]:
    where = f"grid.{name}"
    if isinstance(data, Mapping):
        _check_keys(data, ("start", "stop", "num", "log"), where)
        for key in ("start", "stop", "num"):
            if key not in data:
                raise SweepError(f"{where}: a range needs start, stop and num")
        start, stop = _number(data["start"], where + ".start"), _number(data["stop"], where + ".stop")
        num = data["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise SweepError(f"{where}.num: expected an integer >= 1, got {num!r}")
        if data.get("log", False):
            if not (start > 0 and stop > 0):
                raise SweepError(f"{where}: a log range needs start > 0 and stop > 0")
            return tuple(float(v) for v in np.geomspace(start, stop, num))
        return tuple(float(v) for v in np.linspace(start, stop, num))
    if isinstance(data, (list, tuple)) and data:
        return tuple(_plain(list(data)))
    raise SweepError(f"{where}: expected a non-empty list or {{start, stop, num}}, got {data!r}")


def _distribution(name: str, data: Any) -> Distribution:
    where = f"monte_carlo.parameters.{name}"
    d = _mapping(data, where)
    kind = d.pop("distribution", None)
    if kind not in DISTRIBUTIONS:
        raise SweepError(f"{where}.distribution: expected one of {', '.join(DISTRIBUTIONS)}, got {kind!r}")
    needed = DISTRIBUTIONS[kind]
    _check_keys(d, needed, where)
    missing = [k for k in needed if k not in d]
    if missing:
        raise SweepError(f"{where}: {kind} needs {', '.join(needed)}")
    if kind == "choice":
        if not isinstance(d["values"], list) or not d["values"]:
            raise SweepError(f"{where}.values: expected a non-empty list")
        return Distribution(name, kind, {"values": _plain(d["values"])})
    args = {k: _number(d[k], f"{where}.{k}") for k in needed}
    if kind in ("uniform", "loguniform", "integers") and not args["low"] <= args["high"]:
        raise SweepError(f"{where}: low must be <= high, got {args['low']} > {args['high']}")
    if kind == "loguniform" and not args["low"] > 0:
        raise SweepError(f"{where}.low: loguniform needs low > 0, got {args['low']}")
    if kind == "normal" and not args["std"] >= 0:
        raise SweepError(f"{where}.std: expected >= 0, got {args['std']}")
    return Distribution(name, kind, args)


def _stage_ref(value: Any, base_dir: Path | None, where: str) -> Any:
    """A stage name stays a name; a relative file path is made absolute against the sweep file."""
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise SweepError(f"{where}: expected a preset name or a stage file path, got {value!r}")
    if value.endswith((".yaml", ".yml")) and base_dir is not None and not Path(value).is_absolute():
        return str((base_dir / value).resolve())
    return value


def _base(data: Mapping[str, Any], base_dir: Path | None) -> dict[str, Any]:
    stage = {**STAGE_KEYS, **_mapping(data.get("stage"), "stage")}
    _check_keys(stage, tuple(STAGE_KEYS), "stage")
    stage["preset"] = _stage_ref(stage["preset"], base_dir, "stage.preset")
    chain = _mapping(data.get("chain"), "chain")
    _check_keys(chain, CHAIN_KEYS, "chain")
    reference = {**REFERENCE_KEYS, **_mapping(data.get("reference"), "reference")}
    _check_keys(reference, tuple(REFERENCE_KEYS), "reference")
    if reference["trajectory"] not in TRAJECTORIES:
        raise SweepError(
            f"reference.trajectory: expected one of {', '.join(TRAJECTORIES)}, "
            f"got {reference['trajectory']!r}"
        )
    controller = _mapping(data.get("controller"), "controller")
    _check_keys(controller, CONTROLLER_KEYS, "controller")
    if not isinstance(controller.get("scheme"), str):
        raise SweepError("controller.scheme: required (a tuning scheme name, pi or rc)")
    controller["params"] = _mapping(controller.get("params"), "controller.params")
    controller["design_stage"] = _stage_ref(
        controller.get("design_stage"), base_dir, "controller.design_stage"
    )
    if controller["scheme"] == "rc":
        inner = _mapping(controller.get("inner"), "controller.inner")
        _check_keys(inner, ("scheme", "params"), "controller.inner")
        controller["inner"] = {
            "scheme": inner.get("scheme", "pi"),
            "params": _mapping(inner.get("params"), "controller.inner.params"),
        }
    elif "inner" in controller:
        raise SweepError("controller.inner: only the rc scheme wraps an inner law")
    time = {**TIME_KEYS, **_mapping(data.get("time"), "time")}
    _check_keys(time, tuple(TIME_KEYS), "time")
    if time["error"] is True:  # YAML reads a bare `true` as a bool
        time["error"] = "true"
    if time["error"] not in ERROR_KINDS:
        raise SweepError(f"time.error: expected true (r − w) or measured (F r − y_m), got {time['error']!r}")
    for key in ("periods", "window_periods"):
        v = time[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise SweepError(f"time.{key}: expected an integer >= 1, got {v!r}")
    if time["window_periods"] > time["periods"]:
        raise SweepError(
            f"time.window_periods {time['window_periods']} exceeds time.periods {time['periods']}"
        )
    return _plain(
        {"stage": stage, "chain": chain, "reference": reference, "controller": controller, "time": time}
    )


def _plot(data: Any, i: int, parameters: Sequence[str]) -> PlotSpec:
    where = f"plots[{i}]"
    d = _mapping(data, where)
    _check_keys(d, ("type", "x", "y", "group", "metric", "file", "logx", "logy"), where)
    kind = d.get("type", "line")
    if kind not in PLOT_TYPES:
        raise SweepError(f"{where}.type: expected one of {', '.join(PLOT_TYPES)}, got {kind!r}")
    for key in ("x", "y"):
        if not isinstance(d.get(key), str):
            raise SweepError(f"{where}.{key}: required (a parameter or metric name)")
    if d["x"] not in parameters:
        raise SweepError(f"{where}.x: {d['x']!r} is not a varied parameter ({', '.join(parameters)})")
    if kind == "region":
        if d["y"] not in parameters:
            raise SweepError(f"{where}.y: a region plot spans two parameters; {d['y']!r} is not varied")
        if not isinstance(d.get("metric"), str):
            raise SweepError(f"{where}.metric: required for a region plot (e.g. stable)")
    if d.get("group") is not None and d["group"] not in parameters:
        raise SweepError(f"{where}.group: {d['group']!r} is not a varied parameter")
    return PlotSpec(
        kind,
        d["x"],
        d["y"],
        d.get("group"),
        d.get("metric"),
        str(d.get("file", "")),
        bool(d.get("logx", False)),
        bool(d.get("logy", False)),
    )


def _varied(name: str, grid: Sequence[tuple[str, tuple[Any, ...]]], dists: Sequence[Distribution],
            base_value: Any) -> list[Any]:
    """Every value parameter `name` takes: the base one, or the grid axis' / Monte Carlo choices."""
    for axis, values in grid:
        if axis == name:
            return list(values)
    for d in dists:
        if d.name == name:
            if d.kind != "choice":
                raise SweepError(f"monte_carlo.parameters.{name}: a name is drawn with `choice`, not {d.kind}")
            return list(d.args["values"])
    return [base_value]


def _check_names(base: Mapping[str, Any], grid: Sequence[tuple[str, tuple[Any, ...]]],
                 dists: Sequence[Distribution]) -> None:
    """Every scheme, law field and stage the sweep names exists: refused before any point runs."""
    varied = [n for n, _ in grid] + [d.name for d in dists]
    controller = base["controller"]
    for preset in _varied("stage.preset", grid, dists, base["stage"]["preset"]):
        _check_stage(preset, "stage.preset")
    for design in _varied("controller.design_stage", grid, dists, controller.get("design_stage")):
        _check_stage(design, "controller.design_stage")
    fields = [*controller["params"], *(n.split(".", 1)[1] for n in varied
                                       if n.startswith("controller.") and not n.startswith("controller.inner.")
                                       and n not in ("controller.scheme", "controller.design_stage"))]
    for scheme in _varied("controller.scheme", grid, dists, controller["scheme"]):
        _check_controller(scheme, fields, "controller")
        if scheme != "rc" and any(n.startswith("controller.inner.") for n in varied):
            raise SweepError(f"controller.inner: only the rc scheme wraps an inner law, not {scheme}")
    if "inner" in controller:
        inner_fields = [*controller["inner"]["params"],
                        *(n.split(".", 2)[2] for n in varied if n.startswith("controller.inner."))]
        _check_controller(controller["inner"]["scheme"], inner_fields, "controller.inner", inner=True)


def parse_sweep(data: Any, path: Path | None = None) -> SweepSpec:
    """A SweepSpec from the mapping of a sweep file (SweepError names the bad field)."""
    top = _mapping(data, "sweep file")
    _check_keys(
        top, ("name", "description", "analysis", "grid", "monte_carlo", "plots", *SECTIONS), "sweep file"
    )
    name = top.get("name") or (path.stem if path is not None else "sweep")
    analysis = top.get("analysis", "frequency")
    if analysis not in ANALYSES:
        raise SweepError(f"analysis: expected one of {', '.join(ANALYSES)}, got {analysis!r}")
    base = _base(top, path.parent if path is not None else None)
    grid_data = _mapping(top.get("grid"), "grid")
    grid = []
    for axis_name, axis_data in grid_data.items():
        parameter_path(axis_name)
        grid.append((axis_name, _axis(axis_name, axis_data)))
    samples, seed, dists = 0, 0, []
    mc_samples: Any
    mc_seed: Any
    if top.get("monte_carlo") is not None:
        mc = _mapping(top["monte_carlo"], "monte_carlo")
        _check_keys(mc, ("samples", "seed", "parameters"), "monte_carlo")
        mc_samples, mc_seed = mc.get("samples"), mc.get("seed", 0)
        if isinstance(mc_samples, bool) or not isinstance(mc_samples, int) or mc_samples < 1:
            raise SweepError(f"monte_carlo.samples: expected an integer >= 1, got {mc_samples!r}")
        if isinstance(mc_seed, bool) or not isinstance(mc_seed, int) or mc_seed < 0:
            raise SweepError(f"monte_carlo.seed: expected an integer >= 0, got {mc_seed!r}")
        samples, seed = mc_samples, mc_seed
        for pname, pdata in _mapping(mc.get("parameters"), "monte_carlo.parameters").items():
            parameter_path(pname)
            if pname in grid_data:
                raise SweepError(f"monte_carlo.parameters.{pname}: already a grid axis")
            dists.append(_distribution(pname, pdata))
        if not dists:
            raise SweepError("monte_carlo.parameters: at least one parameter to draw")
    _check_names(base, grid, dists)
    parameters = [n for n, _ in grid] + [d.name for d in dists]
    plots_data = top.get("plots")
    if plots_data is not None and not isinstance(plots_data, list):
        raise SweepError("plots: expected a list")
    plots = tuple(_plot(p, i, parameters) for i, p in enumerate(plots_data or []))
    return SweepSpec(
        name=str(name),
        description=str(top.get("description", "")),
        analysis=analysis,
        base=base,
        grid=tuple(grid),
        samples=samples,
        seed=seed,
        distributions=tuple(dists),
        plots=plots,
        path=path,
    )


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and parse a sweep file."""
    p = Path(path)
    from nanopos_tools.shipped import load_yaml

    data = load_yaml(p, SweepError, "sweep file")
    try:
        return parse_sweep(data, p.resolve())
    except SweepError as error:
        raise SweepError(f"{p}: {error}") from None


def shipped_sweeps() -> dict[str, Path]:
    """The sweeps shipped in nanopos_bringup (share/…/sweeps, or the source tree)."""
    from nanopos_tools.shipped import shipped_files

    return shipped_files("sweeps")


def resolve_sweep(name_or_path: str) -> Path:
    """A sweep file path, or the shipped sweep of that name."""
    from nanopos_tools.shipped import resolve_shipped

    path = resolve_shipped("sweeps", name_or_path)
    if path is not None:
        return path
    shipped = shipped_sweeps()
    raise SweepError(f"no sweep file {name_or_path!r} (shipped: {', '.join(shipped) or 'none'})")
