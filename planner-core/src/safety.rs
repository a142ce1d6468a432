//! The safety layer between every planner and the output (model.md C18-C20): whatever
//! planner made a trajectory (IUPF or a baseline), what is published
//!
//! 1. keeps the host's body on the road (C18): every step's lateral jerk is bounded to the
//!    interval that leaves the state *laterally viable*, i.e. from which a lateral stop
//!    under the jerk bound and the lateral-acceleration limit keeps the whole body (with
//!    its heading) inside the road edges. A host found off the road gets the jerk that
//!    brings it back fastest;
//! 2. is a verified fail-safe (C19, after Pek and Althoff's online verification of
//!    fail-safe trajectories): the planned trajectory up to the commit time (`commit_s`,
//!    what is executed before the next plan can take over), then an emergency
//!    continuation that brakes in a lane at the host's limits within the input box, is
//!    checked against the others' *possible* behaviour, not only their prediction (C20):
//!    a vehicle ahead may brake at up to `other_max_decel` (reached at `other_decel_jerk`),
//!    a vehicle behind the host responds as RSS assumes (up to `other_max_accel` for
//!    `other_response_s`, then braking at `other_min_decel`), every vehicle continues its
//!    lateral motion up to the centre of the lane it is moving toward, within
//!    `lateral_margin_m`. A vehicle behind the host in the host's own lane is the one that
//!    must keep its distance (RSS) and is not checked against. What passes is published:
//!    the committed part and the emergency continuation, so that a vehicle left without
//!    new plans follows a trajectory that stays collision-free.
//!
//! If the plan fails, the previous cycle's verified fail-safe is published (shifted to
//! now and checked again), else a newly computed emergency manoeuvre; if no candidate is
//! collision-free, the one whose conflict comes latest, where a conflict that would be the
//! other vehicle's doing under RSS (a cut-in into the lane the host brakes in) counts
//! `blameless_credit_s` later and one in the previous fail-safe's lane
//! `no_safe_option_hysteresis_s` later; then the slowest. Each is a
//! [`SafetyVerdict`] on the wire. The work is bounded: at most [`MAX_CANDIDATES`]
//! emergency lanes per start, [`MAX_CHECK_STEPS`] steps per check, every vehicle once
//! per step.

use crate::config::{PlannerConfig, SafetyConfig};
use crate::derived::Derived;
use crate::dynamics::{self, AD, AS, D, S, State, VD, VS};
use crate::scene::Scene;
use crate::time::SimTime;
use crate::wire::Trajectory;
use crate::{HORIZON, MAX_CANDIDATES};

/// Steps a check follows the host at most: the trajectory, then the emergency law until
/// the host stands (at 100 m/s, 6 m/s^2 and 3 m/s^3: about 19 s).
pub const MAX_CHECK_STEPS: usize = 240;
/// Steps a lateral stop is followed at most.
const MAX_STOP_STEPS: usize = 160;
/// Bisection steps of the viable lateral jerk.
const BISECTIONS: usize = 14;
/// Points across the lateral jerk box at which the viable lateral jerk is searched.
const GRID: usize = 9;

/// What the safety layer did with a plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafetyVerdict {
    /// The check is switched off (`safety.enabled = false`): the plan as the planner made
    /// it.
    Unchecked = 0,
    /// The plan's fail-safe passed: published.
    Verified = 1,
    /// The plan failed; the previous cycle's verified fail-safe is published.
    PreviousFailSafe = 2,
    /// The plan failed and so did (or there was no) previous fail-safe; a new emergency
    /// manoeuvre passed and is published.
    Emergency = 3,
    /// Nothing passed: the least bad emergency manoeuvre is published.
    NoSafeOption = 4,
}

impl SafetyVerdict {
    /// Every verdict, in code order.
    pub const ALL: [SafetyVerdict; 5] = [
        Self::Unchecked,
        Self::Verified,
        Self::PreviousFailSafe,
        Self::Emergency,
        Self::NoSafeOption,
    ];

    /// Decodes a wire code.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Unchecked),
            1 => Some(Self::Verified),
            2 => Some(Self::PreviousFailSafe),
            3 => Some(Self::Emergency),
            4 => Some(Self::NoSafeOption),
            _ => None,
        }
    }

    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Unchecked => "unchecked",
            Self::Verified => "verified",
            Self::PreviousFailSafe => "previous_fail_safe",
            Self::Emergency => "emergency",
            Self::NoSafeOption => "no_safe_option",
        }
    }

    /// Whether the plan was replaced.
    pub const fn overrides(self) -> bool {
        matches!(
            self,
            Self::PreviousFailSafe | Self::Emergency | Self::NoSafeOption
        )
    }
}

/// The first conflict of a checked trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Conflict {
    /// The vehicle whose possible occupancy the host's body meets.
    pub vehicle: u32,
    /// The step at which it does (possibly past the horizon, on the emergency law).
    pub step: usize,
    /// The host's speed there, m/s.
    pub speed: f32,
    /// Whether under RSS the conflict would be the host's doing: false only when the
    /// host brakes in the lane it is in and the other vehicle is the one coming into
    /// that lane (a cut-in, the cutter's responsibility); true otherwise (the host enters
    /// a lane with a vehicle in it, or does not keep its distance to a leader).
    pub host_fault: bool,
}

/// What [`Safety::apply`] reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyReport {
    /// What was published.
    pub verdict: SafetyVerdict,
    /// The plan's first conflict, if it failed.
    pub plan_conflict: Option<Conflict>,
    /// The conflict of what was published, if even that is not collision-free.
    pub published_conflict: Option<Conflict>,
    /// Steps of the planner's trajectory kept before the emergency continuation.
    pub committed_steps: usize,
    /// Lane index the emergency continuation brakes in.
    pub emergency_lane: usize,
    /// Steps whose lateral input the road constraint bounded.
    pub road_clamped_steps: usize,
    /// Vehicles the check considered.
    pub checked_vehicles: usize,
}

impl SafetyReport {
    /// The report of an unchecked plan.
    pub const UNCHECKED: Self = Self {
        verdict: SafetyVerdict::Unchecked,
        plan_conflict: None,
        published_conflict: None,
        committed_steps: 0,
        emergency_lane: 0,
        road_clamped_steps: 0,
        checked_vehicles: 0,
    };
}

