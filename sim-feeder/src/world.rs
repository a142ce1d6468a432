//! The simulated world: vehicles, their drivers, the host's execution of its trajectory,
//! process and sensor noise.
//!
//! Every vehicle follows the paper's jerk-driven dynamics (eq. 1-5, [`dynamics::step`])
//! plus process noise `w = sigma_w * noise_gain(dt) * xi` per axis (`xi ~ N(0, 1)`, which
//! samples the paper's Q exactly, C2). Surrounding vehicles are driven by IDM + MOBIL per
//! style ([`planner_core::traffic`]) with their reaction delay, and react to the host like
//! to any other car; with `--traffic iupf` they plan with the core instead. The host
//! executes the jerk inputs of the newest valid trajectory ([`Executor`]).

use std::collections::VecDeque;

use planner_core::config::PlannerConfig;
use planner_core::config::TrafficTable;
use planner_core::dynamics::{self, AS, Body, D, InputBounds, S, State, VD, VS};
use planner_core::styles::Behaviour;
use planner_core::traffic::{self, Driver, Lanes, TrafficAgent};
use planner_core::wire::{FLAG_LOCKSTEP, LAYOUT_VERSION, Trajectory, VehicleStates, WireVehicle};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::scenario::{Action, Scenario, VehicleInit};

/// MOBIL is consulted this often per vehicle (staggered over the vehicles), s.
pub const DECISION_INTERVAL_S: f32 = 1.0;
/// No new lane change this long after one completed, s.
pub const LANE_CHANGE_COOLDOWN_S: f32 = 3.0;
/// A lane change is complete within this distance of the target lane's centre, m ...
pub const LANE_CHANGE_DONE_M: f32 = 0.1;
/// ... and below this lateral speed, m/s.
pub const LANE_CHANGE_DONE_MPS: f32 = 0.1;
/// A MOBIL lane change that turns unsafe is given up only while the car's centre is
/// within this distance of the lane it leaves, m (later it is committed).
pub const ABORT_WINDOW_M: f32 = 1.0;
/// A given-up change returns with this multiple of the lateral jerk bound.
pub const ABORT_JERK_FACTOR: f32 = 2.0;

/// Who drives a vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    /// The planner under test (the host).
    Host,
    /// IDM + MOBIL.
    Idm,
    /// The IUPF core, planning for this vehicle (`--traffic iupf`).
    Iupf,
    /// Its recorded trajectory ([`crate::scenario::Replay`]): non-reactive.
    Replay,
}

/// A lane change in progress.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneChange {
    /// Lane left.
    pub from: usize,
    /// Lane entered.
    pub to: usize,
    /// Lateral jerk bound, m/s^3.
    pub lateral_jerk: f32,
    /// Scripted (a cut-in) rather than MOBIL's.
    pub forced: bool,
    /// A change given up, returning to `to` (the lane it had left).
    pub aborted: bool,
    /// Step it started.
    pub start_step: usize,
}

/// A scripted brake in progress.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Braking {
    decel: f32,
    jerk: f32,
    until_step: Option<usize>,
}

/// The state of an IDM + MOBIL driver.
#[derive(Clone, Debug)]
pub struct DriverState {
    /// Its parameters.
    pub driver: Driver,
    /// Desired accelerations of the last `reaction_steps` steps (the reaction delay).
    delay_line: VecDeque<f32>,
    /// Lane change in progress.
    pub lane_change: Option<LaneChange>,
    /// Lane it keeps when not changing.
    pub lane: usize,
    /// Step before which MOBIL is not consulted.
    next_decision: usize,
    braking: Option<Braking>,
    script: Vec<(usize, Action)>,
    script_next: usize,
    allow_lane_changes: bool,
}

/// One vehicle.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// What the scenario says.
    pub init: VehicleInit,
    /// Who drives it.
    pub control: Control,
    /// Its C3 behaviour (desired speed resolved, reaction steps).
    pub behaviour: Behaviour,
    /// True state.
    pub state: State,
    /// The desired speed in force (scripts may change it), m/s.
    pub desired_speed: f32,
    /// IDM + MOBIL state (for every vehicle: the host's is used only as others' model of it).
    pub driver: DriverState,
    /// Its body: the scenario's, or the planner configuration's car (C24).
    pub body: Body,
}

