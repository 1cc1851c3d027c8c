"""The names of the exportable schemes, importable without the laws (the command line's choices);
`schemes.export_scheme` builds each of them."""
from __future__ import annotations

from nanopos_control import schemes

# The registry's schemes that export to C (nanopos_control.schemes, `exports_c`), in its order: the LTI
# laws of chapters 3 and 4 (the tuning registry's schemes, then the modified PI law of §4.3.2), then PI²
# with its anti-windup (§3.6), the linear feed-forward u = r/K (2.9), plug-in repetitive control
# around PI or DI (§4.3.1), the CH hysteresis compensation with fixed estimates (§2.3) and the MRAC (§6.4).
EXPORT_SCHEMES: tuple[str, ...] = tuple(n for n in schemes.export_names() if n in schemes.built_in_names())
