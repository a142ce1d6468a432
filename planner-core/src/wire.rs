//! Wire types: the messages between the feeder, the host and any client.
//!
//! Every type here is `#[repr(C)]`, `Copy`, built of fixed-size arrays, `u32`/`u64`/`i64`
//! integers and `f32` only (no pointers, no `bool`, no Rust enums), so that an all-zero
//! byte pattern is a valid value and any byte pattern from another language is at worst a
//! *validation* error, never undefined behaviour. Codes are `u32` and are decoded with
//! `from_code`, which rejects unknown values. `planner-ipc` wraps these types for iceoryx2
//! and pins their type names; [`LAYOUT_VERSION`] changes whenever a layout does.

use crate::time::{MonoTime, SimTime};
use crate::{GRID_POINTS, HORIZON, MAX_CANDIDATES, MAX_EQUILIBRIUM_ITERATIONS, MAX_VEHICLES};

/// Version of every layout in this module; checked on every received sample.
pub const LAYOUT_VERSION: u32 = 3;

/// Header flag: the feeder runs in lockstep (simulation time only advances when the
/// answer arrives), so the host judges staleness in simulation time and never replaces a
/// plan because of a budget overrun.
pub const FLAG_LOCKSTEP: u32 = 1;

/// Common header of every sample.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SampleHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout_version: u32,
    /// Epoch of the sender; a feeder increments it whenever it restarts.
    pub epoch: u32,
    /// Sequence number of the sample within its epoch.
    pub sequence: u64,
    /// Simulation time the content refers to, ns.
    pub sim_time_ns: i64,
    /// `CLOCK_MONOTONIC` when the content was measured or made, ns (sample age).
    pub capture_mono_ns: u64,
    /// `CLOCK_MONOTONIC` just before publishing, ns (IPC latency).
    pub publish_mono_ns: u64,
    /// Bit set of `FLAG_*`.
    pub flags: u32,
    /// Zero.
    pub reserved: u32,
}

impl SampleHeader {
    /// The simulation time the content refers to.
    pub const fn sim_time(&self) -> SimTime {
        SimTime(self.sim_time_ns)
    }
    /// When the content was measured or made.
    pub const fn capture_time(&self) -> MonoTime {
        MonoTime(self.capture_mono_ns)
    }
    /// When the sample was published.
    pub const fn publish_time(&self) -> MonoTime {
        MonoTime(self.publish_mono_ns)
    }
    /// The all-zero header.
    pub const ZERO: Self = Self {
        layout_version: 0,
        epoch: 0,
        sequence: 0,
        sim_time_ns: 0,
        capture_mono_ns: 0,
        publish_mono_ns: 0,
        flags: 0,
        reserved: 0,
    };
}

/// Discrete driving style on the wire (eq. 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum StyleCode {
    /// Risk-averse (theta_c).
    Conservative = 0,
    /// Efficiency-focused (theta_a).
    Aggressive = 1,
    /// Balanced, socially aware (theta_co); the paper's host.
    Cooperative = 2,
}

impl StyleCode {
    /// All styles, in code order.
    pub const ALL: [StyleCode; 3] = [Self::Conservative, Self::Aggressive, Self::Cooperative];
    /// Decodes a wire code; `None` for an unknown one.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Conservative),
            1 => Some(Self::Aggressive),
            2 => Some(Self::Cooperative),
            _ => None,
        }
    }
    /// The wire code.
    pub const fn code(self) -> u32 {
        self as u32
    }
    /// Index into per-style tables.
    pub const fn index(self) -> usize {
        self as usize
    }
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Conservative => "conservative",
            Self::Aggressive => "aggressive",
            Self::Cooperative => "cooperative",
        }
    }
}

