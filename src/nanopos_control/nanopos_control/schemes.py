"""The one registry of control schemes (issue 22 item 2): for each scheme its name, title, law and
params classes, node executable, thesis section and tuning table, tuning space, whether it can be
the inner law of a composition (plug-in repetitive control), whether it exports to C, and its
shipped parameter file. The tuner (`tuning.registry`), the command line (`tune`, `loop`, `export`,
sweeps), the parameter-file writer (scripts/write_scheme_params.py), the chapter-3 reproduction,
imaging, the run analysis (`analysis.designed`) and the README's scheme table all read it.

Importing this module costs nothing but the standard library: classes and functions are named
by dotted path ("module:attribute") and imported on first use, so `nanopos --help` lists the
choices without numpy, python-control or rclpy.

Adding a law: write its kernel module (a params dataclass with `validated()`, a law class
`Law(params, sample_rate_hz)`), then `register(SchemeEntry(...))` from a module named in the
environment variable NANOPOS_SCHEME_MODULES (comma-separated module names, imported when the
registry is first read) or add the entry to `_BUILT_IN` below. With `docs` (and optionally
`defaults`) in the entry and `node=generic_node(NAME)`, the generic controller node (`nanopos run
nanopos_control law_controller --ros-args -p scheme:=NAME`) runs it; a node module of its own is
needed only for more than that (RC's inner-law choice, the hysteresis compensator's estimates, ...).
"""
from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

# Environment variable naming modules that register schemes of their own (see the module docstring).
PLUGIN_VARIABLE = "NANOPOS_SCHEME_MODULES"

Docs = Mapping[str, tuple[str, str, Any, Any]]  # field -> (description, unit, minimum, maximum)


def load(path: str) -> Any:
    """The object at dotted path "package.module:attribute" (imported now)."""
    module, sep, attribute = path.partition(":")
    if not sep or not module or not attribute:
        raise ValueError(f"dotted path {path!r} must be 'package.module:attribute'")
    return getattr(importlib.import_module(module), attribute)


@dataclass(frozen=True)
class NodeRef:
    """A node executable: `nanopos run PACKAGE EXECUTABLE` (and `ros2 run`) starts node NAME."""

    package: str
    executable: str
    name: str


@dataclass(frozen=True)
class SchemeEntry:
    """One control scheme (see the module docstring). Paths are "module:attribute"."""

    name: str  # the scheme name the command line takes (`nanopos tune di`)
    title: str
    law: str  # the law class: Law(params, sample_rate_hz)
    params: str  # the frozen params dataclass with validated()
    node: NodeRef
    thesis_section: str  # e.g. "§3.4.6"
    thesis_tuning: str  # where its default tuning comes from, e.g. "Table 3.6" (or why there is none)
    short: str = ""  # the label of tables and figures ("DI"); default the name in capitals
    space: str | None = None  # tuning space function preset -> tuning.registry.SchemeSpace; None: not tunable
    tuned_by_flatness: bool = True  # False for MRC: (3.14) is met by any stable ω set (§3.4.7)
    table_3_8_row: str | None = None  # its row in Table 3.8 (the chapter-3 comparison), if any
    inner_law: bool = False  # the rc_controller node (§4.3.1) accepts it as its inner law
    composition: bool = False  # it wraps an inner law (RC): cannot itself be an inner law
    exports_c: bool = False  # `nanopos export` writes it as C99 (nanopos_control.export)
    role: str = "feedback"  # feedback | feedforward (its place in the sample cycle)
    parameter_file: str | None = None  # nanopos_bringup/config/<file>: the node's thesis values
    binding: str | None = None  # the node module's LawBinding; None: built by the generic node from below
    # the generic node (law_controller) runs it: no node module, or one that is only ControllerNode + binding
    generic: bool = True
    docs: Docs = field(default_factory=dict)  # generic node: field -> (description, unit, min, max)
    defaults: str | None = None  # generic node: function preset -> params (default: params_class())

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"scheme name {self.name!r} must be an identifier (it names files and nodes)")
        if self.role not in ("feedback", "feedforward"):
            raise ValueError(f"{self.name}: role must be feedback or feedforward, got {self.role!r}")
        if self.inner_law and self.composition:
            raise ValueError(f"{self.name}: a composition cannot be an inner law")
        if self.binding is None and not self.generic:
            raise ValueError(f"{self.name}: without a node binding only the generic node can run it (generic)")

    @property
    def label(self) -> str:
        return self.short or self.name.upper()

    @property
    def tunable(self) -> bool:
        return self.space is not None

    def law_class(self) -> type:
        return type_at(self.law)

    def params_class(self) -> type:
        return type_at(self.params)

    def space_function(self) -> Callable[[Any], Any]:
        if self.space is None:
            raise ValueError(f"scheme {self.name!r} has no tuning space (not tunable)")
        function: Callable[[Any], Any] = load(self.space)
        return function

    def field_names(self) -> tuple[str, ...]:
        """The law's parameter names (the params dataclass fields)."""
        import dataclasses

        return tuple(f.name for f in dataclasses.fields(self.params_class()))


