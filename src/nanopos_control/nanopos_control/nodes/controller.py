"""The generic controller node: one control law (nanopos_control.laws) as a ROS node.

A thin `<scheme>_controller_node.py` binds a law class, its Params dataclass, the documentation of
each field (description, unit, range) and the thesis tuning as defaults (`LawBinding`); this base
does the rest:

- parameters: the law's params dataclass fields (`specs_from_dataclass`), plus `axis`,
  `sample_rate_hz` and `frame_size` (read-only, must equal the stage's), `plant_preset` (the stage
  model the closed-loop check uses; default the chapter's stage), `check_stability`,
  `stage_node` (distributed mode: where the law's stage requirements are set);
- validation: a change builds the new params (their `validated()` names the field and the
  equation), the new law (sample-rate checks), and — with `check_stability` — closes the loop on
  `plant_preset` with the law's stage requirements and rejects an unstable loop naming the pole:
  "integral_gain 9e+12 makes the loop unstable: closed-loop pole at +1.1e+04 rad/s (…)";
  the old values stay in force;
- application: at the next frame boundary the law's params are swapped (`set_params`, state kept)
  and changed stage requirements (DI's filter cut-off, PSD's shunt) are set on the stage node;
- topics: publishes /<axis>/actuation (nanopos_msgs/ActuationFrame) every frame; in the
  distributed mode (the node in its own process) it also subscribes /<axis>/reference and
  /<axis>/lockstep/measurement and answers every y_k with u_k on /<axis>/lockstep/actuation, and
  announces its law (LTI form) on /<axis>/controller_law (latched) at start and after each change,
  so the stage can reject a stage change that would make the loop unstable (stage_gate).

Bad input (distributed mode; issue 26 item 2). Every frame is checked before it reaches the law
(nanopos_plant.frame_checks) and a bad one is dropped and counted by kind in the /diagnostics values
(`rejected_malformed`, `rejected_wrong_rate`, `rejected_off_grid`, `rejected_nonfinite`,
`rejected_stale`, `rejected_ahead`), the status WARN for 5 s with the reason:
- a y_k must have one sample in every channel, this node's fs and finite values (true_displacement,
  simulation truth, excepted), and be the next sample (k = the last answered + 1; a repeat of the
  last one is answered again). The stage sends y_k only after it has u_{k-1}, so a later k is not
  from the loop and is dropped, not kept;
- a reference frame must have N = frame_size samples in r, ṙ, r̈, start on the frame grid, have
  this node's fs and finite values, and lie in the window from the loop's present frame to
  REFERENCE_WINDOW_FRAMES (1000) frames ahead; a frame sent again replaces the one held;
- a y_k that waits REFERENCE_TIMEOUT_S (1 s) for a reference frame that never came (lost in a
  flood: the trajectory sends each frame once) runs that frame on the last reference held
  (`missing_reference_frames`, WARN) rather than stall the loop.
A law whose output u_k is NaN or Inf (its state overflowed) is reset to rest and the node answers
0 V — the stage's own safe value, where holding the last u could hold a run-away one at the rails —
and runs on from rest (`law_resets`; /diagnostics ERROR with the sample and reason for 5 s).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

# the ROS-free parts, importable from here as before (scheme node modules, nanopos_tools.names)
from nanopos_control.law_binding import Docs as Docs
from nanopos_control.law_binding import LawBinding as LawBinding
from nanopos_control.law_binding import base_specs as base_specs
from nanopos_control.law_binding import law_specs as law_specs
from nanopos_control.law_binding import positive as positive
from nanopos_control.law_ports import LawPort as LawPort
from nanopos_control.laws.base import LinearControlLaw
from nanopos_msgs.msg import ActuationFrame, ControllerLaw, ReferenceFrame, StageMeasurementFrame
from nanopos_plant import frame_checks
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples import ReferenceSample, StageSample
from nanopos_plant.nodes import frames, startup, topics
from nanopos_plant.nodes.common import (
    STATUS_ERROR,
    STATUS_OK,
    STATUS_WARN,
    NanoposNode,
    params_from_values,
    run_node_loop,
)
from nanopos_plant.nodes.lockstep import DRAIN_PERIOD_S, LockstepCallbackGroup, LockstepWait, drain

# Frame intake of the distributed lockstep (issue 26 item 2). Reference frames are kept from the
# loop's present frame up to this many frames ahead (the trajectory runs `lead_frames`, default 10,
# ahead; at most 1000 x N samples are held); frames outside are dropped and counted.
REFERENCE_WINDOW_FRAMES = 1000
# A y_k whose r_k has not come after this long (wall time) runs on the held reference (see
# _reference_overdue): below the stage's default actuation_timeout_s (2 s), far above the
# trajectory's normal lead (its frames arrive ~10 frames, a few ms, before they are needed).
REFERENCE_TIMEOUT_S = 1.0
INTAKE_HOLD_S = 5.0  # /diagnostics stays WARN this long after a rejected or missing frame
LAW_RESET_HOLD_S = 5.0  # ... and ERROR this long after the law was reset (non-finite output)


class ControllerNode(NanoposNode):
    """Base of the scheme controller nodes (see the module docstring)."""

    binding: LawBinding  # set by each scheme class; choose_binding() may set it per instance
    default_name: ClassVar[str] = "controller"

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name or self.default_name, base_specs(self.binding), **kwargs)
        self.choose_binding()  # hook: a read-only parameter may pick the law (e.g. RC's inner law)
        binding = self.binding
        self.declare_specs(law_specs(binding, get_preset(str(self.get_parameter("plant_preset").value))))
        values = self.parameter_values()
        self.sample_rate_hz = float(values["sample_rate_hz"])
        self.frame_size = int(values["frame_size"])
        self.axis = str(values["axis"])
        self.law = self._check(values, None)
        self.port = LawPort(self.law)
        self._applied = values
        self._dac_gain = _amplifier_gain(values)  # DAC value = u / gain (cached: get_preset builds the stage)
        # composed mode: the loop node sets this to forward stage requirements in-process
        self.on_requirements: Callable[[dict[str, Any]], None] | None = None
        # composed mode: the other nodes of the loop by name (the loop sets it; empty when run alone)
        self.composed_peers: dict[str, NanoposNode] = {}
        # the loop's next sample index (for the log of applied changes); the composed loop sets it
        self.sample_index: Callable[[], int] = lambda: self._next_k
        self._actuation_pub = self.create_publisher(
            ActuationFrame, topics.node_topic(self.axis, topics.ACTUATION), topics.frame_qos())
        self._stage_client: AsyncParameterClient | None = None
        # reference frames by frame index j = k0 // N: (k0, the frame's samples, built once per frame)
        self._refs: dict[int, tuple[int, list[ReferenceSample]]] = {}
        self._feedforward = binding.role == "feedforward"
        self._u_message = frames.ActuationSampleWriter(self.sample_rate_hz)  # u_k of the lockstep
        self._waiting: dict[int, StageSample] = {}  # y_k for k = _next_k only, until r_k is here
        # reference frames received but not yet needed: j -> (k0, r, ṙ, r̈ as lists), see _on_reference
        self._raw_refs: dict[int, tuple[int, list[float], list[float], list[float]]] = {}
        self._reference_wait: float | None = None  # since when y_{_next_k} waits for its r_k (monotonic)
        self._last_reference: ReferenceSample | None = None
        self.intake_rejections = frame_checks.RejectionCounts()
        self.missing_reference_frames = 0  # frames run on a held reference (_reference_overdue)
        self.law_resets = 0  # times the law's output went non-finite and the law was reset
        self._intake_reason = ""
        self._intake_event: float | None = None  # monotonic time of the latest rejected/missing frame
        self._law_reset_reason = ""
        self._law_reset_at: float | None = None
        self._intake_values: dict[str, Any] = {}  # the intake's counters (in every /diagnostics values)
        self._intake_status: tuple[int, str] | None = None  # the intake's WARN/ERROR while it lasts
        self._next_k = 0
        self._prepared_k = -1  # the sample whose u_k the law has prepared (pipelined lockstep)
        self._prepared_law: LinearControlLaw | None = None  # ... that law
        self._pipeline_key: tuple[Any, Any] | None = None  # (port, law) _pipeline_law was found for
        self._pipeline_law: LinearControlLaw | None = None  # the port's LTI law, None: no pipelining
        self._pipelined = 0  # samples answered the pipelined way (logged when the lockstep ends)
        self._answered = 0   # samples answered over the node's life (a resync moves _next_k back)
        self._last: tuple[int, ActuationFrame] | None = None
        self._resync_marker = ""  # the stage's last resync marker taken (_resync)
        self._lockstep_pub: Any = None
        self._frame_u: list[float] = []
        self._frame_k0 = 0
        self.set_status(STATUS_OK, f"{type(self.law).__name__} ready")
        self.get_logger().info(f"{self.get_name()} ready: {type(self.law).__name__} {self.law.params}")

    @property
    def applied(self) -> Mapping[str, Any]:
        """The parameter values in force (applied at the last frame boundary); not to be changed."""
        return self._applied

    @property
    def actuation_publisher(self) -> Any:
        """The publisher of /<axis>/actuation (a composed loop waits for its last frames' acks)."""
        return self._actuation_pub

    # -- hooks of the scheme nodes ------------------------------------------------------------
    def choose_binding(self) -> None:
        """Called after the base parameters are declared and before the law's: a scheme node may
        declare a read-only choice here and set `self.binding` from it. Default: nothing."""

    def on_frame(self, first_sample: int, n: int) -> None:
        """Called once per frame after its n samples from `first_sample` on were stepped (composed: by
        the loop after the frame is published; distributed: when the node's frame is complete), before
        the next frame boundary. Scheme nodes publish per-frame state (estimates) here. Default: nothing."""

    # -- parameters -----------------------------------------------------------------------
    def _params(self, values: Mapping[str, Any]) -> Any:
        return params_from_values(self.binding.params_type, values)

    def _check(self, values: Mapping[str, Any], old: Mapping[str, Any] | None) -> Any:
        """Build the law for `values` and check the closed loop; raise ValueError with the reason."""
        params = self._params(values)
        law = self.binding.law_type(params, float(values["sample_rate_hz"]))
        if values["check_stability"]:
            reason = self._instability(law, values, old)
            if reason is not None:
                raise ValueError(reason)
        return law

    def _instability(self, law: Any, values: Mapping[str, Any], old: Mapping[str, Any] | None) -> str | None:
        from nanopos_control.analysis import instability_reason

        plant: Any = str(values["plant_preset"])
        extra = self.extra_requirements(values)
        if extra:
            from nanopos_control.analysis import loop_plant

            plant = loop_plant(plant, {**extra, **law.stage_requirements()})
        return instability_reason(law, plant, self.changed_parameters(values, old), values=values,
                                  plant_name=str(values["plant_preset"]))

    def changed_parameters(self, values: Mapping[str, Any], old: Mapping[str, Any] | None) -> list[str]:
        """The law parameters (and the scheme's extra ones) that differ from `old` (none if no `old`)."""
        names = [f.name for f in dataclasses.fields(self.binding.params_type)] + [s.name for s in
                                                                                   self.binding.extra_specs]
        return [n for n in names if old is not None and old.get(n) != values[n]]

    def changed_names(self, values: Mapping[str, Any], old: Mapping[str, Any] | None) -> tuple[str, str]:
        """("integral_gain 9e+12", "makes") for the law parameters that differ from `old`."""
        from nanopos_control.analysis import changed_phrase

        return changed_phrase({n: values[n] for n in self.changed_parameters(values, old)})

    def validate_parameters(self, values: Mapping[str, Any]) -> None:
        self._check(values, self._applied)

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        old_requirements = self.stage_requirements()
        params = self._params(values)
        if params != self.law.params:
            if callable(getattr(self.law, "set_params", None)):
                self.law.set_params(params)  # state kept: bumpless at the frame boundary
            else:
                self.law = self.law.with_params(params)
                self.port.bind(self.law)
        if values["plant_preset"] != self._applied["plant_preset"]:
            self._dac_gain = _amplifier_gain(values)
        self._applied = dict(values)
        requirements = self.stage_requirements()
        self.get_logger().info(f"applied at sample {self.sample_index()}: {params}")
        self.publish_law()  # before the requirements: the stage checks them with this law
        if requirements != old_requirements:
            self._forward_requirements(requirements)

    def extra_requirements(self, values: Mapping[str, Any]) -> dict[str, Any]:
        extra = self.binding.extra_requirements
        return dict(extra(values)) if extra is not None else {}

    def stage_requirements(self) -> dict[str, Any]:
        """Stage parameters this law relies on (law.stage_requirements() plus the node's extras)."""
        get = getattr(self.law, "stage_requirements", None)
        return {**self.extra_requirements(self._applied), **(dict(get()) if callable(get) else {})}

    def _forward_requirements(self, requirements: dict[str, Any]) -> None:
        if not requirements:
            return
        if self.on_requirements is not None:
            self.on_requirements(requirements)
            return
        if self._stage_client is None:
            return
        future = self._stage_client.set_parameters(_as_parameters(requirements))

        def done(fut: Any) -> None:
            results = fut.result().results if fut.result() is not None else []
            for result in results:
                if not result.successful:
                    self.get_logger().error(f"the stage rejected {requirements}: {result.reason}")
                    self.set_status(STATUS_WARN, f"stage requirements rejected: {result.reason}")

        future.add_done_callback(done)

    def publish_law(self) -> None:
        """Distributed mode: this law's LTI form on /<axis>/controller_law (latched) for the stage's
        plant-change gate (nanopos_control.analysis.stage_gate); nothing in the composed mode, where
        the loop hands the stage the laws themselves."""
        publisher = getattr(self, "_law_pub", None)
        if publisher is None:
            return
        from nanopos_control.analysis.stage_gate import describe_law

        law = describe_law(self.law, self.get_fully_qualified_name(),
                           check_stability=bool(self._applied["check_stability"]))
        publisher.publish(ControllerLaw(**law.flat()))

    # -- frames --------------------------------------------------------------------------------
    def publish_actuation(self, frame: frames.ActuationArrays) -> None:
        self._actuation_pub.publish(frames.actuation_to_msg(frame))

    # -- the distributed lockstep --------------------------------------------------------------
    def _push_requirements_blocking(self, executor: SingleThreadedExecutor) -> bool:
        """Set this law's stage requirements on the stage before the loop starts (False: shut down)."""
        name = str(self._applied["stage_node"])
        self._stage_client = AsyncParameterClient(self, name)
        requirements = self.stage_requirements()
        if not requirements:
            return True
        last_log = time.monotonic()
        while rclpy.ok() and not self._stage_client.services_are_ready():
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() - last_log > 5.0:
                self.get_logger().warning(f"waiting for the stage node {name} to set {requirements}")
                last_log = time.monotonic()
        if not rclpy.ok():
            return False
        future = self._stage_client.set_parameters(_as_parameters(requirements))
        while rclpy.ok() and not future.done():
            executor.spin_once(timeout_sec=0.1)
        if not rclpy.ok():
            return False
        response = future.result()
        reasons = [r.reason for r in (response.results if response is not None else []) if not r.successful]
        if reasons or response is None:
            raise ValueError(f"the stage {name} rejected this law's requirements {requirements}: "
                             f"{'; '.join(reasons) or 'no reply'}")
        self.get_logger().info(f"stage requirements set on {name}: {requirements}")
        return True

    # -- frame intake (issue 26 item 2): every frame checked (nanopos_plant.frame_checks), a bad one
    # dropped and counted; references kept in a bounded window; y_k taken in sequence only ----------
    def _reject(self, rejection: frame_checks.Rejection) -> None:
        self.intake_rejections.add(rejection)
        self._note_intake(rejection.reason)

    def _note_intake(self, reason: str) -> None:
        self._intake_reason, self._intake_event = reason, time.monotonic()

    def _on_reference(self, msg: ReferenceFrame) -> None:
        n = self.frame_size
        problem = frame_checks.reference_frame_problem(msg, self.sample_rate_hz, n)
        k0 = int(msg.first_sample)
        if problem is None:
            j, now = k0 // n, self._next_k // n
            if j < now:
                problem = frame_checks.Rejection(frame_checks.STALE, f"reference frame at sample {k0}: the loop "
                                                 f"is at sample {self._next_k} already")
            elif j > now + REFERENCE_WINDOW_FRAMES:
                problem = frame_checks.Rejection(frame_checks.AHEAD, f"reference frame at sample {k0} is more than "
                                                 f"{REFERENCE_WINDOW_FRAMES} frames ahead of the loop "
                                                 f"(sample {self._next_k})")
        if problem is not None:
            self._reject(problem)
            return
        # kept as arrays (a buffer copy each): the samples are built when the loop first needs them,
        # so a flood of frames costs little (and at most REFERENCE_WINDOW_FRAMES + 2 are held)
        self._raw_refs[k0 // n] = (k0, msg.position.tolist(), msg.velocity.tolist(), msg.acceleration.tolist())
        self._refs.pop(k0 // n, None)  # a frame sent again replaces the one held (a restarted trajectory)
        self._process()

    def _on_measurement(self, msg: StageMeasurementFrame) -> None:
        problem = frame_checks.lockstep_measurement_problem(msg, self.sample_rate_hz)
        if problem is not None:
            self._reject(problem)
            return
        k = msg.first_sample
        law = self._prepared_law
        if k == self._prepared_k and law is not None and law.step_prepared:  # pipelined: y_k's term left
            self._prepared_k = -1
            u = law.finish_step([getattr(msg, name)[0] for name in law.measurement_channels])
            self._answer(k, u)
            law.complete_step()
            self._pipelined += 1
            self._prepare_next()
            return
        k = int(k)
        if msg.header.frame_id:  # a resync y_k: the stage (re)starts its lockstep here
            self._resync(k, msg.header.frame_id)
        if self._last is not None and k == self._last[0]:
            self._lockstep_pub.publish(self._last[1])  # the stage repeated y_k: our u_k was lost
            return
        if k != self._next_k:
            # The stage sends y_k only after it has u_{k-1}: a y_k for a later sample is not from the
            # loop, and answering it would run the law ahead of the stage (whose real y_k would then
            # be dropped as old: a stalled loop). One for an earlier sample is a late duplicate.
            kind = frame_checks.AHEAD if k > self._next_k else frame_checks.STALE
            self._reject(frame_checks.Rejection(kind, f"lockstep y_k {k} out of sequence: the next sample is "
                                                f"{self._next_k}"))
            return
        self._waiting[k] = frames.sample_from_measurement_msg(msg)
        self._process()

    def _resync(self, k: int, marker: str) -> None:
        """The stage (re)starts its lockstep at sample k (the y_k's header.frame_id is a marker, new
        per restart; copies of one already taken are ignored): after it held its safe output
        (watchdog trip, safe state, data fault) or after either process restarted. The law restarts
        from rest — its state ran on or stood still while the stage held 0 V, and the stage ramps
        from 0 V to the law's output (bumpless, issue 26 item 7) — and the node answers from k on,
        whatever sample it was at (a restarted controller or stage rejoins, issue 26 item 1). A
        resync y_k that the pipelined path answered (k prepared) is not seen here; the stage does
        not take that answer (no marker echoed) and sends y_k again, which comes here."""
        if marker == self._resync_marker:
            return
        self._resync_marker = marker
        self._u_message.msg.header.frame_id = marker  # every u_k from now on echoes it: the stage
        # holding at k takes only an answer of a law restarted for this resync
        self._flush()
        self.port.reset()
        self._waiting.clear()
        self._prepared_k, self._prepared_law, self._last = -1, None, None
        if k or self._next_k:
            self.get_logger().info(f"lockstep resync at sample {k} (was at {self._next_k}): the law restarts from rest")
        self._next_k = k

    def reference_at(self, k: int) -> ReferenceSample | None:
        j = k // self.frame_size
        ref = self._refs.get(j)
        if ref is None:
            raw = self._raw_refs.pop(j, None)
            if raw is None:
                return None
            k0, p, v, a = raw
            ref = self._refs[j] = (k0, [ReferenceSample(*s) for s in zip(p, v, a, strict=True)])
        return ref[1][k - ref[0]]

    def _process(self) -> None:
        n = self.frame_size
        while self._next_k in self._waiting:
            k = self._next_k
            ref = self.reference_at(k)
            if ref is None:
                if self._reference_wait is None:
                    self._reference_wait = time.monotonic()
                return  # r_k not here yet: the trajectory frame will call us again
            self._reference_wait = None
            y = self._waiting.pop(k)
            if k % n == 0 and k > 0:
                self._flush()
                self.apply_pending()  # frame boundary: before sample k = jN, as in the composed loop
                for old in [j for j in self._refs if j < k // n - 1]:
                    del self._refs[old]
                for old in [j for j in self._raw_refs if j < k // n]:
                    del self._raw_refs[old]
            self._last_reference = ref
            self._answer(k, self.port.step(ref, y))
        self._prepare_next()

    def _reference_overdue(self) -> None:
        """A y_k has waited REFERENCE_TIMEOUT_S for its r_k (the frame was lost, e.g. pushed out of
        the subscription's queue by a flood, and the trajectory sends each frame once): hold the
        last reference (r kept, ṙ = r̈ = 0) for that frame, count it and say so, rather than stall
        the loop for good. Only once the loop runs (before the first u_k the stage waits anyway)."""
        since = self._reference_wait
        if since is None or self._last is None or time.monotonic() - since < REFERENCE_TIMEOUT_S:
            return
        n, k = self.frame_size, self._next_k
        if k not in self._waiting or self.reference_at(k) is not None:
            self._reference_wait = None
            return
        last = self._last_reference or ReferenceSample(0.0)
        held = ReferenceSample(last.position)
        j = k // n
        self._refs[j] = (j * n, [held] * n)
        self.missing_reference_frames += 1
        reason = (f"no reference frame for samples {j * n}..{j * n + n - 1} within {REFERENCE_TIMEOUT_S:g} s: "
                  f"r held at {held.position:.6g} m for that frame")
        self._note_intake(reason)
        self.get_logger().warning(reason)
        self._process()

    def _answer(self, k: int, u: float) -> None:
        """Publish u_k, then the bookkeeping (the writer's message is kept for a repeat of y_k)."""
        if not math.isfinite(u):
            u = self._law_went_nonfinite(k, u)
        msg = self._u_message(k, u, u if self._feedforward else 0.0, u / self._dac_gain)
        self._lockstep_pub.publish(msg)
        self._answered += 1
        self._last = (k, msg)
        if not self._frame_u:
            self._frame_k0 = k
        self._frame_u.append(u)
        self._next_k = k + 1
        if len(self._frame_u) == self.frame_size:
            self._flush()

    def _law_went_nonfinite(self, k: int, u: float) -> float:
        """The law's output u_k is NaN or Inf (its state overflowed or went NaN): reset it to rest
        and answer 0 V. 0 V rather than the last finite u: that is the stage's own safe state (the
        piezo at rest), while the last finite u may be the run-away value that led here (up to the
        amplifier's rails). The law starts again from rest at the next sample; /diagnostics says
        so (ERROR for LAW_RESET_HOLD_S, `law_resets` counted)."""
        self.port.reset()
        self._prepared_k, self._prepared_law = -1, None
        self.law_resets += 1
        self._law_reset_reason = (f"the law's output was {u} at sample {k}: law reset to rest, 0 V output "
                                  f"(reset {self.law_resets} times)")
        self._law_reset_at = time.monotonic()
        self.get_logger().error(self._law_reset_reason)
        return 0.0

    def intake_status(self) -> None:
        """/diagnostics of the intake (called once per frame and when the lockstep is quiet): the
        counters in the values; ERROR for LAW_RESET_HOLD_S after a law reset, WARN for INTAKE_HOLD_S
        after a rejected or missing frame (long enough for the 1 Hz diagnostics to show it), then
        the node's own status again (see set_status)."""
        now = time.monotonic()
        self._intake_values = {"sample": self._next_k, **self.intake_rejections.values(),
                               "missing_reference_frames": self.missing_reference_frames,
                               "law_resets": self.law_resets}
        if self._law_reset_at is not None and now - self._law_reset_at < LAW_RESET_HOLD_S:
            self._intake_status = (STATUS_ERROR, self._law_reset_reason)
        elif self._intake_event is not None and now - self._intake_event < INTAKE_HOLD_S:
            total = self.intake_rejections.total
            self._intake_status = (STATUS_WARN, f"bad input frames ({total} rejected so far): {self._intake_reason}")
        else:
            self._intake_status = None
        self.set_status(*self._own_status)

    def set_status(self, level: int, message: str, values: Mapping[str, Any] | None = None) -> None:
        """The node's status, merged with the intake's: the intake's counters are always among the
        values, and while the intake reports a WARN/ERROR (intake_status) a milder status set by the
        node (or its scheme's on_frame) is kept aside (`_own_status`) and shown again after it."""
        self._own_status = (level, message)
        intake_values = getattr(self, "_intake_values", None)
        if intake_values:
            values = {**(self._status_values if values is None else values), **intake_values}
        intake = getattr(self, "_intake_status", None)
        if intake is not None and level <= intake[0]:
            level, message = intake
        super().set_status(level, message, values)

    def _prepare_next(self) -> None:
        """Pipelined lockstep: an LTI law computes the part of u_k it can without y_k while the stage
        computes y_k (LinearControlLaw.prepare_step). Not at a frame boundary: parameter changes
        apply there, before the sample."""
        k = self._next_k
        if k == self._prepared_k or k % self.frame_size == 0 or k in self._waiting:
            return
        port = self.port
        if self._pipeline_key != (port, port.law):  # a new law or port (parameter change): look again
            law = port.law
            linear = (type(port) is LawPort and isinstance(law, LinearControlLaw)
                      and type(law).step is LinearControlLaw.step)  # what the port steps is the base step
            self._pipeline_key, self._pipeline_law = (port, law), law if linear else None
        law = self._pipeline_law
        ref = self.reference_at(k) if law is not None else None
        if ref is None:
            return  # no LTI law, or r_k not here yet (prepared when the reference frame arrives)
        law.prepare_step(ref)
        self._prepared_law, self._prepared_k = law, k

    def _flush(self) -> None:
        if not self._frame_u:
            return
        u = self._frame_u
        ff = u if self._feedforward else [0.0] * len(u)
        gain = self._dac_gain
        self.publish_actuation(frames.ActuationArrays(self._frame_k0, self.sample_rate_hz, frames.as_float_array(u),
                                                      frames.as_float_array(ff),
                                                      frames.as_float_array([v / gain for v in u])))
        self._frame_u = []
        self.intake_status()
        self.on_frame(self._frame_k0, len(u))

    def run_distributed(self, executor: SingleThreadedExecutor) -> int:
        self._law_pub = self.create_publisher(ControllerLaw, topics.node_topic(self.axis, topics.CONTROLLER_LAW),
                                              topics.controller_law_qos())
        self.publish_law()  # before the requirements: the stage checks them with this law
        if not self._push_requirements_blocking(executor):
            return 0
        axis = self.axis
        lockstep = LockstepCallbackGroup()
        reference = self.create_subscription(ReferenceFrame, topics.node_topic(axis, topics.REFERENCE),
                                             self._on_reference, topics.reference_qos(), callback_group=lockstep)
        self._lockstep_pub = self.create_publisher(
            ActuationFrame, topics.node_topic(axis, topics.LOCKSTEP_ACTUATION), topics.lockstep_qos())
        measurement = self.create_subscription(
            StageMeasurementFrame, topics.node_topic(axis, topics.LOCKSTEP_MEASUREMENT), self._on_measurement,
            topics.lockstep_qos(), callback_group=lockstep)
        self.get_logger().info("lockstep: waiting for y_k on " + measurement.topic_name)
        # Per sample: wait for y_k (or a reference frame) alone and answer it; the executor (parameter
        # services, /clock, the stage's parameter client) is drained without waiting every few ms and
        # whenever the lockstep is quiet (see nanopos_plant.nodes.lockstep).
        wait = LockstepWait(self, [measurement, reference])
        context = self.context
        last_drain = time.perf_counter()
        try:
            while context.ok():
                taken = wait.poll(0.01)
                now = time.perf_counter()
                if not taken or now - last_drain > DRAIN_PERIOD_S:
                    drain(executor)
                    last_drain = now
                    if not taken:  # quiet: a y_k may wait for a lost reference frame; the status shows the counters
                        self._reference_overdue()
                        self.intake_status()
        finally:
            wait.destroy()
            summary = (f"lockstep: answered {self._answered} samples, {self._pipelined} of them pipelined "
                       "(C x + D r ready before y_k)")
            # After a signal rclpy's own handler shuts the context down from its thread, maybe between a
            # context.ok() and the log call ("Failed to publish log message to rosout: publisher's context
            # is invalid", seen in a fresh-clone run): then the line goes to stderr, not through /rosout.
            if context.ok() and not startup.signal_received():
                self.get_logger().info(summary)
            else:
                print(f"[{self.get_name()}]: {summary}", file=sys.stderr, flush=True)
        return 0

    @classmethod
    def main(cls) -> None:
        """Entry point of `<scheme>_controller` (distributed mode: its own process)."""
        raise SystemExit(run_node_loop(cls, lambda node, executor: node.run_distributed(executor)))


def _amplifier_gain(values: Mapping[str, Any]) -> float:
    """The amplifier gain of the plant preset (DAC value = u / gain)."""
    return float(get_preset(str(values["plant_preset"])).config.chain.amplifier.gain)


def _as_parameters(requirements: Mapping[str, Any]) -> list[Parameter]:
    out = []
    for key, value in requirements.items():
        typed: Any = value if isinstance(value, (bool, int)) else float(value)  # never an int for a double
        out.append(Parameter(key, value=typed))
    return out
