//! Every parameter of the planner, with the paper's values and model.md's completions as
//! defaults. With the `serde` feature these structs derive `Deserialize` (every field has
//! a default, unknown keys are errors), so `configs/planner.toml` may set only what it
//! changes. [`PlannerConfig::validate`] checks ranges and names the offending key.

use crate::wire::PlannerKind;
use crate::{HORIZON, MAX_EQUILIBRIUM_ITERATIONS, MAX_KNOTS, MAX_LANES};

/// `range!(x, lo, hi, key)`: [`in_range`] with the message `must be in [lo, hi]`, written
/// from the literals at compile time (no allocation). In scope in the submodules below.
macro_rules! range {
    ($x:expr, $lo:literal, $hi:literal, $key:expr) => {
        $crate::config::in_range(
            $x,
            $lo as f32,
            $hi as f32,
            $key,
            concat!("must be in [", stringify!($lo), ", ", stringify!($hi), "]"),
        )
    };
}

/// `count!(n, lo, hi, key)`: an integer in `lo..=hi`, the message `must be lo..=hi`.
macro_rules! count {
    ($x:expr, $lo:literal, $hi:literal, $key:expr) => {
        $crate::config::check_count(
            ($lo..=$hi).contains(&$x),
            $key,
            concat!("must be ", stringify!($lo), "..=", stringify!($hi)),
        )
    };
}

pub mod baselines;
pub mod styles;
pub mod traffic;

pub use baselines::{
    BaselineConfig, IbrConfig, LatticeConfig, MAX_DURATIONS, MAX_OFFSETS, MAX_SPEEDS,
};
pub use styles::{ContinuousMap, StyleParams, StyleTable, UnknownDesiredSpeed};
pub use traffic::{LateralParams, TrafficError, TrafficStyle, TrafficTable};

macro_rules! serde_struct {
    ($(#[$m:meta])* pub struct $name:ident { $($body:tt)* }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq)]
        #[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
        #[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
        pub struct $name { $($body)* }
    };
}
pub(crate) use serde_struct;

serde_struct! {
    /// The whole planner configuration.
    pub struct PlannerConfig {
        /// Which planner `plan_into` runs.
        pub planner: PlannerKind,
        /// Road geometry.
        pub road: RoadConfig,
        /// Grid window around the host.
        pub grid: GridConfig,
        /// Horizon, step, knots, validity.
        pub horizon: HorizonConfig,
        /// Input bounds and state limits (C1).
        pub dynamics: DynamicsConfig,
        /// Benefit and risk fields (C4-C9).
        pub fields: FieldConfig,
        /// Fusion into the unified potential (C10-C11).
        pub fusion: FusionConfig,
        /// Optimal control and candidates (C13-C15).
        pub control: ControlConfig,
        /// Mean-field equilibrium (C16).
        pub equilibrium: EquilibriumConfig,
        /// Driving styles (eq. 9, C3).
        pub styles: StyleTable,
        /// Input validation limits.
        pub validation: ValidationConfig,
        /// Parameters of the baseline planners (`--planner idm-mobil|lattice|ibr`).
        pub baselines: BaselineConfig,
        /// The safety layer between every planner and the output (C18-C20).
        pub safety: SafetyConfig,
    }
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            planner: PlannerKind::Iupf,
            road: RoadConfig::default(),
            grid: GridConfig::default(),
            horizon: HorizonConfig::default(),
            dynamics: DynamicsConfig::default(),
            fields: FieldConfig::default(),
            fusion: FusionConfig::default(),
            control: ControlConfig::default(),
            equilibrium: EquilibriumConfig::default(),
            styles: StyleTable::default(),
            validation: ValidationConfig::default(),
            baselines: BaselineConfig::default(),
            safety: SafetyConfig::default(),
        }
    }
}

serde_struct! {
    /// Straight multi-lane road in the Frenet frame; lanes are numbered from the right.
    pub struct RoadConfig {
        /// Number of lanes (1..=3: the lateral grid is fixed at compile time).
        pub lanes: u32,
        /// Lane width, m (the paper: 3.75). Range: [2.5, 5].
        pub lane_width: f32,
    }
}

impl Default for RoadConfig {
    fn default() -> Self {
        Self {
            lanes: 3,
            lane_width: 3.75,
        }
    }
}

impl RoadConfig {
    /// Centre of lane `i` (0 = rightmost), m: lanes are symmetric about d = 0.
    pub fn lane_center(&self, i: usize) -> f32 {
        (i as f32 - (self.lanes as f32 - 1.0) * 0.5) * self.lane_width
    }
    /// Half the paved width, m (road edges at +-this).
    pub fn half_width(&self) -> f32 {
        0.5 * self.lanes as f32 * self.lane_width
    }
    /// Index of the lane whose band holds `d`, clamped to the road.
    pub fn lane_of(&self, d: f32) -> usize {
        let x = (d + self.half_width()) / self.lane_width;
        let i = libm::floorf(x);
        if i.is_nan() || i < 0.0 {
            0
        } else {
            (i as usize).min(self.lanes as usize - 1)
        }
    }
}

serde_struct! {
    /// The fixed-size grid window (model.md section 3): `GRID_S` x `GRID_D` points.
    pub struct GridConfig {
        /// Window start behind the host, m (the paper's window: 200 behind, 400 ahead).
        /// Range: [20, 500].
        pub behind_m: f32,
        /// Window end ahead of the host, m.
        /// Range: [50, 1000], and at least `dynamics.v_max * horizon.steps * horizon.dt` (the horizon fits the window).
        pub ahead_m: f32,
        /// Lowest lateral grid line, m. Range: [-20, 20], at most -road half width.
        pub d_min: f32,
        /// Highest lateral grid line, m.
        /// Range: [-20, 20], above `d_min`, at least the road half width.
        pub d_max: f32,
    }
}

impl Default for GridConfig {
    fn default() -> Self {
        Self {
            behind_m: 200.0,
            ahead_m: 400.0,
            d_min: -8.0,
            d_max: 8.0,
        }
    }
}

