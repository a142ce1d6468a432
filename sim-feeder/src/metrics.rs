//! Metrics of a run (the keys of `summary.json`), from the recorded states, the executed
//! inputs and the received plans.
//!
//! Geometry: vehicles are oriented boxes of their own length and width (`states.csv`'s
//! `length` and `width`; 4.8 m x 1.8 m, [`Footprint::CAR`], where a recording has none)
//! centred on `(s, d)` with heading `atan2(d', s')` (0 below 0.5 m/s, where the heading of
//! a noisy standstill means nothing). The road is straight, so Frenet coordinates are
//! Cartesian. "Half widths" and "half lengths" below are the host's and the other's,
//! summed (for two 4.8 m x 1.8 m cars: 1.8 m and 4.8 m).
//!
//! | key | definition |
//! | --- | --- |
//! | `collisions` | contact episodes involving the host: per other vehicle, maximal runs of steps in which the boxes overlap |
//! | `collisions_at_fault`, `collisions_not_at_fault`, `collision_kinds` | the episodes split by who caused them ([`CollisionKind`], judged at the first step of contact) |
//! | `min_safety_distance_m` | C17: min over steps of the centre distance to the nearest vehicle *in conflict* (lateral centre separation < half widths + 1 m); null if none ever was |
//! | `min_center_distance_m` | min centre distance to any vehicle |
//! | `min_footprint_clearance_m` | min distance between the host's box and any other (0 in contact) |
//! | `min_bumper_gap_m` | vehicles in line (lateral separation < half widths): min of abs(ds) - half lengths, ahead or behind |
//! | `min_time_headway_s` | vehicles in line ahead: bumper gap / host speed (host faster than 0.1 m/s) |
//! | `min_ttc_s` | vehicles in line closing in: bumper gap (>= 0) / closing speed, ahead (host faster) or behind (follower faster) |
//! | `time_in_warning_s` | time whose safety distance lies in [8, 15) m (dt per recorded state) |
//! | `time_in_critical_s` | time whose safety distance is below 8 m |
//! | `time_off_road_s` | time the host's body reached beyond a road edge |
//! | `lane_changes` | changes of the lane whose centre band (+-1.875 m) holds the host's centre |
//! | `lane_changes_per_km` | `lane_changes` per km the host drove (its s at the end minus at the start) |
//! | `lane_change_reversals` | lane changes back to the lane left less than 10 s before ([`REVERSAL_S`]); `lane_change_reversals_forced` counts those with a safety override between the two changes |
//! | `time_below_rss_s` | time with the leader in line (the nearest vehicle ahead with lateral centre separation < half widths) closer, bumper to bumper, than the RSS safe distance ([`rss_safe_gap`], [`RSS`]), outside cut-ins (the leader in another lane [`CUT_IN_S`] before, or closer than that distance ever since such a cut-in) |
//! | `min_rss_margin_m` | min over the same steps of bumper gap minus RSS safe distance (negative: closer than RSS allows); null if never a leader in line |
//! | `min_steady_headway_s` | min time headway to the leader in line in steady following: outside cut-ins, the host in its lane for [`CUT_IN_S`], speeds within 1 m/s, abs(s'') of the host < 0.5 m/s^2; null if never |
//! | `final_lane` | that lane at the end: `right`, `center`, `left` |
//! | `lane_change_time_s` | from the onset of the lateral motion that carried the host into another lane (the last time before the crossing that abs(d') rose above 0.1 m/s) to its first time within 0.2 m of the new lane's centre; null if none |
//! | `mean_speed_mps` | mean host speed over the recorded states |
//! | `rms_jerk_lon`, `rms_jerk_lat` | RMS of the executed jerk inputs |
//! | `max_abs_jerk` | max abs executed jerk, either axis (also per axis) |
//! | `max_abs_lat_acc` | max abs d'' of the host |
//! | `prediction_ade_m` | mean over plans, predicted vehicles and steps with a recorded truth of the distance between the most likely predicted candidate and the vehicle's true position |
//! | `prediction_fde_m` | the same at the horizon's last step, for plans whose horizon ends within the run |
//! | `late_trajectories` | steps whose answer did not arrive in time (realtime mode) |
//! | `fallbacks` | received trajectories with status fallback |
//! | `safety_overrides` | received trajectories with status `safety_override` (the planner's plan replaced by the C19 fail-safe) |
//! | `override_rate` | `safety_overrides` / received trajectories (null if none) |
//! | `planner_status_counts` | received trajectories per status |
//! | `compute_ms` | p50, p99, p99.9 and max of the planning calls' wall-clock time |

use std::collections::BTreeMap;

use planner_core::dynamics::{AD, AS, D, S, State, VD, VS};
use planner_core::wire::{StatusCode, Trajectory};
use serde::Serialize;

use crate::scenario::lane_name;

/// A car's footprint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Length, m.
    pub length: f32,
    /// Width, m.
    pub width: f32,
}

impl From<planner_core::dynamics::Body> for Footprint {
    fn from(b: planner_core::dynamics::Body) -> Self {
        Self {
            length: b.length,
            width: b.width,
        }
    }
}

impl Footprint {
    /// The paper's 4.8 m x 1.8 m car.
    pub const CAR: Self = Self {
        length: 4.8,
        width: 1.8,
    };
}

/// Lateral margin of C17 added to the half widths for "in conflict", m.
pub const CONFLICT_MARGIN_M: f32 = 1.0;
/// Safety distance below which it is critical (model.md section 8), m.
pub const CRITICAL_M: f32 = 8.0;
/// Upper end of the warning zone, m.
pub const WARNING_M: f32 = 15.0;
/// A lane change back to the lane left within this time is a reversal, s.
pub const REVERSAL_S: f64 = 10.0;
/// A vehicle that was in another lane this long before is cutting in (and a host that
/// was is cutting in itself), s.
pub const CUT_IN_S: f64 = 3.0;

/// The parameters of the RSS longitudinal safe distance (Shalev-Shwartz et al. 2017,
/// definition 1) used by the metrics, the host as the rear car. They are the defaults of
/// the planner's safety layer (`planner_core::config::SafetyConfig`), fixed here so that
/// the metric does not move with a planner's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RssParams {
    /// Response time of the rear car, s (`safety.other_response_s`).
    pub response_s: f64,
    /// Its acceleration during the response time, m/s^2 (`safety.other_max_accel`).
    pub max_accel: f64,
    /// Its braking after the response time, m/s^2 (`safety.emergency_decel`).
    pub min_brake: f64,
    /// The front car's hardest braking, m/s^2 (`safety.other_max_decel`).
    pub max_brake: f64,
}

/// See [`RssParams`].
pub const RSS: RssParams = RssParams {
    response_s: 0.5,
    max_accel: 1.5,
    min_brake: 6.0,
    max_brake: 8.0,
};

/// RSS's safe longitudinal distance (bumper to bumper) of a rear car at `v_rear` behind
/// a front car at `v_front`, m: `[v_r rho + a rho^2 / 2 + (v_r + rho a)^2 / (2 b_min) -
/// v_f^2 / (2 b_max)]_+`. At 22 m/s behind 22 m/s: 24.1 m (1.1 s).
pub fn rss_safe_gap(v_rear: f64, v_front: f64, p: &RssParams) -> f64 {
    let (vr, vf, rho) = (v_rear.max(0.0), v_front.max(0.0), p.response_s);
    let v_after = vr + rho * p.max_accel;
    (vr * rho + 0.5 * p.max_accel * rho * rho + v_after * v_after / (2.0 * p.min_brake)
        - vf * vf / (2.0 * p.max_brake))
        .max(0.0)
}

