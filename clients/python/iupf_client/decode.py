"""Received samples as plain Python objects (copied out of shared memory).

:class:`ReceivedTrajectory` is the host's plan (or fallback) with its status, fallback
reason, diagnostics and the predictions of the surrounding vehicles;
:class:`ReceivedDiagnostics` the host's loop statistics. Codes are decoded to the names of
:mod:`iupf_client.wire`; ``rho`` and ``rho_fit`` are ``None`` unless the host estimated
them (``rho_valid``: three equilibrium residuals or more).
"""

import ctypes
import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from . import wire


def _floats(arr) -> List[float]:
    """A ctypes float array (of any shape) as a flat list, fast."""
    return memoryview(arr).cast("B").cast("f").tolist()


def _rows(flat: List[float], width: int, n: int) -> List[Tuple[float, ...]]:
    """The first ``n`` rows of ``width`` values of ``flat`` as tuples (grouped in C: a
    trajectory with 64 predicted vehicles decodes in about a millisecond)."""
    it = iter(flat[: width * n])
    return list(zip(*[it] * width))


@dataclass
class Header:
    """The sample header."""

    layout_version: int
    epoch: int
    sequence: int
    sim_time_ns: int
    capture_mono_ns: int
    publish_mono_ns: int
    flags: int

    @classmethod
    def of(cls, h: wire.SampleHeader) -> "Header":
        return cls(
            h.layout_version,
            h.epoch,
            h.sequence,
            h.sim_time_ns,
            h.capture_mono_ns,
            h.publish_mono_ns,
            h.flags,
        )


@dataclass
class CandidateCost:
    """Cost of one host candidate (a lane index), by term."""

    lane: int
    valid: bool
    total: float
    terms: Dict[str, float]
    iterations: int


@dataclass
class SafetyDiagnostics:
    """What the safety layer did with a plan (C18-C20). Vehicle fields are ``None`` for
    "no vehicle"."""

    verdict: str
    committed_steps: int
    emergency_lane: int
    road_clamped_steps: int
    checked_vehicles: int
    plan_conflict_vehicle: Optional[int]
    plan_conflict_step: int
    published_conflict_vehicle: Optional[int]
    published_conflict_step: int

    @classmethod
    def of(cls, s: wire.SafetyDiagnostics) -> "SafetyDiagnostics":
        def vehicle(v: int) -> Optional[int]:
            return None if v == wire.NO_VEHICLE else v

        return cls(
            verdict=wire.code_name(wire.SAFETY_VERDICTS, s.verdict),
            committed_steps=s.committed_steps,
            emergency_lane=s.emergency_lane,
            road_clamped_steps=s.road_clamped_steps,
            checked_vehicles=s.checked_vehicles,
            plan_conflict_vehicle=vehicle(s.plan_conflict_vehicle),
            plan_conflict_step=s.plan_conflict_step,
            published_conflict_vehicle=vehicle(s.published_conflict_vehicle),
            published_conflict_step=s.published_conflict_step,
        )


@dataclass
class PlanDiagnostics:
    """What a plan reports besides the trajectory (model.md section 7)."""

    mfg_iterations: int
    fusion_iterations: int
    vehicles_in_fields: int
    vehicles_outside_window: int
    target_lane: int
    knots: int
    fusion_solves: int
    fusion_iterations_total: int
    fusion_point_iterations: int
    control_iterations_total: int
    rho: Optional[float]
    rho_fit: Optional[float]
    vehicles_off_road: int
    fusion_residual: float
    fusion_energy: float
    host_b: float
    host_r: float
    host_b_bar: float
    host_r_bar: float
    host_phi: float
    host_grad_phi: Tuple[float, float]
    mfg_residuals: List[float]
    maneuver_probabilities: List[float]
    candidate_costs: List[CandidateCost]
    safety: SafetyDiagnostics

    @classmethod
    def of(cls, d: wire.PlanDiagnostics) -> "PlanDiagnostics":
        n = min(d.mfg_iterations, wire.MAX_EQUILIBRIUM_ITERATIONS)
        costs = []
        for lane, c in enumerate(d.candidate_costs):
            costs.append(
                CandidateCost(
                    lane=lane,
                    valid=bool(c.valid),
                    total=c.total,
                    terms=dict(zip(wire.COST_TERMS, _floats(c.terms))),
                    iterations=c.iterations,
                )
            )
        return cls(
            mfg_iterations=d.mfg_iterations,
            fusion_iterations=d.fusion_iterations,
            vehicles_in_fields=d.vehicles_in_fields,
            vehicles_outside_window=d.vehicles_outside_window,
            target_lane=d.target_lane,
            knots=d.knots,
            fusion_solves=d.fusion_solves,
            fusion_iterations_total=d.fusion_iterations_total,
            fusion_point_iterations=d.fusion_point_iterations,
            control_iterations_total=d.control_iterations_total,
            rho=d.rho if d.rho_valid else None,
            rho_fit=d.rho_fit if d.rho_valid else None,
            vehicles_off_road=d.vehicles_off_road,
            fusion_residual=d.fusion_residual,
            fusion_energy=d.fusion_energy,
            host_b=d.host_b,
            host_r=d.host_r,
            host_b_bar=d.host_b_bar,
            host_r_bar=d.host_r_bar,
            host_phi=d.host_phi,
            host_grad_phi=(d.host_grad_phi[0], d.host_grad_phi[1]),
            mfg_residuals=_floats(d.mfg_residuals)[:n],
            maneuver_probabilities=_floats(d.maneuver_probabilities),
            candidate_costs=costs,
            safety=SafetyDiagnostics.of(d.safety),
        )