serde_struct! {
    /// Horizon and time knots (model.md section 1, C12).
    pub struct HorizonConfig {
        /// Steps of the horizon (at most `HORIZON` = 80).
        pub steps: usize,
        /// Step length, s (the paper: 0.1). Range: [0.02, 0.2].
        pub dt: f32,
        /// Field time knots over the horizon, both ends included (2..=`MAX_KNOTS`).
        pub knots: usize,
        /// A trajectory may be followed this long after its start, s.
        /// Range: [0.1, steps * dt].
        pub validity_s: f32,
    }
}

impl Default for HorizonConfig {
    fn default() -> Self {
        Self {
            steps: HORIZON,
            dt: 0.1,
            knots: 5,
            validity_s: 3.0,
        }
    }
}

impl HorizonConfig {
    /// Step index of knot `m` of `knots`.
    pub fn knot_step(&self, m: usize) -> usize {
        let k = self.knots.max(2) - 1;
        (m * self.steps + k / 2) / k
    }
}

serde_struct! {
    /// Input bounds (eq. 2) and the soft state limits of C1.
    pub struct DynamicsConfig {
        /// |jerk_s| bound, m/s^3 (the paper's a_max = 3.0). Range: [0.5, 30].
        pub jerk_s_max: f32,
        /// |jerk_d| bound, m/s^3 (the paper's omega_max = 1.0). Range: [0.3, 10].
        pub jerk_d_max: f32,
        /// Speed limit v_max, m/s (C1). Range: [5, 70].
        pub v_max: f32,
        /// Largest braking deceleration a_brake, m/s^2 (C1). Range: [1, 12].
        pub a_brake: f32,
        /// Largest longitudinal acceleration a_acc, m/s^2 (C1). Range: [0.5, 8].
        pub a_acc: f32,
        /// Largest lateral acceleration a_lat, m/s^2 (C1). Range: [0.5, 10].
        pub a_lat: f32,
        /// Largest heading angle psi_max, degrees: |d'| <= s' tan(psi_max) (C1).
        /// Range: [1, 45].
        pub psi_max_deg: f32,
        /// Car length, m. Range: [2, 25].
        pub car_length: f32,
        /// Car width, m. Range: [1, 3].
        pub car_width: f32,
    }
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            jerk_s_max: 3.0,
            jerk_d_max: 1.0,
            v_max: 40.0,
            a_brake: 6.0,
            a_acc: 3.0,
            a_lat: 2.0,
            psi_max_deg: 10.0,
            car_length: 4.8,
            car_width: 1.8,
        }
    }
}

/// How the benefit source of a vehicle is weighted (C7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum BenefitSource {
    /// C7: weight = clip((v_j - v_o) / v_ref_benefit, -1, 1): opportunity.
    RelativeSpeed,
    /// The paper as printed: a positive bump around every car.
    Literal,
}

/// Sign of the risk source (C5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum RiskSign {
    /// C5: R positive near vehicles.
    Positive,
    /// The paper as printed (V_R = +alpha_R H R makes R negative near vehicles).
    Literal,
}

/// Speed factor of the risk kernel H (C8).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum RiskSpeed {
    /// C8: 1 + |v_j - v_o|^2 / v_ref^2 with the observer's velocity v_o.
    Relative,
    /// 1 + |v_j|^2 / v_ref^2 (the printed ||pi'(x)||).
    Absolute,
}

/// Shape of the kernels (C6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum KernelShape {
    /// C6: exp(-sqrt((ds/decay)^2 + (dd/spread)^2)).
    Anisotropic,
    /// The paper's isotropic exp(-r/decay) (spread = decay).
    Isotropic,
}

serde_struct! {
    /// Benefit and risk fields (eq. 10-15, C4-C9).
    pub struct FieldConfig {
        /// Screening coefficient eta_B of the benefit PDE, 1/m^2 (C4; literal: 155).
        /// Range: [0.1, 1e4].
        pub eta_b: f32,
        /// Screening coefficient eta_R of the risk PDE, 1/m^2 (C4; literal: 8).
        /// Range: [0.1, 1e4].
        pub eta_r: f32,
        /// Benefit source weighting (C7).
        pub benefit_source: BenefitSource,
        /// Reference speed of the C7 weight, m/s. Range: [1, 100].
        pub v_ref_benefit: f32,
        /// Risk source sign (C5).
        pub risk_sign: RiskSign,
        /// Risk speed factor (C8).
        pub risk_speed: RiskSpeed,
        /// Reference speed of the risk speed factor, m/s (C8; the paper's v_max).
        /// Range: [1, 100].
        pub v_ref_risk: f32,
        /// Kernel shape (C6).
        pub kernel: KernelShape,
        /// Normalisation treats a field whose range is below this fraction of its largest
        /// magnitude as flat (normalised to 0). Range: [1e-9, 0.1].
        pub flat_tolerance: f32,
        /// Contributions whose coefficient is below this (relative to the style's
        /// amplitude) are skipped; bounds work, changes fields by at most this fraction.
        /// Range: [0, 0.1].
        pub negligible_weight: f32,
    }
}

impl Default for FieldConfig {
    fn default() -> Self {
        Self {
            eta_b: 155.0,
            eta_r: 8.0,
            benefit_source: BenefitSource::RelativeSpeed,
            v_ref_benefit: 15.0,
            risk_sign: RiskSign::Positive,
            risk_speed: RiskSpeed::Relative,
            v_ref_risk: 40.0,
            kernel: KernelShape::Anisotropic,
            flat_tolerance: 1e-6,
            negligible_weight: 1e-4,
        }
    }
}

/// Which flow defines the unified potential (C10).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum FusionMode {
    /// Steady state of the L2 gradient flow (Allen-Cahn), C = 0: the default.
    AllenCahn,
    /// Mean-conserving flow: C is the Lagrange multiplier of the mean.
    Conserved,
}