/// Who caused a contact, judged at its first step from the two cars' relative position,
/// lateral motion and lane history. A contact is longitudinal when the centres are
/// further apart along the road than across it, each measured in half lengths and half
/// widths.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionKind {
    /// At fault: the host's front into a vehicle ahead that had been in its lane for
    /// [`CUT_IN_S`] and whose distance, if unsafe, did not become so with its cut-in (a
    /// rear-end by the host).
    HostFront,
    /// At fault: a side contact in which the host moved toward the other at least as fast
    /// as the other toward it (the host changing lanes into it or drifting).
    HostSide,
    /// At fault: struck from behind within [`CUT_IN_S`] of the host's own lane change (the
    /// host cut in).
    HostCutIn,
    /// At fault: the host's front into a vehicle that cut in, without the host braking at
    /// RSS's proper response (at least [`PROPER_RESPONSE_DECEL`]) at the contact.
    CutInNoResponse,
    /// Not at fault: struck from behind while keeping its lane.
    StruckRear,
    /// Not at fault: struck from the side by a vehicle moving toward the host faster than
    /// the host toward it.
    StruckSide,
    /// Not at fault: the host's front into a vehicle that cut in (in another lane
    /// [`CUT_IN_S`] before, or closer than RSS's safe distance ever since its cut-in:
    /// RSS's blame time) while the host brakes at RSS's proper response.
    CutInByOther,
}

/// The host's braking that counts as the proper response to a cut-in, m/s^2 (RSS's
/// a_min,brake of the host, 2/3 of its emergency deceleration: the jerk bound takes time
/// to reach the full value).
pub const PROPER_RESPONSE_DECEL: f32 = 4.0;

impl CollisionKind {
    /// Whether the host is to blame.
    pub fn host_at_fault(self) -> bool {
        matches!(
            self,
            Self::HostFront | Self::HostSide | Self::HostCutIn | Self::CutInNoResponse
        )
    }
}

/// Contacts per [`CollisionKind`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CollisionKinds {
    /// See [`CollisionKind::HostFront`].
    pub host_front: u64,
    /// See [`CollisionKind::HostSide`].
    pub host_side: u64,
    /// See [`CollisionKind::HostCutIn`].
    pub host_cut_in: u64,
    /// See [`CollisionKind::CutInNoResponse`].
    pub cut_in_no_response: u64,
    /// See [`CollisionKind::StruckRear`].
    pub struck_rear: u64,
    /// See [`CollisionKind::StruckSide`].
    pub struck_side: u64,
    /// See [`CollisionKind::CutInByOther`].
    pub cut_in_by_other: u64,
}

impl CollisionKinds {
    fn count(&mut self, k: CollisionKind) {
        let c = match k {
            CollisionKind::HostFront => &mut self.host_front,
            CollisionKind::HostSide => &mut self.host_side,
            CollisionKind::HostCutIn => &mut self.host_cut_in,
            CollisionKind::CutInNoResponse => &mut self.cut_in_no_response,
            CollisionKind::StruckRear => &mut self.struck_rear,
            CollisionKind::StruckSide => &mut self.struck_side,
            CollisionKind::CutInByOther => &mut self.cut_in_by_other,
        };
        *c += 1;
    }
}

type P = [f64; 2];

/// Whether any corner of the body of `x`, at the heading of its velocity
/// ([`corners`]), lies beyond a road edge (`|d| > half_width`). The body's width alone
/// (the form before) missed a car angled toward the edge: at 22 m/s and d' = 2 m/s a
/// 4.8 m car reaches 0.2 m further sideways than its half width.
pub fn body_beyond_edge(x: &State, fp: &Footprint, half_width: f32) -> bool {
    corners(x, fp)
        .iter()
        .any(|c| c[1].abs() > f64::from(half_width))
}

/// Corners of the oriented box of a car in state `x`, counter-clockwise.
pub fn corners(x: &State, fp: &Footprint) -> [P; 4] {
    let heading = if x[VS] > 0.5 {
        f64::from(x[VD]).atan2(f64::from(x[VS]))
    } else {
        0.0
    };
    let (sn, cs) = heading.sin_cos();
    let (hl, hw) = (f64::from(fp.length) / 2.0, f64::from(fp.width) / 2.0);
    let c = [f64::from(x[S]), f64::from(x[D])];
    let pt = |a: f64, b: f64| [c[0] + a * cs - b * sn, c[1] + a * sn + b * cs];
    [pt(hl, hw), pt(-hl, hw), pt(-hl, -hw), pt(hl, -hw)]
}

fn project(poly: &[P; 4], axis: P) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for p in poly {
        let v = p[0] * axis[0] + p[1] * axis[1];
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo, hi)
}

fn polys_overlap(a: &[P; 4], b: &[P; 4]) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let p = poly[i];
            let q = poly[(i + 1) % 4];
            let axis = [-(q[1] - p[1]), q[0] - p[0]];
            let (a0, a1) = project(a, axis);
            let (b0, b1) = project(b, axis);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