/// Something the world reports for the event log.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldEvent {
    /// Step.
    pub step: usize,
    /// Vehicle id.
    pub id: u32,
    /// What.
    pub kind: &'static str,
    /// Detail.
    pub detail: String,
}

/// The world.
#[derive(Debug)]
pub struct World {
    /// Vehicles, in scenario order (host included).
    pub vehicles: Vec<Vehicle>,
    /// Index of the host.
    pub host: usize,
    /// Lanes and car geometry.
    pub lanes: Lanes,
    /// Traffic parameters.
    pub traffic: TrafficTable,
    /// Input bounds of the paper.
    pub bounds: InputBounds,
    dt: f32,
    dt_ns: i64,
    sigma_w: f32,
    sensor_sigma: [f32; 6],
    hide_desired_speeds: bool,
    hide_bodies: bool,
    process: ChaCha8Rng,
    sensor: ChaCha8Rng,
    events: Vec<WorldEvent>,
    /// Steps advanced so far (the replayed vehicles' clock).
    steps_done: usize,
}

impl World {
    /// A world at step 0 for `scenario` with these vehicles.
    pub fn new(
        scenario: &Scenario,
        vehicles: &[VehicleInit],
        config: &PlannerConfig,
        iupf_traffic: bool,
        seed: u64,
    ) -> Self {
        let lanes = Lanes::new(scenario.road);
        let car = Body::of_config(&config.dynamics);
        let dt = scenario.dt;
        let vs: Vec<Vehicle> = vehicles
            .iter()
            .map(|v| {
                let behaviour = Behaviour::of(
                    &config.styles,
                    v.style,
                    v.aggressiveness,
                    v.reaction_time,
                    v.social_awareness,
                    v.desired_speed,
                    dt,
                );
                let driver = Driver::of(
                    &scenario.traffic,
                    &behaviour,
                    v.aggressiveness,
                    v.social_awareness,
                );
                let control = if v.host {
                    Control::Host
                } else if v.replay.is_some() {
                    Control::Replay
                } else if iupf_traffic {
                    Control::Iupf
                } else {
                    Control::Idm
                };
                Vehicle {
                    body: v.body_or(car),
                    init: v.clone(),
                    control,
                    behaviour,
                    state: v.state,
                    desired_speed: behaviour.desired_speed,
                    driver: DriverState {
                        driver,
                        delay_line: VecDeque::new(),
                        lane_change: None,
                        lane: lanes.lane_of(v.state[D]),
                        next_decision: 0,
                        braking: None,
                        script: v.script.clone(),
                        script_next: 0,
                        allow_lane_changes: v.lane_changes,
                    },
                }
            })
            .collect();
        let host = vs
            .iter()
            .position(|v| v.control == Control::Host)
            .unwrap_or(0);
        Self {
            vehicles: vs,
            host,
            lanes,
            traffic: scenario.traffic,
            bounds: InputBounds::from_config(&config.dynamics),
            dt,
            dt_ns: scenario.dt_ns,
            sigma_w: scenario.sigma_w,
            sensor_sigma: scenario.sensor_sigma,
            hide_desired_speeds: scenario.hide_desired_speeds,
            hide_bodies: scenario.hide_bodies,
            process: crate::seeds::rng(seed, crate::seeds::Stream::Process),
            sensor: crate::seeds::rng(seed, crate::seeds::Stream::Sensor),
            events: Vec::new(),
            steps_done: 0,
        }
    }

    /// Simulation time of step `k`, ns.
    pub fn time_ns(&self, k: usize) -> i64 {
        k as i64 * self.dt_ns
    }

    /// What happened since the previous call.
    pub fn take_events(&mut self) -> Vec<WorldEvent> {
        std::mem::take(&mut self.events)
    }