serde_struct! {
    /// Fusion of benefit and risk into the unified potential (eq. 16-18, C10-C11).
    pub struct FusionConfig {
        /// Flow whose steady state is the unified potential.
        pub mode: FusionMode,
        /// Coupling coefficients gamma_1..gamma_5 of eq. 17 (paper: gamma_1 = gamma_2 =
        /// kappa = 3.3; gamma_3..5 not given, chosen small, C11). Range: each in [0, 100].
        pub gamma: [f32; 5],
        /// Exponent alpha_1 on the normalised benefit (paper: 2.8). Range: [1, 10].
        pub alpha_1: f32,
        /// Exponent alpha_2 on the normalised risk (paper: 2.8). Range: [1, 10].
        pub alpha_2: f32,
        /// Interface width along s, m (C11). Range: [0.05, 50].
        pub eps_s: f32,
        /// Interface width along d, m (C11). Range: [0.01, 10].
        pub eps_d: f32,
        /// Iteration cap of one fusion solve of the host's view. Range: 1..=1000.
        pub max_iterations: u32,
        /// Iteration cap of one fusion solve of a surrounding vehicle's view (warm
        /// starts carry the iteration on across equilibrium iterations and cycles).
        /// Range: 1..=1000.
        pub others_max_iterations: u32,
        /// Stop when the largest update of Phi is below this. Range: (0, 1].
        pub tolerance: f32,
        /// Start the host's first-knot solve from the previous cycle's field.
        pub warm_start: bool,
        /// Cells added around the region a vehicle's candidates visit, on each side of a
        /// knot's patch (Neumann boundary of the patch is that far from any use).
        /// Range: 0..=32.
        pub patch_margin_cells: u32,
    }
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            mode: FusionMode::AllenCahn,
            gamma: [3.3, 3.3, 0.5, 0.5, 0.2],
            alpha_1: 2.8,
            alpha_2: 2.8,
            eps_s: 2.0,
            eps_d: 0.4,
            max_iterations: 8,
            others_max_iterations: 4,
            tolerance: 1e-3,
            warm_start: true,
            patch_margin_cells: 4,
        }
    }
}

serde_struct! {
    /// Weights of the cost terms of C14 (each may be 0: the paper's form is `potential`
    /// and the control effort alone).
    pub struct CostWeights {
        /// w_Phi on -Phi (the paper's running cost). Range: [0, 1e6].
        pub potential: f32,
        /// Tracking of the desired speed, per (m/s)^2 and step. Range: [0, 1e6].
        pub speed: f32,
        /// Distance to the candidate lane's centre, per m^2 and step. Range: [0, 1e6].
        pub lane: f32,
        /// Soft state limits of C1 (speed, accelerations, heading), per squared violation
        /// and second. Range: [0, 1e6].
        pub limits: f32,
        /// The body inside the road edges (C1), per squared metre of violation and second:
        /// stiffer than the other limits, so that no risk is ever escaped off the road.
        /// Range: [0, 1e6].
        pub road_edge: f32,
        /// Contact: the vehicle's body overlapping a neighbour's predicted body, per squared
        /// metre of penetration (along the shallower axis), second and unit of the
        /// neighbour's candidate probability (C14 with footprints, stiff like the road
        /// edges). The footprint risk is flat inside an overlap (the clearance is 0 there),
        /// so without this term nothing pushes a plan out of a car once it overlaps it, and
        /// a plan squeezing through a braking leader costs less speed than braking. 0 turns
        /// it off (the paper has no such term). Range: [0, 1e6].
        pub contact: f32,
        /// Raw (unnormalised) risk at the vehicle, per second, in units of the response at
        /// the centre of a cooperative car (so the weight does not depend on eta_R).
        /// Range: [0, 1e6].
        pub risk: f32,
        /// Risk the vehicle's plan creates for others, scaled by social awareness (C3), in
        /// the same units as `risk`. Range: [0, 1e6].
        pub social: f32,
        /// The safe gap to a vehicle ahead that the safety layer's check needs (C22), per
        /// squared metre of missing gap and second; the host's best responses only. 0
        /// turns it off. Range: [0, 1e6].
        pub gap: f32,
        /// Terminal: distance to the lane centre, per m^2. Range: [0, 1e6].
        pub terminal_lane: f32,
        /// Terminal: lateral speed, per (m/s)^2. Range: [0, 1e6].
        pub terminal_lateral_speed: f32,
        /// Terminal: lateral acceleration, per (m/s^2)^2. Range: [0, 1e6].
        pub terminal_lateral_acc: f32,
    }
}

impl Default for CostWeights {
    fn default() -> Self {
        Self {
            potential: 1.0,
            speed: 0.2,
            lane: 2.0,
            limits: 50.0,
            road_edge: 5000.0,
            contact: 5000.0,
            risk: 100.0,
            social: 20.0,
            gap: 50.0,
            terminal_lane: 20.0,
            terminal_lateral_speed: 20.0,
            terminal_lateral_acc: 10.0,
        }
    }
}

/// Where the per-step risk terms (C14) take the offset between two vehicles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum RiskOffset {
    /// The clearance between the two footprints (C14 "at the vehicle": the body, not its
    /// centre): `(max(0, |ds| - length), max(0, |dd| - width))`.
    Footprint,
    /// Centre to centre.
    Centre,
}