fn point_segment(p: P, a: P, b: P) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let ap = [p[0] - a[0], p[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        ((ap[0] * ab[0] + ap[1] * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c = [a[0] + t * ab[0] - p[0], a[1] + t * ab[1] - p[1]];
    (c[0] * c[0] + c[1] * c[1]).sqrt()
}

/// Whether the boxes of two vehicles overlap (separating axis test).
pub fn boxes_overlap(a: &State, fa: &Footprint, b: &State, fb: &Footprint) -> bool {
    polys_overlap(&corners(a, fa), &corners(b, fb))
}

/// Distance between the boxes of two vehicles, m; 0 when they overlap.
pub fn footprint_clearance(a: &State, fa: &Footprint, b: &State, fb: &Footprint) -> f64 {
    let pa = corners(a, fa);
    let pb = corners(b, fb);
    if polys_overlap(&pa, &pb) {
        return 0.0;
    }
    let mut best = f64::INFINITY;
    for (x, y) in [(&pa, &pb), (&pb, &pa)] {
        for p in x.iter() {
            for i in 0..4 {
                best = best.min(point_segment(*p, y[i], y[(i + 1) % 4]));
            }
        }
    }
    best
}

/// The host-relative safety quantities of one step (C17).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepSafety {
    /// Centre distance to the nearest vehicle in conflict.
    pub safety_distance: Option<f64>,
    /// Min centre distance.
    pub center_distance: Option<f64>,
    /// Min footprint clearance.
    pub footprint_clearance: Option<f64>,
    /// Min bumper gap in line.
    pub bumper_gap: Option<f64>,
    /// Min time headway to a vehicle in line ahead.
    pub time_headway: Option<f64>,
    /// Min time to collision in line.
    pub ttc: Option<f64>,
}

fn min_opt(a: Option<f64>, b: f64) -> Option<f64> {
    Some(a.map_or(b, |a| a.min(b)))
}

/// The half lengths and half widths of two bodies, summed, m.
pub fn half_sums(a: &Footprint, b: &Footprint) -> (f64, f64) {
    (
        0.5 * (f64::from(a.length) + f64::from(b.length)),
        0.5 * (f64::from(a.width) + f64::from(b.width)),
    )
}

/// Safety quantities of the host `h` with body `hf` against the others (`others`, with
/// their bodies, excludes the host).
pub fn step_safety(h: &State, hf: &Footprint, others: &[(State, Footprint)]) -> StepSafety {
    let mut out = StepSafety::default();
    for (o, of) in others {
        let (half_l, half_w) = half_sums(hf, of);
        let ds = f64::from(o[S]) - f64::from(h[S]);
        let dd = f64::from(o[D]) - f64::from(h[D]);
        let centre = ds.hypot(dd);
        out.center_distance = min_opt(out.center_distance, centre);
        out.footprint_clearance =
            min_opt(out.footprint_clearance, footprint_clearance(h, hf, o, of));
        if dd.abs() < half_w + f64::from(CONFLICT_MARGIN_M) {
            out.safety_distance = min_opt(out.safety_distance, centre);
        }
        if dd.abs() < half_w {
            let gap = ds.abs() - half_l;
            out.bumper_gap = min_opt(out.bumper_gap, gap);
            let (vh, vo) = (f64::from(h[VS]), f64::from(o[VS]));
            let closing = if ds > 0.0 { vh - vo } else { vo - vh };
            if ds > 0.0 && vh > 0.1 {
                out.time_headway = min_opt(out.time_headway, gap.max(0.0) / vh);
            }
            if closing > 1e-3 {
                out.ttc = min_opt(out.ttc, gap.max(0.0) / closing);
            }
        }
    }
    out
}

/// Percentiles and maximum of compute times, ms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ComputeMs {
    /// Median.
    pub p50: Option<f64>,
    /// 99th percentile.
    pub p99: Option<f64>,
    /// 99.9th percentile.
    pub p999: Option<f64>,
    /// Maximum.
    pub max: Option<f64>,
}

/// Received plans per status.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StatusCounts {
    /// Converged.
    pub converged: u64,
    /// Iteration cap.
    pub iteration_cap: u64,
    /// Fallback.
    pub fallback: u64,
    /// Safety override (C19).
    pub safety_override: u64,
    /// Stopped by the caller's budget.
    pub budget_stop: u64,
}

/// `summary.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Seed of the run.
    pub seed: u64,
    /// Planner name.
    pub planner: String,
    /// Who drives the traffic: `idm` or `iupf`.
    pub traffic: String,
    /// Transport: `in-process`, ...
    pub link: String,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Recorded states (steps + 1 unless terminated early).
    pub steps: u64,
    /// Why the run ended: `duration`, `collision`, `end_of_road`, `host_s_max`.
    pub terminated_by: String,
    /// Contact episodes involving the host.
    pub collisions: u64,
    /// Contact episodes between surrounding vehicles (a check of the traffic model).
    pub traffic_collisions: u64,
    /// Whether the host had any contact.
    pub collided: bool,
    /// Contact episodes the host caused ([`CollisionKind::host_at_fault`]).
    pub collisions_at_fault: u64,
    /// Contact episodes the host did not cause.
    pub collisions_not_at_fault: u64,
    /// Contact episodes per kind.
    pub collision_kinds: CollisionKinds,
    /// C17 safety distance, m.
    pub min_safety_distance_m: Option<f64>,
    /// The safety distance never went below 8 m (true when nothing was ever in conflict).
    pub safety_above_critical: bool,
    /// Min centre distance, m.
    pub min_center_distance_m: Option<f64>,
    /// Min footprint clearance, m.
    pub min_footprint_clearance_m: Option<f64>,
    /// Min bumper gap in line, m.
    pub min_bumper_gap_m: Option<f64>,
    /// Min time headway, s.
    pub min_time_headway_s: Option<f64>,
    /// Min time to collision, s.
    pub min_ttc_s: Option<f64>,
    /// Time in the warning zone, s.
    pub time_in_warning_s: f64,
    /// Time below the critical distance, s.
    pub time_in_critical_s: f64,
    /// Time the host's body reached beyond a road edge, s.
    pub time_off_road_s: f64,
    /// Lane changes of the host.
    pub lane_changes: u64,
    /// Lane changes per km driven.
    pub lane_changes_per_km: f64,
    /// Lane changes back within [`REVERSAL_S`].
    pub lane_change_reversals: u64,
    /// Those with a safety override between the two changes.
    pub lane_change_reversals_forced: u64,
    /// Time closer to the leader than RSS's safe distance, outside cut-ins, s.
    pub time_below_rss_s: f64,
    /// Min of bumper gap minus RSS safe distance to the leader, outside cut-ins, m.
    pub min_rss_margin_m: Option<f64>,
    /// Min time headway in steady following, s.
    pub min_steady_headway_s: Option<f64>,
    /// Host's lane at the start.
    pub initial_lane: String,
    /// Host's lane at the end.
    pub final_lane: String,
    /// The host ended in another lane than it started in.
    pub changed_lane: bool,
    /// Duration of the first lane change, s.
    pub lane_change_time_s: Option<f64>,
    /// Mean host speed, m/s.
    pub mean_speed_mps: f64,
    /// RMS executed longitudinal jerk, m/s^3.
    pub rms_jerk_lon: f64,
    /// RMS executed lateral jerk, m/s^3.
    pub rms_jerk_lat: f64,
    /// Max abs executed jerk, either axis, m/s^3.
    pub max_abs_jerk: f64,
    /// Max abs executed longitudinal jerk, m/s^3.
    pub max_abs_jerk_lon: f64,
    /// Max abs executed lateral jerk, m/s^3.
    pub max_abs_jerk_lat: f64,
    /// Max abs lateral acceleration, m/s^2.
    pub max_abs_lat_acc: f64,
    /// Average displacement error of the predictions, m.
    pub prediction_ade_m: Option<f64>,
    /// Final displacement error of the predictions, m.
    pub prediction_fde_m: Option<f64>,
    /// Late trajectories.
    pub late_trajectories: u64,
    /// Received fallbacks.
    pub fallbacks: u64,
    /// Received safety overrides.
    pub safety_overrides: u64,
    /// Safety overrides per received trajectory.
    pub override_rate: Option<f64>,
    /// Received plans per status.
    pub planner_status_counts: StatusCounts,
    /// Rejected input samples.
    pub rejected_inputs: u64,
    /// Steps the host stopped in lane for lack of a valid trajectory.
    pub host_stop_steps: u64,
    /// Times the host started such a stop.
    pub host_stop_incidents: u64,
    /// Compute time of the host's planning calls, ms.
    pub compute_ms: ComputeMs,
}

/// One top-1 prediction of one vehicle.
#[derive(Clone, Debug)]
struct Prediction {
    step: usize,
    id: u32,
    positions: Vec<[f32; 2]>,
}