/// The previous cycle's published fail-safe: its inputs from its start.
#[derive(Clone, Copy, Debug)]
struct FailSafe {
    controls: [[f32; 2]; HORIZON],
    start: SimTime,
    steps: usize,
    /// The lane its emergency continuation brakes in.
    lane: usize,
}

/// The safety layer's state: the last verified fail-safe.
#[derive(Clone, Copy, Debug)]
pub struct Safety {
    previous: Option<FailSafe>,
}

impl Default for Safety {
    fn default() -> Self {
        Self::new()
    }
}

/// The host's body as the checks see it.
#[derive(Clone, Copy, Debug)]
struct Body {
    length: f32,
    width: f32,
    /// Below this speed the heading is taken along the road.
    min_heading_speed: f32,
    /// The lateral viability takes the body's extent at every step of the lateral stop
    /// (`safety.heading_along_stop`, C18), not the present one throughout.
    heading_along_stop: bool,
}

impl Body {
    /// Half extent across the road of the body at the heading of velocity `(vs, vd)`
    /// (along the road below `min_heading_speed`), at least half the width: what
    /// `half_extents(..).1` gives, with one square root and one division.
    fn lateral_half(&self, vs: f32, vd: f32) -> f32 {
        let hw = 0.5 * self.width;
        let n2 = vs * vs + vd * vd;
        if n2.is_finite() && n2 > self.min_heading_speed * self.min_heading_speed {
            let e = (0.5 * self.length * vd.abs() + hw * vs.abs()) / libm::sqrtf(n2);
            e.max(hw)
        } else {
            hw
        }
    }

    /// Half extents `(along s, along d)` of the axis-aligned box around the body at the
    /// heading of its velocity.
    fn half_extents(&self, x: &State) -> (f32, f32) {
        let (c, s) = heading(x[VS], x[VD], self.min_heading_speed);
        let (hl, hw) = (0.5 * self.length, 0.5 * self.width);
        (hl * c + hw * s, hl * s + hw * c)
    }
}

/// `(|cos psi|, |sin psi|)` of the heading of velocity `(vs, vd)`; along the road below
/// `min_speed`.
fn heading(vs: f32, vd: f32, min_speed: f32) -> (f32, f32) {
    let n = libm::sqrtf(vs * vs + vd * vd);
    if n.is_finite() && n > min_speed {
        ((vs / n).abs(), (vd / n).abs())
    } else {
        (1.0, 0.0)
    }
}

/// The lateral bounds of the road constraint.
#[derive(Clone, Copy, Debug)]
struct Lateral {
    /// Road edge less `safety.road_margin_m`, m.
    edge: f32,
    /// `safety.road_margin_m`, m.
    margin: f32,
    /// Jerk bound, m/s^3.
    jerk: f32,
    /// The jerk the viability's lateral stop is computed with, m/s^3: the bound times
    /// `safety.viability_jerk_fraction` (C18). The rest of the bound is the reserve that
    /// takes back what the process noise adds to d'' every step.
    stop_jerk: f32,
    /// Lateral acceleration limit, m/s^2.
    accel: f32,
    /// What one step's process noise may add to d'', m/s^2
    /// (`safety.lateral_accel_margin`, C18).
    accel_margin: f32,
    /// `tan(dynamics.psi_max_deg)` if the heading limit of C1 is enforced
    /// (`safety.enforce_heading`), else `None`.
    tan_psi: Option<f32>,
    /// Lateral speed allowed above `s' tan(psi_max)`, m/s (`safety.heading_slack_mps`).
    heading_slack: f32,
    dt: f32,
}

impl Lateral {
    fn of(config: &PlannerConfig, derived: &Derived) -> Self {
        Self {
            edge: config.road.half_width() - config.safety.road_margin_m,
            margin: config.safety.road_margin_m,
            jerk: derived.bounds.jerk_d,
            stop_jerk: derived.bounds.jerk_d * config.safety.viability_jerk_fraction,
            accel: derived.limits.a_lat,
            accel_margin: config.safety.lateral_accel_margin,
            tan_psi: config
                .safety
                .enforce_heading
                .then_some(derived.limits.tan_psi),
            heading_slack: config.safety.heading_slack_mps,
            dt: derived.horizon.dt,
        }
    }

    /// How far the lateral speed of `x`, once its lateral acceleration is ramped to 0 at
    /// the viability's jerk, would be above `s' tan(psi_max)` (plus the slack) at its
    /// present forward speed, toward the left and the right (<= 0: within the heading
    /// limit of C1 on that side); `(0, 0)` if the limit is not enforced. The left one
    /// grows with the next jerk, the right one shrinks. The forward speed is not
    /// anticipated: with the braking carried on over the whole lateral stop, a host
    /// braking hard could barely move sideways at any speed, and IDM + MOBIL behind a
    /// braking cut-in (`cut_in_brake`, seeds 20-39) collided in 13 runs of 20 (3
    /// without the bound).
    fn heading_excess(&self, x: &State) -> (f32, f32) {
        let Some(tan) = self.tan_psi else {
            return (0.0, 0.0);
        };
        let peak = x[VD] + x[AD] * x[AD].abs() / (2.0 * self.stop_jerk);
        let allow = x[VS].max(0.0) * tan + self.heading_slack;
        (peak - allow, -allow - peak)
    }

    /// The jerk of the fastest lateral stop from `(v, a)` at jerk bound `jerk`:
    /// decelerate at the limit, and release the acceleration in time for the speed to
    /// reach 0 with it.
    fn stop_jerk(&self, v: f32, a: f32, jerk: f32) -> f32 {
        // The speed still gained while the acceleration is ramped to 0 at the jerk bound.
        let coast = v + a * a.abs() / (2.0 * jerk);
        let target = if coast > 1e-3 {
            -self.accel
        } else if coast < -1e-3 {
            self.accel
        } else {
            0.0
        };
        ((target - a) / self.dt).clamp(-jerk, jerk)
    }