serde_struct! {
    /// Optimal control (C13-C15).
    pub struct ControlConfig {
        /// Cost weights (C14).
        pub weights: CostWeights,
        /// Offset at which the per-step risk terms read the risk response (C14).
        pub risk_offset: RiskOffset,
        /// iLQR iterations of the host's cold best response. Range: 1..=100.
        pub max_iterations: u32,
        /// iLQR iterations of a surrounding vehicle's cold best response. Range: 1..=100.
        pub others_cold_iterations: u32,
        /// iLQR iterations of the host's warm best response (later equilibrium iterations).
        /// Range: 1..=100.
        pub warm_iterations: u32,
        /// iLQR iterations of a surrounding vehicle's warm best response (its unlikely
        /// candidates, below 1%, are only re-evaluated). Range: 0..=100.
        pub others_warm_iterations: u32,
        /// Stop when the relative cost decrease of an iteration is below this.
        /// Range: (0, 1].
        pub tolerance: f32,
        /// Backtracking steps of the line search. Range: 1..=20.
        pub line_search_steps: u32,
        /// Levenberg regularisation added to the input Hessian. Range: [0, 1e6].
        pub regularisation: f32,
        /// Temperature T of the maneuver probabilities (C15; the paper: 0.1).
        /// Range: [1e-3, 100].
        pub temperature: f32,
        /// J_scale of C15: cost units per unit of T (see `control`). Range: [1e-3, 1e6].
        pub cost_scale: f32,
        /// Lane commitment (C21): a candidate replaces the target only when it is cheaper
        /// by at least this many cost units ... Range: [0, 1e6].
        pub lane_switch_margin: f32,
        /// ... or by this fraction of the target's cost, whichever is larger.
        /// Range: [0, 1].
        pub lane_switch_fraction: f32,
        /// ... and has been, for the same lane, in every plan for this long, s (C21): a
        /// single plan's cost jump does not move the target. 0 is the form before.
        /// Range: [0, 5].
        pub lane_switch_persistence_s: f32,
        /// The lane last left is not taken again for this long after the change, s.
        /// Range: [0, 60].
        pub lane_reversal_cooldown_s: f32,
        /// The safe gap of C22 lets the vehicle ahead brake from the acceleration its
        /// prediction has at each step, as the check (C20) does from its present one: a
        /// leader already braking stops shorter than one that first has to ramp its
        /// braking up. false (the default) is the form before: every leader ramps up
        /// from none. Not the default: over 200 seeds it halved the time below RSS's
        /// distance behind a braking leader but had two host-caused side contacts in
        /// dense traffic (docs/model.md C22).
        pub gap_leader_acceleration: bool,
    }
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            weights: CostWeights::default(),
            risk_offset: RiskOffset::Footprint,
            max_iterations: 8,
            others_cold_iterations: 3,
            warm_iterations: 2,
            others_warm_iterations: 1,
            tolerance: 1e-4,
            line_search_steps: 6,
            regularisation: 1e-4,
            temperature: 0.1,
            cost_scale: 20.0,
            lane_switch_margin: 20.0,
            lane_switch_fraction: 0.1,
            lane_switch_persistence_s: 0.3,
            lane_reversal_cooldown_s: 10.0,
            gap_leader_acceleration: false,
        }
    }
}

serde_struct! {
    /// Mean-field equilibrium (Theorems 1-2, C16).
    pub struct EquilibriumConfig {
        /// Damping beta of the prediction update. Range: [0.01, 1].
        pub damping: f32,
        /// Stop when the identity-coupling distance between successive predictions is
        /// below this, m. Range: (0, 100].
        pub tolerance_m: f32,
        /// Iteration cap (at most `MAX_EQUILIBRIUM_ITERATIONS`). Range: 1..=16.
        pub max_iterations: u32,
        /// Work bound: best responses per plan (vehicles times iterations); the
        /// iterations are capped at `max_best_responses / vehicles`, at least one.
        /// Range: 1..=1024.
        pub max_best_responses: u32,
        /// Cold-start bound: in a plan without a warm start, only this many best responses
        /// of the first iteration are optimised (the host's and those of the vehicles
        /// nearest it along s); the others keep their feedback-law guess, evaluated for
        /// their probabilities, and are optimised from the next iteration or cycle on. So
        /// a cold plan costs about what a warm one does, whatever the vehicle count.
        /// Range: 1..=1024.
        pub max_cold_best_responses: u32,
    }
}

impl Default for EquilibriumConfig {
    fn default() -> Self {
        Self {
            damping: 0.7,
            tolerance_m: 0.5,
            max_iterations: 8,
            max_best_responses: 64,
            max_cold_best_responses: 16,
        }
    }
}

serde_struct! {
    /// Physical bounds of the input (every received value is checked against one; a value
    /// beyond it cannot describe a vehicle on this road and the sample is rejected).
    pub struct ValidationConfig {
        /// Speeds below this are invalid, m/s; between it and 0 they are clamped to 0
        /// (sensor noise on a standing vehicle). Range: [-5, 0].
        pub min_speed: f32,
        /// Fastest speed a vehicle may have, m/s (100 m/s = 360 km/h). Range: [1, 150].
        pub max_speed: f32,
        /// Fastest lateral speed, m/s. Range: [0.1, 30].
        pub max_lateral_speed: f32,
        /// Largest longitudinal or lateral acceleration, m/s^2 (a car brakes at about
        /// 10 m/s^2; 15 leaves room for sensor noise). Range: [1, 50].
        pub max_acceleration: f32,
        /// Largest |s|, m: beyond 1e6 m an f32 position loses centimetres (re-base s).
        /// Range: [1, 1e6].
        pub max_abs_s_m: f32,
        /// Largest |d|, m: beyond it a vehicle is not on this road at all. Range: [1, 100].
        pub max_abs_d_m: f32,
        /// A vehicle other than the host whose whole body lies further than this beyond a
        /// road edge is left out of the plan (it cannot meet a host kept on the road), m.
        /// Range: [0, 10].
        pub off_road_margin: f32,
    }
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            min_speed: -0.5,
            max_speed: 100.0,
            max_lateral_speed: 15.0,
            max_acceleration: 15.0,
            max_abs_s_m: 1.0e6,
            max_abs_d_m: 50.0,
            off_road_margin: 0.5,
        }
    }
}

