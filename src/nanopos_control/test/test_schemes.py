"""The one scheme registry (issue 22 item 2), without ROS: what it lists, that the places that used
to keep their own lists now give exactly the registry's, and that reading it costs no heavy import."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest

from nanopos_control import schemes


def test_every_entry_resolves_its_classes_and_tuning_space():
    for entry in schemes.entries():
        law, params = entry.law_class(), entry.params_class()
        assert dataclasses.is_dataclass(params), entry.name
        assert callable(law), entry.name
        if entry.tunable:
            space = entry.space_function()("table_3_1")
            fields = {f.name for f in dataclasses.fields(params)}
            assert {t.name for t in space.tunables} | set(space.fixed) <= fields, entry.name


def test_the_old_lists_are_the_registry():
    from nanopos_control.export import EXPORT_SCHEMES
    from nanopos_control.reproductions.chapter3 import SCHEME_OF_ROW, THESIS_TABLE_3_8
    from nanopos_control.tuning import SCHEMES, get_scheme, scheme_names
    from nanopos_control.tuning.names import TUNABLE_SCHEMES

    # the names and order the command line offered before the registry (behaviour unchanged)
    assert TUNABLE_SCHEMES == scheme_names() == tuple(SCHEMES) == ("integral", "ppf", "irc", "iff", "psd", "di",
                                                                   "mrc")
    assert EXPORT_SCHEMES == ("integral", "ppf", "irc", "iff", "psd", "di", "mrc", "pi", "pi2", "feedforward", "rc",
                              "hysteresis", "mrac")
    from nanopos_control.export.schemes import export_scheme

    for name in EXPORT_SCHEMES:  # the registry's `exports_c` and the exporter agree both ways
        assert export_scheme(name).name == name
    for name in set(schemes.built_in_names()) - set(EXPORT_SCHEMES):
        with pytest.raises(ValueError, match="cannot be exported"):
            export_scheme(name)
    assert set(SCHEME_OF_ROW) == set(THESIS_TABLE_3_8)  # every Table 3.8 row has its scheme
    for name in scheme_names():
        scheme, entry = get_scheme(name), schemes.get(name)
        assert (scheme.law_class, scheme.params_class, scheme.thesis_section) == (
            entry.law_class(), entry.params_class(), entry.thesis_section)
    assert not get_scheme("mrc").tuned_by_flatness


def test_unknown_scheme_names_the_choices():
    with pytest.raises(ValueError, match="unknown scheme 'pid'; choose from integral, ppf"):
        schemes.get("pid")


def test_an_entry_that_cannot_be_consistent_is_refused():
    node = schemes.generic_node("bad")
    with pytest.raises(ValueError, match="identifier"):
        schemes.SchemeEntry("bad-name", "t", "m:L", "m:P", node, "§0", "none")
    with pytest.raises(ValueError, match="composition cannot be an inner law"):
        schemes.SchemeEntry("bad", "t", "m:L", "m:P", node, "§0", "none", inner_law=True, composition=True)
    with pytest.raises(ValueError, match="already registered"):
        schemes.register(dataclasses.replace(schemes.get("di"), title="another DI"))
    with pytest.raises(ValueError, match="built in"):
        schemes.unregister("di")


def test_reading_the_registry_imports_nothing_heavy():
    probe = ("import json, sys\n"
             "from nanopos_control import schemes\n"
             "from nanopos_control.tuning.names import TUNABLE_SCHEMES\n"
             "from nanopos_control.export.names import EXPORT_SCHEMES\n"
             "schemes.readme_table(); [e.field_names for e in schemes.entries()]\n"
             "print(json.dumps(sorted(m for m in ('numpy', 'control', 'scipy', 'rclpy') if m in sys.modules)))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []


def test_a_scheme_module_that_cannot_be_imported_is_named():
    import os

    env = {**os.environ, schemes.PLUGIN_VARIABLE: "no_such_scheme_module"}
    done = subprocess.run([sys.executable, "-c", "from nanopos_control import schemes; schemes.entries()"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "NANOPOS_SCHEME_MODULES: scheme module 'no_such_scheme_module' cannot be imported" in done.stderr
