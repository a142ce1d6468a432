//! Scenarios: the TOML format under `configs/scenarios/`, its loader and its checks.
//!
//! A scenario fixes the road, the vehicles (one of them the host, driven by the planner),
//! the duration and step, the seed, the process noise (the paper's Q through `sigma_w`),
//! the sensor noise, faults, termination and snapshot times. Every key but `duration_s`
//! and the vehicles' `id`, `style`, `s` and `speed` has a default.
//!
//! ```toml
//! name = "lane_change"              # default: the file stem
//! description = "free text"
//! duration_s = 15.0                 # simulated time, s
//! dt = 0.1                          # world step, s (must equal the planner's horizon.dt)
//! seed = 1                          # default seed (`--seed` overrides)
//! snapshots_s = [0.0, 7.5, 15.0]    # field-grid snapshot times (default: start, middle, end)
//!
//! [road]
//! lanes = 3                         # 1..=3, numbered from the right
//! lane_width = 3.75                 # m
//! length_m = 800.0                  # m; vehicles must start on it
//!
//! [noise]
//! sigma_w = 0.05                    # process noise: w = sigma_w * [dt^2/2, dt, 1] * xi per axis
//!
//! [sensor]                          # Gaussian measurement noise on what the planner sees
//! sigma_s = 0.0                     # m; also sigma_d, sigma_vs, sigma_vd, sigma_as, sigma_ad
//! hide_desired_speeds = false       # true: 0 (unknown) is sent as the others' desired speed
//!                                   # (the planner estimates it, C23; the world keeps it)
//! hide_bodies = false               # true: 0 (unknown: the planner's car) is sent as the
//!                                   # others' length and width (C24; the world keeps them)
//!
//! [faults]                          # seeded, per published state sample
//! drop = 0.0                        # probabilities in [0, 1]
//! delay = 0.0
//! delay_steps = 3                   # how late a delayed sample arrives, steps (1..=100)
//! duplicate = 0.0
//! corrupt = 0.0
//! pause = [{ at_s = 5.0, duration_s = 1.0 }]   # the feeder publishes nothing
//! restart = [{ at_s = 8.0 }]                   # new epoch, sequence from 0
//!
//! [termination]
//! on_collision = "continue"         # or "stop"
//! end_of_road = true                # stop when the host passes length_m
//! host_s_max = 700.0                # optional: stop when the host passes this s ([0, 1e5])
//!
//! [traffic]                         # optional overrides of planner_core::config::TrafficTable
//! aggressive = { time_headway_s = 0.8 }
//!
//! [[vehicles]]
//! id = 0
//! host = true                       # exactly one vehicle is the host
//! style = "cooperative"             # conservative | aggressive | cooperative
//! aggressiveness = 0.5              # continuous style parameters in [0, 1] (C3)
//! reaction_time = 0.4               # 0.4 * 1.5 s = 0.6 s reaction delay by default
//! social_awareness = 0.5
//! s = 200.0                         # m
//! d = 0.0                           # m, or lane = "center" (left | center | right | index)
//! speed = 22.0                      # m/s
//! accel = 0.0                       # m/s^2
//! desired_speed = 30.0              # m/s; default: the style's; 0: the vehicle stands
//!                                   # (it brakes to a stop at 3 m/s^2 and stays; traffic only)
//! lane_changes = true               # MOBIL may change this vehicle's lane (traffic only)
//! length = 4.8                      # body, m ([1, 30]), with width ([0.5, 3.5]) or neither:
//! width = 1.8                       # the planner's dynamics.car_length / car_width
//! script = [                        # scripted actions (traffic only)
//!   { action = "brake", at_s = 3.0, decel = 6.0, jerk = 8.0, until_s = 6.0 },
//!   { action = "change_lane", at_s = 1.0, lane = "center", lateral_jerk = 1.0 },
//!   { action = "desired_speed", at_s = 4.0, speed = 12.0 },
//! ]
//!
//! [[vehicles]]                      # a replayed vehicle (traffic only): non-reactive, it
//! id = 7                            # follows its rows whatever the others do ([`Replay`]);
//! style = "cooperative"             # no s, d, lane, speed, accel or script then
//! desired_speed = 24.0              # what the planner is told (its style's by default)
//! trajectory = [                    # [t_s, s, d, s', d'], from t = 0, times increasing
//!   [0.0, 250.0, 3.75, 24.0, 0.0],  # (`commonroad_bridge import` writes them)
//!   [0.1, 252.4, 3.75, 24.0, 0.0],
//! ]
//!
//! [random]                          # extra surrounding vehicles drawn from the run's seed
//! vehicles = 40                     # how many (all vehicles together at most 64)
//! s_min = 0.0                       # m
//! s_max = 800.0
//! speed_min = 18.0                  # m/s
//! speed_max = 30.0
//! min_gap_m = 10.0                  # bumper gap to every vehicle in the same lane (at
//!                                   # least 1 s of the follower's speed plus the distance
//!                                   # to shed a higher speed at 3 m/s^2)
//! style_weights = { conservative = 1.0, aggressive = 1.0, cooperative = 1.0 }
//! desired_speed_spread = 0.1        # desired speed: style default * (1 +- U(spread))
//! parameter_spread = 0.3            # continuous parameters: 0.5 +- U(spread)
//! trucks = 0.0                      # share of the random vehicles that are trucks ([0, 1])
//! truck = { length = 16.5, width = 2.55, desired_speed = 25.0 }  # their body, m, and
//!                                   # desired speed, m/s (x (1 +- U(spread)))
//! ```
//!
//! Unknown keys are errors; every number has a range (the checks of [`Scenario::parse`]
//! and [`FaultSpec::check`]), and every error names the file, the key and the range.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use planner_core::config::RoadConfig;
use planner_core::config::TrafficTable;
use planner_core::wire::StyleCode;
use rand::Rng;
use serde::Deserialize;

use crate::seeds::{Stream, rng};

/// Random positions tried per random vehicle before the scenario is reported as too full
/// for its seed.
const PLACEMENT_ATTEMPTS: usize = 20_000;
/// Largest number of vehicles in a scenario, the host included (the wire capacity).
pub const MAX_VEHICLES: usize = planner_core::MAX_VEHICLES;
/// Highest speed a scenario may give a vehicle, m/s (the planner's default v_max).
pub const MAX_SPEED: f32 = 40.0;
/// The desired speed a standing vehicle (`desired_speed = 0` in the file) is given in the
/// world and on the wire, m/s: the floor the car-following models clamp to
/// (`planner_core::traffic`), since 0 on the wire means "the style's default".
pub const STANDING_DESIRED_SPEED: f32 = 0.1;
/// What a standing vehicle does from t = 0: brake at 3 m/s^2 (jerk 8 m/s^3) to a stop and
/// hold it to the end.
const STANDING_BRAKE: Action = Action::Brake {
    decel: 3.0,
    jerk: 8.0,
    until_step: None,
};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    name: Option<String>,
    #[serde(default)]
    description: String,
    duration_s: f64,
    #[serde(default = "default_dt")]
    dt: f64,
    #[serde(default)]
    seed: u64,
    snapshots_s: Option<Vec<f64>>,
    #[serde(default)]
    road: RoadSpec,
    #[serde(default)]
    noise: NoiseSpec,
    #[serde(default)]
    sensor: SensorSpec,
    #[serde(default)]
    faults: FaultSpec,
    #[serde(default)]
    termination: TerminationSpec,
    #[serde(default)]
    traffic: TrafficTable,
    #[serde(default)]
    vehicles: Vec<VehicleSpec>,
    random: Option<RandomSpec>,
}

fn default_dt() -> f64 {
    0.1
}

#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields, default)]
struct RoadSpec {
    lanes: u32,
    lane_width: f32,
    length_m: f32,
}

impl Default for RoadSpec {
    fn default() -> Self {
        Self {
            lanes: 3,
            lane_width: 3.75,
            length_m: 800.0,
        }
    }
}

#[derive(Debug, Deserialize, Default, Clone, Copy)]
#[serde(deny_unknown_fields, default)]
struct NoiseSpec {
    sigma_w: f32,
}