serde_struct! {
    /// The safety layer (C18-C20, [`crate::safety`]): the road constraint and the fail-safe
    /// check of every published plan, with the assumptions about the other vehicles.
    pub struct SafetyConfig {
        /// Check and enforce (false: every planner's trajectory is published as made, for
        /// comparison).
        pub enabled: bool,
        /// How long the planner's trajectory is followed before the emergency
        /// continuation, s: what is executed before a later plan can take over (one cycle
        /// and the answer's latency, with a missed cycle to spare).
        /// Range: [0, horizon.steps * horizon.dt].
        pub commit_s: f32,
        /// Deceleration of the host's emergency continuation, m/s^2 (at most
        /// `dynamics.a_brake`); reached at the input box's jerk bound.
        /// Range: [0.5, dynamics.a_brake].
        pub emergency_decel: f32,
        /// Hardest braking another vehicle may do, m/s^2. Range: [0.5, 15].
        pub other_max_decel: f32,
        /// Jerk at which another vehicle reaches that braking, m/s^3. Range: [0.5, 100].
        pub other_decel_jerk: f32,
        /// A vehicle behind the host accelerates at up to this during its response time,
        /// m/s^2 (RSS's a_max,accel). Range: [0, 10].
        pub other_max_accel: f32,
        /// Response time of the others, s (RSS's rho). Range: [0, 3].
        pub other_response_s: f32,
        /// A vehicle behind the host brakes at least this hard after its response time,
        /// m/s^2 (RSS's a_min,brake). Range: [0.5, 15].
        pub other_min_decel: f32,
        /// Lateral wobble of the others around their lateral motion, m. Range: [0, 2].
        pub lateral_margin_m: f32,
        /// Below this speed a vehicle's heading is taken along the road, m/s.
        /// Range: [0, 5].
        pub min_heading_speed: f32,
        /// Distance the host's body keeps from a road edge in the lateral viability of
        /// C18, m: room for what the plan does not know (the process noise of eq. 1, a
        /// sensor error), so that the host stays on the road and not just on the
        /// boundary of what a noise-free plant could hold. Range: [0, 1].
        pub road_margin_m: f32,
        /// Fraction of the lateral jerk bound the lateral viability of C18 assumes for the
        /// stop it must keep possible: the rest is the reserve with which the host takes
        /// back what the process noise of eq. 1 adds to d'' (0.05 m/s^2 per step, half the
        /// bound's authority per step). 1 is the form before (a stop at the full bound, no
        /// reserve: the state sits on the boundary and the noise pushes it across).
        /// Range: [0.3, 1].
        pub viability_jerk_fraction: f32,
        /// Lateral acceleration one step of the plant's noise may add, m/s^2: a viable
        /// state must stay viable with its next d'' moved this far toward either edge
        /// (C18). Near the boundary the lateral stop's peak moves by up to 10 m per
        /// m/s^2 of d'' (at d'' = 1 m/s^2 and the jerk bound of 1 m/s^3), so one step of
        /// eq. 1's noise (sigma_w = 0.05 m/s^2) carries a state that rides the boundary
        /// up to 0.5 m across it. 0.2 is four sigma_w: at two (0.1), a run of same-signed
        /// noise over a few steps still carried the body up to 0.3 m beyond the edge in
        /// 9 of 100 `stopped_both_blocked` runs (none at 0.2); 0 is the form before.
        /// Range: [0, 1].
        pub lateral_accel_margin: f32,
        /// The host's body is grown by this on every side when a new trajectory's
        /// fail-safe (the plan's, or a new emergency manoeuvre) is checked, m; the kept one
        /// (the previous fail-safe) is checked without it (C19). 0 is the form before:
        /// what passed by a centimetre failed the next cycle, and the host switched
        /// between an escape into the next lane and braking in its own every cycle.
        /// Range: [0, 2].
        pub accept_margin_m: f32,
        /// When no candidate is collision-free (verdict `no_safe_option`), the one whose
        /// first conflict comes latest is published; a conflict that would be the other
        /// vehicle's doing under RSS (the host brakes in its lane and the other is
        /// cutting into it) counts this much later, s (C19). 0 is the form before: in a
        /// jam the host swerved into the next lane, in front of a faster follower, to
        /// put a cut-in's conflict off by a few tenths of a second. Range: [0, 10].
        pub blameless_credit_s: f32,
        /// When no candidate is collision-free, one braking in the lane of the previous
        /// cycle's published fail-safe counts its conflict this much later, s: the
        /// emergency lane does not switch from one cycle to the next for a tenth of a
        /// second (C19). 0 is the form before. Range: [0, 5].
        pub no_safe_option_hysteresis_s: f32,
        /// The heading limit of C1 (`|d'| <= s' tan(psi_max)`) is a hard bound on the
        /// lateral input of every published step, as the road is (C18), not only a soft
        /// penalty of the cost: a car at walking speed cannot move sideways. false is the
        /// form before.
        pub enforce_heading: bool,
        /// Lateral speed allowed above `s' tan(psi_max)` by that bound, m/s: room for the
        /// process noise of eq. 1, which moves even a standing car sideways.
        /// Range: [0, 2].
        pub heading_slack_mps: f32,
        /// The emergency continuation of C19 brakes until the car stands, and the
        /// brakes hold it there, as the others are assumed to (C20). false is the form
        /// before: the deceleration released in time to stand still without any, about
        /// 1 m longer from 6 m/s^2.
        pub emergency_hold_brake: bool,
        /// The lateral viability of C18 takes the body's extent at every step of its
        /// lateral stop, at the heading of that step's velocity with the forward speed
        /// carrying on the present braking, not the present extent throughout: a slow
        /// host moving back toward its lane turns, its rear corner swings toward the
        /// edge it moves away from, and braking turns it further for the same lateral
        /// speed. false is the form before: in `stopped_both_blocked` the host, braking
        /// from 1.9 to 1.0 m/s while it moved back at 0.2 m/s, turned to 12 degrees and
        /// its rear corner went 0.02 m beyond the edge (0.3 m past the margin the check
        /// kept; seeds 27 and 35).
        pub heading_along_stop: bool,
        /// RSS's responsibility of the merging vehicle in C20: a vehicle behind the host
        /// in another lane is taken to respond (`other_response_s`, then braking at
        /// `other_min_decel`) only once the host's body is in its lane, and may accelerate
        /// at up to `other_max_accel` until then, so that the host does not begin a lane
        /// change beside a car that has not yet seen it. false (the default) is the form
        /// before: it responds from now, wherever the host is.
        pub merge_responsibility: bool,
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            commit_s: 0.3,
            emergency_decel: 6.0,
            other_max_decel: 8.0,
            other_decel_jerk: 10.0,
            other_max_accel: 1.5,
            other_response_s: 0.5,
            other_min_decel: 4.0,
            lateral_margin_m: 0.3,
            min_heading_speed: 0.5,
            road_margin_m: 0.3,
            viability_jerk_fraction: 0.7,
            lateral_accel_margin: 0.2,
            accept_margin_m: 0.3,
            blameless_credit_s: 1.0,
            no_safe_option_hysteresis_s: 0.5,
            enforce_heading: true,
            heading_slack_mps: 0.05,
            emergency_hold_brake: true,
            heading_along_stop: true,
            merge_responsibility: false,
        }
    }
}

