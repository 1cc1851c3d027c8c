"""`nanopos tune` / `nanopos loop` on a python-control plant file (issue 23 item 1): a user-written law,
registered through NANOPOS_SCHEME_MODULES, tuned on a transfer-function plant in its own process; the
same numbers as the Python API on the same plant; bad plant files refused with a one-line reason."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import control
import pytest
import yaml

# The user's law: a class implementing the documented law protocol (controller_lti, measurement_channels,
# params), with its parameter space; and its registry entry (docs/schemes.md, "Adding a law").
KERNEL = '''
import math
from dataclasses import dataclass

import control

from nanopos_control.tuning.registry import SchemeSpace, Tunable
from nanopos_plant.models.presets import as_preset


@dataclass(frozen=True)
class LeakyIntegralParams:
    integral_gain: float  # k, V/(m s)

    def validated(self):
        if not self.integral_gain > 0:
            raise ValueError("integral_gain must be > 0")
        return self


class LeakyIntegral:
    """u = k/(s + a)(r - y) with a = 2 pi 1 Hz: written without any nanopos base class."""

    measurement_channels = ("displacement",)

    def __init__(self, params, sample_rate_hz):
        self.params = params.validated()

    def controller_lti(self):
        k, a = self.params.integral_gain, 2.0 * math.pi
        return control.ss([[-a]], [[k, -k]], [[1.0]], [[0.0, 0.0]])


def space(preset):
    """Bounds from the dominant mode's (3.16) limit, read off the plant (a python-control one too)."""
    modes = as_preset(preset).config.active_model().modes
    m = max(modes, key=lambda m: m.gain / (2.0 * m.damping * m.natural_frequency**2))
    k_star = 2.0 * m.damping * m.natural_frequency**3 / m.gain
    return SchemeSpace((Tunable("integral_gain", 0.01 * k_star, 2.0 * k_star, 0.1 * k_star),), {})


def defaults(preset):
    return LeakyIntegralParams(0.1 * space(preset).tunables[0].upper / 2.0)
'''

ENTRY = '''
from nanopos_control import schemes

ENTRY = schemes.register(schemes.SchemeEntry(
    "leaky_test", "Leaky integral (a user's law)", "leaky_law:LeakyIntegral", "leaky_law:LeakyIntegralParams",
    schemes.generic_node("leaky_test"), "none (a user law)", "0.05 k*", space="leaky_law:space",
    defaults="leaky_law:defaults", parameter_file="leaky_test.yaml",
    docs={"integral_gain": ("integral gain k of u = k/(s + a)(r - y)", "V/(m s)", 0.0, 1e14)}), replace=True)
'''

MODE = (2.54, 0.0196, 10430.0876)  # Table 3.1's dominant mode (β m/(s² V), ζ, ω rad/s), (3.2)


def _plant_um() -> control.TransferFunction:
    beta, zeta, omega = MODE
    return control.tf([beta * 1e6], [1.0, 2 * zeta * omega, omega**2])  # µm/V


@pytest.fixture
def user_law(tmp_path, monkeypatch):
    (tmp_path / "leaky_law.py").write_text(textwrap.dedent(KERNEL))
    (tmp_path / "leaky_law_scheme.py").write_text(textwrap.dedent(ENTRY))
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    from nanopos_control import schemes

    importlib.import_module("leaky_law_scheme")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(tmp_path), env.get("PYTHONPATH", "")]))
    env[schemes.PLUGIN_VARIABLE] = "leaky_law_scheme"
    try:
        yield env
    finally:
        schemes.unregister("leaky_test")
        for module in ("leaky_law_scheme", "leaky_law"):
            sys.modules.pop(module, None)


def _plant_file(path: Path, **extra) -> Path:
    g = _plant_um()
    content = {"transfer_function": {"num": [float(x) for x in g.num[0][0]], "den": [float(x) for x in g.den[0][0]]},
               "input_unit": "V", "output_unit": "um", "sample_rate_hz": 100000.0, "name": "one mode",
               "filters": {"cutoff_hz": 20000.0, "order": 2}, **extra}
    path.write_text(yaml.safe_dump(content))
    return path


def _nanopos(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", *args], env=env, capture_output=True,
                          text=True, timeout=300)


def test_a_user_law_is_tuned_on_a_python_control_plant_file_by_the_cli_as_by_the_api(user_law, tmp_path):
    from nanopos_control.analysis import lti_plant
    from nanopos_control.tuning import tune

    plant_file = _plant_file(tmp_path / "plant.yaml")
    done = _nanopos(user_law, "tune", "leaky_test", "--plant", str(plant_file), "--method", "grid", "--json")
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document["plant"] == "one mode" and document["measures"]["stable"]
    # the API on the same plant, built from the system in code (units stated): the same optimum — the same
    # grid over the same bounds, so the same point; the cost to 1e-9 (one computation, two processes)
    api = tune("leaky_test", lti_plant(_plant_um(), input_unit="V", output_unit="um", sample_rate_hz=1e5,
                                       filter_cutoff_hz=20e3, name="one mode"), method="grid")
    assert document["values"]["integral_gain"] == pytest.approx(api.values["integral_gain"], rel=1e-12)
    assert document["cost"] == pytest.approx(api.cost, rel=1e-9)
    assert document["measures"]["bandwidth_hz"] == pytest.approx(api.measures.bandwidth_hz, rel=1e-9)
    # the tuned law shown by `nanopos loop` on the same file: the same measures
    gain = document["values"]["integral_gain"]
    shown = _nanopos(user_law, "loop", "leaky_test", "--plant", str(plant_file), "--set", f"integral_gain={gain!r}",
                     "--json")
    assert shown.returncode == 0, shown.stderr
    loop = json.loads(shown.stdout)
    for name in ("bandwidth_hz", "h2_noise", "hinf_disturbance", "phase_margin_deg", "max_pole_real"):
        assert loop["measures"][name] == pytest.approx(document["measures"][name], rel=1e-9), name


def test_the_cli_refuses_what_a_python_control_plant_cannot_do_with_one_line(user_law, tmp_path):
    plant_file = _plant_file(tmp_path / "plant.yaml")
    written = _nanopos(user_law, "tune", "integral", "--plant", str(plant_file), "--method", "grid",
                       "--write-params", str(tmp_path / "p.yaml"))
    assert written.returncode == 1 and "cannot run" in written.stderr and "Traceback" not in written.stderr
    assert not (tmp_path / "p.yaml").exists()
    unfilled = _nanopos(user_law, "loop", "leaky_test", "--plant", str(plant_file))
    assert unfilled.returncode == 1 and "give integral_gain with --params or --set" in unfilled.stderr
    bad = _plant_file(tmp_path / "bad.yaml", output_unit="parsec")
    refused = _nanopos(user_law, "tune", "integral", "--plant", str(bad))
    assert refused.returncode == 1 and "Traceback" not in refused.stderr
    assert "output_unit 'parsec' is not a unit" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) <= 2  # the progress line is not printed: the reason alone
    unused = _nanopos(user_law, "tune", "integral", "--plant", str(plant_file), "--method", "grid", "--thesis-plant")
    assert unused.returncode == 0 and "--thesis-plant is not used" in unused.stderr
