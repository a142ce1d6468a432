"""ctypes mirrors of the IUPF wire types (planner-core ``wire``, planner-ipc ``messages``).

Every structure here has the fields of its Rust ``#[repr(C)]`` twin in the same order with
the same C types, so ctypes lays it out exactly as Rust does (natural alignment, no
packing). ``iupf-layout --json`` prints the Rust layouts and ``tests/test_layout.py``
checks every size, alignment and field offset against these classes.

The five message types carry ``type_name()``, returning the name planner-ipc pins with
``ZeroCopySend::type_name``: iceoryx2 matches a service's payload by that name, its size
and its alignment, so a Python port opens the same service as the Rust processes.

Codes on the wire are ``u32``; their names, in code order, are the tuples below
(``STYLES``, ``STATUSES``, ``FALLBACK_REASONS``, ...), also checked against Rust.
"""

import ctypes

#: Version of every layout here; stamped into and checked on every sample.
LAYOUT_VERSION = 3
#: Capacity of a states sample and of the predictions of a trajectory.
MAX_VEHICLES = 64
#: Planning steps (controls); a trajectory holds ``HORIZON + 1`` states.
HORIZON = 80
#: Maneuver candidates per vehicle, one per lane index (0 right, 1 centre, 2 left).
MAX_CANDIDATES = 3
#: Capacity of the equilibrium residuals.
MAX_EQUILIBRIUM_ITERATIONS = 16
#: The former name of ``MAX_EQUILIBRIUM_ITERATIONS``.
MAX_MFG_ITERATIONS = MAX_EQUILIBRIUM_ITERATIONS
#: Points of a field grid.
GRID_POINTS = 5000
#: Cost terms per candidate.
N_COST_TERMS = 10
#: Capacity of the host's per-reason rejection counters.
MAX_REJECT_REASONS = 24
#: Capacity of the host's per-reason fallback counters.
MAX_FALLBACK_REASONS = 8
#: Header flag: the feeder runs in lockstep (simulation time advances only with answers).
FLAG_LOCKSTEP = 1
#: "No vehicle" in a vehicle-id field.
NO_VEHICLE = 0xFFFF_FFFF
#: The body lengths a sample may give, m (0: not known, the planner's car; C24).
BODY_LENGTH_M = (1.0, 30.0)
#: The body widths a sample may give, m (0: not known, the planner's car; C24).
BODY_WIDTH_M = (0.5, 3.5)

#: Driving styles by code (eq. 6).
STYLES = ("conservative", "aggressive", "cooperative")
#: Trajectory statuses by code; ``fallback`` is not a plan of the planner,
#: ``safety_override`` is (a verified fail-safe or emergency manoeuvre, followed like a plan);
#: ``budget_stop`` the best plan when the caller's deadline stopped the equilibrium (a plan).
STATUSES = ("converged", "iteration_cap", "fallback", "safety_override", "budget_stop")
#: Why a fallback was published, by code (0: not a fallback).
FALLBACK_REASONS = (
    "none",
    "budget_exceeded",
    "stale_input",
    "invalid_input",
    "feeder_lost",
    "no_input",
    "planner_failure",
    "no_feasible_trajectory",
)
#: Planners by code.
PLANNERS = ("iupf", "idm-mobil", "lattice", "ibr")
#: The host's deadline monitor states by code.
MONITOR_STATES = ("ok", "failed", "expired")
#: What the host knows about the feeder's node, by code.
FEEDER_STATES = ("unknown", "alive", "dead", "absent")
#: Host trigger modes by code.
TRIGGERS = ("periodic", "triggered")
#: Cost terms of a candidate, in wire order (C14).
COST_TERMS = (
    "potential",
    "control",
    "speed",
    "lane",
    "limits",
    "risk",
    "social",
    "terminal",
    "contact",
    "gap",
)
#: The host's rejection reasons (the core's admission gate), in the order of
#: ``HostDiagnostics.rejected_by_reason``; ``REJECT_REASONS[i]`` has code ``i + 1`` in a
#: ``SampleVerdict`` (whose code 0 means admitted).
REJECT_REASONS = (
    "layout_version",
    "too_many_vehicles",
    "host_missing",
    "non_finite",
    "out_of_range",
    "duplicate_id",
    "unknown_style",
    "old_epoch",
    "epoch_unconfirmed",
    "repeated_sequence",
    "sequence_jump",
    "time_backwards",
    "time_jump",
    "stale",
    "now_before_sample",
    "config",
    "output_unavailable",
)
#: What the safety layer did with a plan (``SafetyDiagnostics.verdict``), by code.
SAFETY_VERDICTS = ("unchecked", "verified", "previous_fail_safe", "emergency", "no_safe_option")

