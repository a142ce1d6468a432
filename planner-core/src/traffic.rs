//! Traffic models: IDM car-following and MOBIL lane changes, per driving style.
//!
//! Implemented once, here, for the simulator's surrounding traffic (`sim-feeder`) and for
//! the rule-based baseline planner ([`crate::wire::PlannerKind::IdmMobil`]). Everything is
//! a pure function of a slice of [`TrafficAgent`]s: no allocation, no clock, no panics,
//! bounded work (every search is one pass over the slice).
//!
//! The dynamics of this crate are jerk-driven (eq. 1-5), while IDM and MOBIL speak in
//! accelerations. [`jerk_toward`] turns a desired acceleration into a jerk within the input
//! box; [`lateral_jerk`] does the same for the lateral position (lane keeping and lane
//! changes, a cascade of saturated proportional loops that does not overshoot).
//!
//! # The models
//!
//! **IDM** (Treiber, Hennecke, Helbing 2000, "Congested traffic states in empirical
//! observations and microscopic simulations", Phys. Rev. E 62, 1805), [`idm_acceleration`]:
//!
//! ```text
//! a = a_max [1 - (v / v0)^delta - (s*(v, dv) / s)^2],   s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))
//! ```
//!
//! with `s` the bumper-to-bumper gap to the leader and `dv = v - v_leader` the approach
//! rate; without a leader only the free-road term remains. The result is clipped to
//! `[-max_decel, a_max]` ([`TrafficTable::max_decel`], the physical limit, about 9 m/s^2).
//! The agents use the enhanced IDM of Kesting, Treiber, Helbing 2010
//! ([`acc_acceleration`], coolness 0.99), which keeps the plain IDM's car-following but
//! not its over-braking when it approaches a slower car from a safe distance.
//!
//! **MOBIL** (Kesting, Treiber, Helbing 2007, "General lane-changing model MOBIL for
//! car-following models", Transp. Res. Rec. 1999, 86-94), [`mobil`]: with `c` the changing
//! vehicle, `n` its new follower and `o` its old follower, `a` the IDM accelerations before
//! and `a~` after the change,
//!
//! ```text
//! safety:     a~_n >= -b_safe   (and a~_c >= -b_safe, both gaps positive)
//! incentive:  a~_c - a_c + p (a~_n - a_n + a~_o - a_o) > a_th + a_bias (to the left)
//!                                                      > a_th - a_bias (to the right)
//! ```
//!
//! `a_bias` is the paper's bias for the right lane (European rules: keep right unless
//! overtaking); `a_bias = 0` gives the symmetric model.
//!
//! **Reaction time** (C3): [`Behaviour::reaction_steps`] is a delay in steps. The caller
//! applies it by acting on the acceleration computed that many steps earlier (Treiber,
//! Kesting, Helbing 2006, "Delays, inaccuracies and anticipation in microscopic traffic
//! models", Physica A 360, 71-88: the acceleration at `t` is the IDM's at `t - T'`). These
//! functions are instantaneous; the simulator keeps the delay line.
//!
//! # Per-style parameters
//!
//! | style | T s | s0 m | a_max m/s^2 | b m/s^2 | delta | p | a_th m/s^2 | b_safe m/s^2 | a_bias m/s^2 |
//! | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
//! | conservative | 1.8 | 2.5 | 1.0 | 1.5 | 4 | 0.5 | 0.3 | 3.0 | 0.3 |
//! | aggressive | 1.0 | 1.5 | 2.0 | 3.0 | 4 | 0.1 | 0.1 | 4.5 | 0.1 |
//! | cooperative | 1.4 | 2.0 | 1.4 | 2.0 | 4 | 0.4 | 0.2 | 3.5 | 0.2 |
//!
//! Sources and reasoning. IDM: Treiber et al. 2000 give T = 1.6 s, s0 = 2 m, a = 0.73 m/s^2,
//! b = 1.67 m/s^2, delta = 4 for a highway; Treiber and Kesting, *Traffic Flow Dynamics*
//! (Springer 2013), table 11.2, give T = 1.0 s, s0 = 2 m, a = 1.0 m/s^2, b = 1.5 m/s^2 for
//! highway traffic. The cooperative style sits between them; the conservative driver keeps
//! a longer headway and accelerates gently; the aggressive driver keeps the book's short
//! 1.0 s headway with ACC-like acceleration (2 m/s^2, within the C1 limit of 3 m/s^2) and
//! brakes harder. MOBIL: Kesting et al. 2007 use p in [0, 0.5] ("realistic" for 0 < p <=
//! 0.5), a_th = 0.1 m/s^2, b_safe = 4 m/s^2 (well below the ~9 m/s^2 a car can brake) and
//! a_bias = 0.3 m/s^2 for cars; traffic-simulation.de's reference implementation uses
//! a_th = 0.2 m/s^2 and a bias of 0.2 m/s^2. The aggressive driver is selfish (p = 0.1),
//! changes for small gains and accepts tighter gaps (b_safe = 4.5); the conservative driver
//! needs a larger gain (0.3) and a more comfortable gap (b_safe = 3.0). Desired speeds come
//! from the style table ([`crate::styles`]) or the scenario, through [`Behaviour`].
//!
//! # Continuous parameters (C3)
//!
//! With `c = x - 0.5` for a continuous parameter `x` in [0, 1] (neutral at 0.5, as in
//! [`crate::styles`]), [`Driver::of`] scales
//!
//! | parameter | acts on | map |
//! | --- | --- | --- |
//! | aggressiveness | time headway T | `T * max(0.2, 1 - headway_gain * c)` |
//! | aggressiveness | maximum acceleration | `a_max * max(0.2, 1 + accel_gain * c)` |
//! | social awareness | politeness p | `clamp(p * max(0, 1 + politeness_gain * c), 0, 1)` |
//! | reaction time | delay | [`Behaviour::reaction_steps`] |