/// One vehicle in a [`VehicleStates`] sample (56 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct WireVehicle {
    /// Unique id within the sample.
    pub id: u32,
    /// [`StyleCode`].
    pub style: u32,
    /// Continuous style parameter in [0, 1] (C3).
    pub aggressiveness: f32,
    /// Continuous style parameter in [0, 1] (C3).
    pub reaction_time: f32,
    /// Continuous style parameter in [0, 1] (C3).
    pub social_awareness: f32,
    /// Desired speed, m/s; 0: not known. For the host, 0 selects its style's default; for
    /// the others the planner estimates it from what it sees (C23:
    /// `styles.unknown_desired_speed`).
    pub desired_speed: f32,
    /// Frenet state `[s, d, s', d', s'', d'']` (eq. 1) of the body's centre, m, m/s,
    /// m/s^2.
    pub state: [f32; 6],
    /// Body length, m, within [`BODY_LENGTH_M`]; 0: not known, the configuration's car
    /// (`dynamics.car_length`, C24).
    pub length: f32,
    /// Body width, m, within [`BODY_WIDTH_M`]; 0: not known, the configuration's car
    /// (`dynamics.car_width`, C24).
    pub width: f32,
}

/// The body lengths a sample may give, m (a motorcycle to a long truck and trailer).
pub const BODY_LENGTH_M: (f32, f32) = (1.0, 30.0);
/// The body widths a sample may give, m (a motorcycle to a wide load).
pub const BODY_WIDTH_M: (f32, f32) = (0.5, 3.5);

impl WireVehicle {
    /// The all-zero vehicle.
    pub const ZERO: Self = Self {
        id: 0,
        style: 0,
        aggressiveness: 0.0,
        reaction_time: 0.0,
        social_awareness: 0.0,
        desired_speed: 0.0,
        state: [0.0; 6],
        length: 0.0,
        width: 0.0,
    };
}

/// Feeder -> host: the measured state of every vehicle, the host among them.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleStates {
    /// Header; `sim_time_ns` is the measurement time.
    pub header: SampleHeader,
    /// Id of the vehicle the planner drives.
    pub host_id: u32,
    /// Number of valid entries in `vehicles`.
    pub count: u32,
    /// The vehicles; entries past `count` are ignored.
    pub vehicles: [WireVehicle; MAX_VEHICLES],
}

impl VehicleStates {
    /// The all-zero sample (not valid: its layout version is 0).
    pub const ZERO: Self = Self {
        header: SampleHeader::ZERO,
        host_id: 0,
        count: 0,
        vehicles: [WireVehicle::ZERO; MAX_VEHICLES],
    };

    /// The valid entries (at most [`MAX_VEHICLES`], even if `count` says more).
    pub fn active(&self) -> &[WireVehicle] {
        let n = (self.count as usize).min(MAX_VEHICLES);
        &self.vehicles[..n]
    }

    /// Appends a vehicle; a full sample hands it back.
    pub fn push(&mut self, v: WireVehicle) -> Result<(), WireVehicle> {
        let n = self.count as usize;
        if n >= MAX_VEHICLES {
            return Err(v);
        }
        self.vehicles[n] = v;
        self.count += 1;
        Ok(())
    }
}

/// Status of a plan on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StatusCode {
    /// Every solver met its tolerance.
    Converged = 0,
    /// A solver hit its iteration cap; the plan is the best found (still valid).
    IterationCap = 1,
    /// Not a plan of the planner: a fallback, see [`FallbackReason`].
    Fallback = 2,
    /// The planner's plan failed the safety check (C19): what is published is a verified
    /// fail-safe or an emergency manoeuvre, see [`PlanDiagnostics::safety`]. Followed like
    /// a plan.
    SafetyOverride = 3,
    /// The caller's deadline stopped the equilibrium between best responses: the plan is
    /// the host's best response of the last completed iteration (of the first one if none
    /// completed), checked by the safety layer like any plan. A valid plan, followed like
    /// one; `mfg_iterations` and `mfg_residuals` count the completed iterations.
    BudgetStop = 4,
}

impl StatusCode {
    /// Every status, in code order.
    pub const ALL: [StatusCode; 5] = [
        Self::Converged,
        Self::IterationCap,
        Self::Fallback,
        Self::SafetyOverride,
        Self::BudgetStop,
    ];