    /// The states sample the sensors publish at step `k`: every vehicle's state plus sensor
    /// noise, stamped with the simulation time (epoch and sequence are the publisher's,
    /// monotonic stamps the transport's).
    pub fn measure(&mut self, k: usize) -> Box<VehicleStates> {
        let mut s = Box::new(VehicleStates::ZERO);
        s.header.layout_version = LAYOUT_VERSION;
        s.header.sim_time_ns = self.time_ns(k);
        s.header.epoch = 1;
        s.header.sequence = k as u64;
        s.header.flags = FLAG_LOCKSTEP;
        s.host_id = self.vehicles[self.host].init.id;
        let noisy = self.sensor_sigma.iter().any(|x| *x > 0.0);
        for (i, v) in self.vehicles.iter().enumerate() {
            let mut x = v.state;
            if noisy {
                for (i, sigma) in self.sensor_sigma.iter().enumerate() {
                    let xi: f64 = self.sensor.sample(StandardNormal);
                    x[i] += sigma * xi as f32;
                }
            }
            let w = WireVehicle {
                id: v.init.id,
                style: v.init.style.code(),
                aggressiveness: v.init.aggressiveness,
                reaction_time: v.init.reaction_time,
                social_awareness: v.init.social_awareness,
                desired_speed: if self.hide_desired_speeds && i != self.host {
                    0.0
                } else {
                    v.desired_speed
                },
                state: x,
                length: if self.hide_bodies && i != self.host {
                    0.0
                } else {
                    v.body.length
                },
                width: if self.hide_bodies && i != self.host {
                    0.0
                } else {
                    v.body.width
                },
            };
            // Scenarios hold at most MAX_VEHICLES vehicles (checked when loading).
            let _ = s.push(w);
        }
        s
    }

    /// The traffic models' view of every vehicle now.
    pub fn agents(&self) -> Vec<TrafficAgent> {
        self.vehicles
            .iter()
            .map(|v| {
                let mut driver = v.driver.driver;
                driver.idm.desired_speed = v.desired_speed;
                // IDM vehicles indicate their changes; for planned vehicles (the host,
                // IUPF traffic) the others see only the lateral motion.
                let signal = match v.control {
                    Control::Idm => v.driver.lane_change.map(|c| c.to),
                    Control::Host | Control::Iupf | Control::Replay => {
                        traffic::lateral_intent(&v.state, &self.lanes)
                    }
                };
                TrafficAgent {
                    id: v.init.id,
                    state: v.state,
                    driver,
                    signal,
                    body: v.body,
                }
            })
            .collect()
    }

    fn event(&mut self, step: usize, id: u32, kind: &'static str, detail: String) {
        self.events.push(WorldEvent {
            step,
            id,
            kind,
            detail,
        });
    }

