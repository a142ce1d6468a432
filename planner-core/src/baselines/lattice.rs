//! `lattice`: optimal trajectories in the Frenet frame after Werling, Ziegler, Kammel,
//! Thrun, "Optimal trajectory generation for dynamic street scenarios in a Frenet frame",
//! ICRA 2010 (the classic optimisation baseline).
//!
//! **Lateral set** (their high-speed mode, d over time): for every lane, every end offset
//! `o` from its centre (`lateral_offsets` values `lateral_offset_step_m` apart, centred on
//! 0) and every end time `T` (`durations` values in `[t_min_s, t_max_s]`), the quintic
//! `d(t)` from the current `(d, d', d'')` to `(centre + o, 0, 0)` at `T`, held after `T`.
//! Its cost is `J_lat = k_jerk int d'''^2 + k_time T + k_offset o^2` (the paper's
//! `C_d = k_j J_t + k_t T + k_d d_1^2` with `d_1` the end offset from the centre line of the
//! lane the candidate targets).
//!
//! **Longitudinal set** (their velocity keeping): for every target speed (`speeds` values
//! `v_des + speed_step_mps (1 - j)`, clamped to `[0, v_max]`: one above the desired speed,
//! then downward, so that slowing behind a leader is in the set) and every `T`, the quartic
//! `s(t)` from `(s, s', s'')` to `(v_1, 0)` at `T` (free end position), held at constant
//! speed after `T`. Its cost is `J_lon = k_jerk int s'''^2 + k_time T + k_speed (v_1 -
//! v_des)^2`.
//!
//! **Combination.** Every lateral with every longitudinal candidate, total cost
//! `k_lat J_lat + k_lon J_lon`, examined in increasing cost (the paper's order): the first
//! one that is feasible and collision-free is executed.
//!
//! **This crate's dynamics.** Each polynomial is turned into the per-step jerk
//! `(a(t_{k+1}) - a_k) / dt` (the mean jerk of the step, so the discrete acceleration
//! follows the polynomial's at every step), projected on the input box (eq. 2), and rolled
//! out with [`dynamics::step`]. The two axes of the triple integrator are independent, so
//! each candidate is rolled out once per axis and a combination is the pair of its axes,
//! bit for bit the trajectory that is finally executed: every check below is made on the
//! executed discrete states, and states and inputs of the output agree exactly. Jerks and
//! integrals are those of the discrete inputs (`int j^2 = sum_k j_k^2 dt`).
//!
//! **Feasibility** ([`StateLimits`], C1, and eq. 2): no step's jerk outside the input box
//! (before projection), speed in `[0, v_max]`, acceleration in `[-a_brake, a_acc]`,
//! `|d''| <= a_lat`, the body within the road edges, `|d'| <= s' tan(psi_max)`, each at
//! steps `1..=H` and up to a tolerance of 1e-3 beyond what the initial state already
//! violates (a plan cannot undo its start). **Collisions**: against the constant-velocity
//! predictions of every other vehicle, as oriented boxes of the car size (heading from
//! the velocity), the host's grown by `margin_lon_m` along and `margin_lat_m` across its
//! heading, separating-axis test at steps `1..=H`.
//!
//! **Bounded work.** Fixed sample counts (capped by [`MAX_DURATIONS`], [`MAX_OFFSETS`],
//! [`MAX_SPEEDS`]); at most `max_collision_checks` combinations are collision-checked
//! (kinematically infeasible ones are skipped without one), plus the in-lane family below
//! when none is clear. After the executed
//! combination is found, the scan goes on (within the same cap) for the cheapest
//! collision-free combination of each other lane, reported as `candidate_costs` (terms:
//! `control` the jerk terms, `speed` the speed term, `lane` the offset term, `terminal`
//! the time terms; `iterations` the combinations checked for that lane).
//!
//! **No feasible combination** (within the cap): the in-lane family is checked as well
//! (the cheapest feasible lateral candidate of the host's lane with every feasible
//! longitudinal candidate, at most `speeds * durations` more checks, so that braking in
//! lane is always considered), and the least bad one is executed: the combination, among
//! the kinematically feasible ones checked, whose first collision
//! comes latest; of those colliding at the same step, the one slowest there (least impact
//! speed: when a collision ahead is unavoidable the host brakes hardest), then the
//! cheapest. If none is kinematically feasible, the one with the smallest excess over the
//! limits. It is reported as `Fallback(NoFeasibleTrajectory)`: not a plan the lattice accepts.
//!
//! Equal costs are broken by index, lanes from the right: two mirror-image lane changes
//! cost exactly the same, and the right one is taken (keep right).