    /// The extreme lateral positions of the body's sides over the lateral stop from `x`
    /// at the viability's jerk (`stop_jerk`): with the body's extent at its heading
    /// (`heading`) or its width alone. With `safety.heading_along_stop` the extent is
    /// taken at every step of the stop, at the heading of that step's velocity, the
    /// forward speed carrying on the present braking (never the present acceleration):
    /// a host that moves back toward its lane turns, its rear swings toward the edge it
    /// moves away from, and a braking one turns further for the same lateral speed.
    /// Without it (the form before) the extent is the present one's throughout.
    fn excursion(&self, x: &State, body: &Body, heading: bool) -> (f32, f32) {
        let (mut d, mut v, mut a) = (x[D], x[VD], x[AD]);
        let along = heading && body.heading_along_stop;
        // Along the stop, a forward speed below the one at which the heading counts is
        // taken as that speed: the host may pull away (or brake to a stand) with the
        // lateral speed it has, and its heading then jumps to that of
        // `(min_heading_speed, d')` (`stopped_both_blocked` seed 54: at rest, 0.11 m/s
        // sideways from the noise, then pulling away: 12.5 degrees at 0.5 m/s).
        let floor = if along { body.min_heading_speed } else { 0.0 };
        let half = |vs: f32, vd: f32| {
            if heading {
                body.lateral_half(vs.max(floor), vd)
            } else {
                0.5 * body.width
            }
        };
        let e0 = half(x[VS], v);
        let (mut lo, mut hi) = (d - e0, d + e0);
        let (mut vs, brake) = (x[VS].max(0.0), x[AS].min(0.0));
        let dt = self.dt;
        let (h, c) = (0.5 * dt * dt, dt * dt * dt / 6.0);
        for _ in 0..MAX_STOP_STEPS {
            if v.abs() < 1e-3 && a.abs() < 1e-3 {
                break;
            }
            let j = self.stop_jerk(v, a, self.stop_jerk);
            d += dt * v + h * a + c * j;
            v += dt * a + h * j;
            a += dt * j;
            let e = if along {
                vs = (vs + dt * brake).max(0.0);
                half(vs, v)
            } else {
                e0
            };
            lo = lo.min(d - e);
            hi = hi.max(d + e);
        }
        (lo, hi)
    }

    /// How far the body of a state would get beyond the left and right edges in its
    /// fastest lateral stop (<= 0: viable on that side), with the body's extent at its
    /// heading, or (`heading` false) its width alone.
    fn violation(&self, x: &State, body: &Body, heading: bool) -> (f32, f32) {
        let (lo, hi) = self.excursion(x, body, heading);
        (hi - self.edge, -self.edge - lo)
    }

    /// The lateral jerk for `x` closest to `wanted` that leaves the next state viable. A
    /// state that is not viable (the host off the road, or too fast toward an edge) must
    /// do at least as well as the fastest lateral stop at the whole jerk bound: the next
    /// state's violation (of the body's centre line, so that turning back toward the road
    /// is not counted against it) is at most what that stop's next state has, and never
    /// more than this one's, on either side. The lateral law so brings the body back
    /// without building up lateral speed. "Not worse than now" alone (the form before)
    /// ratcheted under the process noise: each step's noise that pushed the state out was
    /// kept as the new allowance, and the body reached 0.4 m beyond the edge after a lane
    /// change (`lane_change` seed 160).
    fn viable_jerk(&self, x: &State, js: f32, wanted: f32, body: &Body) -> f32 {
        let next = |j: f32| dynamics::step(x, &[js, j], self.dt);
        let (l0, r0) = self.violation(x, body, true);
        let viable = l0 <= 0.0 && r0 <= 0.0;
        // Not viable with the body at its heading but viable by its width alone (the
        // body turned toward an edge): measured with the heading, or the width-only
        // measure would let the state drift further out; off the road by the width too:
        // by the width, so that turning back is not counted against it.
        // "Off the road by the width" is judged against the road's real edges, not the
        // margin's (`heading_along_stop`): a host between the two turning back toward
        // its lane swings its rear across the real edge (`stopped_both_blocked` seed 85,
        // at rest 0.004 m inside the margin, then pulling away toward the lane centre).
        let (ln, rn) = self.violation(x, body, false);
        let slack = if body.heading_along_stop {
            self.margin
        } else {
            0.0
        };
        let heading = viable || (ln <= slack && rn <= slack);
        let (al, ar) = if viable {
            (0.0, 0.0)
        } else {
            let (l, r) = if heading { (l0, r0) } else { (ln, rn) };
            let stop = self.stop_jerk(x[VD], x[AD], self.jerk);
            let (ls, rs) = self.violation(&next(stop), body, heading);
            (l.min(ls).max(0.0) + 1e-4, r.min(rs).max(0.0) + 1e-4)
        };
        // A viable state stays viable if one step's process noise pushes its lateral
        // acceleration `accel_margin` toward either edge (C18): the check of each side
        // takes the next state with d'' moved toward that side.
        let road = |j: f32| {
            let n = next(j);
            if viable && self.accel_margin > 0.0 {
                let mut up = n;
                up[AD] += self.accel_margin;
                let mut down = n;
                down[AD] -= self.accel_margin;
                (
                    self.violation(&up, body, true).0 <= al,
                    self.violation(&down, body, true).1 <= ar,
                )
            } else {
                let (l, r) = self.violation(&n, body, heading);
                (l <= al, r <= ar)
            }
        };
        // The heading limit of C1 made hard (`safety.enforce_heading`): the lateral speed
        // the next state settles at stays within what its forward speed carries at
        // psi_max, or, if this state is already beyond it (the process noise moving a
        // slow car sideways), gets back at least as fast as the fastest lateral stop
        // does. Without it, a plan crept sideways at walking speed (its soft penalty
        // outweighed), and the body, turned 15-56 degrees by the heading of its velocity,
        // reached up to 0.95 m beyond the edge (`stopped_both_blocked` seeds 0-99: 17 runs
        // off road without the bound, 9 with it, at the noise margin's first value 0.1).
        let (hl0, hr0) = self.heading_excess(x);
        let (hal, har) = if hl0 <= 0.0 && hr0 <= 0.0 {
            (0.0, 0.0)
        } else {
            let stop = self.stop_jerk(x[VD], x[AD], self.jerk);
            let (hls, hrs) = self.heading_excess(&next(stop));
            (hl0.min(hls).max(0.0) + 1e-4, hr0.min(hrs).max(0.0) + 1e-4)
        };
        let heading = |j: f32| {
            let (l, r) = self.heading_excess(&next(j));
            (l <= hal, r <= har)
        };
        let ok = |j: f32| {
            let (rl, rr) = road(j);
            let (hl, hr) = heading(j);
            (rl && hl, rr && hr)
        };
        // The allowed set is searched, not assumed monotone: the body's extent at its
        // heading makes the violation toward the edge the host moves away from grow
        // again with the speed it moves away at (a slow host turning back toward its
        // lane swings its rear out), so "each right violation shrinks with j" no longer
        // holds, and the bisection of the form before took an end of the box that was
        // allowed for the one that was not (`stopped_both_blocked` seed 85: the host
        // steered back at the whole bound at 0.9 m/s and its rear corner left the road).
        // The lateral stops (at the viability's jerk and at the whole bound) are among
        // the points tried: from a viable state the first keeps it viable, and the
        // allowance of a state that is not is what the second does. Where the road and
        // the heading limit leave nothing together, the road alone decides.
        let stops = [
            self.stop_jerk(x[VD], x[AD], self.stop_jerk),
            self.stop_jerk(x[VD], x[AD], self.jerk),
        ];
        let both = |j: f32| ok(j) == (true, true);
        let road_only = |j: f32| road(j) == (true, true);
        for ok in [&both as &dyn Fn(f32) -> bool, &road_only] {
            if let Some(j) = self.nearest_allowed(ok, wanted, stops) {
                return j;
            }
        }
        self.stop_jerk(x[VD], x[AD], self.jerk)
    }