/// Collects a run's metrics step by step.
#[derive(Debug)]
pub struct Metrics {
    /// The body of a vehicle without one in `bodies`.
    fp: Footprint,
    bodies: BTreeMap<u32, Footprint>,
    dt: f64,
    lanes: planner_core::config::RoadConfig,
    host_id: u32,
    steps: u64,
    contact: BTreeMap<(u32, u32), bool>,
    collisions: u64,
    kinds: CollisionKinds,
    /// Per leader: since when it has been closer than RSS's safe distance, and whether
    /// that began with its cut-in (RSS's blame time).
    unsafe_since: BTreeMap<u32, (usize, bool)>,
    rss_s: f64,
    rss_margin: Option<f64>,
    steady_headway: Option<f64>,
    override_steps: Vec<usize>,
    traffic_collisions: u64,
    safety: StepSafety,
    ever_conflict: bool,
    warning_s: f64,
    critical_s: f64,
    off_road_s: f64,
    host_track: Vec<State>,
    speed_sum: f64,
    jerk2: [f64; 2],
    jerk_max: [f64; 2],
    jerk_n: u64,
    lat_acc_max: f64,
    truth: BTreeMap<u32, Vec<Option<State>>>,
    predictions: Vec<Prediction>,
    late: u64,
    status: StatusCounts,
    rejected: u64,
    stop_steps: u64,
    stop_incidents: u64,
    compute_ns: Vec<u64>,
}

impl Metrics {
    /// For a run with step `dt` on `road`, host `host_id`; every vehicle's body is `fp`
    /// unless [`Self::with_bodies`] says otherwise.
    pub fn new(
        dt: f32,
        road: planner_core::config::RoadConfig,
        host_id: u32,
        fp: Footprint,
    ) -> Self {
        Self {
            fp,
            bodies: BTreeMap::new(),
            // f32 steps to the microsecond (0.1f32 is 0.1 s, not 0.100000001 s).
            dt: (f64::from(dt) * 1e6).round() / 1e6,
            lanes: road,
            host_id,
            steps: 0,
            contact: BTreeMap::new(),
            collisions: 0,
            kinds: CollisionKinds::default(),
            unsafe_since: BTreeMap::new(),
            rss_s: 0.0,
            rss_margin: None,
            steady_headway: None,
            override_steps: Vec::new(),
            traffic_collisions: 0,
            safety: StepSafety::default(),
            ever_conflict: false,
            warning_s: 0.0,
            critical_s: 0.0,
            off_road_s: 0.0,
            host_track: Vec::new(),
            speed_sum: 0.0,
            jerk2: [0.0; 2],
            jerk_max: [0.0; 2],
            jerk_n: 0,
            lat_acc_max: 0.0,
            truth: BTreeMap::new(),
            predictions: Vec::new(),
            late: 0,
            status: StatusCounts::default(),
            rejected: 0,
            stop_steps: 0,
            stop_incidents: 0,
            compute_ns: Vec::new(),
        }
    }

    /// The bodies of these vehicles (by id).
    #[must_use]
    pub fn with_bodies(mut self, bodies: BTreeMap<u32, Footprint>) -> Self {
        self.bodies = bodies;
        self
    }

    /// Vehicle `id`'s body.
    pub fn body(&self, id: u32) -> Footprint {
        self.bodies.get(&id).copied().unwrap_or(self.fp)
    }