#[derive(Debug, Deserialize, Default, Clone, Copy)]
#[serde(deny_unknown_fields, default)]
struct SensorSpec {
    /// Send 0 (unknown, C23) as every vehicle's desired speed but the host's.
    hide_desired_speeds: bool,
    /// Send 0 (unknown, C24) as every vehicle's body but the host's.
    hide_bodies: bool,
    sigma_s: f32,
    sigma_d: f32,
    sigma_vs: f32,
    sigma_vd: f32,
    sigma_as: f32,
    sigma_ad: f32,
}

/// A pause of the feeder.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Pause {
    /// Start, s. Range: [0, duration_s].
    pub at_s: f64,
    /// Length, s. Range: (0, duration_s].
    pub duration_s: f64,
}

/// A restart of the feeder (new epoch).
#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Restart {
    /// When, s. Range: (0, duration_s].
    pub at_s: f64,
}

/// Faults applied to the published state samples (see `faults`).
#[derive(Debug, Deserialize, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct FaultSpec {
    /// Probability that a sample is dropped. Range: [0, 1].
    pub drop: f64,
    /// Probability that a sample is delayed by `delay_steps`. Range: [0, 1].
    pub delay: f64,
    /// Delay of a delayed sample, steps. Range: 1..=100 (checked whether or not `delay`
    /// is set, so that a file never carries a value that would break a later edit).
    pub delay_steps: u32,
    /// Probability that a sample is sent twice. Range: [0, 1].
    pub duplicate: f64,
    /// Probability that a sample is corrupted. Range: [0, 1].
    pub corrupt: f64,
    /// Pauses of the feeder.
    pub pause: Vec<Pause>,
    /// Restarts of the feeder.
    pub restart: Vec<Restart>,
}

impl Default for FaultSpec {
    fn default() -> Self {
        Self {
            drop: 0.0,
            delay: 0.0,
            delay_steps: 3,
            duplicate: 0.0,
            corrupt: 0.0,
            pause: vec![],
            restart: vec![],
        }
    }
}

impl FaultSpec {
    /// Whether any fault is configured.
    pub fn any(&self) -> bool {
        self.drop > 0.0
            || self.delay > 0.0
            || self.duplicate > 0.0
            || self.corrupt > 0.0
            || !self.pause.is_empty()
            || !self.restart.is_empty()
    }

    /// Checks ranges; the error names the key.
    pub fn check(&self, duration_s: f64) -> std::result::Result<(), (String, String)> {
        let probs = [
            ("faults.drop", self.drop),
            ("faults.delay", self.delay),
            ("faults.duplicate", self.duplicate),
            ("faults.corrupt", self.corrupt),
        ];
        for (key, p) in probs {
            if !(p.is_finite() && (0.0..=1.0).contains(&p)) {
                return Err((
                    key.into(),
                    format!("must be a probability in [0, 1], got {p}"),
                ));
            }
        }
        if !(1..=100).contains(&self.delay_steps) {
            return Err((
                "faults.delay_steps".into(),
                format!("must be 1..=100, got {}", self.delay_steps),
            ));
        }
        for (i, p) in self.pause.iter().enumerate() {
            if !(p.at_s.is_finite() && p.at_s >= 0.0 && p.at_s <= duration_s) {
                return Err((
                    format!("faults.pause[{i}].at_s"),
                    format!("must be in [0, duration_s = {duration_s}]"),
                ));
            }
            if !(p.duration_s.is_finite() && p.duration_s > 0.0 && p.duration_s <= duration_s) {
                return Err((
                    format!("faults.pause[{i}].duration_s"),
                    format!(
                        "must be in (0, duration_s = {duration_s}], got {}",
                        p.duration_s
                    ),
                ));
            }
        }
        for (i, r) in self.restart.iter().enumerate() {
            if !(r.at_s.is_finite() && r.at_s > 0.0 && r.at_s <= duration_s) {
                return Err((
                    format!("faults.restart[{i}].at_s"),
                    format!("must be in (0, duration_s = {duration_s}]"),
                ));
            }
        }
        Ok(())
    }
}

/// What happens on a collision involving the host.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum OnCollision {
    /// Keep simulating (contact episodes are counted).
    #[default]
    Continue,
    /// End the run at the first contact.
    Stop,
}

/// When a run ends early.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TerminationSpec {
    /// On a host collision.
    pub on_collision: OnCollision,
    /// When the host passes the end of the road.
    pub end_of_road: bool,
    /// When the host passes this s, m. Range: [0, 100000] (the longest road).
    pub host_s_max: Option<f32>,
}

impl Default for TerminationSpec {
    fn default() -> Self {
        Self {
            on_collision: OnCollision::Continue,
            end_of_road: true,
            host_s_max: None,
        }
    }
}

#[derive(Debug, Deserialize, Clone)]
#[serde(untagged)]
enum LaneRef {
    Index(u32),
    Name(String),
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
struct VehicleSpec {
    id: u32,
    #[serde(default)]
    host: bool,
    style: StyleCode,
    #[serde(default = "half")]
    aggressiveness: f32,
    #[serde(default = "default_reaction")]
    reaction_time: f32,
    #[serde(default = "half")]
    social_awareness: f32,
    s: Option<f32>,
    d: Option<f32>,
    lane: Option<LaneRef>,
    speed: Option<f32>,
    #[serde(default)]
    accel: f32,
    desired_speed: Option<f32>,
    #[serde(default = "yes")]
    lane_changes: bool,
    #[serde(default)]
    script: Vec<ActionSpec>,
    /// `[t_s, s, d, s', d']` rows: a replayed vehicle ([`Replay`]).
    trajectory: Option<Vec<[f64; 5]>>,
    length: Option<f32>,
    width: Option<f32>,
}

fn half() -> f32 {
    0.5
}
fn default_reaction() -> f32 {
    0.4
}
fn yes() -> bool {
    true
}

#[derive(Debug, Deserialize, Clone)]
#[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
enum ActionSpec {
    Brake {
        at_s: f64,
        decel: f32,
        jerk: Option<f32>,
        until_s: Option<f64>,
    },
    ChangeLane {
        at_s: f64,
        lane: LaneRef,
        lateral_jerk: Option<f32>,
    },
    DesiredSpeed {
        at_s: f64,
        speed: f32,
    },
}

#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields, default)]
struct StyleWeights {
    conservative: f64,
    aggressive: f64,
    cooperative: f64,
}

impl Default for StyleWeights {
    fn default() -> Self {
        Self {
            conservative: 1.0,
            aggressive: 1.0,
            cooperative: 1.0,
        }
    }
}

/// Randomised surrounding traffic.
#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields, default)]
pub struct RandomSpec {
    /// Vehicles to add.
    pub vehicles: u32,
    /// Lowest start position, m.
    pub s_min: f32,
    /// Highest start position, m.
    pub s_max: f32,
    /// Lowest start speed, m/s.
    pub speed_min: f32,
    /// Highest start speed, m/s.
    pub speed_max: f32,
    /// Smallest bumper gap to any vehicle in the same lane, m. Range: [0, 1000].
    pub min_gap_m: f32,
    style_weights: StyleWeights,
    /// Relative spread of desired speeds around the style's.
    pub desired_speed_spread: f32,
    /// Spread of the continuous parameters around 0.5.
    pub parameter_spread: f32,
    /// Share of the vehicles that are trucks ([`TruckSpec`]). Range: [0, 1].
    pub trucks: f32,
    /// The trucks.
    pub truck: TruckSpec,
}

/// The random trucks' body and desired speed.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TruckSpec {
    /// Body length, m. Range: [1, 30].
    pub length: f32,
    /// Body width, m. Range: [0.5, 3.5].
    pub width: f32,
    /// Desired speed before the spread, m/s (a truck's speed limiter: 90 km/h). Range:
    /// [1, 40].
    pub desired_speed: f32,
}

impl Default for TruckSpec {
    fn default() -> Self {
        // An EU articulated truck at its largest (16.5 m x 2.55 m).
        Self {
            length: 16.5,
            width: 2.55,
            desired_speed: 25.0,
        }
    }
}