    /// The allowed jerk nearest `wanted`: `wanted` itself if `ok` holds for it, else the
    /// nearest of [`GRID`] points across the box and `extra` for which it holds, moved
    /// toward `wanted` by bisection up to where it stops holding; `None` if it holds at
    /// none of them. `ok` is taken to hold on an interval (not to be monotone).
    fn nearest_allowed(
        &self,
        ok: &dyn Fn(f32) -> bool,
        wanted: f32,
        extra: [f32; 2],
    ) -> Option<f32> {
        if ok(wanted) {
            return Some(wanted);
        }
        let mut points = [0.0f32; GRID + 2];
        for (i, p) in points.iter_mut().take(GRID).enumerate() {
            *p = -self.jerk + 2.0 * self.jerk * i as f32 / (GRID - 1) as f32;
        }
        points[GRID] = extra[0].clamp(-self.jerk, self.jerk);
        points[GRID + 1] = extra[1].clamp(-self.jerk, self.jerk);
        // Nearest first (insertion sort of a fixed array).
        for i in 1..points.len() {
            let mut k = i;
            while k > 0 && (points[k] - wanted).abs() < (points[k - 1] - wanted).abs() {
                points.swap(k, k - 1);
                k -= 1;
            }
        }
        let mut good = *points.iter().find(|&&j| ok(j))?;
        let mut bad = wanted;
        for _ in 0..BISECTIONS {
            let mid = 0.5 * (good + bad);
            if ok(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        Some(good)
    }
}

/// A host trajectory as the safety layer builds it: states `0..=steps`, inputs
/// `0..steps` (small, unlike a whole [`Trajectory`] with its predictions).
#[derive(Clone, Copy, Debug)]
struct Path {
    states: [State; HORIZON + 1],
    controls: [[f32; 2]; HORIZON],
    steps: usize,
}

impl Path {
    /// The inputs of `t` from state `x0`.
    fn of(t: &Trajectory, x0: State) -> Self {
        let mut p = Self {
            states: [x0; HORIZON + 1],
            controls: [[0.0; 2]; HORIZON],
            steps: t.valid_steps(),
        };
        p.controls[..p.steps].copy_from_slice(&t.controls[..p.steps]);
        p
    }

    /// Writes the path into `out` (padded to the capacity like every trajectory).
    fn write(&self, out: &mut Trajectory, dt: f32) {
        let n = self.steps;
        out.states[..=n].copy_from_slice(&self.states[..=n]);
        out.controls[..n].copy_from_slice(&self.controls[..n]);
        out.steps = n as u32;
        out.dt = dt;
        for k in n..HORIZON {
            out.controls[k] = [0.0; 2];
            out.states[k + 1] = self.states[n];
        }
    }
}

/// Rolls the first `upto` inputs of `p` out again from its first state with every lateral
/// input bounded by the road constraint (C18); returns how many steps were bounded.
fn enforce_road(p: &mut Path, upto: usize, lat: &Lateral, body: &Body) -> usize {
    let mut clamped = 0;
    let mut x = p.states[0];
    for k in 0..upto {
        let [js, jd] = p.controls[k];
        let j = lat.viable_jerk(&x, js, jd, body);
        if j != jd {
            clamped += 1;
        }
        p.controls[k] = [js, j];
        x = dynamics::step_held(&x, &p.controls[k], lat.dt);
        p.states[k + 1] = x;
    }
    clamped
}

/// The emergency law (C19): brake at `decel`, reached at the longitudinal jerk bound and
/// held until the car stands (`hold`, `safety.emergency_hold_brake`; the brakes then hold
/// it, as [`dynamics::step_held`] does), or else released in time to stand still with no
/// acceleration left (the form before), while the lateral motion settles on
/// the lane centre `lane_d` without overshoot (the saturated cascade of
/// [`crate::traffic::lateral_jerk`]). The braking pauses, early enough for the
/// deceleration to be taken back, while the speed is too low for the lateral speed left
/// (`|d'| <= s' tan(psi_max)`, C1): a car cannot move sideways.
fn emergency_control(
    x: &State,
    lane_d: f32,
    (decel, hold): (f32, bool),
    derived: &Derived,
) -> [f32; 2] {
    let b = &derived.bounds;
    let dt = derived.horizon.dt;
    let v = x[VS].max(0.0);
    // No more lateral speed than the speed can carry at the heading limit (C1): a car
    // slowing down cannot keep moving sideways.
    let mut lateral = crate::config::LateralParams::default();
    lateral.max_speed = lateral.max_speed.min(v * derived.limits.tan_psi);
    let jd = crate::traffic::lateral_jerk(x, lane_d, &lateral, b.jerk_d);
    let a = x[AS];
    let release = a * a / (2.0 * b.jerk_s);
    let lateral_floor = (x[VD].abs() + 0.1) / derived.limits.tan_psi.max(1e-3);
    // The pause is anticipated by the speed still lost while the deceleration is ramped
    // back to zero at the jerk bound (`release`): pausing only at the floor left the car
    // at 0.26 m/s with 0.47 m/s of lateral speed, its body turned 61 degrees and 0.16 m
    // beyond the edge (tests/safety.rs, the property test's counterexample).
    // Releasing to stand still without deceleration is comfortable and costs about 1 m
    // of stopping distance from 6 m/s^2 (the last 6 m/s ramped out over 2 s); the others
    // are assumed to brake until they stand (C20), and so does the safe gap of C22.
    let released = !hold && v <= release + 0.05;
    let a_target = if released || (v <= lateral_floor + release && x[VD].abs() > 0.02) {
        0.0
    } else {
        -decel
    };
    let js = ((a_target - a) / dt).clamp(-b.jerk_s, b.jerk_s);
    b.project([js, jd])
}

/// Where another vehicle may be (C20).
#[derive(Clone, Copy, Debug)]
struct Occupancy {
    id: u32,
    s: f32,
    d: f32,
    vs: f32,
    a0: f32,
    vd: f32,
    /// The lateral position its lateral motion stops at (the next lane centre).
    d_end: f32,
    /// It is outside the host's lane and moving into it (a cut-in).
    cuts_in: bool,
    half_l: f32,
    half_w: f32,
    /// With `safety.merge_responsibility`: it is behind the host in another lane, whose
    /// band `(lo, hi)` the host's body must enter before it responds (C20).
    waits_in: Option<(f32, f32)>,
}

/// Distance travelled from speed `v0` and acceleration `a0` braking toward `-decel` at
/// jerk `jerk` (then holding it) until standing, after `t` seconds.
pub(crate) fn braking_distance(v0: f32, a0: f32, jerk: f32, decel: f32, t: f32) -> f32 {
    let v0 = v0.max(0.0);
    let a0 = a0.clamp(-decel, decel.max(a0));
    // Ramp from a0 to -decel.
    let t1 = ((a0 + decel) / jerk).max(0.0);
    // Speed at the end of the ramp, or the time the ramp already stops the car.
    let v_at = |tt: f32| v0 + a0 * tt - 0.5 * jerk * tt * tt;
    let s_at = |tt: f32| v0 * tt + 0.5 * a0 * tt * tt - jerk * tt * tt * tt / 6.0;
    // The ramp stops the car if v reaches 0 before t1.
    let disc = a0 * a0 + 2.0 * jerk * v0;
    let t_stop_ramp = (a0 + libm::sqrtf(disc.max(0.0))) / jerk;
    if t_stop_ramp <= t1 {
        return s_at(t.min(t_stop_ramp).max(0.0));
    }
    if t <= t1 {
        return s_at(t.max(0.0));
    }
    let (s1, v1) = (s_at(t1), v_at(t1));
    let tb = (t - t1).min(v1 / decel);
    s1 + v1 * tb - 0.5 * decel * tb * tb
}

/// Distance travelled by a follower responding as RSS assumes: up to `accel` for
/// `response` seconds (not above `v_max`), then braking at `decel` until standing.
fn responding_distance(v0: f32, c: &SafetyConfig, v_max: f32, t: f32) -> f32 {
    responding_after(v0, c, v_max, t, c.other_response_s)
}

/// [`responding_distance`] with the response taking `response` seconds (from now).
fn responding_after(v0: f32, c: &SafetyConfig, v_max: f32, t: f32, response: f32) -> f32 {
    let v0 = v0.max(0.0);
    let tr = response.min(t);
    let t_acc = if c.other_max_accel > 0.0 {
        ((v_max - v0) / c.other_max_accel).clamp(0.0, tr)
    } else {
        0.0
    };
    let v1 = v0 + c.other_max_accel * t_acc;
    let mut s = v0 * t_acc + 0.5 * c.other_max_accel * t_acc * t_acc + v1 * (tr - t_acc);
    if t > response {
        let tb = (t - response).min(v1 / c.other_min_decel);
        s += v1 * tb - 0.5 * c.other_min_decel * tb * tb;
    }
    s
}

impl Occupancy {
    /// Its possible box at time `t`: `(s_lo, s_hi, d_lo, d_hi)` of the body; `entered`:
    /// when the host's body first entered its lane's band (infinite: not yet), for a
    /// follower that waits for it (`waits_in`).
    fn at(&self, t: f32, c: &SafetyConfig, v_max: f32, entered: f32) -> (f32, f32, f32, f32) {
        let s_lo =
            self.s + braking_distance(self.vs, self.a0, c.other_decel_jerk, c.other_max_decel, t);
        let s_hi = if self.waits_in.is_some() {
            // The merging vehicle's responsibility (RSS): the follower's response time
            // starts when the host is in its lane; until then it may accelerate.
            let response = entered.min(t) + c.other_response_s;
            self.s + responding_after(self.vs, c, v_max, t, response)
        } else {
            self.s + responding_distance(self.vs, c, v_max, t)
        };
        let reach = self.d + self.vd * t;
        let d = if self.vd >= 0.0 {
            reach.min(self.d_end)
        } else {
            reach.max(self.d_end)
        };
        let (d_lo, d_hi) = (self.d.min(d), self.d.max(d));
        (
            s_lo - self.half_l,
            s_hi + self.half_l,
            d_lo - self.half_w - c.lateral_margin_m,
            d_hi + self.half_w + c.lateral_margin_m,
        )
    }
}

/// The vehicles a check considers: every vehicle but the host, less those behind the host
/// in the host's own lane (C20: the follower keeps the distance).
fn occupancies(
    scene: &Scene,
    config: &PlannerConfig,
) -> heapless::Vec<Occupancy, { crate::MAX_VEHICLES }> {
    let host = &scene.agents[0].state;
    let host_half_w = scene.agents[0].body.half().1;
    let host_lane = config.road.lane_of(host[D]);
    let mut out = heapless::Vec::new();
    for a in scene.agents.iter().skip(1) {
        let x = &a.state;
        let (half_l, half_w) = a.body.half();
        let same_lane = (x[D] - host[D]).abs() < host_half_w + half_w;
        if same_lane && x[S] < host[S] {
            continue;
        }
        let (d_end, cuts_in) = if x[VD].abs() < 0.05 {
            (x[D], false)
        } else {
            let lane = config
                .road
                .lane_of(x[D] + x[VD].signum() * 0.5 * config.road.lane_width);
            (
                config.road.lane_center(lane),
                !same_lane && lane == host_lane,
            )
        };
        let waits_in =
            (config.safety.merge_responsibility && !same_lane && x[S] < host[S]).then(|| {
                let c = config.road.lane_center(config.road.lane_of(x[D]));
                let w = 0.5 * config.road.lane_width;
                (c - w, c + w)
            });
        let _ = out.push(Occupancy {
            waits_in,
            id: a.id,
            s: x[S],
            d: x[D],
            vs: x[VS],
            a0: x[AS],
            vd: x[VD],
            d_end,
            cuts_in,
            half_l,
            half_w,
        });
    }
    out
}

/// The first conflict of the host following `t` and then, past its end, the emergency law
/// in lane `lane_d`, with the possible occupancy of `others`; the host's body grown by
/// `margin` on every side.
fn first_conflict(
    t: &Path,
    others: &[Occupancy],
    (config, derived): (&PlannerConfig, &Derived),
    lane_d: f32,
    body: &Body,
    margin: f32,
) -> Option<Conflict> {
    let c = &config.safety;
    let dt = derived.horizon.dt;
    let steps = t.steps;
    let v_max = config.dynamics.v_max;
    let mut x = t.states[0];
    let keeps_lane = config.road.lane_of(x[D]) == config.road.lane_of(lane_d);
    // When the host's body first entered each waiting follower's lane (C20).
    let mut entered = [f32::INFINITY; crate::MAX_VEHICLES];
    for k in 0..MAX_CHECK_STEPS {
        if k <= steps {
            x = t.states[k];
        } else {
            if x[VS] <= 0.0 && x[AS].abs() < 1e-3 {
                break;
            }
            let u = emergency_control(
                &x,
                lane_d,
                (c.emergency_decel, c.emergency_hold_brake),
                derived,
            );
            x = dynamics::step_held(&x, &u, dt);
        }
        let time = k as f32 * dt;
        let (hs, hd) = body.half_extents(&x);
        let (hs, hd) = (hs + margin, hd + margin);
        for (j, o) in others.iter().enumerate() {
            if let (Some((lo, hi)), Some(e)) = (o.waits_in, entered.get_mut(j))
                && e.is_infinite()
                && x[D] + hd > lo
                && x[D] - hd < hi
            {
                *e = time;
            }
            let e = entered.get(j).copied().unwrap_or(0.0);
            let (s_lo, s_hi, d_lo, d_hi) = o.at(time, c, v_max, e);
            if x[S] + hs > s_lo && x[S] - hs < s_hi && x[D] + hd > d_lo && x[D] - hd < d_hi {
                return Some(Conflict {
                    vehicle: o.id,
                    step: k,
                    speed: x[VS],
                    host_fault: !(keeps_lane && o.cuts_in),
                });
            }
        }
    }
    None
}

/// How the layer chooses when no candidate is collision-free (C19, "no safe option").
#[derive(Clone, Copy, Debug)]
struct Choice {
    /// `safety.blameless_credit_s` in steps: a conflict that would be the other
    /// vehicle's doing counts this much later.
    blameless_steps: usize,
    /// The lane of the previous cycle's published fail-safe.
    kept_lane: Option<usize>,
    /// `safety.no_safe_option_hysteresis_s` in steps: a candidate in `kept_lane` counts
    /// its conflict this much later.
    hysteresis_steps: usize,
}

impl Choice {
    /// The form before: latest, then slowest.
    #[cfg(test)]
    const LITERAL: Self = Self {
        blameless_steps: 0,
        kept_lane: None,
        hysteresis_steps: 0,
    };

    /// Whether candidate `a` is less bad than `b`: collision-free first; then the later
    /// conflict, one the host would not be at fault for counted `blameless_steps` later
    /// and one in the kept lane `hysteresis_steps` later; then the slower.
    fn less_bad(&self, a: &Candidate, b: &Candidate) -> bool {
        let (x, y) = match (&a.conflict, &b.conflict) {
            (None, _) => return true,
            (Some(_), None) => return false,
            (Some(x), Some(y)) => (x, y),
        };
        let late = |c: &Conflict, lane: usize| {
            let mut step = c.step;
            if !c.host_fault {
                step += self.blameless_steps;
            }
            if self.kept_lane == Some(lane) {
                step += self.hysteresis_steps;
            }
            step
        };
        let (sx, sy) = (late(x, a.lane), late(y, b.lane));
        sx > sy || (sx == sy && x.speed < y.speed)
    }
}

/// What one candidate fail-safe came to.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    lane: usize,
    conflict: Option<Conflict>,
    clamped: usize,
}

/// The fixed parts of one application of the layer.
#[derive(Clone, Copy, Debug)]
struct Check<'c> {
    config: &'c PlannerConfig,
    derived: &'c Derived,
    others: &'c [Occupancy],
    lat: Lateral,
    body: Body,
    choice: Choice,
}

