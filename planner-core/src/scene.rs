//! The scene: one states sample admitted as the validated input of a plan.
//!
//! [`validate`] checks a sample against the configuration (layout, count, time, every
//! vehicle's values, unique ids, the host present) and turns it into a [`Scene`]: the
//! vehicles inside the grid window, the host first, each propagated to the plan's start
//! time with zero jerk and with its style decoded into a [`Behaviour`] (C3). Every stage
//! above reads the scene, never the raw sample.

use crate::MAX_VEHICLES;
use crate::admission::RejectReason;
use crate::config::{PlannerConfig, UnknownDesiredSpeed};
use crate::dynamics::FrenetState;
use crate::dynamics::{Body, S, State, VS};
use crate::styles::Behaviour;
use crate::time::SimTime;
use crate::wire::{
    BODY_LENGTH_M, BODY_WIDTH_M, LAYOUT_VERSION, StyleCode, VehicleStates, WireVehicle,
};

/// Which entry of a vehicle record was bad.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VehicleEntry {
    /// `state[i]` (0 s, 1 d, 2 s', 3 d', 4 s'', 5 d'').
    State(u8),
    /// `aggressiveness`.
    Aggressiveness,
    /// `reaction_time`.
    ReactionTime,
    /// `social_awareness`.
    SocialAwareness,
    /// `desired_speed`.
    DesiredSpeed,
    /// `length`.
    Length,
    /// `width`.
    Width,
}

impl VehicleEntry {
    /// The entry's name in the wire record.
    pub const fn name(self) -> &'static str {
        match self {
            Self::State(0) => "state[0] (s)",
            Self::State(1) => "state[1] (d)",
            Self::State(2) => "state[2] (speed s')",
            Self::State(3) => "state[3] (lateral speed d')",
            Self::State(4) => "state[4] (acceleration s'')",
            Self::State(_) => "state[5] (lateral acceleration d'')",
            Self::Aggressiveness => "aggressiveness",
            Self::ReactionTime => "reaction_time",
            Self::SocialAwareness => "social_awareness",
            Self::DesiredSpeed => "desired_speed",
            Self::Length => "length",
            Self::Width => "width",
        }
    }
}

/// Why an input sample was rejected. Every variant names what and which vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InputError {
    /// The sample's layout version is not [`LAYOUT_VERSION`].
    LayoutVersion {
        /// Version found.
        found: u32,
    },
    /// `count` exceeds the capacity [`MAX_VEHICLES`].
    TooManyVehicles {
        /// Count found.
        count: u32,
    },
    /// No vehicle has the sample's `host_id`.
    HostMissing {
        /// The host id the sample names.
        host_id: u32,
    },
    /// A NaN or infinite value.
    NonFinite {
        /// Vehicle id.
        id: u32,
        /// Which value.
        field: VehicleEntry,
    },
    /// A value beyond its physical bound ([`crate::config::ValidationConfig`]): a
    /// position, speed or acceleration no vehicle on this road can have, a continuous
    /// style parameter outside [0, 1], a desired speed outside [0, v_max], a body length
    /// or width other than 0 outside [`crate::wire::BODY_LENGTH_M`] or
    /// [`crate::wire::BODY_WIDTH_M`].
    OutOfRange {
        /// Vehicle id.
        id: u32,
        /// Which value.
        field: VehicleEntry,
        /// The value found.
        value: f32,
    },
    /// Two vehicles share an id.
    DuplicateId {
        /// The id.
        id: u32,
    },
    /// An unknown style code.
    UnknownStyle {
        /// Vehicle id.
        id: u32,
        /// The code found.
        code: u32,
    },
    /// The configuration passed with the call is invalid.
    Config {
        /// Dotted key.
        key: &'static str,
        /// What is wrong.
        problem: &'static str,
    },
    /// `now` lies before the sample's own time.
    NowBeforeSample {
        /// `now`, ns.
        now_ns: i64,
        /// The sample's time, ns.
        sample_ns: i64,
    },
}