impl Default for RandomSpec {
    fn default() -> Self {
        Self {
            vehicles: 20,
            s_min: 0.0,
            s_max: 800.0,
            speed_min: 18.0,
            speed_max: 30.0,
            min_gap_m: 10.0,
            style_weights: StyleWeights::default(),
            desired_speed_spread: 0.1,
            parameter_spread: 0.3,
            trucks: 0.0,
            truck: TruckSpec::default(),
        }
    }
}

/// A scripted action of a traffic vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Brake at `decel` (m/s^2, positive) with jerk up to `jerk` until `until_step` (or
    /// standstill).
    Brake {
        /// Deceleration, m/s^2.
        decel: f32,
        /// Jerk bound while braking, m/s^3.
        jerk: f32,
        /// Step at which IDM takes over again (`None`: hold until the end).
        until_step: Option<usize>,
    },
    /// Change to `lane` now, whatever MOBIL says (a cut-in).
    ChangeLane {
        /// Target lane index.
        lane: usize,
        /// Lateral jerk bound of the change, m/s^3.
        lateral_jerk: f32,
    },
    /// New desired speed, m/s.
    DesiredSpeed {
        /// m/s.
        speed: f32,
    },
}

impl Action {
    /// Short name for the event log.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Brake { .. } => "brake",
            Self::ChangeLane { .. } => "change_lane",
            Self::DesiredSpeed { .. } => "desired_speed",
        }
    }
}

/// A replayed vehicle (non-reactive traffic, the CommonRoad benchmark convention): it
/// moves along recorded `[t_s, s, d, s', d']` rows whatever the others do, without
/// process noise. Between rows position and velocity are interpolated linearly in time
/// and the accelerations are the slopes of the velocity (constant per interval); after
/// the last row it goes on at that row's velocity. The first row is at t = 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    rows: Vec<[f64; 5]>,
}

impl Replay {
    /// The state `[s, d, s', d', s'', d'']` at time `t` (s).
    pub fn state_at(&self, t: f64) -> [f32; 6] {
        let rows = &self.rows;
        let last = rows[rows.len() - 1];
        if t >= last[0] || rows.len() == 1 {
            let dt = (t - last[0]).max(0.0);
            return [
                (last[1] + last[3] * dt) as f32,
                (last[2] + last[4] * dt) as f32,
                last[3] as f32,
                last[4] as f32,
                0.0,
                0.0,
            ];
        }
        // The interval [a, b] holding t (rows[0][0] = 0 <= t).
        let j = rows.partition_point(|r| r[0] <= t).clamp(1, rows.len() - 1);
        let (a, b) = (rows[j - 1], rows[j]);
        let h = b[0] - a[0];
        let w = ((t - a[0]) / h).clamp(0.0, 1.0);
        let lerp = |i: usize| a[i] + w * (b[i] - a[i]);
        [
            lerp(1) as f32,
            lerp(2) as f32,
            lerp(3) as f32,
            lerp(4) as f32,
            ((b[3] - a[3]) / h) as f32,
            ((b[4] - a[4]) / h) as f32,
        ]
    }

    /// Checked rows of `vehicles[i].trajectory`: at least one, finite, the first at t = 0,
    /// times increasing, the position on the road and the speed along it in
    /// `[0, MAX_SPEED]`.
    fn parse(
        rows: &[[f64; 5]],
        key: &str,
        length_m: f32,
        half_width: f32,
    ) -> std::result::Result<Self, (String, String)> {
        let bad = |j: usize, p: String| (format!("{key}[{j}]"), p);
        if rows.is_empty() {
            return Err((
                key.to_string(),
                "empty: give at least the row at t = 0".into(),
            ));
        }
        for (j, r) in rows.iter().enumerate() {
            if let Some(x) = r.iter().find(|x| !x.is_finite()) {
                return Err(bad(j, format!("{x} is not a number")));
            }
            if j == 0 && r[0].abs() > 1e-9 {
                return Err(bad(
                    j,
                    format!("the first row must be at t = 0, got {}", r[0]),
                ));
            }
            if j > 0 && r[0] <= rows[j - 1][0] + 1e-6 {
                return Err(bad(
                    j,
                    format!("t = {} does not come after t = {}", r[0], rows[j - 1][0]),
                ));
            }
            if !(0.0..=f64::from(length_m)).contains(&r[1]) {
                return Err(bad(
                    j,
                    format!("s = {} is not on the road [0, {length_m}] m", r[1]),
                ));
            }
            if r[2].abs() > f64::from(half_width) {
                return Err(bad(
                    j,
                    format!("d = {} is beyond the road's edges (+-{half_width} m)", r[2]),
                ));
            }
            if !(0.0..=f64::from(MAX_SPEED)).contains(&r[3]) || r[4].abs() > 10.0 {
                return Err(bad(
                    j,
                    format!(
                        "velocity ({}, {}) m/s: s' must be in [0, {MAX_SPEED}], |d'| <= 10",
                        r[3], r[4]
                    ),
                ));
            }
        }
        Ok(Self {
            rows: rows.to_vec(),
        })
    }
}

/// One vehicle at the start of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleInit {
    /// Unique id.
    pub id: u32,
    /// Driven by the planner.
    pub host: bool,
    /// Discrete style.
    pub style: StyleCode,
    /// Continuous parameters (C3).
    pub aggressiveness: f32,
    /// Continuous parameters (C3).
    pub reaction_time: f32,
    /// Continuous parameters (C3).
    pub social_awareness: f32,
    /// Desired speed, m/s (0: the style's default, resolved by the planner and the world
    /// alike through `Behaviour`).
    pub desired_speed: f32,
    /// Frenet state `[s, d, s', d', s'', d'']`.
    pub state: [f32; 6],
    /// MOBIL may change its lane.
    pub lane_changes: bool,
    /// Scripted actions, `(step, action)`, in time order.
    pub script: Vec<(usize, Action)>,
    /// A replayed vehicle's trajectory (it is then neither IDM's nor a planner's).
    pub replay: Option<Replay>,
    /// Body length and width, m; `None`: the planner configuration's car
    /// (`dynamics.car_length`, `car_width`, resolved by the world).
    pub body: Option<(f32, f32)>,
}

impl VehicleInit {
    /// Its body, with `car` where the scenario gives none.
    pub fn body_or(&self, car: planner_core::dynamics::Body) -> planner_core::dynamics::Body {
        self.body
            .map_or(car, |(length, width)| planner_core::dynamics::Body {
                length,
                width,
            })
    }

    /// [`Self::body_or`] as the metrics' footprint.
    pub fn footprint(&self, car: crate::metrics::Footprint) -> crate::metrics::Footprint {
        self.body_or(planner_core::dynamics::Body {
            length: car.length,
            width: car.width,
        })
        .into()
    }
}

/// A checked scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Name (the file stem unless set).
    pub name: String,
    /// Description.
    pub description: String,
    /// Where it was read from.
    pub source: PathBuf,
    /// The file's text (copied into recordings).
    pub text: String,
    /// Simulated time, s.
    pub duration_s: f64,
    /// World step, s.
    pub dt: f32,
    /// Step, ns.
    pub dt_ns: i64,
    /// Steps: states are recorded at steps `0..=steps`.
    pub steps: usize,
    /// Default seed.
    pub seed: u64,
    /// Road.
    pub road: RoadConfig,
    /// Road length, m.
    pub road_length_m: f32,
    /// Process noise sigma_w.
    pub sigma_w: f32,
    /// Sensor noise per state component.
    pub sensor_sigma: [f32; 6],
    /// The others' desired speeds are not sent (0 on the wire: the planner estimates
    /// them, C23); the world still drives with them.
    pub hide_desired_speeds: bool,
    /// The others' bodies are not sent (0 on the wire: the planner takes them for its
    /// car, C24); the world and the metrics still have them.
    pub hide_bodies: bool,
    /// Faults.
    pub faults: FaultSpec,
    /// Termination.
    pub termination: TerminationSpec,
    /// Steps at which field grids are exported.
    pub snapshot_steps: Vec<usize>,
    /// Traffic parameters.
    pub traffic: TrafficTable,
    /// The vehicles given in the file.
    pub vehicles: Vec<VehicleInit>,
    /// Randomised extra vehicles.
    pub random: Option<RandomSpec>,
}