impl Check<'_> {
    /// The fail-safe of `plan` committed for `commit` steps: those of its inputs on the
    /// road, then the emergency law in the best lane, on the road, checked. The lanes
    /// tried: the nearest to the host at the commit point, then outward (an evasive
    /// change); the first collision-free one, else the least bad. The host's body is
    /// grown by `margin` for the check.
    fn fail_safe(&self, plan: &Path, commit: usize, margin: f32) -> (Candidate, Path) {
        let (config, derived) = (self.config, self.derived);
        let steps = derived.horizon.steps;
        let dt = derived.horizon.dt;
        let decel = config.safety.emergency_decel;
        let commit = commit.min(plan.steps).min(steps);
        let mut base = *plan;
        let clamped = enforce_road(&mut base, commit, &self.lat, &self.body);
        base.steps = steps;
        let x_commit = base.states[commit];
        let nearest = config.road.lane_of(x_commit[D]);
        let lanes = (config.road.lanes as usize).min(MAX_CANDIDATES);
        let mut best: Option<(Candidate, Path)> = None;
        for &lane in lane_order(nearest, lanes).iter().take(lanes) {
            let lane_d = config.road.lane_center(lane);
            let mut p = base;
            let mut x = x_commit;
            for k in commit..steps {
                let u = emergency_control(
                    &x,
                    lane_d,
                    (decel, config.safety.emergency_hold_brake),
                    derived,
                );
                let j = self.lat.viable_jerk(&x, u[0], u[1], &self.body);
                p.controls[k] = [u[0], j];
                x = dynamics::step_held(&x, &p.controls[k], dt);
                p.states[k + 1] = x;
            }
            let conflict = first_conflict(
                &p,
                self.others,
                (config, derived),
                lane_d,
                &self.body,
                margin,
            );
            let cand = Candidate {
                lane,
                conflict,
                clamped,
            };
            if conflict.is_none() {
                return (cand, p);
            }
            if best
                .as_ref()
                .is_none_or(|(b, _)| self.choice.less_bad(&cand, b))
            {
                best = Some((cand, p));
            }
        }
        best.unwrap_or((
            Candidate {
                lane: nearest,
                conflict: None,
                clamped,
            },
            base,
        ))
    }
}