use super::{finish_trajectory, one_hot, write_constant_velocity_predictions};
use crate::config::{LatticeConfig, MAX_DURATIONS, MAX_OFFSETS, MAX_SPEEDS, PlannerConfig};
use crate::control::term;
use crate::derived::Derived;
use crate::dynamics::{self, AD, AS, D, InputBounds, S, State, StateLimits, VD, VS};
use crate::scene::Scene;
use crate::slab::{Slab, SlabTooSmall};
use crate::status::PlanStatus;
use crate::wire::{CandidateCost, FallbackReason, N_COST_TERMS, Trajectory};
use crate::{HORIZON, MAX_CANDIDATES, MAX_LANES, MAX_VEHICLES};

const MAX_LAT: usize = MAX_LANES * MAX_OFFSETS * MAX_DURATIONS;
const MAX_LON: usize = MAX_SPEEDS * MAX_DURATIONS;
const MAX_COMBOS: usize = MAX_LAT * MAX_LON;
const N: usize = HORIZON + 1;
/// f32 of one axis record: position, speed and acceleration per state, jerk per step.
const AXIS_LEN: usize = 3 * N + HORIZON;
/// Tolerance of the limit checks beyond the initial state's own violation.
const LIMIT_TOL: f32 = 1e-3;

/// Buffers of the lattice: one record per axis candidate, the combination costs and
/// their order.
#[derive(Debug)]
pub(crate) struct LatticeBuffers<'a> {
    lat: &'a mut [f32],
    lon: &'a mut [f32],
    cost: &'a mut [f32],
    /// Combination indices (exact in f32: below 2^24), sorted by cost.
    order: &'a mut [f32],
}

impl<'a> LatticeBuffers<'a> {
    pub(crate) const F32_LEN: usize = (MAX_LAT + MAX_LON) * AXIS_LEN + 2 * MAX_COMBOS;

    pub(crate) fn carve(s: &mut Slab<'a>) -> Result<Self, SlabTooSmall> {
        Ok(Self {
            lat: s.take(MAX_LAT * AXIS_LEN)?,
            lon: s.take(MAX_LON * AXIS_LEN)?,
            cost: s.take(MAX_COMBOS)?,
            order: s.take(MAX_COMBOS)?,
        })
    }
}

/// One axis candidate: what it targets and its cost.
#[derive(Clone, Copy, Debug, Default)]
struct AxisCandidate {
    /// Lane index (lateral candidates).
    lane: usize,
    /// k_jerk int j^2.
    jerk_cost: f32,
    /// k_time T.
    time_cost: f32,
    /// k_offset o^2 or k_speed (v_1 - v_des)^2.
    end_cost: f32,
    /// Sum of the three.
    cost: f32,
    /// Largest excess of a jerk over the box or of a state over its limit (beyond the
    /// initial state's); feasible when at most [`LIMIT_TOL`].
    excess: f32,
}

/// Acceleration of the quintic from `(p0, v0, a0)` to `(p1, 0, 0)` at `t_end`, at `t`
/// (zero after `t_end`: the end state is held).
fn quintic_accel(p0: f32, v0: f32, a0: f32, p1: f32, t_end: f32, t: f32) -> f32 {
    if t >= t_end {
        return 0.0;
    }
    let tt = t_end;
    let r0 = p1 - (p0 + v0 * tt + 0.5 * a0 * tt * tt);
    let r1 = -(v0 + a0 * tt);
    let r2 = -a0;
    let c3 = (10.0 * r0 - 4.0 * r1 * tt + 0.5 * r2 * tt * tt) / (tt * tt * tt);
    let c4 = (-15.0 * r0 + 7.0 * r1 * tt - r2 * tt * tt) / (tt * tt * tt * tt);
    let c5 = (6.0 * r0 - 3.0 * r1 * tt + 0.5 * r2 * tt * tt) / (tt * tt * tt * tt * tt);
    a0 + t * (6.0 * c3 + t * (12.0 * c4 + t * 20.0 * c5))
}

/// Acceleration of the quartic from `(v0, a0)` to `(v1, 0)` at `t_end`, at `t` (zero after
/// `t_end`: the end speed is held).
fn quartic_accel(v0: f32, a0: f32, v1: f32, t_end: f32, t: f32) -> f32 {
    if t >= t_end {
        return 0.0;
    }
    let tt = t_end;
    let a = v1 - v0 - a0 * tt;
    let b = -a0;
    let c3 = (3.0 * a - b * tt) / (3.0 * tt * tt);
    let c4 = (b * tt - 2.0 * a) / (4.0 * tt * tt * tt);
    a0 + t * (6.0 * c3 + t * 12.0 * c4)
}