impl InputError {
    /// The reason code of the rejection.
    pub fn reject_reason(&self) -> RejectReason {
        match self {
            Self::LayoutVersion { .. } => RejectReason::LayoutVersion,
            Self::TooManyVehicles { .. } => RejectReason::TooManyVehicles,
            Self::HostMissing { .. } => RejectReason::HostMissing,
            Self::NonFinite { .. } => RejectReason::NonFinite,
            Self::OutOfRange { .. } => RejectReason::OutOfRange,
            Self::DuplicateId { .. } => RejectReason::DuplicateId,
            Self::UnknownStyle { .. } => RejectReason::UnknownStyle,
            Self::NowBeforeSample { .. } => RejectReason::NowBeforeSample,
            Self::Config { .. } => RejectReason::Config,
        }
    }

    /// The vehicle the error names, if any.
    pub fn vehicle(&self) -> Option<u32> {
        match *self {
            Self::NonFinite { id, .. }
            | Self::OutOfRange { id, .. }
            | Self::DuplicateId { id }
            | Self::UnknownStyle { id, .. } => Some(id),
            Self::HostMissing { host_id } => Some(host_id),
            _ => None,
        }
    }

    /// snake_case reason, as counted by the host's `rejected_by_reason`.
    pub fn reason(&self) -> &'static str {
        self.reject_reason().name()
    }
}

impl core::fmt::Display for InputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::LayoutVersion { found } => {
                write!(f, "layout version {found}, expected {LAYOUT_VERSION}")
            }
            Self::TooManyVehicles { count } => {
                write!(f, "{count} vehicles, capacity {MAX_VEHICLES}")
            }
            Self::HostMissing { host_id } => write!(f, "no vehicle has the host id {host_id}"),
            Self::NonFinite { id, field } => {
                write!(f, "vehicle {id}: {} is not finite", field.name())
            }
            Self::OutOfRange { id, field, value } => write!(
                f,
                "vehicle {id}: {} = {value} is beyond its physical bound",
                field.name()
            ),
            Self::DuplicateId { id } => write!(f, "vehicle id {id} appears twice"),
            Self::UnknownStyle { id, code } => write!(f, "vehicle {id}: unknown style code {code}"),
            Self::Config { key, problem } => write!(f, "configuration: {key}: {problem}"),
            Self::NowBeforeSample { now_ns, sample_ns } => {
                write!(
                    f,
                    "now {now_ns} ns is before the sample time {sample_ns} ns"
                )
            }
        }
    }
}

/// One vehicle after validation: clamped state, decoded style, behaviour (C3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Agent {
    /// Vehicle id.
    pub id: u32,
    /// State at the plan's start time.
    pub state: State,
    /// Decoded style and its C3 behaviour.
    pub behaviour: Behaviour,
    /// Continuous aggressiveness in [0, 1] as received (C3).
    pub aggressiveness: f32,
    /// Continuous social awareness in [0, 1] as received (C3).
    pub social_awareness: f32,
    /// Its body: as received, or the configuration's car where the sample gives 0 (C24).
    pub body: Body,
}

/// The validated input of one plan.
#[derive(Debug)]
pub struct Scene {
    /// Agents inside the grid window; the host is `agents[0]`.
    pub agents: heapless::Vec<Agent, MAX_VEHICLES>,
    /// Vehicles left out because they lie outside the grid window.
    pub outside_window: u32,
    /// Vehicles other than the host left out because their whole body is beyond a road
    /// edge by more than the margin (they cannot meet a host on the road).
    pub off_road: u32,
    /// Start time of the plan.
    pub now: SimTime,
    /// Start of the grid window along s, m.
    pub window_s0: f32,
}