#[doc(hidden)]
pub use crate::config::TrafficTable;
use crate::config::{LateralParams, RoadConfig};
use crate::dynamics::{AD, AS, Body, D, S, State, VD, VS};
use crate::styles::Behaviour;

/// IDM parameters of one driver, after the continuous map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IdmParams {
    /// Desired speed v0, m/s.
    pub desired_speed: f32,
    /// Desired time headway T, s.
    pub time_headway_s: f32,
    /// Minimum gap s0, m.
    pub min_gap_m: f32,
    /// Maximum acceleration a_max, m/s^2.
    pub max_accel: f32,
    /// Comfortable deceleration b, m/s^2.
    pub comfort_decel: f32,
    /// Free-road exponent delta.
    pub exponent: f32,
    /// Output floor, m/s^2 (positive number).
    pub max_decel: f32,
    /// Coolness of the enhanced IDM (0: plain IDM).
    pub coolness: f32,
}

/// MOBIL parameters of one driver, after the continuous map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MobilParams {
    /// Politeness p.
    pub politeness: f32,
    /// Threshold a_th, m/s^2.
    pub threshold: f32,
    /// Maximum safe deceleration b_safe, m/s^2.
    pub safe_decel: f32,
    /// Bias for the right lane a_bias, m/s^2.
    pub right_bias: f32,
}

/// Everything IDM and MOBIL need to know about one driver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Driver {
    /// Car-following.
    pub idm: IdmParams,
    /// Lane changes.
    pub mobil: MobilParams,
    /// Reaction delay in steps (C3; applied by the caller, see the module doc).
    pub reaction_steps: usize,
}

impl Driver {
    /// The driver of a vehicle with this behaviour (C3: desired speed and reaction delay
    /// from `behaviour`) and these continuous parameters (clamped to [0, 1]).
    pub fn of(
        table: &TrafficTable,
        behaviour: &Behaviour,
        aggressiveness: f32,
        social_awareness: f32,
    ) -> Self {
        let p = table.get(behaviour.style);
        let centred = |x: f32| {
            if x.is_finite() {
                x.clamp(0.0, 1.0) - 0.5
            } else {
                0.0
            }
        };
        let a = centred(aggressiveness);
        let s = centred(social_awareness);
        let headway = p.time_headway_s * (1.0 - table.headway_gain * a).max(0.2);
        let accel = p.max_accel * (1.0 + table.accel_gain * a).max(0.2);
        let politeness =
            (p.politeness * (1.0 + table.politeness_gain * s).max(0.0)).clamp(0.0, 1.0);
        Self {
            idm: IdmParams {
                desired_speed: behaviour.desired_speed.max(0.1),
                time_headway_s: headway,
                min_gap_m: p.min_gap_m,
                max_accel: accel,
                comfort_decel: p.comfort_decel,
                exponent: p.exponent,
                max_decel: table.max_decel,
                coolness: table.coolness,
            },
            mobil: MobilParams {
                politeness,
                threshold: p.threshold,
                safe_decel: p.safe_decel,
                right_bias: p.right_bias,
            },
            reaction_steps: behaviour.reaction_steps,
        }
    }
}

/// The IDM acceleration of a driver at speed `v` behind a leader `(gap, leader_speed)`
/// (bumper-to-bumper gap in m, m/s), or on a free road (`None`). Clipped to
/// `[-max_decel, max_accel]`; a non-positive gap gives `-max_decel`; non-finite input
/// gives `-comfort_decel` (brake gently rather than act on garbage).
pub fn idm_acceleration(p: &IdmParams, v: f32, leader: Option<(f32, f32)>) -> f32 {
    let v = v.max(0.0);
    let v0 = p.desired_speed.max(0.1);
    let free = 1.0 - libm::powf(v / v0, p.exponent);
    let interaction = match leader {
        None => 0.0,
        Some((gap, _)) if gap <= 0.0 => return -p.max_decel,
        Some((gap, v_leader)) => {
            let dv = v - v_leader;
            let dynamic =
                v * p.time_headway_s + v * dv / (2.0 * libm::sqrtf(p.max_accel * p.comfort_decel));
            let s_star = p.min_gap_m + dynamic.max(0.0);
            let r = s_star / gap;
            r * r
        }
    };
    let a = p.max_accel * (free - interaction);
    if a.is_finite() {
        a.clamp(-p.max_decel, p.max_accel)
    } else {
        -p.comfort_decel
    }
}

/// A leader as car-following sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Leader {
    /// Bumper-to-bumper gap, m.
    pub gap: f32,
    /// Its speed, m/s.
    pub speed: f32,
    /// Its acceleration, m/s^2.
    pub accel: f32,
}

