"""The names of the tunable schemes, importable without the laws (the command line's choices):
the schemes of the one registry (nanopos_control.schemes) that have a tuning space."""
from __future__ import annotations

from nanopos_control import schemes

# The built-in tunable schemes at import (a law registered later is in `schemes.tunable_names()`).
TUNABLE_SCHEMES: tuple[str, ...] = schemes.tunable_names()
