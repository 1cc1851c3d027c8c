"""The names of the tunable schemes, importable without the laws (the command line's choices):
the schemes of the one registry (nanopos_control.schemes) that have a tuning space."""
from __future__ import annotations

from nanopos_control import schemes

# The built-in tunable schemes (with registered laws: `schemes.tunable_names()`, `tuning.scheme_names()`).
TUNABLE_SCHEMES: tuple[str, ...] = tuple(n for n in schemes.tunable_names() if n in schemes.built_in_names())