GENERIC_NODE = "law_controller"  # nanopos_control/nodes/law_controller_node.py


def generic_node(scheme: str) -> NodeRef:
    """The node of a law without a node module: the generic controller, named <scheme>_controller."""
    return NodeRef("nanopos_control", GENERIC_NODE, f"{scheme}_controller")


def type_at(path: str) -> type:
    value = load(path)
    if not isinstance(value, type):
        raise TypeError(f"{path} is not a class")
    return value


def _entry(name: str, title: str, law: str, node: str, section: str, tuning: str, **kw: Any) -> SchemeEntry:
    """An entry of a law in nanopos_control.laws.<module> with node <node> of nanopos_control."""
    module, law_class, params_class = law.split(":")
    package = kw.pop("package", "nanopos_control")
    laws = f"{package}.laws.{module}"
    return SchemeEntry(name, title, f"{laws}:{law_class}", f"{laws}:{params_class}",
                       NodeRef(package, node, node), section, tuning,
                       binding=kw.pop("binding", f"{package}.nodes.{node}_node:BINDING"), **kw)


_SPACES = "nanopos_control.tuning.registry"
_BUILT_IN: tuple[SchemeEntry, ...] = (
    _entry("integral", "Integral control", "integral:Integral:IntegralParams", "integral_controller", "§3.4.1",
           "none tabulated: 0.5·k_i* of (3.16) on the dominant mode", short="I", space=f"{_SPACES}:integral_space",
           exports_c=True, parameter_file="integral.yaml"),
    _entry("ppf", "Positive position feedback + integral",
           "positive_position_feedback:PositivePositionFeedback:PositivePositionFeedbackParams", "ppf_controller",
           "§3.4.2", "Table 3.2", space=f"{_SPACES}:ppf_space", table_3_8_row="PPF", exports_c=True,
           parameter_file="ppf.yaml"),
    _entry("irc", "Integral resonant control + integral",
           "integral_resonant_control:IntegralResonantControl:IntegralResonantControlParams", "irc_controller",
           "§3.4.3", "Table 3.3", space=f"{_SPACES}:irc_space", table_3_8_row="IRC", exports_c=True,
           parameter_file="irc.yaml"),
    _entry("iff", "Dual-sensor integral force feedback",
           "integral_force_feedback:IntegralForceFeedback:IntegralForceFeedbackParams", "iff_controller",
           "§3.4.4", "Table 3.4", space=f"{_SPACES}:iff_space", table_3_8_row="IFF", exports_c=True,
           parameter_file="iff.yaml"),
    _entry("psd", "Passive shunt damping + integral",
           "passive_shunt_damping:PassiveShuntDamping:PassiveShuntDampingParams", "psd_controller", "§3.4.5",
           "Table 3.5", space=f"{_SPACES}:psd_space", table_3_8_row="PSD", exports_c=True,
           parameter_file="psd.yaml"),
    _entry("di", "Damping integral", "damping_integral:DampingIntegral:DampingIntegralParams", "di_controller",
           "§3.4.6", "Table 3.6", space=f"{_SPACES}:di_space", table_3_8_row="DI", inner_law=True,
           exports_c=True, parameter_file="di.yaml"),
    _entry("mrc", "Model reference control", "model_reference:ModelReferenceControl:ModelReferenceParams",
           "mrc_controller", "§3.4.7", "Table 3.7", space=f"{_SPACES}:mrc_space", tuned_by_flatness=False,
           table_3_8_row="MRC", exports_c=True, parameter_file="mrc.yaml"),
    _entry("pi", "Modified PI control", "proportional_integral:ProportionalIntegral:ProportionalIntegralParams",
           "pi_controller", "§4.3.2", "Table 4.2", inner_law=True, exports_c=True, parameter_file="pi.yaml"),
    _entry("pi2", "PI² control with conditional-integrator anti-windup", "pi_squared:PISquared:PISquaredParams",
           "pi2_controller", "§3.6", "§3.6, (3.56)-(3.65)", short="PI²", exports_c=True, parameter_file="pi2.yaml"),
    _entry("feedforward", "Linear feed-forward u = r/K",
           "linear_feedforward:LinearFeedforward:LinearFeedforwardParams", "feedforward_controller", "(2.9)",
           "K = G_w(0) of the stage (2.9)", short="FF", exports_c=True, role="feedforward",
           parameter_file="feedforward.yaml"),
    _entry("rc", "Plug-in repetitive control", "repetitive_loop:RepetitiveLoop:RepetitiveSettings",
           "rc_controller", "§4.3.1", "Tables 4.2-4.4 (around PI)", short="RC", composition=True, exports_c=True,
           parameter_file="rc.yaml", generic=False, binding="nanopos_control.nodes.rc_controller_node:BINDINGS"),
    _entry("hysteresis", "Adaptive hysteresis compensation",
           "hysteresis_compensation:HysteresisCompensation:HysteresisCompensationParams", "hysteresis_compensator",
           "§2.3, §2.5, §2.7", "Table 2.1 (5.0 µm @ 5.0 Hz)", short="HC", role="feedforward", exports_c=True,
           parameter_file="hysteresis.yaml", generic=False),
    _entry("creep", "Creep compensation", "creep_compensation:CreepCompensation:CreepCompensationParams",
           "creep_compensator", "appendix C.4", "none tabulated: the stage node's creep (5 %, 1 s)", short="CC",
           role="feedforward", parameter_file="creep.yaml", generic=False),
    _entry("mrac", "Indirect model reference adaptive control", "mrac:ModelReferenceAdaptiveControl:MracParams",
           "mrac_controller", "§6.4, appendix E.1", "Table 6.2, §6.4.2", short="MRAC", package="nanopos_ident",
           exports_c=True, parameter_file="mrac.yaml", generic=False),
)