    /// Observes the true states of step `step` (`vehicles` as `(id, state)`, the host
    /// among them) and returns the pairs of ids whose contact began now (the host's pairs
    /// first in each pair).
    pub fn observe_states(&mut self, step: usize, vehicles: &[(u32, State)]) -> Vec<(u32, u32)> {
        self.steps += 1;
        let mut new_contacts = Vec::new();
        let Some(&(_, h)) = vehicles.iter().find(|(id, _)| *id == self.host_id) else {
            return new_contacts;
        };
        let hf = self.body(self.host_id);
        let others: Vec<(State, Footprint)> = vehicles
            .iter()
            .filter(|(id, _)| *id != self.host_id)
            .map(|(id, x)| (*x, self.body(*id)))
            .collect();
        let s = step_safety(&h, &hf, &others);
        let fold = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, None) => a,
            (None, b) => b,
        };
        self.safety = StepSafety {
            safety_distance: fold(self.safety.safety_distance, s.safety_distance),
            center_distance: fold(self.safety.center_distance, s.center_distance),
            footprint_clearance: fold(self.safety.footprint_clearance, s.footprint_clearance),
            bumper_gap: fold(self.safety.bumper_gap, s.bumper_gap),
            time_headway: fold(self.safety.time_headway, s.time_headway),
            ttc: fold(self.safety.ttc, s.ttc),
        };
        if let Some(d) = s.safety_distance {
            self.ever_conflict = true;
            if d < f64::from(CRITICAL_M) {
                self.critical_s += self.dt;
            } else if d < f64::from(WARNING_M) {
                self.warning_s += self.dt;
            }
        }
        // Contact episodes, every pair (each body looked up once per step).
        let bodies: Vec<Footprint> = vehicles.iter().map(|(id, _)| self.body(*id)).collect();
        for i in 0..vehicles.len() {
            for j in 0..i {
                let (a, xa) = vehicles[i];
                let (b, xb) = vehicles[j];
                let key = (a.min(b), a.max(b));
                let now = boxes_overlap(&xa, &bodies[i], &xb, &bodies[j]);
                let before = self.contact.get(&key).copied().unwrap_or(false);
                if now && !before {
                    if a == self.host_id || b == self.host_id {
                        self.collisions += 1;
                        let (other, xo) = if a == self.host_id { (b, xb) } else { (a, xa) };
                        let kind = self.classify(step, &h, other, &xo);
                        self.kinds.count(kind);
                        new_contacts.push((self.host_id, other));
                    } else {
                        self.traffic_collisions += 1;
                        new_contacts.push(key);
                    }
                }
                self.contact.insert(key, now);
            }
        }
        if body_beyond_edge(&h, &hf, self.lanes.half_width()) {
            self.off_road_s += self.dt;
        }
        self.host_track.push(h);
        self.speed_sum += f64::from(h[VS]);
        self.lat_acc_max = self.lat_acc_max.max(f64::from(h[AD]).abs());
        for (id, x) in vehicles {
            let track = self.truth.entry(*id).or_default();
            track.resize(step, None);
            track.push(Some(*x));
        }
        self.observe_following(step, &h, vehicles);
        new_contacts
    }

    /// The lane of vehicle `id` `ago` seconds before `step` (its earliest recorded lane if
    /// the run is younger).
    fn lane_ago(&self, id: u32, step: usize, ago: f64) -> Option<usize> {
        let track = self.truth.get(&id)?;
        let back = (ago / self.dt).round() as usize;
        let k = step.saturating_sub(back);
        let x = track[k.min(track.len().saturating_sub(1))..]
            .iter()
            .flatten()
            .next()?;
        Some(self.lanes.lane_of(x[D]))
    }

    /// Whether vehicle `id` was in another lane than `lane` at some step of the last
    /// [`CUT_IN_S`] before `step`.
    fn entered_lane_recently(&self, id: u32, step: usize, lane: usize) -> bool {
        let n = (CUT_IN_S / self.dt).round() as usize;
        (0..=n).any(|k| {
            self.lane_ago(id, step, k as f64 * self.dt)
                .is_some_and(|l| l != lane)
        })
    }

    /// Who caused the contact of the host `h` with `other` in state `xo` beginning at
    /// `step` ([`CollisionKind`]). Uses the lane histories up to the previous step.
    fn classify(&self, step: usize, h: &State, other: u32, xo: &State) -> CollisionKind {
        let ds = f64::from(xo[S] - h[S]);
        let dd = f64::from(xo[D] - h[D]);
        let (half_l, half_w) = half_sums(&self.body(self.host_id), &self.body(other));
        let longitudinal = ds.abs() / half_l >= dd.abs() / half_w;
        let host_lane = self.lanes.lane_of(h[D]);
        if longitudinal {
            if ds < 0.0 {
                if self.entered_lane_recently(self.host_id, step, host_lane) {
                    CollisionKind::HostCutIn
                } else {
                    CollisionKind::StruckRear
                }
            } else if self.entered_lane_recently(other, step, host_lane)
                || self
                    .unsafe_since
                    .get(&other)
                    .is_some_and(|(_, cut_in)| *cut_in)
            {
                if h[AS] <= -PROPER_RESPONSE_DECEL || h[VS] < 0.5 {
                    CollisionKind::CutInByOther
                } else {
                    CollisionKind::CutInNoResponse
                }
            } else {
                CollisionKind::HostFront
            }
        } else {
            let toward = dd.signum();
            let host_toward = f64::from(h[VD]) * toward;
            let other_toward = -f64::from(xo[VD]) * toward;
            if host_toward >= other_toward {
                CollisionKind::HostSide
            } else {
                CollisionKind::StruckSide
            }
        }
    }

    /// The RSS distance and the steady-following headway to the leader in line.
    fn observe_following(&mut self, step: usize, h: &State, vehicles: &[(u32, State)]) {
        let hf = self.body(self.host_id);
        let leader = vehicles
            .iter()
            .filter(|(id, x)| {
                let half_w = half_sums(&hf, &self.body(*id)).1;
                *id != self.host_id && x[S] > h[S] && f64::from(x[D] - h[D]).abs() < half_w
            })
            .min_by(|a, b| a.1[S].total_cmp(&b.1[S]));
        let Some(&(id, l)) = leader else {
            self.unsafe_since.clear();
            return;
        };
        self.unsafe_since.retain(|k, _| *k == id);
        let host_lane = self.lanes.lane_of(h[D]);
        let gap = f64::from(l[S] - h[S]) - half_sums(&hf, &self.body(id)).0;
        let (vh, vl) = (f64::from(h[VS]), f64::from(l[VS]));
        let margin = gap - rss_safe_gap(vh, vl, &RSS);
        // RSS's blame time: the unsafe distance began with a cut-in, and until it is
        // safe again the cutter is to blame for it (if the host brakes properly).
        let cut_in = self.entered_lane_recently(id, step, host_lane);
        if margin < 0.0 {
            self.unsafe_since.entry(id).or_insert((step, cut_in));
        } else {
            self.unsafe_since.remove(&id);
        }
        if cut_in || self.unsafe_since.get(&id).is_some_and(|(_, c)| *c) {
            return; // a cut-in: RSS gives the cutter the blame, not the follower
        }
        self.rss_margin = min_opt(self.rss_margin, margin);
        if margin < 0.0 {
            self.rss_s += self.dt;
        }
        let steady = !self.entered_lane_recently(self.host_id, step, host_lane)
            && (vh - vl).abs() < 1.0
            && h[AS].abs() < 0.5
            && vh > 1.0;
        if steady {
            self.steady_headway = min_opt(self.steady_headway, gap.max(0.0) / vh);
        }
    }

    /// Whether the host is in contact with anything now.
    pub fn host_in_contact(&self) -> bool {
        self.contact
            .iter()
            .any(|((a, b), c)| *c && (*a == self.host_id || *b == self.host_id))
    }

    /// Observes the host's executed input.
    pub fn observe_input(&mut self, u: [f32; 2], stopping: bool, stop_started: bool) {
        for i in 0..2 {
            let x = f64::from(u[i]);
            self.jerk2[i] += x * x;
            self.jerk_max[i] = self.jerk_max[i].max(x.abs());
        }
        self.jerk_n += 1;
        if stopping {
            self.stop_steps += 1;
        }
        if stop_started {
            self.stop_incidents += 1;
        }
    }

    /// Observes a received host trajectory made at step `step`.
    pub fn observe_plan(&mut self, step: usize, t: &Trajectory) {
        self.observe_status(step, t.status_code());
        if t.status_code() == Some(StatusCode::Fallback) {
            return;
        }
        let steps = (t.steps as usize).min(planner_core::HORIZON);
        let n = (t.prediction_count as usize).min(planner_core::MAX_VEHICLES);
        for p in &t.predictions[..n] {
            let lane = (p.likely_lane as usize).min(planner_core::MAX_CANDIDATES - 1);
            self.predictions.push(Prediction {
                step,
                id: p.id,
                positions: p.positions[lane][..=steps].to_vec(),
            });
        }
    }

    /// Counts a received trajectory of status `code` made at step `step` (`None`: an
    /// unknown code, counted as a fallback).
    pub fn observe_status(&mut self, step: usize, code: Option<StatusCode>) {
        match code {
            Some(StatusCode::Converged) => self.status.converged += 1,
            Some(StatusCode::IterationCap) => self.status.iteration_cap += 1,
            Some(StatusCode::SafetyOverride) => {
                self.status.safety_override += 1;
                self.override_steps.push(step);
            }
            Some(StatusCode::BudgetStop) => self.status.budget_stop += 1,
            Some(StatusCode::Fallback) | None => self.status.fallback += 1,
        }
    }

    /// Counts a rejected input.
    pub fn observe_rejection(&mut self) {
        self.rejected += 1;
    }

    /// Counts a late trajectory.
    pub fn observe_late(&mut self) {
        self.late += 1;
    }

    /// Records a planning call's compute time.
    pub fn observe_compute(&mut self, ns: u64) {
        self.compute_ns.push(ns);
    }

    fn prediction_errors(&self) -> (Option<f64>, Option<f64>) {
        let mut ade = (0.0, 0u64);
        let mut fde = (0.0, 0u64);
        for p in &self.predictions {
            let Some(track) = self.truth.get(&p.id) else {
                continue;
            };
            let last = p.positions.len() - 1;
            for (m, xy) in p.positions.iter().enumerate().skip(1) {
                let Some(Some(truth)) = track.get(p.step + m) else {
                    continue;
                };
                let e = f64::from(xy[0] - truth[S]).hypot(f64::from(xy[1] - truth[D]));
                ade.0 += e;
                ade.1 += 1;
                if m == last {
                    fde.0 += e;
                    fde.1 += 1;
                }
            }
        }
        let mean = |(s, n): (f64, u64)| (n > 0).then(|| s / n as f64);
        (mean(ade), mean(fde))
    }

    fn lane_change_time(&self) -> Option<f64> {
        let track = &self.host_track;
        let first = track.first()?;
        let lane0 = self.lanes.lane_of(first[D]);
        let cross = track
            .iter()
            .position(|x| self.lanes.lane_of(x[D]) != lane0)?;
        let new_lane = self.lanes.lane_of(track[cross][D]);
        let centre = self.lanes.lane_center(new_lane);
        let onset = (0..cross)
            .rev()
            .find(|&k| f64::from(track[k][VD]).abs() <= 0.1)
            .map_or(0, |k| k + 1);
        let done = (cross..track.len()).find(|&k| (track[k][D] - centre).abs() < 0.2)?;
        Some(to_us((done - onset) as f64 * self.dt))
    }

    /// The summary (identity fields left for the caller).
    pub fn finish(&self) -> Summary {
        let lanes: Vec<usize> = self
            .host_track
            .iter()
            .map(|x| self.lanes.lane_of(x[D]))
            .collect();
        let changes: Vec<(usize, usize, usize)> = lanes
            .windows(2)
            .enumerate()
            .filter(|(_, w)| w[0] != w[1])
            .map(|(k, w)| (k + 1, w[0], w[1]))
            .collect();
        let lane_changes = changes.len() as u64;
        let within = (REVERSAL_S / self.dt).round() as usize;
        let reversals: Vec<(usize, usize)> = changes
            .windows(2)
            .filter(|w| w[1].2 == w[0].1 && w[1].0 - w[0].0 < within)
            .map(|w| (w[0].0, w[1].0))
            .collect();
        let forced = reversals
            .iter()
            .filter(|(a, b)| self.override_steps.iter().any(|k| (*a..=*b).contains(k)))
            .count() as u64;
        let km = match (self.host_track.first(), self.host_track.last()) {
            (Some(a), Some(b)) => f64::from(b[S] - a[S]).max(0.0) / 1000.0,
            _ => 0.0,
        };
        let plans = self.status.converged
            + self.status.iteration_cap
            + self.status.fallback
            + self.status.safety_override
            + self.status.budget_stop;
        let at_fault = [
            self.kinds.host_front,
            self.kinds.host_side,
            self.kinds.host_cut_in,
            self.kinds.cut_in_no_response,
        ]
        .iter()
        .sum::<u64>();
        let n = self.host_track.len().max(1) as f64;
        let jn = self.jerk_n.max(1) as f64;
        let (ade, fde) = self.prediction_errors();
        let mut ms: Vec<f64> = self.compute_ns.iter().map(|x| *x as f64 * 1e-6).collect();
        ms.sort_by(f64::total_cmp);
        let first_lane = lanes.first().copied().unwrap_or(0);
        let last_lane = lanes.last().copied().unwrap_or(0);
        Summary {
            steps: self.steps,
            collisions: self.collisions,
            traffic_collisions: self.traffic_collisions,
            collided: self.collisions > 0,
            collisions_at_fault: at_fault,
            collisions_not_at_fault: self.collisions - at_fault,
            collision_kinds: self.kinds,
            min_safety_distance_m: self.safety.safety_distance,
            safety_above_critical: self
                .safety
                .safety_distance
                .is_none_or(|d| d >= f64::from(CRITICAL_M)),
            min_center_distance_m: self.safety.center_distance,
            min_footprint_clearance_m: self.safety.footprint_clearance,
            min_bumper_gap_m: self.safety.bumper_gap,
            min_time_headway_s: self.safety.time_headway,
            min_ttc_s: self.safety.ttc,
            time_in_warning_s: to_us(self.warning_s),
            time_in_critical_s: to_us(self.critical_s),
            time_off_road_s: to_us(self.off_road_s),
            lane_changes,
            lane_changes_per_km: if km > 0.0 {
                lane_changes as f64 / km
            } else {
                0.0
            },
            lane_change_reversals: reversals.len() as u64,
            lane_change_reversals_forced: forced,
            time_below_rss_s: to_us(self.rss_s),
            min_rss_margin_m: self.rss_margin,
            min_steady_headway_s: self.steady_headway,
            initial_lane: lane_name(first_lane, self.lanes.lanes),
            final_lane: lane_name(last_lane, self.lanes.lanes),
            changed_lane: first_lane != last_lane,
            lane_change_time_s: self.lane_change_time(),
            mean_speed_mps: self.speed_sum / n,
            rms_jerk_lon: (self.jerk2[0] / jn).sqrt(),
            rms_jerk_lat: (self.jerk2[1] / jn).sqrt(),
            max_abs_jerk: self.jerk_max[0].max(self.jerk_max[1]),
            max_abs_jerk_lon: self.jerk_max[0],
            max_abs_jerk_lat: self.jerk_max[1],
            max_abs_lat_acc: self.lat_acc_max,
            prediction_ade_m: ade,
            prediction_fde_m: fde,
            late_trajectories: self.late,
            fallbacks: self.status.fallback,
            safety_overrides: self.status.safety_override,
            override_rate: (plans > 0).then(|| self.status.safety_override as f64 / plans as f64),
            planner_status_counts: self.status,
            rejected_inputs: self.rejected,
            host_stop_steps: self.stop_steps,
            host_stop_incidents: self.stop_incidents,
            compute_ms: ComputeMs {
                p50: percentile(&ms, 50.0),
                p99: percentile(&ms, 99.0),
                p999: percentile(&ms, 99.9),
                max: ms.last().copied(),
            },
            ..Summary::default()
        }
    }
}