    /// The inputs of the IDM + MOBIL vehicles at step `k` (entries of other vehicles are
    /// left as they are): scripts, MOBIL decisions, car-following with the reaction delay,
    /// lane keeping or changing.
    pub fn traffic_inputs(&mut self, k: usize, inputs: &mut [[f32; 2]]) {
        let agents = self.agents();
        let decision_every = ((DECISION_INTERVAL_S / self.dt).round() as usize).max(1);
        let cooldown = ((LANE_CHANGE_COOLDOWN_S / self.dt).round() as usize).max(1);
        let n = self.vehicles.len();
        for i in 0..n {
            if self.vehicles[i].control != Control::Idm {
                continue;
            }
            let id = self.vehicles[i].init.id;
            // Scripted actions due now.
            loop {
                let ds = &mut self.vehicles[i].driver;
                let Some(&(at, action)) = ds.script.get(ds.script_next) else {
                    break;
                };
                if at > k {
                    break;
                }
                ds.script_next += 1;
                match action {
                    Action::Brake {
                        decel,
                        jerk,
                        until_step,
                    } => {
                        ds.braking = Some(Braking {
                            decel,
                            jerk,
                            until_step,
                        });
                    }
                    Action::ChangeLane { lane, lateral_jerk } => {
                        let from = self.lanes.lane_of(self.vehicles[i].state[D]);
                        self.vehicles[i].driver.lane_change = Some(LaneChange {
                            from,
                            to: lane,
                            lateral_jerk,
                            forced: true,
                            aborted: false,
                            start_step: k,
                        });
                    }
                    Action::DesiredSpeed { speed } => self.vehicles[i].desired_speed = speed,
                }
                self.event(k, id, "script", format!("{action:?}"));
            }
            let x = self.vehicles[i].state;
            // MOBIL, staggered, not while changing, braking or cooling down.
            let ds = &self.vehicles[i].driver;
            let may_decide = ds.allow_lane_changes
                && ds.lane_change.is_none()
                && ds.braking.is_none()
                && k >= ds.next_decision
                && (k + i).is_multiple_of(decision_every);
            if may_decide && let Some(m) = traffic::choose_lane(&agents, i, &self.lanes) {
                let jerk = self.bounds.jerk_d;
                self.vehicles[i].driver.lane_change = Some(LaneChange {
                    from: m.from_lane,
                    to: m.to_lane,
                    lateral_jerk: jerk,
                    forced: false,
                    aborted: false,
                    start_step: k,
                });
                let detail = format!(
                    "{} -> {} (incentive {:.3} > {:.3}, new follower {:.2} m/s^2)",
                    m.from_lane, m.to_lane, m.incentive, m.required, m.new_follower_accel
                );
                self.event(k, id, "lane_change_start", detail);
            }
            // A change of MOBIL's that has become unsafe before the car crossed into the
            // new lane is given up (the new follower would have to brake too hard).
            if let Some(c) = self.vehicles[i]
                .driver
                .lane_change
                .filter(|c| !c.forced && !c.aborted)
                && (x[D] - self.lanes.road.lane_center(c.from)).abs() < ABORT_WINDOW_M
                && let Some(m) = traffic::mobil(&agents, i, c.to, &self.lanes).filter(|m| !m.safe)
            {
                let back = LaneChange {
                    from: c.to,
                    to: c.from,
                    lateral_jerk: c.lateral_jerk * ABORT_JERK_FACTOR,
                    forced: false,
                    aborted: true,
                    start_step: k,
                };
                self.vehicles[i].driver.lane_change = Some(back);
                let detail = format!(
                    "{} -> {} given up (new follower {:.2} m/s^2, own {:.2} m/s^2)",
                    c.from, c.to, m.new_follower_accel, m.own_accel_after
                );
                self.event(k, id, "lane_change_abort", detail);
            }
            // Lateral: hold the lane or change.
            let ds = &mut self.vehicles[i].driver;
            let (target_lane, lat_bound) = match ds.lane_change {
                Some(c) => (c.to, c.lateral_jerk),
                None => (ds.lane, self.bounds.jerk_d),
            };
            let target_d = self.lanes.road.lane_center(target_lane);
            let jd = traffic::lateral_jerk(&x, target_d, &self.traffic.lateral, lat_bound);
            if let Some(c) = ds.lane_change
                && (x[D] - target_d).abs() < LANE_CHANGE_DONE_M
                && x[VD].abs() < LANE_CHANGE_DONE_MPS
            {
                ds.lane_change = None;
                ds.lane = c.to;
                ds.next_decision = k + cooldown;
                let detail = format!(
                    "{} -> {} in {:.1} s",
                    c.from,
                    c.to,
                    (k - c.start_step) as f32 * self.dt
                );
                self.event(k, id, "lane_change_end", detail);
            }
            // Longitudinal: IDM (delayed) or the scripted brake.
            let ds = &mut self.vehicles[i].driver;
            let a_idm = traffic::following_acceleration(
                &agents,
                i,
                ds.lane_change.map(|c| c.to),
                &self.lanes,
            );
            let delay = ds.driver.reaction_steps;
            if ds.delay_line.is_empty() {
                ds.delay_line.extend(std::iter::repeat_n(a_idm, delay));
            }
            ds.delay_line.push_back(a_idm);
            let a_target = ds.delay_line.pop_front().unwrap_or(a_idm);
            let tau = self.traffic.accel_time_constant_s.max(self.dt);
            // Braking harder than comfortable, a driver may use the emergency jerk (only
            // to brake harder: the jerk toward a higher acceleration keeps the bound).
            let idm_jerk = |a: f32| {
                let j = traffic::longitudinal_jerk(&x, a, tau, self.traffic.emergency_jerk);
                if a < -ds.driver.idm.comfort_decel && j < 0.0 {
                    j
                } else {
                    j.clamp(-self.bounds.jerk_s, self.bounds.jerk_s)
                }
            };
            if ds
                .braking
                .is_some_and(|b| b.until_step.is_some_and(|u| k >= u))
            {
                ds.braking = None;
            }
            let js = match ds.braking {
                Some(b) => traffic::longitudinal_jerk(&x, -b.decel, tau, b.jerk),
                None => idm_jerk(a_target),
            };
            inputs[i] = [js, jd];
        }
    }