    /// Decodes a wire code.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Converged),
            1 => Some(Self::IterationCap),
            2 => Some(Self::Fallback),
            3 => Some(Self::SafetyOverride),
            4 => Some(Self::BudgetStop),
            _ => None,
        }
    }
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::IterationCap => "iteration_cap",
            Self::Fallback => "fallback",
            Self::SafetyOverride => "safety_override",
            Self::BudgetStop => "budget_stop",
        }
    }
    /// Whether a vehicle follows a trajectory of this status as a plan (everything but a
    /// fallback).
    pub const fn is_plan(self) -> bool {
        !matches!(self, Self::Fallback)
    }
}

/// Why a fallback trajectory was published.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FallbackReason {
    /// Not a fallback.
    None = 0,
    /// The planning call overran its compute budget.
    BudgetExceeded = 1,
    /// No fresh input within the staleness limit.
    StaleInput = 2,
    /// The newest input was rejected.
    InvalidInput = 3,
    /// The feeder's node is dead.
    FeederLost = 4,
    /// No input has arrived yet.
    NoInput = 5,
    /// The planner produced a non-finite result and it was discarded.
    PlannerFailure = 6,
    /// No candidate of the planner passed its feasibility and collision checks; the
    /// least-bad one is executed (lattice baseline).
    NoFeasibleTrajectory = 7,
}

impl FallbackReason {
    /// Decodes a wire code.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::None),
            1 => Some(Self::BudgetExceeded),
            2 => Some(Self::StaleInput),
            3 => Some(Self::InvalidInput),
            4 => Some(Self::FeederLost),
            5 => Some(Self::NoInput),
            6 => Some(Self::PlannerFailure),
            7 => Some(Self::NoFeasibleTrajectory),
            _ => None,
        }
    }
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::BudgetExceeded => "budget_exceeded",
            Self::StaleInput => "stale_input",
            Self::InvalidInput => "invalid_input",
            Self::FeederLost => "feeder_lost",
            Self::NoInput => "no_input",
            Self::PlannerFailure => "planner_failure",
            Self::NoFeasibleTrajectory => "no_feasible_trajectory",
        }
    }
}

/// Which planner made a trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum PlannerKind {
    /// The IUPF mean-field planner.
    #[default]
    Iupf = 0,
    /// Rule-based IDM + MOBIL.
    IdmMobil = 1,
    /// Optimal Frenet lattice after Werling et al. 2010.
    Lattice = 2,
    /// Iterated pairwise best responses without the mean field.
    Ibr = 3,
}

impl PlannerKind {
    /// All planners.
    pub const ALL: [PlannerKind; 4] = [Self::Iupf, Self::IdmMobil, Self::Lattice, Self::Ibr];
    /// Decodes a wire code.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Iupf),
            1 => Some(Self::IdmMobil),
            2 => Some(Self::Lattice),
            3 => Some(Self::Ibr),
            _ => None,
        }
    }
    /// Command-line name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Iupf => "iupf",
            Self::IdmMobil => "idm-mobil",
            Self::Lattice => "lattice",
            Self::Ibr => "ibr",
        }
    }
    /// Parses a command-line name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// Number of cost terms reported per candidate (C14), in the order of [`COST_TERM_NAMES`].
pub const N_COST_TERMS: usize = 10;
/// Names of the cost terms.
pub const COST_TERM_NAMES: [&str; N_COST_TERMS] = [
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
];

/// "No vehicle" in a vehicle-id field.
pub const NO_VEHICLE: u32 = u32::MAX;