/// Rolls one axis out from `(p0, v0, a0)` (in the `s` slot of [`dynamics::step`], whose
/// axes are independent and written alike) with the mean jerk of `accel` per step, projected
/// on `[-bound, bound]`; fills `rec` and returns `(sum j^2 dt, largest jerk excess)`.
fn roll_axis(
    (p0, v0, a0): (f32, f32, f32),
    accel: impl Fn(f32) -> f32,
    (steps, dt): (usize, f32),
    bounds: &InputBounds,
    rec: &mut [f32],
) -> (f32, f32) {
    let mut x: State = [p0, 0.0, v0, 0.0, a0, 0.0];
    rec[0] = p0;
    rec[N] = v0;
    rec[2 * N] = a0;
    let mut jerk2 = 0.0f32;
    let mut excess = f32::NEG_INFINITY;
    for k in 0..steps {
        let raw = (accel((k + 1) as f32 * dt) - x[AS]) / dt;
        let j = bounds.project([raw, 0.0])[0];
        excess = excess.max(if raw.is_nan() {
            f32::INFINITY
        } else {
            raw.abs() - bounds.jerk_s
        });
        x = dynamics::step(&x, &[j, 0.0], dt);
        rec[3 * N + k] = j;
        rec[k + 1] = x[S];
        rec[N + k + 1] = x[VS];
        rec[2 * N + k + 1] = x[AS];
        jerk2 += j * j * dt;
    }
    for k in steps..HORIZON {
        rec[3 * N + k] = 0.0;
    }
    (jerk2, excess)
}

/// Largest excess, over steps `1..=steps`, of `limit(rec, k)` (one value per limit, > 0
/// when violated) beyond its value at step 0.
fn limit_excess<const L: usize>(
    rec: &[f32],
    steps: usize,
    limit: impl Fn(&[f32], usize) -> [f32; L],
) -> f32 {
    let start = limit(rec, 0).map(|e| e.max(0.0));
    let mut worst = f32::NEG_INFINITY;
    for k in 1..=steps {
        let e = limit(rec, k);
        for i in 0..L {
            let x = e[i] - start[i];
            worst = worst.max(if x.is_nan() { f32::INFINITY } else { x });
        }
    }
    worst
}

/// Unit heading of a velocity, `(1, 0)` below 0.1 m/s.
#[inline]
fn heading(vs: f32, vd: f32) -> (f32, f32) {
    let n = libm::sqrtf(vs * vs + vd * vd);
    if n > 0.1 && n.is_finite() {
        (vs / n, vd / n)
    } else {
        (1.0, 0.0)
    }
}

/// An oriented box: centre, unit heading, half length and half width.
#[derive(Clone, Copy, Debug)]
struct Footprint {
    s: f32,
    d: f32,
    c: f32,
    n: f32,
    half_l: f32,
    half_w: f32,
}

/// Whether two oriented boxes overlap (separating-axis test on their four edge normals).
fn overlap(a: &Footprint, b: &Footprint) -> bool {
    let (ds, dd) = (b.s - a.s, b.d - a.d);
    let axes = [(a.c, a.n), (-a.n, a.c), (b.c, b.n), (-b.n, b.c)];
    for (x, y) in axes {
        let dist = (ds * x + dd * y).abs();
        let ra = a.half_l * (a.c * x + a.n * y).abs() + a.half_w * (-a.n * x + a.c * y).abs();
        let rb = b.half_l * (b.c * x + b.n * y).abs() + b.half_w * (-b.n * x + b.c * y).abs();
        if dist > ra + rb {
            return false;
        }
    }
    true
}

/// A surrounding vehicle under the constant-velocity prediction.
#[derive(Clone, Copy, Debug)]
struct Obstacle {
    s: f32,
    d: f32,
    vs: f32,
    vd: f32,
    c: f32,
    n: f32,
    /// Its body's half length and width (C24).
    half_l: f32,
    half_w: f32,
    /// Squared distance of the centres beyond which its box and the host's cannot touch.
    reach2: f32,
}

/// Outcome of checking one combination.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Check {
    /// Feasible and collision-free.
    Clear,
    /// The first collision is at this step.
    Collides(usize),
    /// The heading limit `|d'| <= s' tan(psi_max)` is violated.
    Heading,
}

/// Geometry shared by the checks of one plan.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    steps: usize,
    dt: f32,
    half_l: f32,
    half_w: f32,
    margin_lon: f32,
    margin_lat: f32,
    tan_psi: f32,
    /// The initial state's own excess over the heading limit.
    heading_start: f32,
}