@dataclass
class Prediction:
    """The planner's prediction of one surrounding vehicle: a mixture of candidates (C15).

    ``positions[lane][k]`` is the predicted ``(s, d)`` at step ``k`` of the candidate
    towards lane index ``lane`` (0 right, 1 centre, 2 left); ``probabilities[lane]`` its
    weight (0 where the lane does not exist).
    """

    id: int
    likely_lane: int
    probabilities: List[float]
    positions: List[List[Tuple[float, float]]]


@dataclass
class ReceivedTrajectory:
    """A trajectory sample of the host, copied out of shared memory.

    ``states[k]`` is ``(s, d, vs, vd, as, ad)`` at ``start_ns + k * dt``; ``controls[k]``
    the jerks ``(jerk_s, jerk_d)`` applied over step ``k``.
    """

    header: Header
    answers_epoch: int
    answers_sequence: int
    host_id: int
    valid_until_sim_ns: int
    status: str
    fallback_reason: str
    planner: str
    steps: int
    dt: float
    states: List[Tuple[float, ...]]
    controls: List[Tuple[float, float]]
    diagnostics: PlanDiagnostics
    predictions: List[Prediction]
    take_mono_ns: int = 0
    status_code: int = 0
    fallback_code: int = 0

    @property
    def start_ns(self) -> int:
        """Simulation time of state 0, ns."""
        return self.header.sim_time_ns

    @property
    def is_fallback(self) -> bool:
        """Whether this is a fallback, not a plan of the planner (see ``fallback_reason``)."""
        return self.status == "fallback"

    @property
    def is_plan(self) -> bool:
        """Whether the vehicle follows it as a plan: ``converged``, ``iteration_cap`` (the
        best plan found, still valid) or ``safety_override`` (the planner's plan failed the
        safety check; this is a verified fail-safe or an emergency manoeuvre, see
        ``diagnostics.safety``) or ``budget_stop`` (the caller's deadline stopped the
        equilibrium; the best plan so far, checked like any)."""
        return self.status in ("converged", "iteration_cap", "safety_override", "budget_stop")

    @property
    def is_override(self) -> bool:
        """Whether the safety layer replaced the planner's plan."""
        return self.status == "safety_override"

    def end_ns(self) -> int:
        """The last time the trajectory may be followed: the end of its horizon or
        ``valid_until``, whichever is first."""
        horizon_end = self.start_ns + int(round(self.steps * self.dt * 1e9))
        return min(horizon_end, self.valid_until_sim_ns)

    def covers(self, t_ns: int) -> bool:
        """Whether ``state_at(t_ns)`` has an answer."""
        return self.steps > 0 and self.dt > 0 and self.start_ns <= t_ns <= self.end_ns()

    def state_at(self, t_ns: int) -> Optional[Tuple[float, ...]]:
        """The planned state at simulation time ``t_ns``, linearly interpolated between
        steps (as Rust ``Trajectory::state_at``); ``None`` outside the trajectory."""
        if not self.covers(t_ns):
            return None
        rel = (t_ns - self.start_ns) * 1e-9 / self.dt
        k = min(int(math.floor(rel)), max(self.steps - 1, 0))
        w = rel - k
        a = self.states[k]
        b = self.states[min(k + 1, self.steps)]
        return tuple(x + w * (y - x) for x, y in zip(a, b))

    def control_at(self, t_ns: int) -> Optional[Tuple[float, float]]:
        """The planned jerks ``(jerk_s, jerk_d)`` at ``t_ns`` (held over each step);
        ``None`` outside the trajectory."""
        if not self.covers(t_ns):
            return None
        k = int((t_ns - self.start_ns) * 1e-9 / self.dt)
        return self.controls[min(k, self.steps - 1)]

    @classmethod
    def of(cls, t: wire.Trajectory, take_mono_ns: int = 0, predictions: bool = True) -> "ReceivedTrajectory":
        """Decodes ``t``; with ``predictions=False`` the other vehicles' predictions (most of
        the work: up to 64 vehicles x 3 candidates x 81 positions) are left out (empty)."""
        steps = min(t.steps, wire.HORIZON)
        states = _rows(_floats(t.states), 6, steps + 1)
        controls = _rows(_floats(t.controls), 2, steps)
        preds = []
        per_candidate = 2 * (wire.HORIZON + 1)
        n_pred = min(t.prediction_count, wire.MAX_VEHICLES) if predictions else 0
        for p in t.predictions[:n_pred]:
            flat = _floats(p.positions)
            positions = [
                _rows(flat[c * per_candidate : (c + 1) * per_candidate], 2, steps + 1)
                for c in range(wire.MAX_CANDIDATES)
            ]
            preds.append(Prediction(p.id, p.likely_lane, _floats(p.probabilities), positions))
        return cls(
            header=Header.of(t.header),
            answers_epoch=t.answers_epoch,
            answers_sequence=t.answers_sequence,
            host_id=t.host_id,
            valid_until_sim_ns=t.valid_until_sim_ns,
            status=wire.code_name(wire.STATUSES, t.status),
            fallback_reason=wire.code_name(wire.FALLBACK_REASONS, t.fallback_reason),
            planner=wire.code_name(wire.PLANNERS, t.planner),
            steps=steps,
            dt=t.dt,
            states=states,
            controls=controls,
            diagnostics=PlanDiagnostics.of(t.diagnostics),
            predictions=preds,
            take_mono_ns=take_mono_ns,
            status_code=t.status,
            fallback_code=t.fallback_reason,
        )