/// What the safety layer did with a plan (C18-C20).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct SafetyDiagnostics {
    /// `crate::safety::SafetyVerdict` code: 0 unchecked, 1 verified, 2 the previous
    /// fail-safe, 3 a new emergency manoeuvre, 4 no safe option (the least bad one).
    pub verdict: u32,
    /// Steps of the planner's trajectory before the emergency continuation.
    pub committed_steps: u32,
    /// Lane index of the emergency continuation.
    pub emergency_lane: u32,
    /// Steps whose lateral input the road constraint bounded.
    pub road_clamped_steps: u32,
    /// Vehicles the fail-safe was checked against.
    pub checked_vehicles: u32,
    /// The vehicle the plan's fail-safe conflicted with ([`NO_VEHICLE`] if none).
    pub plan_conflict_vehicle: u32,
    /// The step of that conflict.
    pub plan_conflict_step: u32,
    /// The vehicle what was published conflicts with ([`NO_VEHICLE`] unless no option
    /// was safe).
    pub published_conflict_vehicle: u32,
    /// The step of that conflict.
    pub published_conflict_step: u32,
    /// Zero.
    pub reserved: u32,
}

impl SafetyDiagnostics {
    /// Nothing checked.
    pub const NONE: Self = Self {
        verdict: 0,
        committed_steps: 0,
        emergency_lane: 0,
        road_clamped_steps: 0,
        checked_vehicles: 0,
        plan_conflict_vehicle: NO_VEHICLE,
        plan_conflict_step: 0,
        published_conflict_vehicle: NO_VEHICLE,
        published_conflict_step: 0,
        reserved: 0,
    };
}

/// Cost of one maneuver candidate, broken into its terms (C14).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct CandidateCost {
    /// Sum of the terms.
    pub total: f32,
    /// Terms in the order of [`COST_TERM_NAMES`].
    pub terms: [f32; N_COST_TERMS],
    /// 1 if this candidate was optimised, 0 if the lane does not exist.
    pub valid: u32,
    /// Iterations the optimiser used.
    pub iterations: u32,
}

/// What a plan reports besides the trajectory (model.md section 7).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanDiagnostics {
    /// Mean-field iterations run.
    pub mfg_iterations: u32,
    /// Fusion iterations of the host view at the first knot.
    pub fusion_iterations: u32,
    /// Vehicles that took part in the fields and the equilibrium (host included).
    pub vehicles_in_fields: u32,
    /// Vehicles of the sample outside the grid window, left out.
    pub vehicles_outside_window: u32,
    /// Lane index of the executed candidate: 0 right, 1 centre, 2 left.
    pub target_lane: u32,
    /// Number of knots used (C12).
    pub knots: u32,
    /// Fusion solves of the plan (all vehicles, knots and equilibrium iterations).
    pub fusion_solves: u32,
    /// Fusion iterations summed over those solves.
    pub fusion_iterations_total: u32,
    /// Grid points times iterations of those solves (the fusion's work).
    pub fusion_point_iterations: u32,
    /// iLQR iterations summed over every best response of the plan.
    pub control_iterations_total: u32,
    /// Contraction factor of the undamped best-response map (C16); 0 unless `rho_valid`.
    pub rho: f32,
    /// Fitted contraction factor of the damped map; 0 unless `rho_valid`.
    pub rho_fit: f32,
    /// 1 if `rho` and `rho_fit` were estimated (three residuals or more), else 0.
    pub rho_valid: u32,
    /// Vehicles of the sample left out because their body is beyond a road edge.
    pub vehicles_off_road: u32,
    /// Residual of eq. 18 of the host view at the first knot (max norm).
    pub fusion_residual: f32,
    /// Energy E of C10 of the host view at the first knot.
    pub fusion_energy: f32,
    /// Raw benefit B at the host, first knot.
    pub host_b: f32,
    /// Raw risk R at the host, first knot.
    pub host_r: f32,
    /// Normalised benefit at the host, first knot (eq. 17).
    pub host_b_bar: f32,
    /// Normalised risk at the host, first knot (eq. 17).
    pub host_r_bar: f32,
    /// Unified potential at the host, first knot.
    pub host_phi: f32,
    /// Gradient of the unified potential at the host, first knot, `[d/ds, d/dd]`.
    pub host_grad_phi: [f32; 2],
    /// Equilibrium residuals (C16), the first `mfg_iterations` entries valid.
    pub mfg_residuals: [f32; MAX_EQUILIBRIUM_ITERATIONS],
    /// Maneuver probabilities of the host per lane index (C15).
    pub maneuver_probabilities: [f32; MAX_CANDIDATES],
    /// Cost of each host candidate per lane index.
    pub candidate_costs: [CandidateCost; MAX_CANDIDATES],
    /// What the safety layer did (C18-C20).
    pub safety: SafetyDiagnostics,
}