impl SafetyConfig {
    /// Checks every range (against the host's limits); the error names the key.
    pub fn validate(&self, d: &DynamicsConfig, h: &HorizonConfig) -> Result<(), ConfigError> {
        range!(self.other_max_decel, 0.5, 15, "safety.other_max_decel")?;
        range!(self.other_decel_jerk, 0.5, 100, "safety.other_decel_jerk")?;
        range!(self.other_max_accel, 0, 10, "safety.other_max_accel")?;
        range!(self.other_response_s, 0, 3, "safety.other_response_s")?;
        range!(self.other_min_decel, 0.5, 15, "safety.other_min_decel")?;
        range!(self.lateral_margin_m, 0, 2, "safety.lateral_margin_m")?;
        range!(self.min_heading_speed, 0, 5, "safety.min_heading_speed")?;
        range!(self.road_margin_m, 0, 1, "safety.road_margin_m")?;
        range!(
            self.viability_jerk_fraction,
            0.3,
            1,
            "safety.viability_jerk_fraction"
        )?;
        range!(
            self.lateral_accel_margin,
            0,
            1,
            "safety.lateral_accel_margin"
        )?;
        range!(self.accept_margin_m, 0, 2, "safety.accept_margin_m")?;
        range!(
            self.no_safe_option_hysteresis_s,
            0,
            5,
            "safety.no_safe_option_hysteresis_s"
        )?;
        range!(self.heading_slack_mps, 0, 2, "safety.heading_slack_mps")?;
        range!(self.blameless_credit_s, 0, 10, "safety.blameless_credit_s")?;
        in_range(
            self.commit_s,
            0.0,
            h.steps as f32 * h.dt,
            "safety.commit_s",
            "must be in [0, horizon.steps * horizon.dt]",
        )?;
        in_range(
            self.emergency_decel,
            0.5,
            d.a_brake,
            "safety.emergency_decel",
            "must be in [0.5, dynamics.a_brake]",
        )
    }
}

/// A configuration value out of range: which key and what is wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// Dotted key, e.g. `fusion.eps_s`.
    pub key: &'static str,
    /// What is wrong: the range the value must lie in, e.g. `must be in [0.05, 50]`.
    pub problem: &'static str,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}: {}", self.key, self.problem)
    }
}

fn check(ok: bool, key: &'static str, problem: &'static str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError { key, problem })
    }
}

/// Checks `x` against the closed range `[lo, hi]` with finite bounds: NaN and the
/// infinities are outside every such range. `problem` states the range.
pub(crate) fn in_range(
    x: f32,
    lo: f32,
    hi: f32,
    key: &'static str,
    problem: &'static str,
) -> Result<(), ConfigError> {
    check(x >= lo && x <= hi, key, problem)
}

/// [`check`] for [`count!`] (a function, so the macro works in the submodules).
pub(crate) fn check_count(
    ok: bool,
    key: &'static str,
    problem: &'static str,
) -> Result<(), ConfigError> {
    check(ok, key, problem)
}

/// A solver tolerance: any positive normal `f32` up to `hi` (the smallest, `f32::MIN_POSITIVE`,
/// forces the iteration cap, [`PlannerConfig::with_caps_forced`]).
fn tolerance(x: f32, hi: f32, key: &'static str, problem: &'static str) -> Result<(), ConfigError> {
    in_range(x, f32::MIN_POSITIVE, hi, key, problem)
}

impl PlannerConfig {
    /// The same configuration with every tolerance at its smallest positive value, so
    /// that every solver runs to its iteration cap: the worst case of the work bound
    /// (for timing; the plan is as valid as with the defaults).
    pub fn with_caps_forced(&self) -> Self {
        let mut c = *self;
        c.fusion.tolerance = f32::MIN_POSITIVE;
        c.control.tolerance = f32::MIN_POSITIVE;
        c.equilibrium.tolerance_m = f32::MIN_POSITIVE;
        c
    }

    /// Checks every range; the error names the key. Each key's own range is checked
    /// before any check that relates keys, so a value out of its range is reported
    /// under its own key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.road.validate()?;
        self.grid.validate(&self.road)?;
        self.horizon.validate()?;
        self.dynamics.validate()?;
        self.fields.validate()?;
        self.fusion.validate()?;
        self.control.validate()?;
        self.equilibrium.validate()?;
        self.styles.validate()?;
        self.validation.validate()?;
        self.baselines.validate()?;
        self.safety.validate(&self.dynamics, &self.horizon)?;
        // The fastest motion over the horizon must stay inside the grid window (a plan
        // beyond `ahead_m` reads clamped fields).
        let reach = self.dynamics.v_max * self.horizon.steps as f32 * self.horizon.dt;
        check(
            self.grid.ahead_m >= reach,
            "grid.ahead_m",
            "must be at least dynamics.v_max * horizon.steps * horizon.dt (the horizon must fit the grid)",
        )
    }
}

impl RoadConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = self;
        check(
            (1..=MAX_LANES as u32).contains(&r.lanes),
            "road.lanes",
            "must be 1..=3",
        )?;
        range!(r.lane_width, 2.5, 5, "road.lane_width")
    }
}

impl GridConfig {
    /// Checks every range against the road it must cover; the error names the key.
    pub fn validate(&self, r: &RoadConfig) -> Result<(), ConfigError> {
        let g = self;
        range!(g.behind_m, 20, 500, "grid.behind_m")?;
        range!(g.ahead_m, 50, 1000, "grid.ahead_m")?;
        range!(g.d_min, -20, 20, "grid.d_min")?;
        range!(g.d_max, -20, 20, "grid.d_max")?;
        check(g.d_max > g.d_min, "grid.d_max", "must exceed grid.d_min")?;
        check(
            g.d_min <= -r.half_width() && g.d_max >= r.half_width(),
            "grid.d_min",
            "the lateral grid must cover the road (lanes * lane_width)",
        )
    }
}