/// The enhanced IDM (the "ACC model" of Kesting, Treiber, Helbing 2010, "Enhanced
/// intelligent driver model to access the impact of driving strategies on traffic
/// capacity", Phil. Trans. R. Soc. A 368, 4585-4605; Treiber and Kesting 2013, section
/// 11.3.7): the IDM blended with the constant-acceleration heuristic (CAH), which keeps
/// the IDM from braking far harder than the kinematics require when it closes in on a
/// slower car from a safe distance (plain IDM brakes at -6.6 m/s^2 where -0.5 m/s^2 would
/// do, at a = 1, b = 1.5, 29.8 -> 21.9 m/s, 59 m):
///
/// ```text
/// a_l   = min(a_leader, a_max)
/// a_CAH = v^2 a_l / (v_l^2 - 2 s a_l)                if v_l (v - v_l) <= -2 s a_l
///       = a_l - max(0, v - v_l)^2 / (2 s)             otherwise
/// a     = a_IDM                                       if a_IDM >= a_CAH
///       = (1 - c) a_IDM + c (a_CAH + b tanh((a_IDM - a_CAH) / b))   otherwise
/// ```
///
/// with coolness `c` ([`IdmParams::coolness`]; 0 gives the plain IDM). Clipped like
/// [`idm_acceleration`].
pub fn acc_acceleration(p: &IdmParams, v: f32, leader: Option<Leader>) -> f32 {
    let a_idm = idm_acceleration(p, v, leader.map(|l| (l.gap, l.speed)));
    let Some(l) = leader else { return a_idm };
    if l.gap.is_nan() || l.gap <= 0.0 || p.coolness <= 0.0 {
        return a_idm;
    }
    let v = v.max(0.0);
    let v_l = l.speed.max(0.0);
    let a_l = l.accel.min(p.max_accel);
    let s = l.gap;
    let a_cah = if v_l * (v - v_l) <= -2.0 * s * a_l {
        let den = v_l * v_l - 2.0 * s * a_l;
        if den > 0.0 { v * v * a_l / den } else { a_l }
    } else {
        let dv = (v - v_l).max(0.0);
        a_l - dv * dv / (2.0 * s)
    };
    if !a_cah.is_finite() || a_idm >= a_cah {
        return a_idm;
    }
    let b = p.comfort_decel;
    let a =
        (1.0 - p.coolness) * a_idm + p.coolness * (a_cah + b * libm::tanhf((a_idm - a_cah) / b));
    if a.is_finite() {
        a.clamp(-p.max_decel, p.max_accel)
    } else {
        a_idm
    }
}

/// The equilibrium bumper gap of the IDM behind a leader at the same constant speed `v`:
/// `s_e = s*(v, 0) / sqrt(1 - (v / v0)^delta)`; `None` at or above the desired speed (no
/// finite equilibrium gap).
pub fn idm_equilibrium_gap(p: &IdmParams, v: f32) -> Option<f32> {
    let free = 1.0 - libm::powf(v.max(0.0) / p.desired_speed.max(0.1), p.exponent);
    if free.is_nan() || free <= 0.0 {
        return None;
    }
    Some((p.min_gap_m + v.max(0.0) * p.time_headway_s) / libm::sqrtf(free))
}

/// One vehicle as the traffic models see it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrafficAgent {
    /// Vehicle id.
    pub id: u32,
    /// Frenet state `[s, d, s', d', s'', d'']`.
    pub state: State,
    /// Its driver (used when this vehicle is somebody's follower in MOBIL).
    pub driver: Driver,
    /// Its body (bumper gaps, the lanes it is in; C24).
    pub body: Body,
    /// The lane it is changing into, if that is known or visible (its indicator, or
    /// [`lateral_intent`]): it counts as being in that lane already, so followers there
    /// react from the start of the change rather than once its body crosses over.
    pub signal: Option<usize>,
}

/// The lane a car is visibly moving into: the lane its centre reaches in
/// [`INTENT_HORIZON_S`] at its current lateral speed, if that lane differs from its own and
/// it moves sideways faster than [`INTENT_MIN_SPEED`]; for cars whose intention is not
/// known (the host, planned vehicles).
pub fn lateral_intent(x: &State, lanes: &Lanes) -> Option<usize> {
    if x[VD].is_nan() || x[VD].abs() <= INTENT_MIN_SPEED {
        return None;
    }
    let now = lanes.lane_of(x[D]);
    let ahead = lanes.lane_of(x[D] + INTENT_HORIZON_S * x[VD]);
    (ahead != now).then_some(ahead)
}

/// Look-ahead of [`lateral_intent`], s.
pub const INTENT_HORIZON_S: f32 = 1.5;
/// Lateral speed below which [`lateral_intent`] sees no intention, m/s.
pub const INTENT_MIN_SPEED: f32 = 0.3;

/// Road geometry for the neighbour searches (the bodies are each vehicle's,
/// [`TrafficAgent::body`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes {
    /// The road.
    pub road: RoadConfig,
    /// Lateral overlap below which a body does not count as being in a lane, m.
    pub overlap_tolerance: f32,
}

impl Lanes {
    /// The lanes of `road`; bodies reaching less than 0.2 m into a lane are not in it.
    pub fn new(road: RoadConfig) -> Self {
        Self {
            road,
            overlap_tolerance: 0.2,
        }
    }

    /// Whether a body of width `width` centred at lateral position `d` is in lane `lane`:
    /// a car changing lanes is in both lanes it straddles.
    pub fn occupies(&self, d: f32, width: f32, lane: usize) -> bool {
        if lane >= self.road.lanes as usize {
            return false;
        }
        let half = 0.5 * (self.road.lane_width + width) - self.overlap_tolerance;
        (d - self.road.lane_center(lane)).abs() < half
    }

    /// The lane whose band holds `d` (clamped to the road).
    pub fn lane_of(&self, d: f32) -> usize {
        self.road.lane_of(d)
    }
}