fn check(lat: &[f32], lon: &[f32], obstacles: &[Obstacle], g: &Geometry) -> Check {
    for k in 1..=g.steps {
        let (s, v, d, vd) = (lon[k], lon[N + k], lat[k], lat[N + k]);
        let side = vd.abs() - g.tan_psi * v.max(0.0);
        if side.is_nan() || side - g.heading_start > LIMIT_TOL {
            return Check::Heading;
        }
        let (c, n) = heading(v, vd);
        let host = Footprint {
            s,
            d,
            c,
            n,
            half_l: g.half_l + g.margin_lon,
            half_w: g.half_w + g.margin_lat,
        };
        let t = k as f32 * g.dt;
        for o in obstacles {
            let (os, od) = (o.s + o.vs * t, o.d + o.vd * t);
            let (es, ed) = (os - s, od - d);
            if es * es + ed * ed > o.reach2 {
                continue;
            }
            let other = Footprint {
                s: os,
                d: od,
                c: o.c,
                n: o.n,
                half_l: o.half_l,
                half_w: o.half_w,
            };
            if overlap(&host, &other) {
                return Check::Collides(k);
            }
        }
    }
    Check::Clear
}

/// Sanitised sample counts and spacings of `c` for a horizon of `horizon_s` seconds.
#[derive(Clone, Copy, Debug)]
struct Sampling {
    durations: [f32; MAX_DURATIONS],
    n_durations: usize,
    offsets: [f32; MAX_OFFSETS],
    n_offsets: usize,
    n_speeds: usize,
}

fn sampling(c: &LatticeConfig, dt: f32, horizon_s: f32) -> Sampling {
    let lo_bound = 2.0 * dt;
    let hi = if c.t_max_s.is_finite() {
        c.t_max_s.min(horizon_s).max(lo_bound)
    } else {
        horizon_s
    };
    let lo = if c.t_min_s.is_finite() {
        c.t_min_s.max(lo_bound.min(hi)).min(hi)
    } else {
        hi
    };
    let n_durations = (c.durations as usize).clamp(1, MAX_DURATIONS);
    let mut durations = [hi; MAX_DURATIONS];
    for (i, t) in durations.iter_mut().enumerate().take(n_durations) {
        *t = if n_durations > 1 {
            lo + (hi - lo) * i as f32 / (n_durations - 1) as f32
        } else {
            hi
        };
    }
    let n_offsets = (c.lateral_offsets as usize).clamp(1, MAX_OFFSETS);
    let step = if c.lateral_offset_step_m.is_finite() {
        c.lateral_offset_step_m
    } else {
        0.0
    };
    let mut offsets = [0.0; MAX_OFFSETS];
    for (m, o) in offsets.iter_mut().enumerate().take(n_offsets) {
        *o = (m as f32 - 0.5 * (n_offsets - 1) as f32) * step;
    }
    Sampling {
        durations,
        n_durations,
        offsets,
        n_offsets,
        n_speeds: (c.speeds as usize).clamp(1, MAX_SPEEDS),
    }
}

/// The constants of one plan.
#[derive(Clone, Copy, Debug)]
struct Lattice<'c> {
    scene: &'c Scene,
    config: &'c PlannerConfig,
    c: &'c LatticeConfig,
    steps: usize,
    dt: f32,
    bounds: InputBounds,
    limits: StateLimits,
    x0: State,
    v_des: f32,
    smp: &'c Sampling,
}

/// The sampled axis candidates.
#[derive(Clone, Copy, Debug)]
struct Candidates {
    lat: [AxisCandidate; MAX_LAT],
    n_lat: usize,
    lon: [AxisCandidate; MAX_LON],
    n_lon: usize,
}

impl Candidates {
    fn feasible(a: &AxisCandidate) -> bool {
        a.excess <= LIMIT_TOL
    }

    /// The axis indices of combination `idx`.
    fn pair(&self, idx: usize) -> (usize, usize) {
        (idx / self.n_lon.max(1), idx % self.n_lon.max(1))
    }
}

/// What the scan found.
#[derive(Clone, Copy, Debug)]
struct Scan {
    lane_best: [Option<(usize, usize)>; MAX_CANDIDATES],
    lane_checks: [u32; MAX_CANDIDATES],
    best: Option<(usize, usize)>,
    /// The combination whose first collision comes latest (then slowest there).
    least_bad: Option<(usize, usize, usize, f32)>,
}

impl Scan {
    fn collides(&mut self, (i, j): (usize, usize), k: usize, v: f32) {
        if self
            .least_bad
            .is_none_or(|(_, _, kb, vb)| k > kb || (k == kb && v < vb))
        {
            self.least_bad = Some((i, j, k, v));
        }
    }
}