impl HorizonConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let h = self;
        check(
            (2..=HORIZON).contains(&h.steps),
            "horizon.steps",
            "must be 2..=80",
        )?;
        range!(h.dt, 0.02, 0.2, "horizon.dt")?;
        check(
            (2..=MAX_KNOTS).contains(&h.knots),
            "horizon.knots",
            "must be 2..=9",
        )?;
        check(
            h.knots <= h.steps + 1,
            "horizon.knots",
            "must not exceed horizon.steps + 1",
        )?;
        in_range(
            h.validity_s,
            0.1,
            h.steps as f32 * h.dt,
            "horizon.validity_s",
            "must be in [0.1, horizon.steps * horizon.dt]",
        )
    }
}

impl DynamicsConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let d = self;
        range!(d.jerk_s_max, 0.5, 30, "dynamics.jerk_s_max")?;
        range!(d.jerk_d_max, 0.3, 10, "dynamics.jerk_d_max")?;
        range!(d.v_max, 5, 70, "dynamics.v_max")?;
        range!(d.a_brake, 1, 12, "dynamics.a_brake")?;
        range!(d.a_acc, 0.5, 8, "dynamics.a_acc")?;
        range!(d.a_lat, 0.5, 10, "dynamics.a_lat")?;
        range!(d.psi_max_deg, 1, 45, "dynamics.psi_max_deg")?;
        range!(d.car_length, 2, 25, "dynamics.car_length")?;
        range!(d.car_width, 1, 3, "dynamics.car_width")
    }
}

impl FieldConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let f = self;
        range!(f.eta_b, 0.1, 1e4, "fields.eta_b")?;
        range!(f.eta_r, 0.1, 1e4, "fields.eta_r")?;
        range!(f.v_ref_benefit, 1, 100, "fields.v_ref_benefit")?;
        range!(f.v_ref_risk, 1, 100, "fields.v_ref_risk")?;
        range!(f.flat_tolerance, 1e-9, 0.1, "fields.flat_tolerance")?;
        range!(f.negligible_weight, 0, 0.1, "fields.negligible_weight")
    }
}

impl FusionConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let u = self;
        const KEYS: [&str; 5] = [
            "fusion.gamma[0]",
            "fusion.gamma[1]",
            "fusion.gamma[2]",
            "fusion.gamma[3]",
            "fusion.gamma[4]",
        ];
        for (g, key) in u.gamma.iter().zip(KEYS) {
            range!(*g, 0, 100, key)?;
        }
        range!(u.alpha_1, 1, 10, "fusion.alpha_1")?;
        range!(u.alpha_2, 1, 10, "fusion.alpha_2")?;
        range!(u.eps_s, 0.05, 50, "fusion.eps_s")?;
        range!(u.eps_d, 0.01, 10, "fusion.eps_d")?;
        count!(u.max_iterations, 1, 1000, "fusion.max_iterations")?;
        count!(
            u.others_max_iterations,
            1,
            1000,
            "fusion.others_max_iterations"
        )?;
        tolerance(u.tolerance, 1.0, "fusion.tolerance", "must be in (0, 1]")?;
        count!(u.patch_margin_cells, 0, 32, "fusion.patch_margin_cells")
    }
}

impl CostWeights {
    /// Checks every weight; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let w = self;
        let weights = [
            (w.potential, "control.weights.potential"),
            (w.speed, "control.weights.speed"),
            (w.lane, "control.weights.lane"),
            (w.limits, "control.weights.limits"),
            (w.road_edge, "control.weights.road_edge"),
            (w.contact, "control.weights.contact"),
            (w.risk, "control.weights.risk"),
            (w.social, "control.weights.social"),
            (w.gap, "control.weights.gap"),
            (w.terminal_lane, "control.weights.terminal_lane"),
            (
                w.terminal_lateral_speed,
                "control.weights.terminal_lateral_speed",
            ),
            (
                w.terminal_lateral_acc,
                "control.weights.terminal_lateral_acc",
            ),
        ];
        for (x, key) in weights {
            range!(x, 0, 1e6, key)?;
        }
        Ok(())
    }
}

impl ControlConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = self;
        c.weights.validate()?;
        count!(c.max_iterations, 1, 100, "control.max_iterations")?;
        count!(
            c.others_cold_iterations,
            1,
            100,
            "control.others_cold_iterations"
        )?;
        count!(c.warm_iterations, 1, 100, "control.warm_iterations")?;
        count!(
            c.others_warm_iterations,
            0,
            100,
            "control.others_warm_iterations"
        )?;
        tolerance(c.tolerance, 1.0, "control.tolerance", "must be in (0, 1]")?;
        count!(c.line_search_steps, 1, 20, "control.line_search_steps")?;
        range!(c.regularisation, 0, 1e6, "control.regularisation")?;
        range!(c.temperature, 1e-3, 100, "control.temperature")?;
        range!(c.cost_scale, 1e-3, 1e6, "control.cost_scale")?;
        range!(c.lane_switch_margin, 0, 1e6, "control.lane_switch_margin")?;
        range!(c.lane_switch_fraction, 0, 1, "control.lane_switch_fraction")?;
        range!(
            c.lane_switch_persistence_s,
            0,
            5,
            "control.lane_switch_persistence_s"
        )?;
        range!(
            c.lane_reversal_cooldown_s,
            0,
            60,
            "control.lane_reversal_cooldown_s"
        )
    }
}

impl EquilibriumConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let e = self;
        range!(e.damping, 0.01, 1, "equilibrium.damping")?;
        tolerance(
            e.tolerance_m,
            100.0,
            "equilibrium.tolerance_m",
            "must be in (0, 100]",
        )?;
        check(
            (1..=MAX_EQUILIBRIUM_ITERATIONS as u32).contains(&e.max_iterations),
            "equilibrium.max_iterations",
            "must be 1..=16",
        )?;
        count!(
            e.max_best_responses,
            1,
            1024,
            "equilibrium.max_best_responses"
        )?;
        count!(
            e.max_cold_best_responses,
            1,
            1024,
            "equilibrium.max_cold_best_responses"
        )
    }
}