_u32 = ctypes.c_uint32
_u64 = ctypes.c_uint64
_i64 = ctypes.c_int64
_f32 = ctypes.c_float


class SampleHeader(ctypes.Structure):
    """Common header of every sample (48 bytes)."""

    _fields_ = [
        ("layout_version", _u32),
        ("epoch", _u32),
        ("sequence", _u64),
        ("sim_time_ns", _i64),
        ("capture_mono_ns", _u64),
        ("publish_mono_ns", _u64),
        ("flags", _u32),
        ("reserved", _u32),
    ]


class WireVehicle(ctypes.Structure):
    """One vehicle of a states sample (56 bytes); ``state`` is ``[s, d, s', d', s'', d'']``
    of the body's centre, ``length`` and ``width`` its body in m (0: the planner's car)."""

    _fields_ = [
        ("id", _u32),
        ("style", _u32),
        ("aggressiveness", _f32),
        ("reaction_time", _f32),
        ("social_awareness", _f32),
        ("desired_speed", _f32),
        ("state", _f32 * 6),
        ("length", _f32),
        ("width", _f32),
    ]


class VehicleStates(ctypes.Structure):
    """Feeder -> host on ``iupf/vehicle_states``: the state of every vehicle."""

    _fields_ = [
        ("header", SampleHeader),
        ("host_id", _u32),
        ("count", _u32),
        ("vehicles", WireVehicle * MAX_VEHICLES),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name pinned by planner-ipc."""
        return "iupf::VehicleStates"


class CandidateCost(ctypes.Structure):
    """Cost of one maneuver candidate, by term (C14)."""

    _fields_ = [
        ("total", _f32),
        ("terms", _f32 * N_COST_TERMS),
        ("valid", _u32),
        ("iterations", _u32),
    ]


class SafetyDiagnostics(ctypes.Structure):
    """What the safety layer did with a plan (model.md C18-C20)."""

    _fields_ = [
        ("verdict", _u32),
        ("committed_steps", _u32),
        ("emergency_lane", _u32),
        ("road_clamped_steps", _u32),
        ("checked_vehicles", _u32),
        ("plan_conflict_vehicle", _u32),
        ("plan_conflict_step", _u32),
        ("published_conflict_vehicle", _u32),
        ("published_conflict_step", _u32),
        ("reserved", _u32),
    ]


class PlanDiagnostics(ctypes.Structure):
    """What a plan reports besides the trajectory (model.md section 7)."""

    _fields_ = [
        ("mfg_iterations", _u32),
        ("fusion_iterations", _u32),
        ("vehicles_in_fields", _u32),
        ("vehicles_outside_window", _u32),
        ("target_lane", _u32),
        ("knots", _u32),
        ("fusion_solves", _u32),
        ("fusion_iterations_total", _u32),
        ("fusion_point_iterations", _u32),
        ("control_iterations_total", _u32),
        ("rho", _f32),
        ("rho_fit", _f32),
        ("rho_valid", _u32),
        ("vehicles_off_road", _u32),
        ("fusion_residual", _f32),
        ("fusion_energy", _f32),
        ("host_b", _f32),
        ("host_r", _f32),
        ("host_b_bar", _f32),
        ("host_r_bar", _f32),
        ("host_phi", _f32),
        ("host_grad_phi", _f32 * 2),
        ("mfg_residuals", _f32 * MAX_EQUILIBRIUM_ITERATIONS),
        ("maneuver_probabilities", _f32 * MAX_CANDIDATES),
        ("candidate_costs", CandidateCost * MAX_CANDIDATES),
        ("safety", SafetyDiagnostics),
    ]


class VehiclePrediction(ctypes.Structure):
    """The planner's prediction of one surrounding vehicle: a mixture of candidates (C15)."""

    _fields_ = [
        ("id", _u32),
        ("likely_lane", _u32),
        ("probabilities", _f32 * MAX_CANDIDATES),
        ("positions", ((_f32 * 2) * (HORIZON + 1)) * MAX_CANDIDATES),
    ]


class Trajectory(ctypes.Structure):
    """Host -> any on ``iupf/trajectory``: the plan, or a fallback whose status says why."""

    _fields_ = [
        ("header", SampleHeader),
        ("answers_epoch", _u32),
        ("host_id", _u32),
        ("answers_sequence", _u64),
        ("valid_until_sim_ns", _i64),
        ("status", _u32),
        ("fallback_reason", _u32),
        ("planner", _u32),
        ("steps", _u32),
        ("dt", _f32),
        ("prediction_count", _u32),
        ("states", (_f32 * 6) * (HORIZON + 1)),
        ("controls", (_f32 * 2) * HORIZON),
        ("diagnostics", PlanDiagnostics),
        ("predictions", VehiclePrediction * MAX_VEHICLES),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name pinned by planner-ipc."""
        return "iupf::Trajectory"


class SampleVerdict(ctypes.Structure):
    """Host -> any on ``iupf/verdicts``: what the host decided about one sample it took."""

    _fields_ = [
        ("header", SampleHeader),
        ("answers_epoch", _u32),
        ("reason", _u32),
        ("answers_sequence", _u64),
        ("vehicle", _u32),
        ("answered", _u32),
        ("status", _u32),
        ("fallback_reason", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name pinned by planner-ipc."""
        return "iupf::SampleVerdict"

    def reason_name(self) -> str:
        """``"admitted"`` or the name of the rejection reason."""
        if self.reason == 0:
            return "admitted"
        return code_name(REJECT_REASONS, self.reason - 1)


class FieldGrids(ctypes.Structure):
    """Host -> any on ``iupf/fields``: B, R and Phi of the host's view at one knot."""

    _fields_ = [
        ("header", SampleHeader),
        ("answers_sequence", _u64),
        ("knot_time_s", _f32),
        ("ns", _u32),
        ("nd", _u32),
        ("s0", _f32),
        ("ds", _f32),
        ("d0", _f32),
        ("dd", _f32),
        ("reserved", _u32),
        ("benefit", _f32 * GRID_POINTS),
        ("risk", _f32 * GRID_POINTS),
        ("potential", _f32 * GRID_POINTS),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name pinned by planner-ipc."""
        return "iupf::FieldGrids"


class Latency(ctypes.Structure):
    """Quantiles of one latency, in the unit its field name says."""

    _fields_ = [("p50", _f32), ("p99", _f32), ("p999", _f32), ("max", _f32)]


class HostDiagnostics(ctypes.Structure):
    """Host -> any on ``iupf/diagnostics``, about 1 Hz: loop statistics and health."""

    _fields_ = [
        ("header", SampleHeader),
        ("planner", _u32),
        ("trigger", _u32),
        ("monitor_state", _u32),
        ("feeder_state", _u32),
        ("feeder_epoch", _u32),
        ("lockstep", _u32),
        ("period_ns", _u64),
        ("budget_ns", _u64),
        ("cycles", _u64),
        ("deadline_misses", _u64),
        ("fallbacks", _u64),
        ("allocations_in_loop", _u64),
        ("log_drops", _u64),
        ("dead_nodes_cleaned", _u64),
        ("received", _u64),
        ("planned", _u64),
        ("rejected", _u64),
        ("superseded", _u64),
        ("pending", _u64),
        ("rejected_by_reason", _u64 * MAX_REJECT_REASONS),
        ("fallbacks_by_reason", _u64 * MAX_FALLBACK_REASONS),
        ("wake_latency_us", Latency),
        ("compute_ms", Latency),
        ("ipc_us", Latency),
        ("sample_age_ms", Latency),
        ("e2e_ms", Latency),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name pinned by planner-ipc."""
        return "iupf::HostDiagnostics"


#: Every mirrored structure by its Rust name (``iupf-layout`` names the message wrappers
#: ``VehicleStatesMsg`` etc.; their layout is that of the type they wrap).
MIRRORS = {
    "SampleHeader": SampleHeader,
    "WireVehicle": WireVehicle,
    "VehicleStates": VehicleStates,
    "CandidateCost": CandidateCost,
    "SafetyDiagnostics": SafetyDiagnostics,
    "SampleVerdict": SampleVerdict,
    "PlanDiagnostics": PlanDiagnostics,
    "VehiclePrediction": VehiclePrediction,
    "Trajectory": Trajectory,
    "FieldGrids": FieldGrids,
    "Latency": Latency,
    "HostDiagnostics": HostDiagnostics,
    "VehicleStatesMsg": VehicleStates,
    "TrajectoryMsg": Trajectory,
    "FieldGridsMsg": FieldGrids,
    "SampleVerdictMsg": SampleVerdict,
}


def code_name(names, code: int) -> str:
    """The name of a wire code, or ``"unknown(<code>)"`` for a code this client lacks."""
    if 0 <= code < len(names):
        return names[code]
    return f"unknown({code})"