/// Validates the content of `states` against `config` (the stream rules, epoch, sequence
/// and time against the previous sample, are the [`crate::admission::Gate`]'s),
/// propagates every state to `now` with zero jerk and orders the host first.
pub fn validate(
    now: SimTime,
    states: &VehicleStates,
    config: &PlannerConfig,
) -> Result<Scene, InputError> {
    check_header(now.ns(), states)?;
    let vs = states.active();
    let mut host_index = None;
    for (i, v) in vs.iter().enumerate() {
        let host = v.id == states.host_id;
        check_vehicle(v, config)?;
        if vs[..i].iter().any(|w| w.id == v.id) {
            return Err(InputError::DuplicateId { id: v.id });
        }
        if host {
            host_index = Some(i);
        }
    }
    let host_index = host_index.ok_or(InputError::HostMissing {
        host_id: states.host_id,
    })?;
    Ok(build_scene(now, states, host_index, config))
}

/// The header: layout version, count, time against `now`.
fn check_header(now_ns: i64, states: &VehicleStates) -> Result<(), InputError> {
    let h = &states.header;
    if h.layout_version != LAYOUT_VERSION {
        return Err(InputError::LayoutVersion {
            found: h.layout_version,
        });
    }
    if states.count as usize > MAX_VEHICLES {
        return Err(InputError::TooManyVehicles {
            count: states.count,
        });
    }
    if now_ns < h.sim_time_ns {
        return Err(InputError::NowBeforeSample {
            now_ns,
            sample_ns: h.sim_time_ns,
        });
    }
    Ok(())
}

/// One vehicle's values: finite, each within its physical bound, continuous parameters in
/// [0, 1], desired speed in [0, v_max], body length and width 0 or within their ranges, a
/// known style.
fn check_vehicle(v: &WireVehicle, config: &PlannerConfig) -> Result<(), InputError> {
    for (k, x) in v.state.iter().enumerate() {
        if !x.is_finite() {
            return Err(InputError::NonFinite {
                id: v.id,
                field: VehicleEntry::State(k as u8),
            });
        }
    }
    let b = &config.validation;
    let x = FrenetState::of(v);
    let bounds = [
        (x.s.abs() <= b.max_abs_s_m, 0, x.s),
        (x.d.abs() <= b.max_abs_d_m, 1, x.d),
        (x.vs >= b.min_speed && x.vs <= b.max_speed, 2, x.vs),
        (x.vd.abs() <= b.max_lateral_speed, 3, x.vd),
        (x.acc_s.abs() <= b.max_acceleration, 4, x.acc_s),
        (x.acc_d.abs() <= b.max_acceleration, 5, x.acc_d),
    ];
    for (ok, k, value) in bounds {
        if !ok {
            return Err(InputError::OutOfRange {
                id: v.id,
                field: VehicleEntry::State(k),
                value,
            });
        }
    }
    let params = [
        (v.aggressiveness, VehicleEntry::Aggressiveness, 1.0),
        (v.reaction_time, VehicleEntry::ReactionTime, 1.0),
        (v.social_awareness, VehicleEntry::SocialAwareness, 1.0),
        (
            v.desired_speed,
            VehicleEntry::DesiredSpeed,
            config.dynamics.v_max,
        ),
    ];
    for (x, field, hi) in params {
        if !x.is_finite() {
            return Err(InputError::NonFinite { id: v.id, field });
        }
        if !(0.0..=hi).contains(&x) {
            return Err(InputError::OutOfRange {
                id: v.id,
                field,
                value: x,
            });
        }
    }
    let dims = [
        (v.length, VehicleEntry::Length, BODY_LENGTH_M),
        (v.width, VehicleEntry::Width, BODY_WIDTH_M),
    ];
    for (x, field, (lo, hi)) in dims {
        if !x.is_finite() {
            return Err(InputError::NonFinite { id: v.id, field });
        }
        if x != 0.0 && !(lo..=hi).contains(&x) {
            return Err(InputError::OutOfRange {
                id: v.id,
                field,
                value: x,
            });
        }
    }
    if StyleCode::from_code(v.style).is_none() {
        return Err(InputError::UnknownStyle {
            id: v.id,
            code: v.style,
        });
    }
    Ok(())
}