# Nodes that run no control law but ship a parameter file too (every node of the control suite has one).
OTHER_PARAMETER_FILES: dict[str, NodeRef] = {
    "identifier.yaml": NodeRef("nanopos_ident", "identifier", "identifier"),
}

_registry: dict[str, SchemeEntry] = {}
_plugins_loaded: set[str] = set()


def _entries() -> dict[str, SchemeEntry]:
    if not _registry:
        for entry in _BUILT_IN:
            _registry[entry.name] = entry
    for module in filter(None, (m.strip() for m in os.environ.get(PLUGIN_VARIABLE, "").split(","))):
        if module not in _plugins_loaded:
            _plugins_loaded.add(module)  # first: a module that registers imports this one again
            try:
                importlib.import_module(module)
            except ImportError as error:
                raise ImportError(f"{PLUGIN_VARIABLE}: scheme module {module!r} cannot be imported "
                                  f"({error})") from error
    return _registry


def register(entry: SchemeEntry, replace: bool = False) -> SchemeEntry:
    """Add `entry` (a new law); ValueError if the name is taken (unless `replace`)."""
    entries = _entries()
    if entry.name in entries and not replace and entries[entry.name] != entry:
        raise ValueError(f"scheme {entry.name!r} is already registered")
    entries[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Remove a registered scheme (tests); built-in ones stay."""
    if any(e.name == name for e in _BUILT_IN):
        raise ValueError(f"scheme {name!r} is built in")
    _entries().pop(name, None)


def built_in_names() -> tuple[str, ...]:
    """The schemes this module defines (not those registered by other modules)."""
    return tuple(e.name for e in _BUILT_IN)


def entries() -> tuple[SchemeEntry, ...]:
    """Every scheme, built-in ones first, in registry order."""
    return tuple(_entries().values())


def names(predicate: Callable[[SchemeEntry], bool] | None = None) -> tuple[str, ...]:
    return tuple(e.name for e in entries() if predicate is None or predicate(e))


def get(name: str) -> SchemeEntry:
    """The scheme called `name`; ValueError naming the choices otherwise."""
    try:
        return _entries()[name]
    except KeyError:
        raise ValueError(f"unknown scheme {name!r}; choose from {', '.join(_entries())}") from None


def tunable_names() -> tuple[str, ...]:
    """The schemes `nanopos tune` and `nanopos loop` take (those with a tuning space)."""
    return names(lambda e: e.tunable)


def export_names() -> tuple[str, ...]:
    """The schemes `nanopos export` writes as C."""
    return names(lambda e: e.exports_c)


def inner_law_names() -> tuple[str, ...]:
    """The laws rc_controller (and sweeps' RC points) take as the inner law (§4.3.1)."""
    return names(lambda e: e.inner_law)


def generic_names() -> tuple[str, ...]:
    """The schemes the generic controller node (law_controller) runs."""
    return names(lambda e: e.generic)


def node_name(scheme: str) -> str:
    """The controller node scheme `scheme` runs as."""
    return get(scheme).node.name


def scheme_of_node(node: str) -> SchemeEntry | None:
    """The scheme whose node is called `node` (None: not a scheme's node)."""
    return next((e for e in entries() if e.node.name == node), None)


# -- the README's scheme table ---------------------------------------------------------------
README_BEGIN = "<!-- scheme-table:begin -->"
README_NOTE = "<!-- generated from nanopos_control/schemes.py by scripts/write_scheme_params.py: edit there -->"
README_END = "<!-- scheme-table:end -->"


def readme_table() -> str:
    """The Markdown table of every scheme (the README's, between README_BEGIN and README_END)."""
    rows = ["| scheme | law | node (package) | thesis | default tuning | tune | inner of RC | C export | "
            "parameter file |", "|---|---|---|---|---|---|---|---|---|"]
    for e in entries():
        rows.append(
            f"| `{e.name}` | {e.title} | `{e.node.name}` ({e.node.package}) | {e.thesis_section} | "
            f"{e.thesis_tuning} | {'yes' if e.tunable else ''} | {'yes' if e.inner_law else ''} | "
            f"{'yes' if e.exports_c else ''} | "
            f"{f'`config/{e.parameter_file}`' if e.parameter_file else ''} |")
    return "\n".join(rows)


def readme_region() -> str:
    """The generated region of the README, markers included."""
    return f"{README_BEGIN}\n{README_NOTE}\n{readme_table()}\n{README_END}"


def replace_readme_region(text: str) -> str:
    """`text` (the README) with its scheme-table region regenerated; ValueError without markers."""
    start, end = text.find(README_BEGIN), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError("README.md has no scheme-table markers")
    return text[:start] + readme_region() + text[end + len(README_END):]