impl Safety {
    /// No fail-safe yet.
    pub const fn new() -> Self {
        Self { previous: None }
    }

    /// Forgets the previous fail-safe (a new run).
    pub fn reset(&mut self) {
        self.previous = None;
    }

    /// Makes `out` (the planner's trajectory for `scene`, starting at the host's state)
    /// safe as the module doc says and reports what was published. The rest of `out`
    /// (predictions, costs) still describes what the planner intended.
    pub fn apply(
        &mut self,
        scene: &Scene,
        (config, derived): (&PlannerConfig, &Derived),
        out: &mut Trajectory,
    ) -> SafetyReport {
        if !config.safety.enabled {
            self.previous = None;
            return SafetyReport::UNCHECKED;
        }
        let c = &config.safety;
        let others = occupancies(scene, config);
        let check = Check {
            config,
            derived,
            others: &others,
            lat: Lateral::of(config, derived),
            body: Body {
                length: scene.agents[0].body.length,
                width: scene.agents[0].body.width,
                min_heading_speed: c.min_heading_speed,
                heading_along_stop: c.heading_along_stop,
            },
            choice: Choice {
                blameless_steps: libm::roundf(c.blameless_credit_s / derived.horizon.dt) as usize,
                kept_lane: self.previous.map(|p| p.lane),
                hysteresis_steps: libm::roundf(c.no_safe_option_hysteresis_s / derived.horizon.dt)
                    as usize,
            },
        };
        let dt = derived.horizon.dt;
        let commit = (libm::roundf(c.commit_s / dt) as usize).min(derived.horizon.steps);
        let mut report = SafetyReport {
            committed_steps: commit,
            checked_vehicles: others.len(),
            ..SafetyReport::UNCHECKED
        };
        let x0 = scene.agents[0].state;
        // 1. The plan: its committed part, then the emergency continuation.
        let plan = Path::of(out, x0);
        // New trajectories are accepted with the host's body grown by
        // `safety.accept_margin_m`, a kept one (the previous fail-safe) is checked without:
        // what was accepted survives the next cycle's small deviations (noise, the others'
        // motion within their bounds) instead of failing by a centimetre and switching to
        // another lane's manoeuvre every cycle (C19).
        let margin = c.accept_margin_m;
        let (cand, path) = check.fail_safe(&plan, commit, margin);
        if cand.conflict.is_none() {
            return self.publish(
                out,
                &path,
                (cand, SafetyVerdict::Verified),
                report,
                scene.now,
                dt,
            );
        }
        report.plan_conflict = cand.conflict;
        let mut best = (cand, path);
        // 2. The previous fail-safe, shifted to now, from the host's state now.
        if let Some(prev) = self.previous.filter(|p| p.start <= scene.now) {
            let shift = libm::round(scene.now.steps_since(prev.start, dt)) as usize;
            if shift < prev.steps {
                let keep = prev.steps - shift;
                let mut shifted = Path {
                    states: [x0; HORIZON + 1],
                    controls: [[0.0; 2]; HORIZON],
                    steps: keep,
                };
                shifted.controls[..keep].copy_from_slice(&prev.controls[shift..prev.steps]);
                let (cand, path) = check.fail_safe(&shifted, keep, 0.0);
                if cand.conflict.is_none() {
                    return self.publish(
                        out,
                        &path,
                        (cand, SafetyVerdict::PreviousFailSafe),
                        report,
                        scene.now,
                        dt,
                    );
                }
                if check.choice.less_bad(&cand, &best.0) {
                    best = (cand, path);
                }
            }
        }
        // 3. A new emergency manoeuvre from now: with the margin, else without it.
        for m in [margin, 0.0] {
            let (cand, path) = check.fail_safe(&plan, 0, m);
            if cand.conflict.is_none() {
                return self.publish(
                    out,
                    &path,
                    (cand, SafetyVerdict::Emergency),
                    report,
                    scene.now,
                    dt,
                );
            }
            if m == 0.0 && check.choice.less_bad(&cand, &best.0) {
                best = (cand, path);
            }
        }
        let (cand, path) = best;
        report.published_conflict = cand.conflict;
        self.publish(
            out,
            &path,
            (cand, SafetyVerdict::NoSafeOption),
            report,
            scene.now,
            dt,
        )
    }