@dataclass
class LatencySummary:
    """Quantiles of one latency, in the unit of the field's name."""

    p50: float
    p99: float
    p999: float
    max: float

    @classmethod
    def of(cls, l: wire.Latency) -> "LatencySummary":
        return cls(l.p50, l.p99, l.p999, l.max)


@dataclass
class ReceivedDiagnostics:
    """The host's loop statistics and health, about once a second."""

    header: Header
    planner: str
    trigger: str
    monitor_state: str
    feeder_state: str
    feeder_epoch: int
    lockstep: bool
    period_ns: int
    budget_ns: int
    counters: Dict[str, int]
    rejected_by_reason: Dict[str, int]
    fallbacks_by_reason: Dict[str, int]
    latencies: Dict[str, LatencySummary] = field(default_factory=dict)
    take_mono_ns: int = 0

    _COUNTERS = (
        "cycles",
        "deadline_misses",
        "fallbacks",
        "allocations_in_loop",
        "log_drops",
        "dead_nodes_cleaned",
        "received",
        "planned",
        "rejected",
        "superseded",
        "pending",
    )
    _LATENCIES = ("wake_latency_us", "compute_ms", "ipc_us", "sample_age_ms", "e2e_ms")

    @classmethod
    def of(cls, d: wire.HostDiagnostics, take_mono_ns: int = 0) -> "ReceivedDiagnostics":
        rejected = {
            name: d.rejected_by_reason[i]
            for i, name in enumerate(wire.REJECT_REASONS)
            if i < wire.MAX_REJECT_REASONS
        }
        fallbacks = {
            name: d.fallbacks_by_reason[i]
            for i, name in enumerate(wire.FALLBACK_REASONS)
            if i < wire.MAX_FALLBACK_REASONS
        }
        return cls(
            header=Header.of(d.header),
            planner=wire.code_name(wire.PLANNERS, d.planner),
            trigger=wire.code_name(wire.TRIGGERS, d.trigger),
            monitor_state=wire.code_name(wire.MONITOR_STATES, d.monitor_state),
            feeder_state=wire.code_name(wire.FEEDER_STATES, d.feeder_state),
            feeder_epoch=d.feeder_epoch,
            lockstep=bool(d.lockstep),
            period_ns=d.period_ns,
            budget_ns=d.budget_ns,
            counters={k: getattr(d, k) for k in cls._COUNTERS},
            rejected_by_reason=rejected,
            fallbacks_by_reason=fallbacks,
            latencies={k: LatencySummary.of(getattr(d, k)) for k in cls._LATENCIES},
            take_mono_ns=take_mono_ns,
        )


def copy_out(ptr, ctype):
    """A Python-owned copy of the ``ctype`` that ``ptr`` (a ctypes pointer into shared
    memory) points to, so the sample can be returned to iceoryx2 at once."""
    out = ctype()
    ctypes.memmove(ctypes.byref(out), ptr, ctypes.sizeof(ctype))
    return out