impl PlanDiagnostics {
    /// All zero.
    pub const ZERO: Self = Self {
        mfg_iterations: 0,
        fusion_iterations: 0,
        vehicles_in_fields: 0,
        vehicles_outside_window: 0,
        target_lane: 1,
        knots: 0,
        fusion_solves: 0,
        fusion_iterations_total: 0,
        fusion_point_iterations: 0,
        control_iterations_total: 0,
        rho: 0.0,
        rho_fit: 0.0,
        rho_valid: 0,
        vehicles_off_road: 0,
        fusion_residual: 0.0,
        fusion_energy: 0.0,
        host_b: 0.0,
        host_r: 0.0,
        host_b_bar: 0.0,
        host_r_bar: 0.0,
        host_phi: 0.0,
        host_grad_phi: [0.0; 2],
        mfg_residuals: [0.0; MAX_EQUILIBRIUM_ITERATIONS],
        maneuver_probabilities: [0.0; MAX_CANDIDATES],
        candidate_costs: [CandidateCost {
            total: 0.0,
            terms: [0.0; N_COST_TERMS],
            valid: 0,
            iterations: 0,
        }; MAX_CANDIDATES],
        safety: SafetyDiagnostics::NONE,
    };

    /// Records the contraction estimate `(rho_fit, rho)` of C16: finite values, or 0 with
    /// `rho_valid = 0` when there is none.
    pub fn set_contraction(&mut self, (rho_fit, rho): (f32, f32)) {
        let valid = rho_fit.is_finite() && rho.is_finite();
        self.rho_valid = valid as u32;
        self.rho_fit = if valid { rho_fit } else { 0.0 };
        self.rho = if valid { rho } else { 0.0 };
    }
}

/// The planner's prediction of one surrounding vehicle: a mixture of candidates (C15).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehiclePrediction {
    /// Vehicle id.
    pub id: u32,
    /// Lane index of the most probable candidate.
    pub likely_lane: u32,
    /// Probability of each candidate, per lane index (0 where the lane does not exist).
    pub probabilities: [f32; MAX_CANDIDATES],
    /// Predicted `[s, d]` per step `0..=steps` of each candidate.
    pub positions: [[[f32; 2]; HORIZON + 1]; MAX_CANDIDATES],
}

impl VehiclePrediction {
    /// All zero.
    pub const ZERO: Self = Self {
        id: 0,
        likely_lane: 0,
        probabilities: [0.0; MAX_CANDIDATES],
        positions: [[[0.0; 2]; HORIZON + 1]; MAX_CANDIDATES],
    };
}

/// Host -> any: the planned trajectory.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trajectory {
    /// Header: `epoch` is the host's, `sequence` the host's publish counter,
    /// `sim_time_ns` the plan's start time (state 0).
    pub header: SampleHeader,
    /// Feeder epoch of the states sample this answers.
    pub answers_epoch: u32,
    /// Host vehicle id.
    pub host_id: u32,
    /// Sequence number of the states sample this answers.
    pub answers_sequence: u64,
    /// Simulation time after which the trajectory must not be followed, ns.
    pub valid_until_sim_ns: i64,
    /// [`StatusCode`].
    pub status: u32,
    /// [`FallbackReason`] (0 unless `status` is fallback).
    pub fallback_reason: u32,
    /// [`PlannerKind`] that made it.
    pub planner: u32,
    /// Number of valid steps (controls); states hold `steps + 1` entries.
    pub steps: u32,
    /// Step length, s.
    pub dt: f32,
    /// Number of valid entries of `predictions`.
    pub prediction_count: u32,
    /// Planned states `[s, d, s', d', s'', d'']`, state 0 at `header.sim_time_ns`.
    pub states: [[f32; 6]; HORIZON + 1],
    /// Planned inputs `[jerk_s, jerk_d]`, within the input box.
    pub controls: [[f32; 2]; HORIZON],
    /// Diagnostics of the plan.
    pub diagnostics: PlanDiagnostics,
    /// Predictions of the surrounding vehicles.
    pub predictions: [VehiclePrediction; MAX_VEHICLES],
}