/// A time, s, rounded to the microsecond: sums of 0.1 s steps print as 1.6, not as
/// 1.6000000000000003.
fn to_us(t: f64) -> f64 {
    (t * 1e6).round() / 1e6
}

/// The `q`-th percentile of sorted values, linear interpolation between closest ranks
/// (numpy's default); `None` for no values.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let h = (n - 1) as f64 * q / 100.0;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    Some(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

#[cfg(test)]
mod tests {

    #[test]
    fn off_road_is_judged_with_the_body_at_its_heading() {
        let fp = Footprint::CAR;
        let h = 5.625;
        // Along the road, 0.1 m inside the edge with its half width: on the road.
        assert!(!body_beyond_edge(
            &[0.0, 4.625, 22.0, 0.0, 0.0, 0.0],
            &fp,
            h
        ));
        // The same place heading toward the edge at 2 m/s: a front corner is beyond it.
        assert!(body_beyond_edge(&[0.0, 4.625, 22.0, 2.0, 0.0, 0.0], &fp, h));
        // Heading away from the right edge at the mirrored place: beyond on the other side.
        assert!(body_beyond_edge(
            &[0.0, -4.625, 22.0, 2.0, 0.0, 0.0],
            &fp,
            h
        ));
        assert!(!body_beyond_edge(&[0.0, 0.0, 22.0, 2.0, 0.0, 0.0], &fp, h));
    }

    use super::*;
    use planner_core::config::RoadConfig;

    const FP: Footprint = Footprint::CAR;

    fn x(s: f32, d: f32, v: f32) -> State {
        [s, d, v, 0.0, 0.0, 0.0]
    }

    /// Runs hand-made tracks (host id 0) through the metrics.
    fn run(tracks: &[(u32, Vec<State>)]) -> Summary {
        run_with(tracks, BTreeMap::new())
    }

    /// [`run`] with these bodies (the others 4.8 m x 1.8 m).
    fn run_with(tracks: &[(u32, Vec<State>)], bodies: BTreeMap<u32, Footprint>) -> Summary {
        let mut m = Metrics::new(0.1, RoadConfig::default(), 0, FP).with_bodies(bodies);
        let n = tracks[0].1.len();
        for k in 0..n {
            let vs: Vec<(u32, State)> = tracks.iter().map(|(id, t)| (*id, t[k])).collect();
            m.observe_states(k, &vs);
        }
        m.finish()
    }