/// The nearest vehicles ahead and behind in one lane, as indices into the slice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Neighbours {
    /// Nearest vehicle in the lane whose centre is ahead (larger s; ties go to the larger
    /// index).
    pub leader: Option<usize>,
    /// Nearest vehicle in the lane whose centre is not ahead.
    pub follower: Option<usize>,
}

/// Leader and follower of `agents[ego]` in `lane` (vehicles whose body is in the lane,
/// [`Lanes::occupies`], or that signal a change into it, [`TrafficAgent::signal`]; `ego`
/// itself is never its own neighbour, whatever its position).
/// One pass over the slice; ties in s are broken by index so the answer never depends on
/// anything but the slice.
pub fn neighbours(agents: &[TrafficAgent], ego: usize, lane: usize, lanes: &Lanes) -> Neighbours {
    let Some(me) = agents.get(ego) else {
        return Neighbours::default();
    };
    let s = me.state[S];
    let mut out = Neighbours::default();
    let mut best_ahead = f32::INFINITY;
    let mut best_behind = f32::INFINITY;
    for (j, other) in agents.iter().enumerate() {
        if j == ego
            || !(lanes.occupies(other.state[D], other.body.width, lane)
                || other.signal == Some(lane))
        {
            continue;
        }
        let ds = other.state[S] - s;
        // "Ahead" means a larger s, or the same s and a larger index.
        let ahead = ds > 0.0 || (ds == 0.0 && j > ego);
        if ahead {
            if ds < best_ahead {
                best_ahead = ds;
                out.leader = Some(j);
            }
        } else if -ds < best_behind {
            best_behind = -ds;
            out.follower = Some(j);
        }
    }
    out
}

/// Bumper-to-bumper gap from `follower` to `leader` (centre distance minus the two half
/// lengths, C24), m; negative when the bodies overlap along s.
pub fn bumper_gap(follower: &TrafficAgent, leader: &TrafficAgent) -> f32 {
    leader.state[S] - follower.state[S] - (0.5 * follower.body.length + 0.5 * leader.body.length)
}

/// Enhanced-IDM acceleration of `agents[who]` behind `leader` (an index, or `None` for a free road).
fn idm_behind(agents: &[TrafficAgent], who: usize, leader: Option<usize>) -> f32 {
    let Some(me) = agents.get(who) else {
        return 0.0;
    };
    let lead = leader.and_then(|l| agents.get(l)).map(|l| Leader {
        gap: bumper_gap(me, l),
        speed: l.state[VS],
        accel: l.state[AS],
    });
    acc_acceleration(&me.driver.idm, me.state[VS], lead)
}

/// IDM acceleration of `agents[ego]` behind its leader in `lane`.
pub fn acceleration_in_lane(
    agents: &[TrafficAgent],
    ego: usize,
    lane: usize,
    lanes: &Lanes,
) -> f32 {
    let n = neighbours(agents, ego, lane, lanes);
    idm_behind(agents, ego, n.leader)
}

/// The car-following acceleration of `agents[ego]`: the most restrictive IDM acceleration
/// over every lane its body is in and, during a lane change, the target lane (a changing
/// car watches both leaders).
pub fn following_acceleration(
    agents: &[TrafficAgent],
    ego: usize,
    target_lane: Option<usize>,
    lanes: &Lanes,
) -> f32 {
    let Some(me) = agents.get(ego) else {
        return 0.0;
    };
    let d = me.state[D];
    let mut a = f32::INFINITY;
    let mut any = false;
    for lane in 0..lanes.road.lanes as usize {
        if lanes.occupies(d, me.body.width, lane) || target_lane == Some(lane) {
            a = a.min(acceleration_in_lane(agents, ego, lane, lanes));
            any = true;
        }
    }
    if !any {
        // Off every lane (beyond an edge): follow the nearest lane.
        a = acceleration_in_lane(agents, ego, lanes.lane_of(d), lanes);
    }
    a
}

/// What MOBIL thinks of one lane change.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MobilAssessment {
    /// Lane the vehicle would leave.
    pub from_lane: usize,
    /// Lane it would enter.
    pub to_lane: usize,
    /// a~_c - a_c: the changer's own gain, m/s^2.
    pub own_gain: f32,
    /// a~_n - a_n + a~_o - a_o: the followers' gain, m/s^2.
    pub others_gain: f32,
    /// own_gain + p * others_gain.
    pub incentive: f32,
    /// What the changer's threshold requires of `incentive`: a_th +- a_bias.
    pub required: f32,
    /// a~_n: the new follower's acceleration after the change (0 without one), m/s^2.
    pub new_follower_accel: f32,
    /// a~_c: the changer's acceleration in the new lane, m/s^2.
    pub own_accel_after: f32,
    /// The safety criterion holds.
    pub safe: bool,
}

impl MobilAssessment {
    /// Safe and worth it.
    pub fn accepted(&self) -> bool {
        self.safe && self.incentive > self.required
    }
}