impl Trajectory {
    /// All zero.
    pub const ZERO: Self = Self {
        header: SampleHeader::ZERO,
        answers_epoch: 0,
        host_id: 0,
        answers_sequence: 0,
        valid_until_sim_ns: 0,
        status: 0,
        fallback_reason: 0,
        planner: 0,
        steps: 0,
        dt: 0.0,
        prediction_count: 0,
        states: [[0.0; 6]; HORIZON + 1],
        controls: [[0.0; 2]; HORIZON],
        diagnostics: PlanDiagnostics::ZERO,
        predictions: [VehiclePrediction::ZERO; MAX_VEHICLES],
    };

    /// Decoded status; `None` for an unknown code.
    pub fn status_code(&self) -> Option<StatusCode> {
        StatusCode::from_code(self.status)
    }

    /// Valid steps (controls), at most the capacity whatever `steps` says.
    pub fn valid_steps(&self) -> usize {
        (self.steps as usize).min(HORIZON)
    }

    /// The time after which the trajectory must not be followed.
    pub const fn valid_until(&self) -> SimTime {
        SimTime(self.valid_until_sim_ns)
    }

    /// The state the trajectory prescribes at simulation time `t`, interpolated between
    /// steps; `None` outside `[start, start + steps*dt]` or past `valid_until`.
    pub fn state_at(&self, t: SimTime) -> Option<[f32; 6]> {
        if t > self.valid_until() || self.dt.is_nan() || self.dt <= 0.0 {
            return None;
        }
        let steps = self.valid_steps();
        let rel = t.steps_since(self.header.sim_time(), self.dt);
        if !(0.0..=steps as f64).contains(&rel) {
            return None;
        }
        let k = (libm::floor(rel) as usize).min(steps.saturating_sub(1));
        let w = (rel - k as f64) as f32;
        let a = &self.states[k];
        let b = &self.states[(k + 1).min(steps)];
        let mut out = [0.0; 6];
        for i in 0..6 {
            out[i] = a[i] + w * (b[i] - a[i]);
        }
        Some(out)
    }
}

/// Host -> any: what the host decided about one states sample it took, so that a feeder
/// records the host's decision instead of re-implementing its rules. One per taken
/// sample (samples the newest-wins buffer overwrote are never seen, see the host's
/// accounting); published after the answer, if any.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleVerdict {
    /// Header: `epoch` is the host's, `sequence` its verdict counter, `sim_time_ns` and
    /// `capture_mono_ns` those of the sample judged.
    pub header: SampleHeader,
    /// Feeder epoch of the sample.
    pub answers_epoch: u32,
    /// 0: admitted (planned); else a `crate::admission::RejectReason` code.
    pub reason: u32,
    /// Sequence number of the sample.
    pub answers_sequence: u64,
    /// The vehicle a content rejection names ([`NO_VEHICLE`] if none).
    pub vehicle: u32,
    /// 1 if a trajectory answers the sample (a plan or a fallback), else 0.
    pub answered: u32,
    /// [`StatusCode`] of that trajectory.
    pub status: u32,
    /// [`FallbackReason`] of that trajectory.
    pub fallback_reason: u32,
}