    fn straight(s0: f32, d: f32, v: f32, n: usize) -> Vec<State> {
        (0..n).map(|k| x(s0 + v * 0.1 * k as f32, d, v)).collect()
    }

    #[test]
    fn boxes_and_clearance() {
        assert!(boxes_overlap(
            &x(0.0, 0.0, 20.0),
            &FP,
            &x(4.7, 0.0, 20.0),
            &FP
        ));
        assert!(!boxes_overlap(
            &x(0.0, 0.0, 20.0),
            &FP,
            &x(4.9, 0.0, 20.0),
            &FP
        ));
        assert!(
            (footprint_clearance(&x(0.0, 0.0, 20.0), &FP, &x(10.0, 0.0, 20.0), &FP) - 5.2).abs()
                < 1e-6
        );
        assert!(
            (footprint_clearance(&x(0.0, 0.0, 20.0), &FP, &x(0.0, 3.75, 20.0), &FP) - 1.95).abs()
                < 1e-6
        );
        // A car turning (heading 10 degrees) reaches further sideways.
        let turning = [0.0, 1.9, 20.0, 20.0 * 10f32.to_radians().tan(), 0.0, 0.0];
        assert!(boxes_overlap(&x(0.0, 0.0, 20.0), &FP, &turning, &FP));
        assert!(!boxes_overlap(
            &x(0.0, 0.0, 20.0),
            &FP,
            &x(0.0, 1.9, 20.0),
            &FP
        ));
    }

    #[test]
    fn passing_side_by_side_one_lane_over_is_no_conflict() {
        // Host at 25 m/s passes a car at 15 m/s one lane to the right.
        let s = run(&[
            (0, straight(150.0, 0.0, 25.0, 150)),
            (1, straight(200.0, -3.75, 15.0, 150)),
        ]);
        assert_eq!(s.min_safety_distance_m, None, "never in conflict");
        assert!(s.safety_above_critical);
        assert!((s.min_center_distance_m.unwrap() - 3.75).abs() < 0.2);
        assert_eq!(s.collisions, 0);
        assert!(s.min_footprint_clearance_m.unwrap() > 1.9);
        assert_eq!(s.min_bumper_gap_m, None, "not in line");
        assert_eq!(s.time_in_warning_s, 0.0);
        assert_eq!(s.lane_changes, 0);
        assert_eq!(s.final_lane, "center");
    }

    #[test]
    fn a_three_centimetre_squeeze_is_flagged() {
        // Lateral centre separation 1.83 m: 3 cm between the bodies while passing.
        let s = run(&[
            (0, straight(150.0, 0.0, 25.0, 150)),
            (1, straight(200.0, -1.83, 15.0, 150)),
        ]);
        assert_eq!(s.collisions, 0);
        let clearance = s.min_footprint_clearance_m.unwrap();
        assert!((clearance - 0.03).abs() < 1e-3, "{clearance}");
        let safety = s.min_safety_distance_m.unwrap();
        assert!(
            safety < 2.0,
            "in conflict at a 1.83 m centre distance: {safety}"
        );
        assert!(!s.safety_above_critical);
        assert!(s.time_in_critical_s > 0.0);
        assert_eq!(s.min_bumper_gap_m, None, "1.83 m apart is not in line");
    }

    #[test]
    fn following_gives_gap_headway_and_ttc() {
        // Host at 25 m/s closes on a leader at 20 m/s, 40 m ahead (centre to centre).
        let s = run(&[
            (0, straight(100.0, 0.0, 25.0, 2)),
            (1, straight(140.0, 0.0, 20.0, 2)),
        ]);
        assert!((s.min_bumper_gap_m.unwrap() - 34.7).abs() < 1e-3);
        assert!((s.min_time_headway_s.unwrap() - 34.7 / 25.0).abs() < 1e-3);
        assert!((s.min_ttc_s.unwrap() - 34.7 / 5.0).abs() < 1e-3);
        assert!((s.min_safety_distance_m.unwrap() - 39.5).abs() < 1e-3);
        // Nobody closing: no TTC.
        let s = run(&[
            (0, straight(100.0, 0.0, 20.0, 2)),
            (1, straight(140.0, 0.0, 25.0, 2)),
        ]);
        assert_eq!(s.min_ttc_s, None);
    }

    #[test]
    fn every_vehicle_is_measured_with_its_own_body() {
        let truck = Footprint {
            length: 16.5,
            width: 2.55,
        };
        // The same tracks as above behind a 16.5 m truck: the gap is 5.85 m shorter
        // (half of 16.5 - 4.8), the conflict band 0.375 m wider.
        let tracks = [
            (0, straight(100.0, 0.0, 25.0, 2)),
            (1, straight(140.0, 0.0, 20.0, 2)),
        ];
        let s = run_with(&tracks, BTreeMap::from([(1, truck)]));
        assert!((s.min_bumper_gap_m.unwrap() - (34.7 - 5.85)).abs() < 1e-3);
        // 1.83 m to the side: clear of a car, in line with (and touching) a truck.
        let beside = [
            (0, straight(150.0, 0.0, 25.0, 150)),
            (1, straight(200.0, -1.83, 15.0, 150)),
        ];
        assert_eq!(run(&beside).collisions, 0);
        let s = run_with(&beside, BTreeMap::from([(1, truck)]));
        assert_eq!(s.collisions, 1, "the truck's body reaches 1.275 m sideways");
        // A wide host on a car's track is off the road where a car is not.
        let edge = [(0, straight(0.0, 4.6, 25.0, 10))];
        assert_eq!(run(&edge).time_off_road_s, 0.0);
        let s = run_with(&edge, BTreeMap::from([(0, truck)]));
        assert!(s.time_off_road_s > 0.9, "{}", s.time_off_road_s);
    }

    #[test]
    fn contact_episodes_are_counted_once_each() {
        let mut host = straight(100.0, 0.0, 20.0, 30);
        let other = straight(110.0, 0.0, 20.0, 30);
        for (k, h) in host.iter_mut().enumerate() {
            if (5..10).contains(&k) || (20..22).contains(&k) {
                h[S] += 8.0; // bumps into the leader twice
            }
        }
        let s = run(&[(0, host), (1, other)]);
        assert_eq!(s.collisions, 2);
        assert!(s.collided);
        assert_eq!(s.min_footprint_clearance_m, Some(0.0));
    }

    #[test]
    fn lane_change_is_counted_and_timed() {
        // 1 s straight, then a 5 s smooth change to the left lane, then 2 s straight.
        let mut track = Vec::new();
        for k in 0..=80 {
            let t = k as f32 * 0.1;
            let tau = ((t - 1.0) / 5.0).clamp(0.0, 1.0);
            let shape = 10.0 * tau.powi(3) - 15.0 * tau.powi(4) + 6.0 * tau.powi(5);
            let dshape = (30.0 * tau.powi(2) - 60.0 * tau.powi(3) + 30.0 * tau.powi(4)) / 5.0;
            track.push([
                200.0 + 22.0 * t,
                3.75 * shape,
                22.0,
                3.75 * dshape,
                0.0,
                0.0,
            ]);
        }
        let s = run(&[(0, track)]);
        assert_eq!(s.lane_changes, 1);
        assert_eq!(s.final_lane, "left");
        assert!(s.changed_lane);
        let t = s.lane_change_time_s.unwrap();
        assert!(t > 3.5 && t < 5.0, "{t}");
        assert_eq!(s.min_center_distance_m, None, "alone on the road");
    }