fn lane_index(lane: &LaneRef, road: &RoadConfig) -> std::result::Result<usize, String> {
    let n = road.lanes as usize;
    let idx = match lane {
        LaneRef::Index(i) => *i as usize,
        LaneRef::Name(name) => match (name.as_str(), n) {
            ("right", _) => 0,
            ("left", _) => n - 1,
            ("center" | "centre", 3) => 1,
            ("center" | "centre", 1) => 0,
            _ => {
                return Err(format!(
                    "unknown lane {name:?} for a road of {n} lane(s) (right, center, left or an index)"
                ));
            }
        },
    };
    if idx >= n {
        return Err(format!(
            "lane index {idx} does not exist on a road of {n} lane(s)"
        ));
    }
    Ok(idx)
}

/// Name of lane `i` of a road of `lanes` lanes: "right", "center", "left" (or "lane-i").
pub fn lane_name(i: usize, lanes: u32) -> String {
    match (lanes, i) {
        (3, 0) | (2, 0) => "right".into(),
        (3, 1) | (1, 0) => "center".into(),
        (3, 2) | (2, 1) => "left".into(),
        _ => format!("lane-{i}"),
    }
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario {}", path.display()))?;
        Self::parse(&text, path)
    }

    /// Parses and checks scenario text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let file: File = toml::from_str(text)
            .map_err(|e| anyhow!("{}: {}", path.display(), e.to_string().trim_end()))?;
        let bad = |key: &str, problem: String| anyhow!("{}: {key}: {problem}", path.display());
        let name = file.name.clone().unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scenario".into())
        });
        if !(file.duration_s.is_finite() && file.duration_s > 0.0 && file.duration_s <= 3600.0) {
            return Err(bad(
                "duration_s",
                format!("must be in (0, 3600] s, got {}", file.duration_s),
            ));
        }
        if !(file.dt.is_finite() && file.dt >= 0.001 && file.dt <= 1.0) {
            return Err(bad(
                "dt",
                format!("must be in [0.001, 1] s, got {}", file.dt),
            ));
        }
        let dt_ns = (file.dt * 1e9).round() as i64;
        let steps_f = file.duration_s / (dt_ns as f64 * 1e-9);
        let steps = steps_f.round() as usize;
        if (steps_f - steps as f64).abs() > 1e-6 * steps_f.max(1.0) {
            return Err(bad(
                "duration_s",
                format!("must be a whole number of steps of dt = {} s", file.dt),
            ));
        }
        let r = file.road;
        if !(1..=planner_core::MAX_LANES as u32).contains(&r.lanes) {
            return Err(bad(
                "road.lanes",
                format!("must be 1..={}, got {}", planner_core::MAX_LANES, r.lanes),
            ));
        }
        if !(r.lane_width.is_finite() && r.lane_width >= 2.5 && r.lane_width <= 5.0) {
            return Err(bad(
                "road.lane_width",
                format!("must be in [2.5, 5] m, got {}", r.lane_width),
            ));
        }
        if !(r.length_m.is_finite() && r.length_m > 0.0 && r.length_m <= 100_000.0) {
            return Err(bad(
                "road.length_m",
                format!("must be in (0, 100000] m, got {}", r.length_m),
            ));
        }
        let road = RoadConfig {
            lanes: r.lanes,
            lane_width: r.lane_width,
        };
        if !(file.noise.sigma_w.is_finite()
            && file.noise.sigma_w >= 0.0
            && file.noise.sigma_w <= 10.0)
        {
            return Err(bad(
                "noise.sigma_w",
                format!("must be in [0, 10], got {}", file.noise.sigma_w),
            ));
        }
        let s = file.sensor;
        let sensor_sigma = [
            s.sigma_s, s.sigma_d, s.sigma_vs, s.sigma_vd, s.sigma_as, s.sigma_ad,
        ];
        const SENSOR_KEYS: [&str; 6] = [
            "sensor.sigma_s",
            "sensor.sigma_d",
            "sensor.sigma_vs",
            "sensor.sigma_vd",
            "sensor.sigma_as",
            "sensor.sigma_ad",
        ];
        for (key, x) in SENSOR_KEYS.iter().zip(sensor_sigma) {
            if !(x.is_finite() && (0.0..=10.0).contains(&x)) {
                return Err(bad(key, format!("must be in [0, 10], got {x}")));
            }
        }
        file.faults
            .check(file.duration_s)
            .map_err(|(k, p)| bad(&k, p))?;
        if let Some(x) = file.termination.host_s_max
            && !(0.0..=100_000.0).contains(&x)
        {
            return Err(bad(
                "termination.host_s_max",
                format!("must be in [0, 100000] m, got {x}"),
            ));
        }
        file.traffic
            .validate()
            .map_err(|e| bad(&format!("traffic.{}", e.key), e.problem.into()))?;
        let to_step = |t: f64| (t / (dt_ns as f64 * 1e-9)).round() as usize;
        let snapshots = file
            .snapshots_s
            .clone()
            .unwrap_or_else(|| vec![0.0, file.duration_s / 2.0, file.duration_s]);
        let mut snapshot_steps = Vec::new();
        for (i, t) in snapshots.iter().enumerate() {
            if !(t.is_finite() && *t >= 0.0 && *t <= file.duration_s + 1e-9) {
                return Err(bad(
                    &format!("snapshots_s[{i}]"),
                    format!("must be in [0, duration_s = {}], got {t}", file.duration_s),
                ));
            }
            snapshot_steps.push(to_step(*t));
        }
        snapshot_steps.sort_unstable();
        snapshot_steps.dedup();

        let mut vehicles = Vec::new();
        for (i, v) in file.vehicles.iter().enumerate() {
            let key = |k: &str| format!("vehicles[{i}].{k}");
            let mut params = [
                ("aggressiveness", v.aggressiveness),
                ("reaction_time", v.reaction_time),
                ("social_awareness", v.social_awareness),
            ]
            .into_iter();
            if let Some((k, x)) = params.find(|(_, x)| !(x.is_finite() && (0.0..=1.0).contains(x)))
            {
                return Err(bad(&key(k), format!("must be in [0, 1], got {x}")));
            }
            let replay = match &v.trajectory {
                None => None,
                Some(rows) => {
                    let given = [
                        ("s", v.s.is_some()),
                        ("d", v.d.is_some()),
                        ("lane", v.lane.is_some()),
                        ("speed", v.speed.is_some()),
                        ("accel", v.accel != 0.0),
                        ("script", !v.script.is_empty()),
                    ];
                    if let Some((k, _)) = given.iter().find(|(_, g)| *g) {
                        return Err(bad(
                            &key(k),
                            "a replayed vehicle (`trajectory`) starts at its first row and \
                             follows the rows: no s, d, lane, speed, accel or script"
                                .into(),
                        ));
                    }
                    if v.host {
                        return Err(bad(
                            &key("trajectory"),
                            "the host is driven by the planner: no trajectory".into(),
                        ));
                    }
                    let edge = road.half_width();
                    Some(
                        Replay::parse(rows, &key("trajectory"), r.length_m, edge)
                            .map_err(|(k, p)| bad(&k, p))?,
                    )
                }
            };
            let (s0, d, speed) = if let Some(rp) = &replay {
                let x = rp.state_at(0.0);
                (x[0], x[1], x[2])
            } else {
                let s0 =
                    v.s.ok_or_else(|| bad(&key("s"), "missing (m along the road)".into()))?;
                if !(s0.is_finite() && s0 >= 0.0 && s0 <= r.length_m) {
                    return Err(bad(
                        &key("s"),
                        format!("must be on the road, in [0, {}] m, got {s0}", r.length_m),
                    ));
                }
                let d = match (v.d, &v.lane) {
                    (Some(_), Some(_)) => {
                        return Err(bad(&key("lane"), "give either d or lane, not both".into()));
                    }
                    (Some(d), None) => d,
                    (None, Some(l)) => {
                        road.lane_center(lane_index(l, &road).map_err(|p| bad(&key("lane"), p))?)
                    }
                    (None, None) => {
                        return Err(bad(&key("d"), "missing: give d (m) or lane".into()));
                    }
                };
                let edge = road.half_width() - 0.9;
                if !(d.is_finite() && d.abs() <= edge) {
                    return Err(bad(
                        &key("d"),
                        format!("the car must be on the road, |d| <= {edge} m, got {d}"),
                    ));
                }
                let speed = v
                    .speed
                    .ok_or_else(|| bad(&key("speed"), "missing (m/s)".into()))?;
                if !(speed.is_finite() && (0.0..=MAX_SPEED).contains(&speed)) {
                    return Err(bad(
                        &key("speed"),
                        format!("must be in [0, {MAX_SPEED}] m/s, got {speed}"),
                    ));
                }
                (s0, d, speed)
            };
            if !(v.accel.is_finite() && (-6.0..=3.0).contains(&v.accel)) {
                return Err(bad(
                    &key("accel"),
                    format!("must be in [-6, 3] m/s^2, got {}", v.accel),
                ));
            }
            let desired = v.desired_speed.unwrap_or(0.0);
            if v.desired_speed.is_some()
                && !(desired.is_finite() && (0.0..=MAX_SPEED).contains(&desired))
            {
                return Err(bad(
                    &key("desired_speed"),
                    format!(
                        "must be in [0, {MAX_SPEED}] m/s (0: the vehicle stands), got {desired}"
                    ),
                ));
            }
            let body = match (v.length, v.width) {
                (None, None) => None,
                (None, Some(_)) | (Some(_), None) => {
                    let k = if v.length.is_none() {
                        "length"
                    } else {
                        "width"
                    };
                    return Err(bad(
                        &key(k),
                        "missing: give a body's length and width together (or neither: the \
                         planner's car)"
                            .into(),
                    ));
                }
                (Some(l), Some(w)) => {
                    for (k, x, (lo, hi)) in [
                        ("length", l, planner_core::wire::BODY_LENGTH_M),
                        ("width", w, planner_core::wire::BODY_WIDTH_M),
                    ] {
                        if !(x.is_finite() && (lo..=hi).contains(&x)) {
                            return Err(bad(
                                &key(k),
                                format!("must be in [{lo}, {hi}] m, got {x}"),
                            ));
                        }
                    }
                    Some((l, w))
                }
            };
            let stands = v.desired_speed == Some(0.0);
            if stands && v.host {
                return Err(bad(
                    &key("desired_speed"),
                    "the host's desired speed must be > 0 (0 makes a standing vehicle, traffic only)"
                        .into(),
                ));
            }
            if v.host && !v.script.is_empty() {
                return Err(bad(
                    &key("script"),
                    "the host is driven by the planner: no script".into(),
                ));
            }
            let mut script = Vec::new();
            for (j, a) in v.script.iter().enumerate() {
                let akey = |k: &str| format!("vehicles[{i}].script[{j}].{k}");
                let at = match a {
                    ActionSpec::Brake { at_s, .. }
                    | ActionSpec::ChangeLane { at_s, .. }
                    | ActionSpec::DesiredSpeed { at_s, .. } => *at_s,
                };
                if !(at.is_finite() && at >= 0.0 && at <= file.duration_s) {
                    return Err(bad(
                        &akey("at_s"),
                        format!("must be in [0, duration_s = {}], got {at}", file.duration_s),
                    ));
                }
                let action = match a {
                    ActionSpec::Brake {
                        decel,
                        jerk,
                        until_s,
                        ..
                    } => {
                        if !(decel.is_finite() && *decel > 0.0 && *decel <= 12.0) {
                            return Err(bad(
                                &akey("decel"),
                                format!("must be in (0, 12] m/s^2, got {decel}"),
                            ));
                        }
                        let jerk = jerk.unwrap_or(8.0);
                        if !(jerk.is_finite() && jerk > 0.0 && jerk <= 50.0) {
                            return Err(bad(
                                &akey("jerk"),
                                format!("must be in (0, 50] m/s^3, got {jerk}"),
                            ));
                        }
                        if let Some(u) = until_s
                            && !(*u > at && *u <= 3600.0)
                        {
                            return Err(bad(
                                &akey("until_s"),
                                format!("must be in (at_s = {at}, 3600] s, got {u}"),
                            ));
                        }
                        Action::Brake {
                            decel: *decel,
                            jerk,
                            until_step: until_s.map(to_step),
                        }
                    }
                    ActionSpec::ChangeLane {
                        lane, lateral_jerk, ..
                    } => {
                        let lane = lane_index(lane, &road).map_err(|p| bad(&akey("lane"), p))?;
                        let lateral_jerk = lateral_jerk.unwrap_or(1.0);
                        if !(lateral_jerk.is_finite() && lateral_jerk > 0.0 && lateral_jerk <= 10.0)
                        {
                            return Err(bad(
                                &akey("lateral_jerk"),
                                format!("must be in (0, 10] m/s^3, got {lateral_jerk}"),
                            ));
                        }
                        Action::ChangeLane { lane, lateral_jerk }
                    }
                    ActionSpec::DesiredSpeed { speed, .. } => {
                        if !(speed.is_finite() && *speed > 0.0 && *speed <= MAX_SPEED) {
                            return Err(bad(
                                &akey("speed"),
                                format!("must be in (0, {MAX_SPEED}] m/s, got {speed}"),
                            ));
                        }
                        Action::DesiredSpeed { speed: *speed }
                    }
                };
                script.push((to_step(at), action));
            }
            if stands {
                // A standing vehicle brakes to a stop from t = 0 and holds it; it is sent
                // with the smallest desired speed the models use (0 on the wire means the
                // style's default).
                script.push((0, STANDING_BRAKE));
            }
            script.sort_by_key(|(k, _)| *k);
            vehicles.push(VehicleInit {
                id: v.id,
                host: v.host,
                style: v.style,
                aggressiveness: v.aggressiveness,
                reaction_time: v.reaction_time,
                social_awareness: v.social_awareness,
                desired_speed: if stands {
                    STANDING_DESIRED_SPEED
                } else {
                    desired
                },
                state: match &replay {
                    Some(rp) => rp.state_at(0.0),
                    None => [s0, d, speed, 0.0, v.accel, 0.0],
                },
                lane_changes: v.lane_changes && replay.is_none(),
                script,
                replay,
                body,
            });
        }
        if vehicles.is_empty() {
            return Err(bad("vehicles", "no vehicle: give at least the host".into()));
        }
        let hosts: Vec<usize> = vehicles
            .iter()
            .enumerate()
            .filter(|(_, v)| v.host)
            .map(|(i, _)| i)
            .collect();
        if hosts.len() != 1 {
            return Err(bad(
                "vehicles",
                format!(
                    "exactly one vehicle must have host = true, found {}",
                    hosts.len()
                ),
            ));
        }
        for i in 0..vehicles.len() {
            if let Some(j) = (0..i).find(|&j| vehicles[j].id == vehicles[i].id) {
                return Err(bad(
                    &format!("vehicles[{i}].id"),
                    format!("id {} is already used by vehicles[{j}]", vehicles[i].id),
                ));
            }
            for j in 0..i {
                let car = crate::metrics::Footprint::CAR;
                if crate::metrics::boxes_overlap(
                    &vehicles[i].state,
                    &vehicles[i].footprint(car),
                    &vehicles[j].state,
                    &vehicles[j].footprint(car),
                ) {
                    return Err(bad(
                        &format!("vehicles[{i}]"),
                        format!("overlaps vehicles[{j}] at the start"),
                    ));
                }
            }
        }
        if let Some(rs) = &file.random {
            let total = vehicles.len() + rs.vehicles as usize;
            if total > MAX_VEHICLES {
                return Err(bad(
                    "random.vehicles",
                    format!(
                        "{} + {} given vehicles = {total} exceeds {MAX_VEHICLES}",
                        rs.vehicles,
                        vehicles.len()
                    ),
                ));
            }
            check_random(rs, r.length_m).map_err(|(k, p)| bad(&k, p))?;
        }
        if vehicles.len() > MAX_VEHICLES {
            return Err(bad(
                "vehicles",
                format!(
                    "{} vehicles exceed the capacity {MAX_VEHICLES}",
                    vehicles.len()
                ),
            ));
        }
        Ok(Self {
            name,
            description: file.description,
            source: path.to_path_buf(),
            text: text.to_string(),
            duration_s: file.duration_s,
            dt: file.dt as f32,
            dt_ns,
            steps,
            seed: file.seed,
            road,
            road_length_m: r.length_m,
            sigma_w: file.noise.sigma_w,
            sensor_sigma,
            hide_desired_speeds: file.sensor.hide_desired_speeds,
            hide_bodies: file.sensor.hide_bodies,
            faults: file.faults,
            termination: file.termination,
            snapshot_steps,
            traffic: file.traffic,
            vehicles,
            random: file.random,
        })
    }

    /// Index of the host among [`Scenario::vehicles`].
    pub fn host_index(&self) -> usize {
        self.vehicles.iter().position(|v| v.host).unwrap_or(0)
    }

    /// Overrides the number of random vehicles (`--vehicles`); errors name the option.
    pub fn set_random_vehicles(&mut self, n: u32) -> Result<()> {
        let Some(rs) = self.random.as_mut() else {
            bail!(
                "--vehicles: scenario {} has no [random] section",
                self.source.display()
            );
        };
        let total = self.vehicles.len() + n as usize;
        if total > MAX_VEHICLES {
            bail!(
                "--vehicles {n}: with {} given vehicles that is {total}, more than {MAX_VEHICLES}",
                self.vehicles.len()
            );
        }
        rs.vehicles = n;
        Ok(())
    }

    /// The vehicles of a run with `seed`: the given ones, then the random ones drawn from
    /// the seed (stream [`Stream::Scenario`]).
    pub fn vehicles_for_seed(&self, seed: u64) -> Result<Vec<VehicleInit>> {
        let mut out = self.vehicles.clone();
        let Some(rs) = &self.random else {
            return Ok(out);
        };
        let mut rng = rng(seed, Stream::Scenario);
        let table = planner_core::config::StyleTable::default();
        let w = rs.style_weights;
        let total_w = w.conservative + w.aggressive + w.cooperative;
        let mut next_id = out.iter().map(|v| v.id).max().unwrap_or(0) + 1;
        let car = crate::metrics::Footprint::CAR;
        // Which are trucks: drawn first, and only when the scenario has trucks (so that the
        // draws of a scenario without them are those from before trucks); the trucks are
        // placed first, as the longest bodies are the hardest to fit.
        let mut kinds: Vec<bool> = (0..rs.vehicles)
            .map(|_| rs.trucks > 0.0 && rng.random_range(0.0f32..1.0) < rs.trucks)
            .collect();
        kinds.sort_by_key(|truck| !truck);
        for (n, &truck) in kinds.iter().enumerate() {
            let mut placed = false;
            let fp = if truck {
                crate::metrics::Footprint {
                    length: rs.truck.length,
                    width: rs.truck.width,
                }
            } else {
                car
            };
            for _attempt in 0..PLACEMENT_ATTEMPTS {
                let lane = rng.random_range(0..self.road.lanes as usize);
                let s: f32 = rng.random_range(rs.s_min..=rs.s_max);
                let speed: f32 = rng.random_range(rs.speed_min..=rs.speed_max);
                let d = self.road.lane_center(lane);
                // The follower of each same-lane pair must be able to settle behind its
                // leader: at least min_gap_m, one second of its speed, and the distance
                // it needs to shed a higher speed at a comfortable 3 m/s^2.
                let clear = out.iter().all(|v| {
                    let other = v.footprint(car);
                    let same_lane = (v.state[1] - d).abs()
                        < self.road.lane_width * 0.5 + 0.5 * (fp.width + other.width);
                    if !same_lane {
                        return true;
                    }
                    let (follower_v, leader_v) = if v.state[0] < s {
                        (v.state[2], speed)
                    } else {
                        (speed, v.state[2])
                    };
                    let closing = (follower_v - leader_v).max(0.0);
                    let needed =
                        rs.min_gap_m.max(follower_v * 1.0) + closing * closing / (2.0 * 3.0);
                    (v.state[0] - s).abs() - 0.5 * (fp.length + other.length) >= needed
                });
                if !clear {
                    continue;
                }
                let u: f64 = rng.random_range(0.0..total_w);
                let style = if u < w.conservative {
                    StyleCode::Conservative
                } else if u < w.conservative + w.aggressive {
                    StyleCode::Aggressive
                } else {
                    StyleCode::Cooperative
                };
                let spread = |rng: &mut rand_chacha::ChaCha8Rng, c: f32, x: f32| -> f32 {
                    if x > 0.0 {
                        (c + rng.random_range(-x..=x)).clamp(0.0, 1.0)
                    } else {
                        c
                    }
                };
                let aggressiveness = spread(&mut rng, 0.5, rs.parameter_spread);
                let reaction_time = spread(&mut rng, 0.4, rs.parameter_spread);
                let social_awareness = spread(&mut rng, 0.5, rs.parameter_spread);
                let base = if truck {
                    rs.truck.desired_speed
                } else {
                    table.get(style).desired_speed
                };
                let ds = rs.desired_speed_spread;
                let factor = if ds > 0.0 {
                    1.0 + rng.random_range(-ds..=ds)
                } else {
                    1.0
                };
                out.push(VehicleInit {
                    id: next_id,
                    host: false,
                    style,
                    aggressiveness,
                    reaction_time,
                    social_awareness,
                    desired_speed: (base * factor).clamp(1.0, MAX_SPEED),
                    state: [s, d, speed, 0.0, 0.0, 0.0],
                    lane_changes: true,
                    script: vec![],
                    replay: None,
                    body: truck.then_some((fp.length, fp.width)),
                });
                next_id += 1;
                placed = true;
                break;
            }
            if !placed {
                bail!(
                    "{}: random.vehicles: could place only {n} of {} vehicles with min_gap_m = {} in s = [{}, {}] (seed {seed})",
                    self.source.display(),
                    rs.vehicles,
                    rs.min_gap_m,
                    rs.s_min,
                    rs.s_max
                );
            }
        }
        Ok(out)
    }
}

