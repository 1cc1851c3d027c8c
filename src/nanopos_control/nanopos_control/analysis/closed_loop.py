"""Closed loops of a linear control law and an LTI stage, in the general structure of fig. 3.7.

The stage is a *generalised plant* (`LoopPlant`): inputs `u` (the controller output, V at the
u_a scale), `d_u` (the input disturbance of (3.1)/(3.11), V, added at the actuator) and one
sensor-noise input `n_<channel>` per measured channel (added to the physical signal before its
sensor filter, like n_y in fig. 3.3); outputs `w` (the true displacement, m) and the measured
channels, named like `StageSample` fields. A law (`LinearControlLaw.controller_lti()`, inputs
[r, *measurement_channels], output u) closes the loop on the measured channels.

In the thesis' notation, the law's continuous form together with the stage's W_r, W_a gives
C(s) and F(s) of (3.6); the transfer functions below are (3.7)–(3.12) of that structure:

    T:   r → w            (3.8)      E = 1 − T  (3.10)
    N:   n_channel → w    (3.9)      D: d_u → w (3.12)
    S_I = 1/(1 + L)       (3.11)     S_O = (I + L_O)⁻¹ (3.7)

with L the loop gain broken at the controller output u (scalar: one actuator) and L_O the loop
matrix broken at the measured channels. Everything here is continuous-time, as in the thesis'
analysis; the sampled law approximates it (Tustin) well below fs/2.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
import scipy.linalg

CONTROL_INPUT = "u"  # controller output, V (u_a scale)
DISTURBANCE_INPUT = "d_u"  # input disturbance at the actuator, V (3.1)
TRUE_DISPLACEMENT = "w"  # physical displacement, m


def noise_input(channel: str) -> str:
    """Name of the sensor-noise input of a measured channel: `n_<channel>`."""
    return f"n_{channel}"


@dataclass(frozen=True)
class LoopPlant:
    """The stage as the analysis sees it: a generalised plant (fig. 3.3 / fig. 3.7), SI units.

    `system` has inputs `u`, `d_u`, then `n_<channel>` for the channels whose sensor noise it
    models, and outputs `w`, `<channel>`…, where the channels are the measured `StageSample`
    fields it provides (in `channels` order). The path
    u → channel must be strictly proper (the ADC samples a filtered signal), so closing the loop
    has no algebraic loop.

    `requirements` are the stage settings the plant was built with (e.g. the filter cut-off);
    `rebuild`, when present, builds the same stage with other settings — the analysis uses it
    to honour a law's `stage_requirements()` (DI sets the filter cut-off, PSD the shunt).
    """

    system: control.StateSpace
    channels: tuple[str, ...]
    name: str = ""
    requirements: Mapping[str, Any] = field(default_factory=dict)
    rebuild: Callable[[Mapping[str, Any]], LoopPlant] | None = field(default=None, compare=False)
    sample_rate_hz: float | None = None  # the preset's loop rate; sets the default frequency grid
    # G(s), V → m, of a python-control plant (`plants.lti_plant`): its modes place a scheme's search bounds
    structure: control.StateSpace | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        labels = list(self.system.input_labels)
        allowed_noise = {noise_input(c) for c in self.channels}
        if labels[:2] != [CONTROL_INPUT, DISTURBANCE_INPUT] or not set(labels[2:]) <= allowed_noise:
            raise ValueError(
                f"LoopPlant inputs must be ['u', 'd_u', n_<channel>…] for channels {list(self.channels)}, "
                f"got {labels}"
            )
        expected_out = [TRUE_DISPLACEMENT, *self.channels]
        if list(self.system.output_labels) != expected_out:
            raise ValueError(f"LoopPlant outputs must be {expected_out}, got {list(self.system.output_labels)}")
        d_yu = np.asarray(self.system.D)[1:, 0]
        if np.any(d_yu != 0):
            raise ValueError("LoopPlant path u → measured channels must be strictly proper (D = 0)")

    @property
    def noise_inputs(self) -> tuple[str, ...]:
        """The sensor-noise inputs `n_<channel>` this plant models."""
        return tuple(self.system.input_labels[2:])

    def with_requirements(self, requirements: Mapping[str, Any]) -> LoopPlant:
        """This stage with `requirements` applied (self when they are already in force)."""
        merged = {**self.requirements, **requirements}
        if all(self.requirements.get(k) == v for k, v in requirements.items()):
            return self
        if self.rebuild is None:
            raise ValueError(
                f"plant {self.name or '(unnamed)'} cannot apply stage requirements {dict(requirements)}: "
                "it was built without a rebuild function"
            )
        return self.rebuild(merged)

    @classmethod
    def from_blocks(
        cls,
        *,
        actuation: control.StateSpace | control.TransferFunction,
        physical: Mapping[str, control.StateSpace | control.TransferFunction],
        sensors: Mapping[str, tuple[str, control.StateSpace | control.TransferFunction]],
        actuator: control.StateSpace | control.TransferFunction | None = None,
        name: str = "",
        requirements: Mapping[str, Any] | None = None,
        rebuild: Callable[[Mapping[str, Any]], LoopPlant] | None = None,
        sample_rate_hz: float | None = None,
        structure: control.StateSpace | None = None,
    ) -> LoopPlant:
        """Compose a LoopPlant from SISO blocks of fig. 3.3.

        actuation: u → u_s, the reconstruction filter and amplifier W_r (V → V).
        actuator:  (u_s + d_u) → u_e, what lies between the amplifier and the piezo's electrical
                   input (the shunt's filter W_s of §3.4.5); identity when None.
        physical:  name → SISO block from u_e to a physical signal; must contain "w" (G_w of
                   (3.2)); others e.g. "v_f" (G_f, (3.4)) or "q" (G_q, (3.3)).
        sensors:   channel → (physical signal name, W_a): the measured channel is W_a applied to
                   the physical signal plus that channel's sensor noise.
        """
        if TRUE_DISPLACEMENT not in physical:
            raise ValueError("physical blocks must include 'w' (G_w of (3.2))")
        blocks: list[Any] = []
        blocks.append(control.ss(actuation, inputs=[CONTROL_INPUT], outputs=["u_s"], name="actuation"))
        blocks.append(control.summing_junction(inputs=["u_s", DISTURBANCE_INPUT], output="u_sd", name="sum_d"))
        act = actuator if actuator is not None else control.ss([], [], [], [[1.0]])
        blocks.append(control.ss(act, inputs=["u_sd"], outputs=["u_e"], name="actuator"))
        for phys_name, g in physical.items():
            blocks.append(control.ss(g, inputs=["u_e"], outputs=[phys_name], name=f"G_{phys_name}"))
        channels = tuple(sensors)
        for channel, (phys_name, w_a) in sensors.items():
            if phys_name not in physical:
                raise ValueError(f"sensor {channel!r} reads unknown physical signal {phys_name!r}")
            blocks.append(
                control.summing_junction(
                    inputs=[phys_name, noise_input(channel)], output=f"{channel}_noisy", name=f"sum_{channel}"
                )
            )
            blocks.append(control.ss(w_a, inputs=[f"{channel}_noisy"], outputs=[channel], name=f"W_{channel}"))
        inputs = [CONTROL_INPUT, DISTURBANCE_INPUT, *(noise_input(c) for c in channels)]
        outputs = [TRUE_DISPLACEMENT, *channels]
        system = control.interconnect(blocks, inplist=inputs, outlist=outputs, inputs=inputs, outputs=outputs)
        return cls(
            system=system,
            channels=channels,
            name=name,
            requirements=dict(requirements or {}),
            rebuild=rebuild,
            sample_rate_hz=sample_rate_hz,
            structure=structure,
        )


@dataclass(frozen=True)
class ClosedLoopLTI:
    """A law's continuous form closed around a LoopPlant, with the maps of (3.7)–(3.12).

    `system`: inputs [r, d_u, n_<channel>…], outputs [w, u, <channel>…]. The law must read
    only channels the plant provides.
    """

    plant: LoopPlant
    controller: control.StateSpace  # inputs [r, *channels of the law], output u
    system: control.StateSpace
    loop_gain: control.StateSpace  # L(s) at the controller output, negative-feedback convention
    law_channels: tuple[str, ...]

    # -- transfer functions of fig. 3.7 ---------------------------------------------------
    def _siso(self, output: str, input_: str) -> control.StateSpace:
        i = list(self.system.output_labels).index(output)
        j = list(self.system.input_labels).index(input_)
        return control.ss(self.system[i, j])

    @property
    def T(self) -> control.StateSpace:  # noqa: N802 — thesis symbol
        """Complementary sensitivity T(s): r → w (3.8)."""
        return self._siso(TRUE_DISPLACEMENT, "r")

    @property
    def E(self) -> control.StateSpace:  # noqa: N802
        """Tracking-error map E(s) = 1 − T(s): r → ε = r − w (3.10)."""
        return control.ss(control.ss([], [], [], [[1.0]]) - self.T)

    @property
    def D(self) -> control.StateSpace:  # noqa: N802
        """Disturbance map D(s): d_u (V) → w (m) (3.12)."""
        return self._siso(TRUE_DISPLACEMENT, DISTURBANCE_INPUT)

    def N(self, channel: str = "displacement") -> control.StateSpace:  # noqa: N802
        """Noise map N(s) from the sensor noise of `channel` to w (3.9); sign included."""
        if noise_input(channel) not in self.plant.noise_inputs:
            raise ValueError(f"plant {self.plant.name or '(unnamed)'} models no sensor noise on {channel!r}")
        return self._siso(TRUE_DISPLACEMENT, noise_input(channel))

    @property
    def S_I(self) -> control.StateSpace:  # noqa: N802
        """Input sensitivity S_I(s) = 1/(1 + L(s)) (3.11), loop broken at the controller output."""
        return control.ss(control.feedback(control.ss([], [], [], [[1.0]]), self.loop_gain))

    @property
    def S_O(self) -> control.StateSpace:  # noqa: N802
        """Output sensitivity matrix (I + L_O)⁻¹ (3.7), loop broken at the law's measured channels."""
        k_y = self.controller[0, 1:]
        p_y = self._plant_to_channels()
        l_o = control.ss(-(p_y * k_y))  # n × n loop, negative-feedback convention
        eye = control.ss([], [], [], np.eye(len(self.law_channels)))
        return control.ss(control.feedback(eye, l_o))

    def _plant_to_channels(self) -> control.StateSpace:
        out_idx = [list(self.plant.system.output_labels).index(c) for c in self.law_channels]
        return control.ss(self.plant.system[out_idx, 0])

    # -- conveniences ------------------------------------------------------------------------
    def poles(self) -> np.ndarray:
        """Closed-loop poles (eigenvalues of the closed-loop state matrix), rad/s."""
        return np.linalg.eigvals(np.asarray(self.system.A)) if self.system.nstates else np.zeros(0, complex)

    def loop_contributions(self, omega: np.ndarray) -> dict[str, np.ndarray]:
        """Per-channel parts L_i(jω) of the loop gain (L = Σ L_i), as used by (3.13)."""
        k_y = self.controller[0, 1:]
        p_y = self._plant_to_channels()
        out: dict[str, np.ndarray] = {}
        for i, channel in enumerate(self.law_channels):
            k_resp = np.asarray(k_y[0, i](1j * omega)).reshape(-1)
            p_resp = np.asarray(p_y[i, 0](1j * omega)).reshape(-1)
            out[channel] = -k_resp * p_resp
        return out


def balanced(sys: control.StateSpace) -> control.StateSpace:
    """The same system after a diagonal similarity scaling that balances A (scipy
    `matrix_balance`, no permutation); signal names are kept.

    SI closed loops mix states of ~1e-8 m with controller states of ~1 V and gains up to ~1e14;
    unbalanced, python-control's frequency evaluation of such a loop loses all accuracy (the
    IFF loop of Table 3.4 came out 40 dB low). Balancing makes every later step well scaled.
    """
    a = np.asarray(sys.A, dtype=float)
    if a.size == 0:
        return sys
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    a = a * (1.0 / scale)[:, None] * scale[None, :]
    b = np.asarray(sys.B, dtype=float) / scale[:, None]
    c = np.asarray(sys.C, dtype=float) * scale[None, :]
    return control.ss(
        a, b, c, np.asarray(sys.D, dtype=float), inputs=list(sys.input_labels), outputs=list(sys.output_labels)
    )


def _law_lti(law: Any) -> tuple[control.StateSpace, tuple[str, ...]]:
    channels = tuple(law.measurement_channels)
    k = control.ss(law.controller_lti())
    if k.ninputs != 1 + len(channels) or k.noutputs != 1:
        raise ValueError(
            f"{type(law).__name__}.controller_lti() must have inputs [r, {', '.join(channels)}] and one output"
        )
    return control.ss(k, inputs=["r", *channels], outputs=[CONTROL_INPUT], name="law"), channels


def resolve_plant(plant: Any, law: Any | None = None) -> LoopPlant:
    """The LoopPlant of `plant` in any of its forms (`nanopos_control.analysis.plants`: a preset name,
    a StagePreset, a stage YAML file, a python-control TransferFunction/StateSpace read as u in V →
    displacement in m (state other units with `plants.lti_plant`), a python-control plant file,
    `module:attribute`, or a LoopPlant), with the law's `stage_requirements()` applied (e.g. the DI
    filter cut-off). The one conversion every analysis and tuning entry point uses."""
    from nanopos_control.analysis.plants import plant_source

    source = plant_source(plant)
    if not isinstance(source, LoopPlant):
        from nanopos_control.analysis.stage import loop_plant

        source = loop_plant(source)
    if law is not None:
        requirements = law.stage_requirements() if hasattr(law, "stage_requirements") else {}
        if requirements:
            source = source.with_requirements(requirements)
    return source


def close_loop(law: Any, plant: Any) -> ClosedLoopLTI:
    """Close `law` (anything with `controller_lti()` and `measurement_channels`) around `plant`.

    `law`: a law object of the documented protocol — `controller_lti()` (python-control, inputs
    [r (m), *measurement_channels (SI)], output u (V)), `measurement_channels` (StageSample field
    names), optionally `stage_requirements()`. `plant`: any form `resolve_plant` takes (preset name,
    StagePreset, stage file, python-control system V → m or plant file, LoopPlant); the law's stage
    requirements are applied first. Raises ValueError if the law reads a channel the plant
    does not provide.
    """
    lp = resolve_plant(plant, law)
    k, channels = _law_lti(law)
    missing = [c for c in channels if c not in lp.channels]
    if missing:
        raise ValueError(f"law reads channels {missing} that plant {lp.name or '(unnamed)'} does not provide")
    inputs = ["r", DISTURBANCE_INPUT, *lp.noise_inputs]
    outputs = [TRUE_DISPLACEMENT, CONTROL_INPUT, *lp.channels]
    plant_sys = control.ss(lp.system, name="plant")
    system = balanced(
        control.interconnect([k, plant_sys], inplist=inputs, outlist=outputs, inputs=inputs, outputs=outputs)
    )
    # loop gain at u: L = −K_y P_y (the law adds its feedback with its own sign)
    if channels:
        out_idx = [list(lp.system.output_labels).index(c) for c in channels]
        p_y = control.ss(lp.system[out_idx, 0])
        k_y = control.ss(k[0, 1:])
        loop_gain = balanced(control.ss(-(k_y * p_y)))
    else:  # a pure feed-forward law (2.9) closes no loop: L = 0
        loop_gain = control.ss(control.tf([0.0], [1.0]))
    return ClosedLoopLTI(plant=lp, controller=k, system=system, loop_gain=loop_gain, law_channels=channels)