    #[test]
    fn perfect_predictions_have_zero_error() {
        let mut m = Metrics::new(0.1, RoadConfig::default(), 0, FP);
        let other = straight(150.0, 3.75, 20.0, 100);
        let mut t = Box::new(Trajectory::ZERO);
        t.status = StatusCode::Converged as u32;
        t.steps = 10;
        t.prediction_count = 1;
        t.predictions[0].id = 1;
        t.predictions[0].likely_lane = 2;
        for kk in 0..=10 {
            t.predictions[0].positions[2][kk] = [other[kk][S], other[kk][D]];
        }
        m.observe_plan(0, &t);
        for k in 0..100 {
            m.observe_states(k, &[(0, x(0.0, 0.0, 0.0)), (1, other[k])]);
        }
        let s = m.finish();
        assert_eq!(s.prediction_ade_m, Some(0.0));
        assert_eq!(s.prediction_fde_m, Some(0.0));
        assert_eq!(s.planner_status_counts.converged, 1);
    }

    #[test]
    fn rss_safe_gap_follows_definition_1() {
        // 22 m/s behind 22 m/s: 11 + 0.1875 + 22.75^2 / 12 - 22^2 / 16.
        let g = rss_safe_gap(22.0, 22.0, &RSS);
        assert!((g - (11.0 + 0.1875 + 22.75f64.powi(2) / 12.0 - 30.25)).abs() < 1e-9);
        // A much faster front car needs no distance; a stopped front car the whole stop.
        assert_eq!(rss_safe_gap(10.0, 40.0, &RSS), 0.0);
        assert!(rss_safe_gap(20.0, 0.0, &RSS) > 20.0f64.powi(2) / 12.0);
    }

    /// The kind of the one contact of a host track with another track.
    fn kind(host: Vec<State>, other: Vec<State>) -> CollisionKinds {
        let s = run(&[(0, host), (1, other)]);
        assert_eq!(s.collisions, 1, "{s:?}");
        s.collision_kinds
    }

    #[test]
    fn collisions_are_split_by_who_caused_them() {
        // The host runs into a leader that kept its lane: the host's fault.
        let k = kind(
            straight(100.0, 0.0, 25.0, 50),
            straight(120.0, 0.0, 20.0, 50),
        );
        assert_eq!(k.host_front, 1);
        // A faster car runs into the host from behind in its lane: not the host's.
        let k = kind(
            straight(120.0, 0.0, 20.0, 50),
            straight(100.0, 0.0, 25.0, 50),
        );
        assert_eq!(k.struck_rear, 1);
        // A car beside the host moves over into it while the host keeps its lane.
        let mut other = straight(100.0, 3.75, 20.0, 40);
        for (k, x) in other.iter_mut().enumerate() {
            x[D] = 3.75 - 0.1 * k as f32;
            x[VD] = -1.0;
        }
        let k = kind(straight(100.0, 0.0, 20.0, 40), other.clone());
        assert_eq!(k.struck_side, 1);
        // The same with the roles swapped: the host moved into the car.
        let mut host = other;
        for x in &mut host {
            x[D] = -x[D];
            x[VD] = 1.0;
        }
        let k = kind(host, straight(100.0, 0.0, 20.0, 40));
        assert_eq!(k.host_side, 1);
    }

    #[test]
    fn a_cut_in_is_the_cutters_fault_only_if_the_host_brakes() {
        // A car cuts in from the left lane 16 m ahead (centre to centre), 5 m/s slower,
        // done in 1.9 s: the contact is with its rear, 2.2 s after the cut-in began.
        let cutter = |k: usize| {
            let t = k as f32 * 0.1;
            let d = (3.75 - 2.0 * t).max(0.0);
            [
                116.0 + 15.0 * t,
                d,
                15.0,
                if d > 0.0 { -2.0 } else { 0.0 },
                0.0,
                0.0,
            ]
        };
        let other: Vec<State> = (0..30).map(cutter).collect();
        let coasting = straight(100.0, 0.0, 20.0, 30);
        let k = kind(coasting.clone(), other.clone());
        assert_eq!(k.cut_in_no_response, 1, "the host did not brake");
        let mut braking = coasting;
        for x in &mut braking {
            x[AS] = -5.0;
        }
        let k = kind(braking, other);
        assert_eq!(k.cut_in_by_other, 1);
    }

    #[test]
    fn a_cut_in_that_never_gets_a_safe_distance_stays_the_cutters() {
        // The cutter is in the host's lane after 1.9 s, 5 m ahead and slower, and the
        // contact comes 4 s later: past CUT_IN_S, but never at RSS's safe distance.
        let cutter: Vec<State> = (0..70)
            .map(|k| {
                let t = k as f32 * 0.1;
                let d = (3.75 - 2.0 * t).max(0.0);
                [
                    110.0 + 20.0 * t,
                    d,
                    20.0,
                    if d > 0.0 { -2.0 } else { 0.0 },
                    0.0,
                    0.0,
                ]
            })
            .collect();
        let mut host = straight(100.0, 0.0, 20.0, 70);
        for (k, x) in host.iter_mut().enumerate().skip(30) {
            x[S] += 0.012 * ((k - 30) * (k - 30)) as f32;
            x[AS] = -5.0;
        }
        let k = kind(host, cutter);
        assert_eq!(k.cut_in_by_other, 1, "{k:?}");
    }

    #[test]
    fn following_closer_than_rss_is_timed_and_reversals_counted() {
        // 10 m behind a leader at the same 22 m/s: RSS wants 24 m, steady headway 0.45 s.
        let s = run(&[
            (0, straight(100.0, 0.0, 22.0, 20)),
            (1, straight(114.8, 0.0, 22.0, 20)),
        ]);
        assert!(
            (s.time_below_rss_s - 2.0).abs() < 1e-9,
            "{}",
            s.time_below_rss_s
        );
        assert!(s.min_rss_margin_m.unwrap() < -10.0);
        assert!((s.min_steady_headway_s.unwrap() - 10.0 / 22.0).abs() < 1e-3);
        // Into the left lane and back after 2 s: one reversal, 2 changes.
        let mut track = straight(0.0, 0.0, 20.0, 60);
        for x in &mut track[20..40] {
            x[D] = 3.75;
        }
        let s = run(&[(0, track)]);
        assert_eq!((s.lane_changes, s.lane_change_reversals), (2, 1));
        assert!((s.lane_changes_per_km - 2.0 / (59.0 * 2.0 / 1000.0)).abs() < 1e-6);
    }

    #[test]
    fn percentiles_interpolate() {
        let v: Vec<f64> = (1..=5).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), Some(3.0));
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 100.0), Some(5.0));
        assert_eq!(percentile(&v, 25.0), Some(2.0));
        assert_eq!(percentile(&[], 50.0), None);
    }
}