/// Whether a vehicle other than the host is off the road: its whole body beyond an edge by
/// more than the margin.
fn off_road(v: &WireVehicle, config: &PlannerConfig) -> bool {
    let beyond =
        FrenetState::of(v).d.abs() - 0.5 * body_of(v, config).width - config.road.half_width();
    beyond > config.validation.off_road_margin
}

/// A (validated) vehicle's body: as given, or the configuration's car where it gives 0
/// (C24).
pub fn body_of(v: &WireVehicle, config: &PlannerConfig) -> Body {
    let car = Body::of_config(&config.dynamics);
    Body {
        length: if v.length > 0.0 { v.length } else { car.length },
        width: if v.width > 0.0 { v.width } else { car.width },
    }
}

/// Lanes the road may have (`RoadConfig::lanes` is 1..=3).
const MAX_LANES: usize = 3;

/// The median speed of each lane over the sample's vehicles on the road (C23; the mean of
/// the two middle ones for an even count, 0 for an empty lane), m/s.
fn lane_medians(vs: &[WireVehicle], config: &PlannerConfig) -> [f32; MAX_LANES] {
    // One pass: each vehicle's speed into its lane's bucket.
    let mut speeds = [[0.0f32; MAX_VEHICLES]; MAX_LANES];
    let mut n = [0usize; MAX_LANES];
    for v in vs.iter().filter(|v| !off_road(v, config)) {
        let x = FrenetState::of(v);
        let lane = config.road.lane_of(x.d).min(MAX_LANES - 1);
        if let Some(slot) = speeds[lane].get_mut(n[lane]) {
            *slot = x.vs.max(0.0);
            n[lane] += 1;
        }
    }
    core::array::from_fn(|lane| {
        let lane_speeds = &mut speeds[lane][..n[lane]];
        lane_speeds.sort_unstable_by(f32::total_cmp);
        match lane_speeds.len() {
            0 => 0.0,
            k if k % 2 == 1 => lane_speeds[k / 2],
            k => 0.5 * (lane_speeds[k / 2 - 1] + lane_speeds[k / 2]),
        }
    })
}

/// The desired speed the planner takes for a vehicle (C23): the sample's when it gives
/// one (> 0); for the host, or with `unknown_desired_speed = "style"`, 0 (its style's,
/// resolved by [`Behaviour::of`]); otherwise the larger of its speed `v` and the median
/// speed of its lane, at least [`UNKNOWN_DESIRED_SPEED_MIN`].
fn desired_speed(
    v: &WireVehicle,
    speed: f32,
    host: bool,
    medians: &[f32; MAX_LANES],
    config: &PlannerConfig,
) -> f32 {
    let given = v.desired_speed;
    if (given > 0.0 && given.is_finite()) || host {
        return given;
    }
    match config.styles.unknown_desired_speed {
        UnknownDesiredSpeed::Style => 0.0,
        UnknownDesiredSpeed::Observed => {
            let lane = config.road.lane_of(FrenetState::of(v).d).min(MAX_LANES - 1);
            speed.max(medians[lane]).max(UNKNOWN_DESIRED_SPEED_MIN)
        }
    }
}

/// The smallest estimated desired speed (a standing vehicle in a standing lane), m/s: 0
/// would mean "the style's".
pub const UNKNOWN_DESIRED_SPEED_MIN: f32 = 0.1;