/// Plans the host with the lattice (see the module doc).
pub(crate) fn plan(
    scene: &Scene,
    (config, derived): (&PlannerConfig, &Derived),
    c: &LatticeConfig,
    buf: &mut LatticeBuffers<'_>,
    out: &mut Trajectory,
) -> PlanStatus {
    let (steps, dt) = (derived.horizon.steps, derived.horizon.dt);
    let smp = sampling(c, dt, steps as f32 * dt);
    let l = Lattice {
        scene,
        config,
        c,
        steps,
        dt,
        bounds: derived.bounds,
        limits: derived.limits.for_body(&scene.agents[0].body, &config.road),
        x0: scene.agents[0].state,
        v_des: scene.agents[0].behaviour.desired_speed,
        smp: &smp,
    };
    let mut cands = Candidates {
        lat: [AxisCandidate::default(); MAX_LAT],
        n_lat: 0,
        lon: [AxisCandidate::default(); MAX_LON],
        n_lon: 0,
    };
    lateral_candidates(&l, buf, &mut cands);
    let (s_lo, s_hi) = longitudinal_candidates(&l, buf, &mut cands);
    let (obstacles, geom) = obstacles(&l, (s_lo, s_hi));
    let n_combos = cands.n_lat * cands.n_lon;
    if n_combos == 0 {
        // No lane (a configuration that fails validation): nothing to sample.
        crate::fallback::comfortable_stop(
            &l.x0,
            scene.now,
            FallbackReason::PlannerFailure,
            config,
            out,
        );
        return PlanStatus::Fallback(FallbackReason::PlannerFailure);
    }
    order_combinations(&l, &cands, buf);
    let mut scan = scan(&l, &cands, buf, &obstacles, &geom);
    if scan.best.is_none() {
        in_lane_family(&l, &cands, buf, &obstacles, &geom, &mut scan);
    }
    let (chosen, status) = choose(&cands, buf, &scan);
    write_plan(&l, &cands, buf, &scan, chosen, out);
    write_constant_velocity_predictions(scene, (config, derived), out);
    status
}

/// Lateral candidates: for every lane, end offset and end time, the quintic to the
/// offset from the lane's centre, rolled out with the lateral jerk bound.
fn lateral_candidates(l: &Lattice<'_>, buf: &mut LatticeBuffers<'_>, cands: &mut Candidates) {
    let (c, x0, smp) = (l.c, &l.x0, l.smp);
    let lat_bounds = InputBounds {
        jerk_s: l.bounds.jerk_d,
        jerk_d: l.bounds.jerk_d,
    };
    let lanes = (l.config.road.lanes as usize).min(MAX_LANES);
    for lane in 0..lanes {
        for &o in &smp.offsets[..smp.n_offsets] {
            for &t_end in &smp.durations[..smp.n_durations] {
                let n = cands.n_lat;
                let d1 = l.config.road.lane_center(lane) + o;
                let rec = &mut buf.lat[n * AXIS_LEN..(n + 1) * AXIS_LEN];
                let accel = |t: f32| quintic_accel(x0[D], x0[VD], x0[AD], d1, t_end, t);
                let axis0 = (x0[D], x0[VD], x0[AD]);
                let (jerk2, jerk_excess) =
                    roll_axis(axis0, accel, (l.steps, l.dt), &lat_bounds, rec);
                let limits = &l.limits;
                let state_excess = limit_excess(rec, l.steps, |r, k| {
                    [
                        r[2 * N + k].abs() - limits.a_lat,
                        r[k].abs() - limits.d_edge,
                    ]
                });
                let a = &mut cands.lat[n];
                *a = AxisCandidate {
                    lane,
                    jerk_cost: c.k_jerk * jerk2,
                    time_cost: c.k_time * t_end,
                    end_cost: c.k_offset * o * o,
                    cost: 0.0,
                    excess: jerk_excess.max(state_excess),
                };
                a.cost = a.jerk_cost + a.time_cost + a.end_cost;
                cands.n_lat += 1;
            }
        }
    }
}

/// Longitudinal candidates: for every target speed and end time, the quartic to the
/// speed. Returns the range of s they cover.
fn longitudinal_candidates(
    l: &Lattice<'_>,
    buf: &mut LatticeBuffers<'_>,
    cands: &mut Candidates,
) -> (f32, f32) {
    let (c, x0, smp, limits) = (l.c, &l.x0, l.smp, &l.limits);
    let (mut s_lo, mut s_hi) = (x0[S], x0[S]);
    for j in 0..smp.n_speeds {
        // max/min rather than clamp: no panic whatever the configuration.
        let v1 = (l.v_des + c.speed_step_mps * (1.0 - j as f32))
            .min(limits.v_max)
            .max(0.0);
        let v1 = if v1.is_finite() { v1 } else { 0.0 };
        for &t_end in &smp.durations[..smp.n_durations] {
            let n = cands.n_lon;
            let rec = &mut buf.lon[n * AXIS_LEN..(n + 1) * AXIS_LEN];
            let accel = |t: f32| quartic_accel(x0[VS], x0[AS], v1, t_end, t);
            let axis0 = (x0[S], x0[VS], x0[AS]);
            let (jerk2, jerk_excess) = roll_axis(axis0, accel, (l.steps, l.dt), &l.bounds, rec);
            let state_excess = limit_excess(rec, l.steps, |r, k| {
                let (v, a) = (r[N + k], r[2 * N + k]);
                [-v, v - limits.v_max, -limits.a_brake - a, a - limits.a_acc]
            });
            for &s in &rec[..=l.steps] {
                s_lo = s_lo.min(s);
                s_hi = s_hi.max(s);
            }
            let dv = v1 - l.v_des;
            let a = &mut cands.lon[n];
            *a = AxisCandidate {
                lane: 0,
                jerk_cost: c.k_jerk * jerk2,
                time_cost: c.k_time * t_end,
                end_cost: c.k_speed * dv * dv,
                cost: 0.0,
                excess: jerk_excess.max(state_excess),
            };
            a.cost = a.jerk_cost + a.time_cost + a.end_cost;
            cands.n_lon += 1;
        }
    }
    (s_lo, s_hi)
}