impl ValidationConfig {
    /// Checks every range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let v = self;
        range!(v.min_speed, -5, 0, "validation.min_speed")?;
        range!(v.max_speed, 1, 150, "validation.max_speed")?;
        range!(v.max_lateral_speed, 0.1, 30, "validation.max_lateral_speed")?;
        range!(v.max_acceleration, 1, 50, "validation.max_acceleration")?;
        range!(v.max_abs_s_m, 1, 1e6, "validation.max_abs_s_m")?;
        range!(v.max_abs_d_m, 1, 100, "validation.max_abs_d_m")?;
        range!(v.off_road_margin, 0, 10, "validation.off_road_margin")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_the_paper() {
        let c = PlannerConfig::default();
        c.validate().unwrap();
        assert_eq!(c.road.lane_center(0), -3.75);
        assert_eq!(c.road.lane_center(1), 0.0);
        assert_eq!(c.road.lane_center(2), 3.75);
        assert_eq!(c.road.half_width(), 5.625);
        assert_eq!(c.dynamics.jerk_s_max, 3.0);
        assert_eq!(c.dynamics.jerk_d_max, 1.0);
        assert_eq!(c.fusion.gamma[0], 3.3);
        assert_eq!(c.fusion.alpha_1, 2.8);
        assert_eq!(c.control.temperature, 0.1);
        assert_eq!(c.horizon.knot_step(0), 0);
        assert_eq!(c.horizon.knot_step(c.horizon.knots - 1), c.horizon.steps);
    }

    #[test]
    fn lane_of_clamps() {
        let r = RoadConfig::default();
        assert_eq!(r.lane_of(-100.0), 0);
        assert_eq!(r.lane_of(-3.0), 0);
        assert_eq!(r.lane_of(0.5), 1);
        assert_eq!(r.lane_of(4.0), 2);
        assert_eq!(r.lane_of(100.0), 2);
        assert_eq!(r.lane_of(f32::NAN), 0);
    }

    #[test]
    fn bad_values_name_their_key() {
        let mut c = PlannerConfig::default();
        c.fusion.eps_s = f32::NAN;
        assert_eq!(c.validate().unwrap_err().key, "fusion.eps_s");
        let mut c = PlannerConfig::default();
        c.horizon.knots = 1;
        assert_eq!(c.validate().unwrap_err().key, "horizon.knots");
        let mut c = PlannerConfig::default();
        c.equilibrium.max_iterations = 17;
        assert_eq!(c.validate().unwrap_err().key, "equilibrium.max_iterations");
    }

    /// The error of `validate` after `edit` of the defaults.
    fn error_after(edit: impl FnOnce(&mut PlannerConfig)) -> ConfigError {
        let mut c = PlannerConfig::default();
        edit(&mut c);
        c.validate().unwrap_err()
    }

    #[test]
    fn messages_state_the_range() {
        let e = error_after(|c| c.road.lane_width = 7.0);
        assert_eq!(
            (e.key, e.problem),
            ("road.lane_width", "must be in [2.5, 5]")
        );
        let e = error_after(|c| c.grid.d_min = -1e30);
        assert_eq!((e.key, e.problem), ("grid.d_min", "must be in [-20, 20]"));
        let e = error_after(|c| c.fields.flat_tolerance = 0.0);
        assert_eq!(
            (e.key, e.problem),
            ("fields.flat_tolerance", "must be in [1e-9, 0.1]")
        );
        let e = error_after(|c| c.fusion.max_iterations = 1_000_000_000);
        assert_eq!(
            (e.key, e.problem),
            ("fusion.max_iterations", "must be 1..=1000")
        );
        let e = error_after(|c| c.styles.aggressive.desired_speed = f32::NAN);
        assert_eq!(
            (e.key, e.problem),
            ("styles.aggressive.desired_speed", "must be in [1, 70]")
        );
    }

    /// Issue 12 item 6: values that passed validation before and made the planner abort
    /// or misbehave.
    #[test]
    fn values_that_were_accepted_are_errors() {
        // With the default grid (400 m ahead) and v_max = 40 m/s, a 0.2 s step takes the
        // 80-step horizon 640 m ahead, past the window.
        let e = error_after(|c| c.horizon.dt = 0.2);
        assert_eq!(e.key, "grid.ahead_m");
        assert!(e.problem.contains("horizon"), "{e}");
        let mut c = PlannerConfig::default();
        c.horizon.dt = 0.2;
        c.grid.ahead_m = 700.0;
        c.validate().unwrap();
        /// An edit of the defaults, the key and the problem it must give.
        type Case = (fn(&mut PlannerConfig), &'static str, &'static str);
        let cases: [Case; 5] = [
            (
                |c| c.horizon.validity_s = 1e30,
                "horizon.validity_s",
                "must be in [0.1, horizon.steps * horizon.dt]",
            ),
            (
                |c| c.grid.ahead_m = 1e30,
                "grid.ahead_m",
                "must be in [50, 1000]",
            ),
            (
                |c| c.dynamics.car_length = 1e30,
                "dynamics.car_length",
                "must be in [2, 25]",
            ),
            (
                |c| c.fusion.eps_s = 0.0,
                "fusion.eps_s",
                "must be in [0.05, 50]",
            ),
            (
                |c| c.horizon.dt = f32::INFINITY,
                "horizon.dt",
                "must be in [0.02, 0.2]",
            ),
        ];
        for (edit, key, problem) in cases {
            assert_eq!(error_after(edit), ConfigError { key, problem });
        }
    }

    #[test]
    fn forced_caps_stay_valid() {
        PlannerConfig::default()
            .with_caps_forced()
            .validate()
            .unwrap();
        let e = error_after(|c| c.control.tolerance = 0.0);
        assert_eq!(
            (e.key, e.problem),
            ("control.tolerance", "must be in (0, 1]")
        );
    }
}