/// The agent of a validated vehicle at the plan's start time: speed clamped at 0, coasted from the
/// sample's time with zero jerk and kept within the physical bounds, style decoded (C3),
/// desired speed given or estimated ([`desired_speed`], C23).
fn agent(
    v: &WireVehicle,
    tau: f32,
    host: bool,
    medians: &[f32; MAX_LANES],
    config: &PlannerConfig,
) -> Agent {
    let mut x = v.state;
    x[VS] = x[VS].max(0.0); // small negatives from noise are clamped
    if tau > 0.0 {
        x = crate::dynamics::coast(&x, tau);
        // A long coast (`now` far after the sample: any `now` not before it is admitted)
        // leaves every bound, up to positions of 1e21 m whose costs overflow to infinity;
        // the stages above only ever see states a vehicle on this road can have.
        let b = &config.validation;
        let bounds = [
            (-b.max_abs_s_m, b.max_abs_s_m),
            (-b.max_abs_d_m, b.max_abs_d_m),
            (0.0, b.max_speed),
            (-b.max_lateral_speed, b.max_lateral_speed),
            (-b.max_acceleration, b.max_acceleration),
            (-b.max_acceleration, b.max_acceleration),
        ];
        for (x, (lo, hi)) in x.iter_mut().zip(bounds) {
            *x = x.clamp(lo, hi);
        }
    }
    let style = StyleCode::from_code(v.style).unwrap_or(StyleCode::Cooperative);
    Agent {
        id: v.id,
        aggressiveness: v.aggressiveness,
        social_awareness: v.social_awareness,
        body: body_of(v, config),
        state: x,
        behaviour: Behaviour::of(
            &config.styles,
            style,
            v.aggressiveness,
            v.reaction_time,
            v.social_awareness,
            desired_speed(v, x[VS], host, medians, config),
            config.horizon.dt,
        ),
    }
}