/// The obstacles that can come near the host's candidates (the host's boxes reach `r`
/// around its centre), and the geometry of the checks.
fn obstacles(
    l: &Lattice<'_>,
    (s_lo, s_hi): (f32, f32),
) -> (heapless::Vec<Obstacle, MAX_VEHICLES>, Geometry) {
    let (c, x0) = (l.c, &l.x0);
    let (half_l, half_w) = l.scene.agents[0].body.half();
    let margin = |m: f32| if m.is_finite() { m.max(0.0) } else { 0.0 };
    let (margin_lon, margin_lat) = (margin(c.margin_lon_m), margin(c.margin_lat_m));
    let r_host = libm::sqrtf(
        (half_l + margin_lon) * (half_l + margin_lon)
            + (half_w + margin_lat) * (half_w + margin_lat),
    );
    let horizon_s = l.steps as f32 * l.dt;
    let mut obstacles = heapless::Vec::new();
    for a in l.scene.agents.iter().skip(1) {
        let (o_l, o_w) = a.body.half();
        let reach = r_host + libm::sqrtf(o_l * o_l + o_w * o_w);
        let x = &a.state;
        let end = x[S] + x[VS] * horizon_s;
        if end.max(x[S]) + reach < s_lo || end.min(x[S]) - reach > s_hi {
            continue;
        }
        let (hc, hn) = heading(x[VS], x[VD]);
        let _ = obstacles.push(Obstacle {
            s: x[S],
            d: x[D],
            vs: x[VS],
            vd: x[VD],
            c: hc,
            n: hn,
            half_l: o_l,
            half_w: o_w,
            reach2: reach * reach,
        });
    }
    let geom = Geometry {
        steps: l.steps,
        dt: l.dt,
        half_l,
        half_w,
        margin_lon,
        margin_lat,
        tan_psi: l.limits.tan_psi,
        heading_start: (x0[VD].abs() - l.limits.tan_psi * x0[VS].max(0.0)).max(0.0),
    };
    (obstacles, geom)
}

/// Every combination's total cost, and the combinations in increasing cost (ties by
/// index).
fn order_combinations(l: &Lattice<'_>, cands: &Candidates, buf: &mut LatticeBuffers<'_>) {
    let (n_lat, n_lon) = (cands.n_lat, cands.n_lon);
    let n_combos = n_lat * n_lon;
    for i in 0..n_lat {
        for j in 0..n_lon {
            buf.cost[i * n_lon + j] = l.c.k_lat * cands.lat[i].cost + l.c.k_lon * cands.lon[j].cost;
            buf.order[i * n_lon + j] = (i * n_lon + j) as f32;
        }
    }
    let cost = &buf.cost[..n_combos];
    buf.order[..n_combos].sort_unstable_by(|a, b| {
        let (ia, ib) = (*a as usize, *b as usize);
        cost[ia].total_cmp(&cost[ib]).then(ia.cmp(&ib))
    });
}

