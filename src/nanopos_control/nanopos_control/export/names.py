"""The names of the exportable schemes, importable without the laws (the command line's choices);
`schemes.export_scheme` builds each of them."""
from __future__ import annotations

# The LTI laws of chapters 3 and 4 (the tuning registry's schemes, then the modified PI law of §4.3.2),
# then PI² with its anti-windup (§3.6), the linear feed-forward u = r/K (2.9) and plug-in repetitive
# control around PI or DI (§4.3.1).
EXPORT_SCHEMES: tuple[str, ...] = ("integral", "ppf", "irc", "iff", "psd", "di", "mrc", "pi", "pi2", "feedforward",
                                   "rc", "hysteresis", "mrac")