/// The scene of a validated sample: the host first, then the vehicles inside the grid
/// window around it (the others counted).
fn build_scene(
    now: SimTime,
    states: &VehicleStates,
    host_index: usize,
    config: &PlannerConfig,
) -> Scene {
    let vs = states.active();
    let tau = now.secs_since(states.header.sim_time()) as f32;
    let medians = lane_medians(vs, config);
    let host = agent(&vs[host_index], tau, true, &medians, config);
    let s0 = host.state[S] - config.grid.behind_m;
    let s1 = host.state[S] + config.grid.ahead_m;
    let mut scene = Scene {
        agents: heapless::Vec::new(),
        outside_window: 0,
        off_road: 0,
        now,
        window_s0: s0,
    };
    let _ = scene.agents.push(host);
    for (i, v) in vs.iter().enumerate() {
        if i == host_index {
            continue;
        }
        if off_road(v, config) {
            scene.off_road += 1;
            continue;
        }
        let a = agent(v, tau, false, &medians, config);
        if a.state[S] < s0 || a.state[S] > s1 {
            scene.outside_window += 1;
        } else {
            let _ = scene.agents.push(a);
        }
    }
    scene
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::D;
    use crate::paper;

    #[test]
    fn an_unknown_desired_speed_is_estimated_from_the_vehicle_and_its_lane() {
        // C23: every desired speed 0 on the wire. The centre lane holds the host (22 m/s)
        // and the slow leader (15): median 18.5; right 25 alone, left 30 alone.
        let mut s = paper::lane_change();
        for v in &mut s.vehicles[..4] {
            v.desired_speed = 0.0;
        }
        let now = s.header.sim_time();
        let desired = |s: &VehicleStates, c: &PlannerConfig| -> [f32; 4] {
            let scene = validate(now, s, c).unwrap();
            core::array::from_fn(|i| scene.agents[i].behaviour.desired_speed)
        };
        let mut c = PlannerConfig::default();
        let t = c.styles;
        // The host keeps its style's; the leader is held up: its lane's flow.
        assert_eq!(
            desired(&s, &c),
            [t.cooperative.desired_speed, 18.5, 25.0, 30.0]
        );
        c.styles.unknown_desired_speed = UnknownDesiredSpeed::Style;
        assert_eq!(
            desired(&s, &c),
            [
                t.cooperative.desired_speed,
                t.conservative.desired_speed,
                t.aggressive.desired_speed,
                t.aggressive.desired_speed,
            ]
        );
        // A given desired speed is taken as given in both forms.
        s.vehicles[1].desired_speed = 12.0;
        assert_eq!(desired(&s, &c)[1], 12.0);
        c.styles.unknown_desired_speed = UnknownDesiredSpeed::Observed;
        assert_eq!(desired(&s, &c)[1], 12.0);
        // A standing vehicle in a standing lane: the floor, not 0 ("the style's").
        s.vehicles[1].desired_speed = 0.0;
        s.vehicles[1].state[VS] = 0.0;
        s.vehicles[0].state[VS] = 0.0;
        assert_eq!(desired(&s, &c)[1], UNKNOWN_DESIRED_SPEED_MIN);
    }

    #[test]
    fn the_host_comes_first_and_states_are_propagated_to_now() {
        let c = PlannerConfig::default();
        let mut s = paper::lane_change();
        // Host last in the sample: it is still agents[0].
        s.vehicles.swap(0, 3);
        s.header.sim_time_ns = 1_000_000_000;
        let scene = validate(SimTime(1_500_000_000), &s, &c).unwrap();
        assert_eq!(scene.agents[0].id, paper::HOST_ID);
        assert_eq!(scene.agents.len(), 4);
        // 0.5 s at 22 m/s with zero acceleration.
        assert!((scene.agents[0].state[S] - 211.0).abs() < 1e-3);
        assert_eq!(scene.now, SimTime(1_500_000_000));
    }

    #[test]
    fn a_long_coast_keeps_every_state_within_its_physical_bound() {
        // Found by the fuzz harness: `now` an era after the sample coasted the host to
        // s = d = 6.4e20 m at 1.4e11 m/s, and IUPF's and IBR's costs overflowed.
        let c = PlannerConfig::default();
        let b = &c.validation;
        let mut s = paper::lane_change();
        for v in &mut s.vehicles[..4] {
            v.state = [v.state[S], v.state[D], 100.0, 15.0, 15.0, -15.0];
        }
        for now in [i64::MAX, 3_600_000_000_000, 10_000_000_000] {
            let scene = validate(SimTime(now), &s, &c).unwrap();
            for a in &scene.agents {
                let x = a.state;
                assert!(
                    x[S].abs() <= b.max_abs_s_m && x[D].abs() <= b.max_abs_d_m,
                    "{x:?}"
                );
                assert!((0.0..=b.max_speed).contains(&x[2]), "{x:?}");
                assert!(x[3].abs() <= b.max_lateral_speed, "{x:?}");
                assert!(x[4].abs() <= b.max_acceleration && x[5].abs() <= b.max_acceleration);
            }
        }
    }

    #[test]
    fn vehicles_outside_the_window_are_counted_not_planned() {
        let c = PlannerConfig::default();
        let mut s = paper::lane_change();
        s.vehicles[1].state[S] = 200.0 + c.grid.ahead_m + 10.0;
        let scene = validate(SimTime(0), &s, &c).unwrap();
        assert_eq!(scene.outside_window, 1);
        assert_eq!(scene.agents.len(), 3);
    }

    #[test]
    fn an_off_road_host_is_planned_an_off_road_vehicle_left_out() {
        let c = PlannerConfig::default();
        let mut s = paper::lane_change();
        s.vehicles[0].state[D] = 9.5;
        let scene = validate(SimTime(0), &s, &c).unwrap();
        assert_eq!(scene.agents[0].id, paper::HOST_ID);
        // Another vehicle whose body is on the shoulder beyond the margin is left out;
        // one that still reaches the road is kept.
        let mut s = paper::lane_change();
        s.vehicles[1].state[D] = 5.625 + 0.9 + 0.6;
        let scene = validate(SimTime(0), &s, &c).unwrap();
        assert_eq!((scene.off_road, scene.agents.len()), (1, 3));
        s.vehicles[1].state[D] = 6.3;
        assert_eq!(validate(SimTime(0), &s, &c).unwrap().off_road, 0);
        // Beyond any road: physically impossible for this road.
        s.vehicles[1].state[D] = 80.0;
        assert!(matches!(
            validate(SimTime(0), &s, &c),
            Err(InputError::OutOfRange { id: 1, .. })
        ));
    }

    #[test]
    fn every_value_has_a_physical_bound() {
        let c = PlannerConfig::default();
        for (k, bad) in [
            (0usize, 1e30f32),
            (2, 3.4e38),
            (2, -5.0),
            (3, -40.0),
            (4, 1e9),
            (5, -1e30),
        ] {
            let mut s = paper::lane_change();
            s.vehicles[2].state[k] = bad;
            match validate(SimTime(0), &s, &c) {
                Err(InputError::OutOfRange {
                    id: 2,
                    field,
                    value,
                }) => {
                    assert_eq!(field, VehicleEntry::State(k as u8));
                    assert_eq!(value, bad);
                }
                other => panic!("state[{k}] = {bad}: {other:?}"),
            }
        }
        let mut s = paper::lane_change();
        s.vehicles[2].desired_speed = 1e9;
        assert!(matches!(
            validate(SimTime(0), &s, &c),
            Err(InputError::OutOfRange {
                field: VehicleEntry::DesiredSpeed,
                ..
            })
        ));
    }

    #[test]
    fn a_body_is_taken_as_given_the_configuration_s_car_where_0_and_bounded() {
        // C24.
        let mut c = PlannerConfig::default();
        c.dynamics.car_length = 5.0;
        c.dynamics.car_width = 2.0;
        let mut s = paper::lane_change();
        s.vehicles[1].length = 16.5;
        s.vehicles[1].width = 2.55;
        s.vehicles[2].length = 0.0;
        s.vehicles[2].width = 0.0;
        s.vehicles[3].length = 0.0;
        s.vehicles[3].width = 2.2;
        let scene = validate(SimTime(0), &s, &c).unwrap();
        let body = |id: u32| scene.agents.iter().find(|a| a.id == id).unwrap().body;
        assert_eq!(
            body(1),
            Body {
                length: 16.5,
                width: 2.55
            }
        );
        assert_eq!(
            body(2),
            Body {
                length: 5.0,
                width: 2.0
            }
        );
        assert_eq!(
            body(3),
            Body {
                length: 5.0,
                width: 2.2
            }
        );
        // The paper's samples give the paper's cars.
        assert_eq!(
            body(0),
            Body {
                length: 4.8,
                width: 1.8
            }
        );
        for (field, bad) in [
            (VehicleEntry::Length, 30.5f32),
            (VehicleEntry::Length, 0.9),
            (VehicleEntry::Length, -4.8),
            (VehicleEntry::Width, 3.6),
            (VehicleEntry::Width, 0.4),
        ] {
            let mut s = paper::lane_change();
            match field {
                VehicleEntry::Length => s.vehicles[2].length = bad,
                _ => s.vehicles[2].width = bad,
            }
            let e = validate(SimTime(0), &s, &c).unwrap_err();
            assert_eq!(
                e,
                InputError::OutOfRange {
                    id: 2,
                    field,
                    value: bad
                }
            );
            let mut text = heapless::String::<160>::new();
            core::fmt::Write::write_fmt(&mut text, format_args!("{e}")).unwrap();
            assert!(text.contains(field.name()), "{e}");
        }
        let mut s = paper::lane_change();
        s.vehicles[2].width = f32::NAN;
        assert_eq!(
            validate(SimTime(0), &s, &c).unwrap_err(),
            InputError::NonFinite {
                id: 2,
                field: VehicleEntry::Width
            }
        );
    }
}