    /// Advances every vehicle one step with `inputs` and process noise (a replayed vehicle
    /// to its recorded state at the new step's time, without either). A vehicle does not
    /// roll backwards: a speed below zero after the step is set to zero (with no
    /// deceleration left).
    pub fn advance(&mut self, inputs: &[[f32; 2]]) {
        let g = dynamics::noise_gain(self.dt);
        self.steps_done += 1;
        let t = self.steps_done as f64 * self.dt_ns as f64 * 1e-9;
        for (v, u) in self.vehicles.iter_mut().zip(inputs) {
            if let Some(r) = &v.init.replay {
                // Replayed: where its recording puts it, no noise (and no draw, so the
                // other vehicles' noise does not depend on which ones are replayed).
                v.state = r.state_at(t);
                continue;
            }
            let mut x = dynamics::step(&v.state, u, self.dt);
            if self.sigma_w > 0.0 {
                for axis in 0..2 {
                    let xi: f64 = self.process.sample(StandardNormal);
                    let w = self.sigma_w * xi as f32;
                    x[axis] += w * g[0];
                    x[axis + 2] += w * g[1];
                    x[axis + 4] += w * g[2];
                }
            }
            if x[VS] < 0.0 {
                x[VS] = 0.0;
                x[AS] = x[AS].max(0.0);
            }
            v.state = x;
        }
    }

    /// The host's state.
    pub fn host_state(&self) -> State {
        self.vehicles[self.host].state
    }

    /// s of the host.
    pub fn host_s(&self) -> f32 {
        self.vehicles[self.host].state[S]
    }
}

/// What the executor did in a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Execution {
    /// Followed step `index` of the current trajectory.
    Following {
        /// Control index.
        index: usize,
    },
    /// No valid trajectory: stopping in lane.
    Stopping,
}

/// Executes received trajectories for one vehicle (the host, or an IUPF traffic vehicle).
///
/// It applies the jerk input of the current trajectory for the current time; when there
/// is none that is valid (never received, past `valid_until`, or past its last step) it
/// brakes to a comfortable stop in the lane it can come to rest in
/// ([`planner_core::fallback::stop_control`]).
#[derive(Debug)]
pub struct Executor {
    trajectory: Box<Trajectory>,
    have: bool,
    stopping: bool,
}

impl Default for Executor {
    fn default() -> Self {
        Self::new()
    }
}

impl Executor {
    /// No trajectory yet.
    pub fn new() -> Self {
        Self {
            trajectory: Box::new(Trajectory::ZERO),
            have: false,
            stopping: false,
        }
    }

    /// Takes a newly received trajectory.
    pub fn accept(&mut self, t: &Trajectory) {
        *self.trajectory = *t;
        self.have = true;
    }

    /// Whether the executor is stopping for lack of a valid trajectory.
    pub fn stopping(&self) -> bool {
        self.stopping
    }

    /// The input at time `now_ns` for state `x`, and whether the executor just started
    /// (`Some(true)`) or stopped (`Some(false)`) stopping in lane.
    pub fn control(
        &mut self,
        x: &State,
        now_ns: i64,
        dt: f32,
        world: &World,
    ) -> ([f32; 2], Execution, Option<bool>) {
        let t = &self.trajectory;
        let mut step = None;
        if self.have && now_ns <= t.valid_until_sim_ns && t.dt > 0.0 {
            // f32 steps to the microsecond: 0.1f32 is 100 ms, not 100.000001 ms.
            let dt_ns = (f64::from(t.dt) * 1e6).round() as i64 * 1000;
            let rel = now_ns - t.header.sim_time_ns;
            if rel >= 0 && dt_ns > 0 {
                let j = ((rel + dt_ns / 2) / dt_ns) as usize;
                if j < (t.steps as usize).min(planner_core::HORIZON) {
                    step = Some(j);
                }
            }
        }
        let (u, e) = match step {
            Some(j) => (
                world.bounds.project(t.controls[j]),
                Execution::Following { index: j },
            ),
            None => (
                planner_core::fallback::stop_control(x, &world.lanes.road, &world.bounds, dt),
                Execution::Stopping,
            ),
        };
        let now_stopping = e == Execution::Stopping;
        let change = (now_stopping != self.stopping).then_some(now_stopping);
        self.stopping = now_stopping;
        (u, e, change)
    }
}