/// The scan in increasing cost: the first clear combination is executed; the scan goes on
/// (within the check budget) for the cheapest clear one of every other lane.
fn scan(
    l: &Lattice<'_>,
    cands: &Candidates,
    buf: &LatticeBuffers<'_>,
    obstacles: &[Obstacle],
    geom: &Geometry,
) -> Scan {
    let lanes = (l.config.road.lanes as usize).min(MAX_LANES);
    let n_combos = cands.n_lat * cands.n_lon;
    let mut scan = Scan {
        lane_best: [None; MAX_CANDIDATES],
        lane_checks: [0; MAX_CANDIDATES],
        best: None,
        least_bad: None,
    };
    let mut checks = 0u32;
    for &o in &buf.order[..n_combos] {
        let (i, j) = cands.pair(o as usize);
        if !(Candidates::feasible(&cands.lat[i]) && Candidates::feasible(&cands.lon[j])) {
            continue;
        }
        let lane = cands.lat[i].lane.min(MAX_CANDIDATES - 1);
        if scan.lane_best[lane].is_some() {
            continue;
        }
        if checks >= l.c.max_collision_checks {
            break;
        }
        checks += 1;
        scan.lane_checks[lane] += 1;
        let lat_rec = &buf.lat[i * AXIS_LEN..(i + 1) * AXIS_LEN];
        let lon_rec = &buf.lon[j * AXIS_LEN..(j + 1) * AXIS_LEN];
        match check(lat_rec, lon_rec, obstacles, geom) {
            Check::Clear => {
                scan.lane_best[lane] = Some((i, j));
                if scan.best.is_none() {
                    scan.best = Some((i, j));
                }
                if scan.lane_best[..lanes.min(MAX_CANDIDATES)]
                    .iter()
                    .all(Option::is_some)
                {
                    break;
                }
            }
            Check::Collides(k) => scan.collides((i, j), k, lon_rec[N + k]),
            Check::Heading => {}
        }
    }
    scan
}

/// Nothing clear: the in-lane family as well (the host's lane, its cheapest feasible
/// lateral candidate, with every feasible longitudinal one), so that braking in lane is
/// always among the least bad whatever the budget spent on cheaper combinations.
fn in_lane_family(
    l: &Lattice<'_>,
    cands: &Candidates,
    buf: &LatticeBuffers<'_>,
    obstacles: &[Obstacle],
    geom: &Geometry,
    scan: &mut Scan,
) {
    let own = l.config.road.lane_of(l.x0[D]);
    let keep = (0..cands.n_lat)
        .filter(|&i| cands.lat[i].lane == own && Candidates::feasible(&cands.lat[i]))
        .min_by(|&a, &b| cands.lat[a].cost.total_cmp(&cands.lat[b].cost));
    let Some(i) = keep else { return };
    let lat_rec = &buf.lat[i * AXIS_LEN..(i + 1) * AXIS_LEN];
    for j in (0..cands.n_lon).filter(|&j| Candidates::feasible(&cands.lon[j])) {
        let lon_rec = &buf.lon[j * AXIS_LEN..(j + 1) * AXIS_LEN];
        if let Check::Collides(k) = check(lat_rec, lon_rec, obstacles, geom) {
            scan.collides((i, j), k, lon_rec[N + k]);
        }
    }
}

/// The executed combination and the status: the first clear one; else the least bad
/// kinematically feasible one; else the smallest excess over the limits, the cheapest of
/// those.
fn choose(
    cands: &Candidates,
    buf: &LatticeBuffers<'_>,
    scan: &Scan,
) -> ((usize, usize), PlanStatus) {
    match (scan.best, scan.least_bad) {
        (Some(b), _) => (b, PlanStatus::Converged),
        (None, Some((i, j, _, _))) => (
            (i, j),
            PlanStatus::Fallback(FallbackReason::NoFeasibleTrajectory),
        ),
        (None, None) => {
            let mut pick = (0usize, 0usize);
            let mut worst = f32::INFINITY;
            for &o in &buf.order[..cands.n_lat * cands.n_lon] {
                let (i, j) = cands.pair(o as usize);
                let e = cands.lat[i].excess.max(cands.lon[j].excess);
                if e < worst {
                    worst = e;
                    pick = (i, j);
                }
            }
            (
                pick,
                PlanStatus::Fallback(FallbackReason::NoFeasibleTrajectory),
            )
        }
    }
}