impl SampleVerdict {
    /// All zero.
    pub const ZERO: Self = Self {
        header: SampleHeader::ZERO,
        answers_epoch: 0,
        reason: 0,
        answers_sequence: 0,
        vehicle: NO_VEHICLE,
        answered: 0,
        status: 0,
        fallback_reason: 0,
    };
}

/// Host -> any: field grids of the host's view at one knot, for figures (a) and (b).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldGrids {
    /// Header: `sim_time_ns` is the plan's start time.
    pub header: SampleHeader,
    /// Sequence number of the states sample the plan answered.
    pub answers_sequence: u64,
    /// Time of the knot after the plan's start, s.
    pub knot_time_s: f32,
    /// Longitudinal points (row length).
    pub ns: u32,
    /// Lateral points.
    pub nd: u32,
    /// s of the first column, m.
    pub s0: f32,
    /// Longitudinal spacing, m.
    pub ds: f32,
    /// d of the first row, m.
    pub d0: f32,
    /// Lateral spacing, m.
    pub dd: f32,
    /// Zero.
    pub reserved: u32,
    /// Raw benefit B, row-major `[d][s]`.
    pub benefit: [f32; GRID_POINTS],
    /// Raw risk R, row-major `[d][s]`.
    pub risk: [f32; GRID_POINTS],
    /// Unified potential Phi, row-major `[d][s]`.
    pub potential: [f32; GRID_POINTS],
}

impl FieldGrids {
    /// All zero.
    pub const ZERO: Self = Self {
        header: SampleHeader::ZERO,
        answers_sequence: 0,
        knot_time_s: 0.0,
        ns: 0,
        nd: 0,
        s0: 0.0,
        ds: 0.0,
        d0: 0.0,
        dd: 0.0,
        reserved: 0,
        benefit: [0.0; GRID_POINTS],
        risk: [0.0; GRID_POINTS],
        potential: [0.0; GRID_POINTS],
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, size_of};

    #[test]
    fn layouts_have_no_implicit_padding() {
        assert_eq!(size_of::<SampleHeader>(), 48);
        assert_eq!(size_of::<WireVehicle>(), 56);
        assert_eq!(size_of::<VehicleStates>(), 48 + 8 + 56 * MAX_VEHICLES);
        assert_eq!(size_of::<CandidateCost>(), 4 * (1 + N_COST_TERMS + 2));
        assert_eq!(align_of::<Trajectory>(), 8);
        assert_eq!(size_of::<Trajectory>() % 8, 0);
    }

    #[test]
    fn codes_round_trip_and_reject_unknown() {
        for s in StyleCode::ALL {
            assert_eq!(StyleCode::from_code(s.code()), Some(s));
        }
        assert_eq!(StyleCode::from_code(3), None);
        assert_eq!(StyleCode::from_code(u32::MAX), None);
        assert_eq!(StatusCode::from_code(7), None);
        assert_eq!(StatusCode::from_code(5), None);
        for c in 0..5 {
            let s = StatusCode::from_code(c).expect("codes 0..=4 are statuses");
            assert_eq!(s as u32, c);
        }
        assert_eq!(
            StatusCode::from_code(4).map(StatusCode::name),
            Some("budget_stop")
        );
        assert_eq!(FallbackReason::from_code(99), None);
        for p in PlannerKind::ALL {
            assert_eq!(PlannerKind::from_name(p.name()), Some(p));
            assert_eq!(PlannerKind::from_code(p as u32), Some(p));
        }
    }

    #[test]
    fn full_sample_hands_vehicle_back() {
        let mut s = VehicleStates::ZERO;
        for i in 0..MAX_VEHICLES {
            assert!(
                s.push(WireVehicle {
                    id: i as u32,
                    ..WireVehicle::ZERO
                })
                .is_ok()
            );
        }
        let extra = WireVehicle {
            id: 999,
            ..WireVehicle::ZERO
        };
        assert_eq!(s.push(extra), Err(extra));
        s.count = 1000;
        assert_eq!(s.active().len(), MAX_VEHICLES);
    }
}