/// MOBIL's assessment of `agents[ego]` changing from the lane whose band holds its centre
/// to `to_lane`; `None` if `to_lane` does not exist or is not adjacent.
pub fn mobil(
    agents: &[TrafficAgent],
    ego: usize,
    to_lane: usize,
    lanes: &Lanes,
) -> Option<MobilAssessment> {
    let me = agents.get(ego)?;
    let from_lane = lanes.lane_of(me.state[D]);
    if to_lane >= lanes.road.lanes as usize || to_lane.abs_diff(from_lane) != 1 {
        return None;
    }
    let m = &me.driver.mobil;
    let old = neighbours(agents, ego, from_lane, lanes);
    let new = neighbours(agents, ego, to_lane, lanes);
    let a_c = idm_behind(agents, ego, old.leader);
    let a_c_after = idm_behind(agents, ego, new.leader);
    // New follower: behind its current leader (the changer's new leader) before, behind the
    // changer after.
    let (a_n, a_n_after, n_gap) = match new.follower {
        Some(n) => (
            idm_behind(agents, n, new.leader),
            idm_behind(agents, n, Some(ego)),
            bumper_gap(&agents[n], me),
        ),
        None => (0.0, 0.0, f32::INFINITY),
    };
    // Old follower: behind the changer before, behind the changer's old leader after.
    let (a_o, a_o_after) = match old.follower {
        Some(o) => (
            idm_behind(agents, o, Some(ego)),
            idm_behind(agents, o, old.leader),
        ),
        None => (0.0, 0.0),
    };
    let lead_gap = new
        .leader
        .and_then(|l| agents.get(l))
        .map_or(f32::INFINITY, |l| bumper_gap(me, l));
    let own_gain = a_c_after - a_c;
    let others_gain = (a_n_after - a_n) + (a_o_after - a_o);
    let incentive = own_gain + m.politeness * others_gain;
    let to_left = to_lane > from_lane;
    let required = if to_left {
        m.threshold + m.right_bias
    } else {
        m.threshold - m.right_bias
    };
    let safe = a_n_after >= -m.safe_decel
        && a_c_after >= -m.safe_decel
        && n_gap > 0.0
        && lead_gap > 0.0
        && incentive.is_finite();
    Some(MobilAssessment {
        from_lane,
        to_lane,
        own_gain,
        others_gain,
        incentive,
        required,
        new_follower_accel: a_n_after,
        own_accel_after: a_c_after,
        safe,
    })
}

/// The lane MOBIL changes `agents[ego]` to, if any: of the adjacent lanes whose change is
/// accepted, the one with the larger margin `incentive - required` (the left lane on a
/// tie).
pub fn choose_lane(agents: &[TrafficAgent], ego: usize, lanes: &Lanes) -> Option<MobilAssessment> {
    let me = agents.get(ego)?;
    let from = lanes.lane_of(me.state[D]);
    let mut best: Option<MobilAssessment> = None;
    let candidates = [from.checked_add(1), from.checked_sub(1)];
    for to in candidates.into_iter().flatten() {
        if let Some(m) = mobil(agents, ego, to, lanes) {
            let better = best.is_none_or(|b| m.incentive - m.required > b.incentive - b.required);
            if m.accepted() && better {
                best = Some(m);
            }
        }
    }
    best
}

/// The jerk that moves the acceleration `a_now` toward `a_target` with time constant `tau`
/// (>= one step), within `[-bound, bound]`: `clamp((a_target - a_now) / tau)`. Non-finite
/// input gives 0.
pub fn jerk_toward(a_target: f32, a_now: f32, tau: f32, bound: f32) -> f32 {
    let j = (a_target - a_now) / tau;
    if j.is_finite() {
        j.clamp(-bound, bound)
    } else {
        0.0
    }
}

/// The lateral jerk that brings a vehicle in state `x` to `target_d` (a lane centre) with
/// no lateral speed: saturated proportional loops on position, speed and acceleration
/// (time constants 3/p, 1/p, 1/(3p), a triple pole at `-p` in the linear range), speed and
/// acceleration commands within the [`LateralParams`] limits, the jerk within
/// `[-bound, bound]`. Used for lane keeping (target: the current lane) and lane changes.
pub fn lateral_jerk(x: &State, target_d: f32, p: &LateralParams, bound: f32) -> f32 {
    let pole = p.pole.max(1e-3);
    let e = x[D] - target_d;
    let v_ref = (-e * pole / 3.0).clamp(-p.max_speed, p.max_speed);
    let a_ref = ((v_ref - x[VD]) * pole).clamp(-p.max_accel, p.max_accel);
    let j = (a_ref - x[AD]) * 3.0 * pole;
    if j.is_finite() {
        j.clamp(-bound, bound)
    } else {
        0.0
    }
}