/// The executed trajectory (the chosen pair of axes, rolled out once more) and the
/// diagnostics.
fn write_plan(
    l: &Lattice<'_>,
    cands: &Candidates,
    buf: &LatticeBuffers<'_>,
    scan: &Scan,
    (ci, cj): (usize, usize),
    out: &mut Trajectory,
) {
    let c = l.c;
    let lat_rec = &buf.lat[ci * AXIS_LEN..(ci + 1) * AXIS_LEN];
    let lon_rec = &buf.lon[cj * AXIS_LEN..(cj + 1) * AXIS_LEN];
    let mut x = l.x0;
    out.states[0] = x;
    for k in 0..l.steps {
        let u = l.bounds.project([lon_rec[3 * N + k], lat_rec[3 * N + k]]);
        x = dynamics::step(&x, &u, l.dt);
        out.controls[k] = u;
        out.states[k + 1] = x;
    }
    finish_trajectory(out, l.steps, l.dt);
    let target = cands.lat[ci].lane.min(MAX_CANDIDATES - 1);
    let d = &mut out.diagnostics;
    d.target_lane = target as u32;
    d.maneuver_probabilities = one_hot(target);
    for lane in 0..MAX_CANDIDATES {
        let mut cc = CandidateCost {
            iterations: scan.lane_checks[lane],
            ..CandidateCost::default()
        };
        if let Some((i, j)) = scan.lane_best[lane] {
            let (lat, lon) = (&cands.lat[i], &cands.lon[j]);
            let mut terms = [0.0; N_COST_TERMS];
            terms[term::CONTROL] = c.k_lat * lat.jerk_cost + c.k_lon * lon.jerk_cost;
            terms[term::SPEED] = c.k_lon * lon.end_cost;
            terms[term::LANE] = c.k_lat * lat.end_cost;
            terms[term::TERMINAL] = c.k_lat * lat.time_cost + c.k_lon * lon.time_cost;
            cc.terms = terms;
            cc.total = c.k_lat * lat.cost + c.k_lon * lon.cost;
            cc.valid = 1;
        }
        d.candidate_costs[lane] = cc;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomials_meet_their_end_conditions() {
        // Quintic: integrate the acceleration numerically and compare the end state.
        let (p0, v0, a0, p1, t_end) = (0.3f32, 0.4f32, -0.2f32, 3.75f32, 7.0f32);
        let n = 70_000;
        let h = t_end / n as f32;
        let (mut p, mut v) = (p0 as f64, v0 as f64);
        for i in 0..n {
            let a = quintic_accel(p0, v0, a0, p1, t_end, (i as f32 + 0.5) * h) as f64;
            p += v * h as f64 + 0.5 * a * (h as f64) * (h as f64);
            v += a * h as f64;
        }
        assert!((p - p1 as f64).abs() < 2e-3, "end position {p}");
        assert!(v.abs() < 1e-3, "end speed {v}");
        assert!((quintic_accel(p0, v0, a0, p1, t_end, 0.0) - a0).abs() < 1e-6);
        assert!(quintic_accel(p0, v0, a0, p1, t_end, t_end - 1e-3).abs() < 1e-2);
        // Quartic: end speed and zero end acceleration.
        let (v0, a0, v1, t_end) = (22.0f32, 0.5f32, 30.0f32, 6.0f32);
        let mut v = v0 as f64;
        for i in 0..60_000 {
            v += quartic_accel(v0, a0, v1, t_end, (i as f32 + 0.5) * 1e-4) as f64 * 1e-4;
        }
        assert!((v - v1 as f64).abs() < 1e-3, "end speed {v}");
        assert!(quartic_accel(v0, a0, v1, t_end, t_end - 1e-4).abs() < 1e-3);
        assert_eq!(quartic_accel(v0, a0, v1, t_end, t_end + 1.0), 0.0);
    }

    #[test]
    fn discrete_axis_follows_the_polynomial() {
        let bounds = InputBounds {
            jerk_s: 3.0,
            jerk_d: 3.0,
        };
        let mut rec = [0.0f32; AXIS_LEN];
        let accel = |t: f32| quartic_accel(20.0, 0.0, 26.0, 5.0, t);
        let (_, excess) = roll_axis((100.0, 20.0, 0.0), accel, (80, 0.1), &bounds, &mut rec);
        assert!(excess <= 0.0, "within the box: {excess}");
        for k in 0..=80 {
            assert!(
                (rec[2 * N + k] - accel(k as f32 * 0.1)).abs() < 1e-4,
                "acceleration at {k}"
            );
        }
        assert!(
            (rec[N + 80] - 26.0).abs() < 1e-2,
            "end speed {}",
            rec[N + 80]
        );
    }

    #[test]
    fn boxes_overlap_only_when_they_touch() {
        let a = Footprint {
            s: 0.0,
            d: 0.0,
            c: 1.0,
            n: 0.0,
            half_l: 2.4,
            half_w: 0.9,
        };
        let mut b = Footprint {
            s: 4.7,
            d: 0.0,
            c: 1.0,
            n: 0.0,
            half_l: 2.4,
            half_w: 0.9,
        };
        assert!(overlap(&a, &b));
        b.s = 4.9;
        assert!(!overlap(&a, &b));
        b.s = 0.0;
        b.d = 1.7;
        assert!(overlap(&a, &b));
        b.d = 1.9;
        assert!(!overlap(&a, &b));
        // Rotated by 90 degrees: 0.9 + 2.4 = 3.3 m along s.
        let r = Footprint {
            s: 3.2,
            d: 0.0,
            c: 0.0,
            n: 1.0,
            half_l: 2.4,
            half_w: 0.9,
        };
        assert!(overlap(&a, &r));
        let r = Footprint { s: 3.4, ..r };
        assert!(!overlap(&a, &r));
    }
}