fn check_random(rs: &RandomSpec, length: f32) -> std::result::Result<(), (String, String)> {
    let e = |k: &str, p: String| Err((format!("random.{k}"), p));
    if !(rs.s_min.is_finite()
        && rs.s_max.is_finite()
        && 0.0 <= rs.s_min
        && rs.s_min < rs.s_max
        && rs.s_max <= length)
    {
        return e(
            "s_max",
            format!(
                "need 0 <= s_min < s_max <= road.length_m = {length}, got [{}, {}]",
                rs.s_min, rs.s_max
            ),
        );
    }
    if !(rs.speed_min.is_finite()
        && rs.speed_max.is_finite()
        && 0.0 <= rs.speed_min
        && rs.speed_min <= rs.speed_max
        && rs.speed_max <= MAX_SPEED)
    {
        return e(
            "speed_max",
            format!(
                "need 0 <= speed_min <= speed_max <= {MAX_SPEED}, got [{}, {}]",
                rs.speed_min, rs.speed_max
            ),
        );
    }
    if !(0.0..=1000.0).contains(&rs.min_gap_m) {
        return e(
            "min_gap_m",
            format!("must be in [0, 1000] m, got {}", rs.min_gap_m),
        );
    }
    let w = rs.style_weights;
    for (k, x) in [
        ("style_weights.conservative", w.conservative),
        ("style_weights.aggressive", w.aggressive),
        ("style_weights.cooperative", w.cooperative),
    ] {
        if !(0.0..=1000.0).contains(&x) {
            return e(k, format!("must be in [0, 1000], got {x}"));
        }
    }
    if (w.conservative + w.aggressive + w.cooperative).partial_cmp(&0.0)
        != Some(std::cmp::Ordering::Greater)
    {
        return e("style_weights", "at least one weight must be > 0".into());
    }
    if !(rs.desired_speed_spread.is_finite() && (0.0..=0.5).contains(&rs.desired_speed_spread)) {
        return e(
            "desired_speed_spread",
            format!("must be in [0, 0.5], got {}", rs.desired_speed_spread),
        );
    }
    if !(rs.parameter_spread.is_finite() && (0.0..=0.5).contains(&rs.parameter_spread)) {
        return e(
            "parameter_spread",
            format!("must be in [0, 0.5], got {}", rs.parameter_spread),
        );
    }
    if !(rs.trucks.is_finite() && (0.0..=1.0).contains(&rs.trucks)) {
        return e("trucks", format!("must be in [0, 1], got {}", rs.trucks));
    }
    let t = rs.truck;
    for (k, x, (lo, hi)) in [
        ("truck.length", t.length, planner_core::wire::BODY_LENGTH_M),
        ("truck.width", t.width, planner_core::wire::BODY_WIDTH_M),
        ("truck.desired_speed", t.desired_speed, (1.0, MAX_SPEED)),
    ] {
        if !(x.is_finite() && (lo..=hi).contains(&x)) {
            return e(k, format!("must be in [{lo}, {hi}], got {x}"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Scenario> {
        Scenario::parse(text, Path::new("test.toml"))
    }

    const MINIMAL: &str = r#"
        duration_s = 2.0
        [[vehicles]]
        id = 0
        host = true
        style = "cooperative"
        s = 100.0
        lane = "center"
        speed = 20.0
    "#;

    #[test]
    fn minimal_scenario_has_defaults() {
        let s = parse(MINIMAL).unwrap();
        assert_eq!(s.name, "test");
        assert_eq!(s.steps, 20);
        assert_eq!(s.dt_ns, 100_000_000);
        assert_eq!(s.snapshot_steps, vec![0, 10, 20]);
        assert_eq!(s.vehicles[0].state, [100.0, 0.0, 20.0, 0.0, 0.0, 0.0]);
        assert_eq!(s.vehicles[0].desired_speed, 0.0);
        assert!(!s.faults.any());
    }

    fn err(text: &str) -> String {
        format!("{:#}", parse(text).unwrap_err())
    }

    #[test]
    fn errors_name_file_key_and_problem() {
        let e = err(&MINIMAL.replace("speed = 20.0", "speed = -3.0"));
        assert!(
            e.starts_with("test.toml: vehicles[0].speed: must be in [0, 40]"),
            "{e}"
        );
        let e = err(&MINIMAL.replace("speed = 20.0", "speed = 20.0\nspeeed = 3"));
        assert!(
            e.contains("test.toml") && e.contains("unknown field `speeed`"),
            "{e}"
        );
        let e = err(&MINIMAL.replace("host = true", ""));
        assert!(
            e.contains("vehicles: exactly one vehicle must have host = true"),
            "{e}"
        );
        let e = err(&MINIMAL.replace("lane = \"center\"", "lane = \"middle\""));
        assert!(
            e.contains("vehicles[0].lane: unknown lane \"middle\""),
            "{e}"
        );
        let e = err(&MINIMAL.replace("duration_s = 2.0", "duration_s = 2.0\n[faults]\ndrop = 1.5"));
        assert!(e.contains("faults.drop: must be a probability"), "{e}");
        // Issue 12 item 6: checked even without `delay`.
        let e = err(&MINIMAL.replace(
            "duration_s = 2.0",
            "duration_s = 2.0\n[faults]\ndelay_steps = 1000000000",
        ));
        assert!(
            e.contains("test.toml: faults.delay_steps: must be 1..=100, got 1000000000"),
            "{e}"
        );
        let e = err(&MINIMAL.replace(
            "duration_s = 2.0",
            "duration_s = 2.0\n[faults]\npause = [{ at_s = 1.0, duration_s = 1e30 }]",
        ));
        assert!(
            e.contains("faults.pause[0].duration_s: must be in (0, duration_s = 2]"),
            "{e}"
        );
        let e = err(&MINIMAL.replace(
            "duration_s = 2.0",
            "duration_s = 2.0\n[termination]\nhost_s_max = 1e30",
        ));
        assert!(
            e.contains("termination.host_s_max: must be in [0, 100000]"),
            "{e}"
        );
        let e = err(&MINIMAL.replace(
            "duration_s = 2.0",
            "duration_s = 2.0\n[traffic]\nmax_decel = 1e30",
        ));
        assert!(e.contains("traffic.max_decel: must be in [1, 15]"), "{e}");
        let e = err(&MINIMAL.replace("duration_s = 2.0", "duration_s = 2.05"));
        assert!(
            e.contains("duration_s: must be a whole number of steps"),
            "{e}"
        );
        let e = err(&MINIMAL.replace(
            "duration_s = 2.0",
            "duration_s = 2.0\n[traffic.aggressive]\npoliteness = 2.0",
        ));
        assert!(
            e.contains("traffic.aggressive.politeness: must be in [0, 1]"),
            "{e}"
        );
        let two = format!(
            "{MINIMAL}\n[[vehicles]]\nid = 0\nstyle = \"aggressive\"\ns = 300.0\nd = 3.75\nspeed = 20.0\n"
        );
        assert!(err(&two).contains("vehicles[1].id: id 0 is already used by vehicles[0]"));
        let overlap = format!(
            "{MINIMAL}\n[[vehicles]]\nid = 1\nstyle = \"aggressive\"\ns = 102.0\nd = 0.5\nspeed = 20.0\n"
        );
        assert!(err(&overlap).contains("vehicles[1]: overlaps vehicles[0]"));
        let script = format!(
            "{MINIMAL}\n[[vehicles]]\nid = 1\nstyle = \"aggressive\"\ns = 150.0\nd = 3.75\nspeed = 20.0\nscript = [{{ action = \"brake\", at_s = 1.0, decel = 40.0 }}]\n"
        );
        assert!(
            err(&script).contains("vehicles[1].script[0].decel: must be in (0, 12]"),
            "{}",
            err(&script)
        );
        let unknown_action = script.replace("\"brake\"", "\"hover\"");
        assert!(err(&unknown_action).contains("test.toml"));
    }

    #[test]
    fn random_traffic_is_seeded_and_respects_gaps() {
        let text = format!(
            "{MINIMAL}\n[random]\nvehicles = 30\ns_min = 0.0\ns_max = 800.0\nmin_gap_m = 8.0\n"
        );
        let s = parse(&text).unwrap();
        let a = s.vehicles_for_seed(7).unwrap();
        let b = s.vehicles_for_seed(7).unwrap();
        let c = s.vehicles_for_seed(8).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(a.len(), 31);
        for i in 0..a.len() {
            for j in 0..i {
                let same_lane = (a[i].state[1] - a[j].state[1]).abs() < 1.0;
                if same_lane {
                    assert!((a[i].state[0] - a[j].state[0]).abs() - 4.8 >= 8.0 - 1e-3);
                }
            }
        }
        let mut too_many = s.clone();
        assert!(too_many.set_random_vehicles(64).is_err());
        too_many.set_random_vehicles(63).unwrap();
        let crowded = format!("{MINIMAL}\n[random]\nvehicles = 60\ns_min = 0.0\ns_max = 100.0\n");
        let e = format!(
            "{:#}",
            parse(&crowded).unwrap().vehicles_for_seed(1).unwrap_err()
        );
        assert!(e.contains("random.vehicles: could place only"), "{e}");
    }

    #[test]
    fn lane_names() {
        assert_eq!(lane_name(0, 3), "right");
        assert_eq!(lane_name(1, 3), "center");
        assert_eq!(lane_name(2, 3), "left");
        assert_eq!(lane_name(0, 1), "center");
    }

    /// A 5 s scenario with the host alone, at s = 0 in the centre lane (tests add vehicles).
    const HOST_ONLY: &str = "duration_s = 5.0\n[[vehicles]]\nid = 0\nhost = true\nstyle = \"cooperative\"\ns = 0.0\nlane = \"center\"\nspeed = 20.0\n";

    #[test]
    fn bodies_are_given_together_within_their_ranges_and_trucks_drawn_apart() {
        // C24.
        let truck = format!(
            "{HOST_ONLY}[[vehicles]]\nid = 1\nstyle = \"conservative\"\ns = 100.0\nlane = \"center\"\nspeed = 20.0\nlength = 16.5\nwidth = 2.55\n"
        );
        let s = parse(&truck).unwrap();
        assert_eq!(s.vehicles[0].body, None, "the planner's car");
        assert_eq!(s.vehicles[1].body, Some((16.5, 2.55)));
        for (edit, key, what) in [
            ("width = 2.55\n", "vehicles[1].width", "together"),
            ("length = 16.5\n", "vehicles[1].length", "together"),
            ("length = 16.5", "vehicles[1].length", "[1, 30]"),
            ("width = 2.55", "vehicles[1].width", "[0.5, 3.5]"),
        ] {
            let text = match what {
                "together" => truck.replace(edit, ""),
                _ if key.ends_with("length") => truck.replace(edit, "length = 31.0"),
                _ => truck.replace(edit, "width = 0.2"),
            };
            let e = format!("{:#}", parse(&text).unwrap_err());
            assert!(e.contains(key) && e.contains(what), "{e}");
        }
        // Bodies that overlap at the start: 10 m between the centres is clear for cars
        // only (half lengths 10.65 m with the truck).
        let close = truck.replace("s = 100.0", "s = 10.0");
        let e = format!("{:#}", parse(&close).unwrap_err());
        assert!(e.contains("overlaps vehicles[0]"), "{e}");
        assert!(parse(&close.replace("length = 16.5", "length = 4.8")).is_ok());
        // Random trucks: their share, their body, gaps kept bumper to bumper.
        let random = format!(
            "duration_s = 5.0\n[road]\nlength_m = 3000.0\n{}[random]\nvehicles = 40\ns_max = 3000.0\ntrucks = 0.25\ntruck = {{ length = 18.0, width = 2.5, desired_speed = 24.0 }}\n",
            &HOST_ONLY["duration_s = 5.0\n".len()..]
        );
        let s = parse(&random).unwrap();
        let vs = s.vehicles_for_seed(3).unwrap();
        let trucks: Vec<_> = vs.iter().filter(|v| v.body == Some((18.0, 2.5))).collect();
        assert!(
            (4..=18).contains(&trucks.len()),
            "{} trucks of 40",
            trucks.len()
        );
        assert!(
            trucks
                .iter()
                .all(|v| (21.5..=26.5).contains(&v.desired_speed))
        );
        let car = crate::metrics::Footprint::CAR;
        for (i, a) in vs.iter().enumerate() {
            for b in &vs[..i] {
                if (a.state[1] - b.state[1]).abs() < 1.0 {
                    let gap = (a.state[0] - b.state[0]).abs()
                        - 0.5 * (a.footprint(car).length + b.footprint(car).length);
                    assert!(
                        gap >= 10.0 - 1e-3,
                        "vehicles {} and {}: gap {gap}",
                        a.id,
                        b.id
                    );
                }
            }
        }
        // Without trucks the draws are those from before trucks.
        let none = random.replace("trucks = 0.25\n", "");
        let before = parse(&none).unwrap().vehicles_for_seed(3).unwrap();
        assert!(before.iter().all(|v| v.body.is_none()));
        let e = format!(
            "{:#}",
            parse(&random.replace("trucks = 0.25", "trucks = 1.5")).unwrap_err()
        );
        assert!(e.contains("random.trucks"), "{e}");
        let e = format!(
            "{:#}",
            parse(&random.replace("width = 2.5", "width = 4.0")).unwrap_err()
        );
        assert!(e.contains("random.truck.width"), "{e}");
    }

    #[test]
    fn desired_speed_zero_makes_a_standing_vehicle_traffic_only() {
        let base = HOST_ONLY;
        let stand = format!(
            "{base}[[vehicles]]\nid = 1\nstyle = \"conservative\"\ns = 100.0\nlane = \"center\"\nspeed = 0.0\ndesired_speed = 0.0\n"
        );
        let s = parse(&stand).unwrap();
        let v = &s.vehicles[1];
        assert_eq!(v.desired_speed, STANDING_DESIRED_SPEED);
        assert_eq!(v.script, vec![(0, STANDING_BRAKE)]);
        let host = base.replace("speed = 20.0", "speed = 20.0\ndesired_speed = 0.0");
        let e = format!("{:#}", parse(&host).unwrap_err());
        assert!(
            e.contains("vehicles[0].desired_speed") && e.contains("traffic only"),
            "{e}"
        );
    }

    #[test]
    fn a_replayed_vehicle_follows_its_rows_and_goes_on_at_the_last_velocity() {
        let base = HOST_ONLY;
        let replayed = format!(
            "{base}[[vehicles]]\nid = 1\nstyle = \"conservative\"\ntrajectory = [[0.0, 100.0, 0.0, 20.0, 0.0], [1.0, 121.0, 1.0, 22.0, 2.0]]\n"
        );
        let s = parse(&replayed).unwrap();
        let v = &s.vehicles[1];
        let r = v.replay.as_ref().expect("a replay");
        assert_eq!(v.state, [100.0, 0.0, 20.0, 0.0, 2.0, 2.0]);
        assert!(!v.lane_changes);
        let mid = r.state_at(0.5);
        assert!(
            (mid[0] - 110.5).abs() < 1e-4 && (mid[1] - 0.5).abs() < 1e-6,
            "{mid:?}"
        );
        assert_eq!(&mid[2..], &[21.0, 1.0, 2.0, 2.0]);
        // After the last row: at its velocity, no acceleration.
        assert_eq!(r.state_at(2.0), [143.0, 3.0, 22.0, 2.0, 0.0, 0.0]);
        // Bad rows and keys that conflict with a replay are named.
        let cases = [
            (
                "[[0.0, 100.0, 0.0, 20.0, 0.0], [1.0, 121.0, 1.0, 22.0, 2.0]]",
                "s = 5.0\n",
                "vehicles[1].s: a replayed vehicle",
            ),
            (
                "[[0.5, 100.0, 0.0, 20.0, 0.0]]",
                "",
                "vehicles[1].trajectory[0]: the first row must be at t = 0",
            ),
            (
                "[[0.0, 100.0, 0.0, 20.0, 0.0], [0.0, 101.0, 0.0, 20.0, 0.0]]",
                "",
                "vehicles[1].trajectory[1]: t = 0 does not come after",
            ),
            (
                "[[0.0, 100.0, 9.0, 20.0, 0.0]]",
                "",
                "vehicles[1].trajectory[0]: d = 9 is beyond",
            ),
            (
                "[[0.0, 100.0, 0.0, 45.0, 0.0]]",
                "",
                "vehicles[1].trajectory[0]: velocity (45, 0)",
            ),
            (
                "[[0.0, 100.0, 0.0, nan, 0.0]]",
                "",
                "vehicles[1].trajectory[0]: NaN is not a number",
            ),
            ("[]", "", "vehicles[1].trajectory: empty"),
        ];
        for (rows, extra, want) in cases {
            let text = format!(
                "{base}[[vehicles]]\nid = 1\nstyle = \"conservative\"\n{extra}trajectory = {rows}\n"
            );
            let e = format!("{:#}", parse(&text).unwrap_err());
            assert!(e.contains(want), "{want}: {e}");
        }
        let host = base.replace(
            "s = 0.0\nlane = \"center\"\nspeed = 20.0\n",
            "trajectory = [[0.0, 10.0, 0.0, 20.0, 0.0]]\n",
        );
        let e = format!("{:#}", parse(&host).unwrap_err());
        assert!(e.contains("vehicles[0].trajectory: the host"), "{e}");
    }
}