/// Longitudinal jerk of `x` tracking the acceleration `a_target` (see [`jerk_toward`]),
/// never driving the car backwards: at or below standstill the target is at least 0.
pub fn longitudinal_jerk(x: &State, a_target: f32, tau: f32, bound: f32) -> f32 {
    let a = if x[VS] <= 0.0 {
        a_target.max(0.0)
    } else {
        a_target
    };
    jerk_toward(a, x[AS], tau, bound)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;
    use crate::config::StyleTable;
    use crate::dynamics::step;
    use crate::wire::StyleCode;

    const DT: f32 = 0.1;

    fn lanes() -> Lanes {
        Lanes::new(RoadConfig::default())
    }

    fn driver(style: StyleCode, v0: f32) -> Driver {
        let b = Behaviour::of(&StyleTable::default(), style, 0.5, 0.0, 0.5, v0, DT);
        Driver::of(&TrafficTable::default(), &b, 0.5, 0.5)
    }

    fn agent(id: u32, s: f32, d: f32, v: f32, drv: Driver) -> TrafficAgent {
        TrafficAgent {
            id,
            state: [s, d, v, 0.0, 0.0, 0.0],
            driver: drv,
            signal: None,
            body: Body {
                length: 4.8,
                width: 1.8,
            },
        }
    }

    /// Advances every agent one step under IDM (its lane) and lane keeping.
    fn step_all(agents: &mut [TrafficAgent], lanes: &Lanes) {
        let t = TrafficTable::default();
        let mut u = [[0.0f32; 2]; 8];
        for i in 0..agents.len() {
            let a = following_acceleration(agents, i, None, lanes);
            let x = &agents[i].state;
            let lane_d = lanes.road.lane_center(lanes.lane_of(x[D]));
            u[i] = [
                longitudinal_jerk(x, a, t.accel_time_constant_s, 3.0),
                lateral_jerk(x, lane_d, &t.lateral, 1.0),
            ];
        }
        for (i, ag) in agents.iter_mut().enumerate() {
            ag.state = step(&ag.state, &u[i], DT);
        }
    }

    #[test]
    fn default_table_is_valid_and_neutral_parameters_give_the_table() {
        let t = TrafficTable::default();
        t.validate().unwrap();
        for s in StyleCode::ALL {
            let d = driver(s, 30.0);
            assert_eq!(d.idm.time_headway_s, t.get(s).time_headway_s);
            assert_eq!(d.idm.max_accel, t.get(s).max_accel);
            assert_eq!(d.mobil.politeness, t.get(s).politeness);
            assert_eq!(d.idm.desired_speed, 30.0);
        }
        let mut bad = t;
        bad.aggressive.politeness = 1.5;
        assert_eq!(bad.validate().unwrap_err().key, "aggressive.politeness");
        let mut bad = t;
        bad.conservative.time_headway_s = f32::NAN;
        assert_eq!(
            bad.validate().unwrap_err().key,
            "conservative.time_headway_s"
        );
    }

    #[test]
    fn continuous_parameters_shift_the_driver() {
        let t = TrafficTable::default();
        let st = StyleTable::default();
        let b = Behaviour::of(&st, StyleCode::Cooperative, 1.0, 0.5, 1.0, 0.0, DT);
        let bold = Driver::of(&t, &b, 1.0, 1.0);
        let calm = Driver::of(&t, &b, 0.0, 0.0);
        assert!(bold.idm.time_headway_s < calm.idm.time_headway_s);
        assert!(bold.idm.max_accel > calm.idm.max_accel);
        assert!(bold.mobil.politeness > calm.mobil.politeness);
        assert_eq!(bold.reaction_steps, b.reaction_steps);
        assert_eq!(bold.idm.desired_speed, st.cooperative.desired_speed);
    }

    #[test]
    fn free_road_reaches_the_desired_speed() {
        let l = lanes();
        for style in StyleCode::ALL {
            let mut agents = [agent(1, 0.0, 0.0, 15.0, driver(style, 28.0))];
            for _ in 0..1500 {
                step_all(&mut agents, &l);
            }
            let v = agents[0].state[VS];
            assert!((v - 28.0).abs() < 0.3, "{style:?}: v = {v}");
            assert!(v <= 28.0 + 1e-3, "no overshoot of the desired speed: {v}");
        }
    }

    #[test]
    fn car_following_settles_at_the_equilibrium_gap() {
        let l = lanes();
        let lead_v = 20.0;
        for style in StyleCode::ALL {
            let drv = driver(style, 30.0);
            // The leader drives at constant speed (desired = its speed, so IDM keeps it).
            let lead = agent(1, 100.0, 0.0, lead_v, driver(style, lead_v));
            let mut agents = [lead, agent(2, 0.0, 0.0, 25.0, drv)];
            for _ in 0..3000 {
                step_all(&mut agents, &l);
                agents[0].state[VS] = lead_v;
                agents[0].state[AS] = 0.0;
            }
            let gap = bumper_gap(&agents[1], &agents[0]);
            let want = idm_equilibrium_gap(&drv.idm, lead_v).unwrap();
            assert!(
                (gap - want).abs() < 0.02 * want,
                "{style:?}: gap {gap} vs {want}"
            );
            assert!((agents[1].state[VS] - lead_v).abs() < 0.05);
        }
        assert_eq!(
            idm_equilibrium_gap(&driver(StyleCode::Aggressive, 20.0).idm, 20.0),
            None
        );
    }

    #[test]
    fn idm_output_is_bounded_and_brakes_on_overlap() {
        let p = driver(StyleCode::Aggressive, 30.0).idm;
        assert_eq!(idm_acceleration(&p, 30.0, Some((-1.0, 0.0))), -p.max_decel);
        assert_eq!(idm_acceleration(&p, 30.0, Some((0.5, 0.0))), -p.max_decel);
        assert_eq!(idm_acceleration(&p, 0.0, None), p.max_accel);
        assert!(idm_acceleration(&p, f32::NAN, Some((10.0, 1.0))).is_finite());
        assert_eq!(
            idm_acceleration(&p, 10.0, Some((f32::NAN, 1.0))),
            -p.comfort_decel
        );
        for v in [0.0, 5.0, 20.0, 45.0] {
            for gap in [0.1, 1.0, 10.0, 100.0] {
                let a = idm_acceleration(&p, v, Some((gap, 10.0)));
                assert!(a.is_finite() && a >= -p.max_decel && a <= p.max_accel);
            }
        }
    }

    #[test]
    fn the_enhanced_idm_does_not_overreact_and_still_brakes_when_it_must() {
        let p = driver(StyleCode::Conservative, 30.0).idm;
        let lead = Leader {
            gap: 58.7,
            speed: 21.9,
            accel: 0.0,
        };
        let plain = idm_acceleration(&p, 29.8, Some((lead.gap, lead.speed)));
        let enhanced = acc_acceleration(&p, 29.8, Some(lead));
        assert!(plain < -6.0, "{plain}");
        assert!(enhanced > -2.5 && enhanced < -0.5, "{enhanced}");
        // Close behind a car braking hard, it brakes hard too.
        let critical = acc_acceleration(
            &p,
            25.0,
            Some(Leader {
                gap: 8.0,
                speed: 15.0,
                accel: -6.0,
            }),
        );
        assert!(critical < -6.0, "{critical}");
        // Coolness 0 is the plain IDM; free road is the IDM's free road.
        let mut q = p;
        q.coolness = 0.0;
        assert_eq!(acc_acceleration(&q, 29.8, Some(lead)), plain);
        assert_eq!(
            acc_acceleration(&p, 20.0, None),
            idm_acceleration(&p, 20.0, None)
        );
        let nan = acc_acceleration(
            &p,
            20.0,
            Some(Leader {
                gap: 10.0,
                speed: f32::NAN,
                accel: 0.0,
            }),
        );
        assert!(nan.is_finite());
    }

    #[test]
    fn neighbours_are_nearest_per_lane_and_straddlers_count_twice() {
        let l = lanes();
        let d = driver(StyleCode::Cooperative, 30.0);
        let agents = [
            agent(0, 100.0, 0.0, 20.0, d),   // ego, centre lane
            agent(1, 150.0, 0.0, 20.0, d),   // centre, ahead
            agent(2, 120.0, 0.0, 20.0, d),   // centre, nearer ahead
            agent(3, 80.0, 0.0, 20.0, d),    // centre, behind
            agent(4, 110.0, 3.75, 20.0, d),  // left, ahead
            agent(5, 90.0, 1.9, 20.0, d),    // straddling centre/left, behind
            agent(6, 100.0, -3.75, 20.0, d), // right, same s, larger index: ahead
        ];
        let c = neighbours(&agents, 0, 1, &l);
        assert_eq!(
            c,
            Neighbours {
                leader: Some(2),
                follower: Some(5)
            }
        );
        let left = neighbours(&agents, 0, 2, &l);
        assert_eq!(
            left,
            Neighbours {
                leader: Some(4),
                follower: Some(5)
            }
        );
        let right = neighbours(&agents, 0, 0, &l);
        assert_eq!(
            right,
            Neighbours {
                leader: Some(6),
                follower: None
            }
        );
        assert_eq!(neighbours(&agents, 99, 1, &l), Neighbours::default());
        assert!(!l.occupies(0.0, 1.8, 7));
    }

    #[test]
    fn mobil_wants_to_pass_a_slow_leader_when_the_lane_is_free() {
        let l = lanes();
        let me = driver(StyleCode::Cooperative, 30.0);
        let agents = [
            agent(0, 200.0, 0.0, 25.0, me),
            agent(1, 230.0, 0.0, 15.0, driver(StyleCode::Conservative, 15.0)),
        ];
        let m = mobil(&agents, 0, 2, &l).unwrap();
        assert!(m.safe && m.accepted(), "{m:?}");
        assert!(m.own_gain > 0.0);
        let c = choose_lane(&agents, 0, &l).unwrap();
        // Both sides are free and equally good: the bias for the right lane (keep right)
        // lowers the bar of the right change.
        assert_eq!(c.to_lane, 0);
        assert!(c.required < m.required);
        assert!(mobil(&agents, 0, 1, &l).is_none(), "not a change");
        assert!(mobil(&agents, 0, 3, &l).is_none(), "no such lane");
    }

    #[test]
    fn mobil_safety_rejects_cutting_in_front_of_a_fast_follower() {
        let l = lanes();
        let me = driver(StyleCode::Aggressive, 33.0);
        // Slow leader ahead: a strong incentive to go left.
        let slow = agent(1, 220.0, 0.0, 12.0, driver(StyleCode::Conservative, 12.0));
        // A fast car in the left lane just behind: the change would make it brake hard.
        let fast = agent(2, 190.0, 3.75, 32.0, driver(StyleCode::Cooperative, 32.0));
        let agents = [agent(0, 200.0, 0.0, 22.0, me), slow, fast];
        let m = mobil(&agents, 0, 2, &l).unwrap();
        assert!(
            m.incentive > m.required,
            "the incentive alone would change: {m:?}"
        );
        assert!(!m.safe, "{m:?}");
        assert!(m.new_follower_accel < -me.mobil.safe_decel);
        assert!(!m.accepted());
        // A body alongside is never safe, whatever the speeds.
        let beside = agent(2, 202.0, 3.75, 22.0, driver(StyleCode::Cooperative, 22.0));
        let agents = [agent(0, 200.0, 0.0, 22.0, me), slow, beside];
        assert!(!mobil(&agents, 0, 2, &l).unwrap().safe);
    }

    #[test]
    fn politeness_holds_back_a_change_that_costs_the_new_follower() {
        let l = lanes();
        // The changer gains a little (a slowish leader), the new follower would have to
        // brake moderately (safe, but a cost).
        let setup = |p: f32| {
            let mut me = driver(StyleCode::Cooperative, 30.0);
            me.mobil.politeness = p;
            me.mobil.right_bias = 0.0;
            me.mobil.threshold = 0.1;
            [
                agent(0, 200.0, 0.0, 24.0, me),
                agent(1, 280.0, 0.0, 20.0, driver(StyleCode::Conservative, 20.0)),
                agent(2, 145.0, 3.75, 27.0, driver(StyleCode::Cooperative, 27.0)),
            ]
        };
        let selfish = mobil(&setup(0.0), 0, 2, &l).unwrap();
        let polite = mobil(&setup(1.0), 0, 2, &l).unwrap();
        assert!(selfish.safe && polite.safe, "{selfish:?}");
        assert!(selfish.others_gain < 0.0, "the follower loses: {selfish:?}");
        assert!(selfish.accepted(), "{selfish:?}");
        assert!(!polite.accepted(), "{polite:?}");
    }

    #[test]
    fn lateral_control_changes_lane_within_the_box_without_overshoot() {
        let p = LateralParams::default();
        let mut x: State = [0.0, 0.0, 25.0, 0.0, 0.0, 0.0];
        let mut settled = None;
        let mut max_d = 0.0f32;
        for k in 0..150 {
            let j = lateral_jerk(&x, 3.75, &p, 1.0);
            assert!(j.abs() <= 1.0);
            x = step(&x, &[0.0, j], DT);
            max_d = max_d.max(x[D]);
            assert!(x[AD].abs() <= p.max_accel + 0.11);
            if settled.is_none() && (x[D] - 3.75).abs() < 0.1 && x[VD].abs() < 0.05 {
                settled = Some(k);
            }
        }
        let k = settled.expect("settles");
        assert!(k < 75, "settles in {k} steps");
        assert!(max_d < 3.75 + 0.05, "overshoot {max_d}");
        assert_eq!(lateral_jerk(&[f32::NAN; 6], 0.0, &p, 1.0), 0.0);
    }

    #[test]
    fn jerk_toward_respects_the_bound_and_standstill() {
        assert_eq!(jerk_toward(5.0, 0.0, 0.2, 3.0), 3.0);
        assert_eq!(jerk_toward(-5.0, 0.0, 0.2, 3.0), -3.0);
        assert!((jerk_toward(0.1, 0.0, 0.2, 3.0) - 0.5).abs() < 1e-6);
        assert_eq!(jerk_toward(f32::NAN, 0.0, 0.2, 3.0), 0.0);
        let stopped = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(longitudinal_jerk(&stopped, -2.0, 0.2, 3.0), 0.0);
    }

    #[test]
    fn a_signalling_car_counts_in_its_target_lane_and_intent_is_visible() {
        let l = lanes();
        let d = driver(StyleCode::Cooperative, 30.0);
        let mut changer = agent(1, 120.0, 0.2, 20.0, d);
        let agents = [agent(0, 100.0, 3.75, 25.0, d), changer];
        assert_eq!(neighbours(&agents, 0, 2, &l).leader, None);
        changer.signal = Some(2);
        let agents = [agent(0, 100.0, 3.75, 25.0, d), changer];
        assert_eq!(neighbours(&agents, 0, 2, &l).leader, Some(1));
        let mut x = [0.0, 1.0, 20.0, 0.8, 0.0, 0.0];
        assert_eq!(lateral_intent(&x, &l), Some(2));
        x[VD] = 0.1;
        assert_eq!(lateral_intent(&x, &l), None);
        x[VD] = -0.8;
        assert_eq!(
            lateral_intent(&x, &l),
            None,
            "moving back to the centre of its lane"
        );
        assert_eq!(lateral_intent(&[f32::NAN; 6], &l), None);
    }

    #[test]
    fn follows_both_leaders_while_changing() {
        let l = lanes();
        let d = driver(StyleCode::Cooperative, 30.0);
        // Ego in the centre, a slow car ahead in the left lane: keeping the lane ignores
        // it, a change toward the left lane respects it.
        let agents = [
            agent(0, 200.0, 0.0, 25.0, d),
            agent(1, 215.0, 3.75, 10.0, d),
        ];
        let keep = following_acceleration(&agents, 0, None, &l);
        let change = following_acceleration(&agents, 0, Some(2), &l);
        assert!(change < keep - 1.0, "{change} vs {keep}");
        let cfg = PlannerConfig::default();
        let l2 = Lanes::new(cfg.road);
        assert_eq!(l2, l);
    }

    #[test]
    fn the_follower_keeps_its_gap_to_a_long_leaders_rear_and_a_wide_body_is_in_more_lanes() {
        let l = lanes();
        let truck = Body {
            length: 16.5,
            width: 2.55,
        };
        let lead_v = 20.0;
        let drv = driver(StyleCode::Cooperative, 30.0);
        let mut lead = agent(
            1,
            100.0,
            0.0,
            lead_v,
            driver(StyleCode::Cooperative, lead_v),
        );
        lead.body = truck;
        let mut agents = [lead, agent(2, 0.0, 0.0, 25.0, drv)];
        for _ in 0..3000 {
            step_all(&mut agents, &l);
            agents[0].state[VS] = lead_v;
            agents[0].state[AS] = 0.0;
        }
        let want = idm_equilibrium_gap(&drv.idm, lead_v).unwrap();
        let centre = agents[0].state[S] - agents[1].state[S];
        // Bumper to bumper the car's gap; centre to centre 5.85 m more than behind a car.
        let gap = centre - 0.5 * (16.5 + 4.8);
        assert!((gap - want).abs() < 0.02 * want, "gap {gap} vs {want}");
        assert!((bumper_gap(&agents[1], &agents[0]) - gap).abs() < 1e-4);
        // 2.8 m from the centre lane's centre: a car (0.9 m half width) is not in it, a
        // 2.55 m truck is (0.2 m tolerance).
        assert!(!l.occupies(2.8, 1.8, 1));
        assert!(l.occupies(2.8, 2.55, 1));
    }
}