    /// Writes `path` into `out` as the published plan, its candidate and verdict into
    /// the report, and keeps it as the fail-safe to shift next time.
    fn publish(
        &mut self,
        out: &mut Trajectory,
        path: &Path,
        (cand, verdict): (Candidate, SafetyVerdict),
        mut report: SafetyReport,
        now: SimTime,
        dt: f32,
    ) -> SafetyReport {
        path.write(out, dt);
        report.verdict = verdict;
        report.emergency_lane = cand.lane;
        report.road_clamped_steps = cand.clamped;
        self.previous = Some(FailSafe {
            controls: path.controls,
            start: now,
            steps: path.steps,
            lane: cand.lane,
        });
        report
    }
}

/// Lanes in the order the emergency continuation tries them: the nearest, then outward.
fn lane_order(nearest: usize, lanes: usize) -> [usize; MAX_CANDIDATES] {
    let mut order = [nearest; MAX_CANDIDATES];
    let mut n = 1;
    for step in 1..MAX_CANDIDATES {
        for lane in [nearest.checked_add(step), nearest.checked_sub(step)]
            .into_iter()
            .flatten()
        {
            if lane < lanes && n < MAX_CANDIDATES {
                order[n] = lane;
                n += 1;
            }
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_road_constraint_takes_the_host_s_own_width() {
        // C24: a plan drifting toward the left edge at 0.5 m/s. The layer bounds its
        // lateral input from the first d at which the lateral stop would no longer keep
        // the body on the road; for a 2.55 m wide body that d is 0.375 m (the half widths'
        // difference) nearer the centre than for a 1.8 m one.
        let config = PlannerConfig::default();
        let derived = Derived::of(&config);
        let first_clamped = |width: f32| {
            (0..200)
                .map(|i| 3.0 + 0.01 * i as f32)
                .find(|&d0| {
                    let mut st = crate::paper::lane_change();
                    st.count = 1;
                    st.vehicles[0].state = [200.0, d0, 22.0, 0.5, 0.0, 0.0];
                    st.vehicles[0].width = width;
                    let scene = crate::scene::validate(SimTime(0), &st, &config).unwrap();
                    let mut out = rolled_out(&scene, &derived, |_| [0.0, 0.0]);
                    let report = Safety::new().apply(&scene, (&config, &derived), &mut out);
                    report.road_clamped_steps > 0
                })
                .expect("clamped before d = 5")
        };
        let (car, truck) = (first_clamped(1.8), first_clamped(2.55));
        assert!(
            (car - truck - 0.375).abs() <= 0.015,
            "bounded from d = {car} (1.8 m) and {truck} (2.55 m)"
        );
    }

    #[test]
    fn a_lane_change_beside_a_car_that_has_not_seen_it_is_not_verified() {
        // C20, `safety.merge_responsibility`: the host at 22 m/s already moving toward the
        // left lane (0.6 m/s) while braking at 2 m/s^2, as in `dense64` seed 153; a car
        // there 3 m behind it centre to centre (beside it) at 18 m/s. The plan completes
        // the change braking. Taking that car to respond from now (the form before), it
        // falls back and the plan's fail-safe passes; taking it to respond only once the
        // host is in its lane (it may accelerate until then), it does not, and what is
        // published is not that plan.
        let report = |merge: bool| {
            let mut config = PlannerConfig::default();
            config.safety.merge_responsibility = merge;
            let derived = Derived::of(&config);
            let mut st = crate::paper::lane_change();
            st.count = 2;
            st.vehicles[0].state = [200.0, 0.2, 22.0, 0.6, -2.0, 0.5];
            st.vehicles[1].state = [197.0, 3.75, 18.0, 0.0, 0.0, 0.0];
            st.vehicles[1].length = 0.0;
            st.vehicles[1].width = 0.0;
            let scene = crate::scene::validate(SimTime(0), &st, &config).unwrap();
            // Toward the left lane's centre; braking held at 2 m/s^2 down to 20 m/s, then
            // released.
            let mut out = rolled_out(&scene, &derived, |x| {
                let jd = (2.0 * (3.75 - x[D]) - 3.0 * x[VD] - 2.5 * x[AD]).clamp(-1.0, 1.0);
                let hold = if x[VS] > 20.0 {
                    2.0 * (-2.0 - x[AS])
                } else {
                    0.0
                };
                [
                    ((-2.0 * x[AS]).clamp(-3.0, 3.0) + hold).clamp(-3.0, 3.0),
                    jd,
                ]
            });
            Safety::new().apply(&scene, (&config, &derived), &mut out)
        };
        let before = report(false);
        assert_eq!(before.verdict, SafetyVerdict::Verified, "{before:?}");
        let now = report(true);
        assert_ne!(now.verdict, SafetyVerdict::Verified, "{now:?}");
        assert_eq!(now.plan_conflict.map(|c| c.vehicle), Some(1), "{now:?}");
    }

    /// The host's trajectory over the horizon from its state in `scene` under the
    /// feedback law `law` (state -> jerks).
    fn rolled_out(
        scene: &Scene,
        derived: &Derived,
        law: impl Fn(&State) -> [f32; 2],
    ) -> Trajectory {
        let mut out = Trajectory::ZERO;
        let steps = derived.horizon.steps;
        out.steps = steps as u32;
        out.dt = derived.horizon.dt;
        out.states[0] = scene.agents[0].state;
        for k in 0..steps {
            out.controls[k] = law(&out.states[k]);
            out.states[k + 1] = dynamics::step_held(&out.states[k], &out.controls[k], out.dt);
        }
        out
    }

    fn cand(lane: usize, step: usize, host_fault: bool) -> Candidate {
        Candidate {
            lane,
            conflict: Some(Conflict {
                vehicle: 1,
                step,
                speed: 10.0,
                host_fault,
            }),
            clamped: 0,
        }
    }

    #[test]
    fn the_choice_with_no_safe_option_prefers_blameless_then_the_kept_lane_then_later() {
        let free = Candidate {
            lane: 0,
            conflict: None,
            clamped: 0,
        };
        let rule = Choice {
            blameless_steps: 10,
            kept_lane: Some(1),
            hysteresis_steps: 5,
        };
        // Collision-free beats everything.
        assert!(rule.less_bad(&free, &cand(1, 30, false)));
        assert!(!rule.less_bad(&cand(1, 30, false), &free));
        // Blameless counts 10 steps later (on top of the kept lane's 5).
        assert!(rule.less_bad(&cand(0, 10, false), &cand(2, 19, true)));
        assert!(!rule.less_bad(&cand(0, 10, false), &cand(2, 21, true)));
        assert!(rule.less_bad(&cand(1, 10, false), &cand(0, 24, true)));
        assert!(!Choice::LITERAL.less_bad(&cand(0, 10, false), &cand(2, 19, true)));
        // The kept lane holds unless another lane's conflict is more than 5 steps later.
        assert!(rule.less_bad(&cand(1, 20, true), &cand(0, 24, true)));
        assert!(rule.less_bad(&cand(0, 26, true), &cand(1, 20, true)));
        assert!(!Choice::LITERAL.less_bad(&cand(1, 20, true), &cand(0, 24, true)));
    }
}
