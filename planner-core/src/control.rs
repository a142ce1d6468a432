//! Optimal control: one vehicle's best response to the fields and to the predictions of
//! the others (eq. 19-26, C12-C15).
//!
//! The cost of a candidate (target lane `d*`) over the horizon is (C14)
//!
//! `J = sum_k dt [ 1/2 u_k' R u_k ] + sum_{k=1..H} dt [ -w_Phi Phi(s_k, d_k, t_k)
//!      + w_v (s'_k - v_des)^2 + w_lane (d_k - d*)^2 + w_lim l_C1(x_k)
//!      + w_R v R_raw(x_k, t_k) + w_soc sigma R_others(x_k, t_k) ]
//!      + w_T (d_H - d*)^2 + w_T' d'_H^2 + w_T'' d''_H^2`
//!
//! where the first two terms are the paper's (eq. 20), `Phi` is the vehicle's unified
//! potential interpolated between time knots (C12: bicubic in space, linear in time),
//! `R_raw` the unnormalised risk the others' predictions put at the vehicle (normalising
//! hides whether a car is 5 m or 100 m away, C14), evaluated per step from the predicted
//! positions (not from the knots, so that a car moving 40 m between knots still repels),
//! `R_others` the risk the vehicle's own kernel puts on the others (social awareness,
//! C3), `v` and `sigma` the C3 multipliers. Every weight may be 0: `potential` and the
//! control effort alone are the paper's pure form.
//!
//! **Discrete Pontryagin (C13).** The adjoint `y_H = grad Psi + grad l_H`,
//! `y_k = grad l_k + A' y_{k+1}` gives the exact gradient `dJ/du_k = dt R u_k + B' y_{k+1}`
//! ([`BestResponse::gradient`]); its zero is the optimality condition of eq. 24, `u_k = -R^-1 B' y_{k+1}`
//! (with `R` scaled by dt). The minimiser is an iLQR (Newton-type) iteration on this
//! adjoint system: a Riccati backward pass on a Gauss-Newton model of the cost (its
//! Hessian approximated by a positive diagonal per axis, so the longitudinal and lateral
//! triple integrators decouple into two scalar-input 3x3 recursions) that solves the box
//! constraint of each input exactly (control-limited DDP, Tassa et al. 2014: a saturated
//! input gets no feedback), a forward pass that projects each input on the box (eq. 2),
//! and a backtracking line search on `J`. Bounded
//! by an iteration cap; never returns a non-finite input.
//!
//! A vehicle with a reaction delay (C3) goes on with what it was doing for its first
//! `reaction_steps` steps: those inputs are not optimised (they are the previous cycle's
//! prediction of it, shifted, or zero jerk on a cold start).

use crate::config::{ControlConfig, CostWeights, RiskSpeed};
use crate::dynamics::{self, AD, AS, D, Input, InputBounds, S, State, StateLimits, VD, VS};
use crate::fields::{ResponseTable, Stencil, TableScale};
use crate::grid::{AxisWeights, Block, GridGeometry, Sample};
use crate::styles::Behaviour;
use crate::wire::N_COST_TERMS;
use crate::{GRID_D, HORIZON, MAX_KNOTS};

/// Index of each cost term in [`crate::wire::COST_TERM_NAMES`].
pub mod term {
    /// -w_Phi Phi.
    pub const POTENTIAL: usize = 0;
    /// Control effort.
    pub const CONTROL: usize = 1;
    /// Desired speed tracking.
    pub const SPEED: usize = 2;
    /// Lane centre.
    pub const LANE: usize = 3;
    /// C1 limits.
    pub const LIMITS: usize = 4;
    /// Raw risk.
    pub const RISK: usize = 5;
    /// Social.
    pub const SOCIAL: usize = 6;
    /// Terminal.
    pub const TERMINAL: usize = 7;
    /// Contact (bodies overlapping).
    pub const CONTACT: usize = 8;
    /// The safe gap to a vehicle ahead (C22).
    pub const GAP: usize = 9;
}

/// The unified potential of one observer at the knots (C12).
#[derive(Clone, Copy, Debug)]
pub struct Potential<'a> {
    /// Knot patches of Phi.
    pub blocks: [Block<'a>; MAX_KNOTS],
    /// Step of each knot.
    pub knot_steps: [usize; MAX_KNOTS],
    /// Knots used.
    pub knots: usize,
    /// Window geometry.
    pub geom: GridGeometry,
}

impl Potential<'_> {
    /// Phi and its spatial derivatives at `(s, d)` at step `k` (per metre).
    pub fn sample(&self, s: f32, d: f32, k: usize) -> (f32, f32, f32, f32, f32) {
        if self.knots == 0 {
            return (0.0, 0.0, 0.0, 0.0, 0.0);
        }
        let mut m = 0;
        while m + 2 < self.knots && self.knot_steps[m + 1] <= k {
            m += 1;
        }
        let (k0, k1) = (
            self.knot_steps[m],
            self.knot_steps[(m + 1).min(self.knots - 1)],
        );
        let w = if k1 > k0 {
            ((k.saturating_sub(k0)) as f32 / (k1 - k0) as f32).min(1.0)
        } else {
            0.0
        };
        let u = self.geom.col_of(s);
        let r = self.geom.row_of(d);
        // One row stencil for both knots, and one column polynomial where both knots'
        // patches see the point at the same fraction.
        let wd = AxisWeights::at(r, GRID_D);
        let (ba, bb) = (&self.blocks[m], &self.blocks[(m + 1).min(self.knots - 1)]);
        let wa = ba.col_weights(u);
        let a = wa.map_or(Sample::default(), |ws| ba.sample_with(&ws, &wd));
        let b = if w > 0.0 {
            let wb = match &wa {
                Some(wa) => bb.col_weights_like(u, wa),
                None => bb.col_weights(u),
            };
            wb.map_or(Sample::default(), |ws| bb.sample_with(&ws, &wd))
        } else {
            a
        };
        let lerp = |x: f32, y: f32| x + w * (y - x);
        let (ihs, ihd) = (1.0 / self.geom.hs, 1.0 / self.geom.hd);
        (
            lerp(a.v, b.v),
            lerp(a.ds, b.ds) * ihs,
            lerp(a.dd, b.dd) * ihd,
            lerp(a.dss, b.dss) * ihs * ihs,
            lerp(a.ddd, b.ddd) * ihd * ihd,
        )
    }
}

/// One neighbour candidate whose risk enters the cost: its predicted states per step.
#[derive(Clone, Copy, Debug)]
pub struct Neighbour<'a> {
    /// `[s, d, s', d']` per step `0..=steps`, flattened.
    pub track: &'a [f32],
    /// Probability of the candidate.
    pub p: f32,
    /// Its risk amplitude (signed by C5).
    pub amplitude: f32,
    /// Its risk response table.
    pub table: &'a ResponseTable<'a>,
    /// The box its track spans in each window of steps ([`track_windows`]): a window
    /// where the vehicle's own box stays out of reach skips the neighbour.
    pub windows: &'a [[f32; 4]],
    /// Its body's half length and half width, m (C24).
    pub half: (f32, f32),
}

/// Steps of one window of the neighbour culling: the neighbour terms of the steps of a
/// window only visit the neighbours whose track comes within reach of the vehicle's
/// trajectory in that window (exact: every term a skipped neighbour could add is zero).
pub const WINDOW_STEPS: usize = 8;
/// Windows over the states `1..=HORIZON`.
pub const WINDOWS: usize = HORIZON.div_ceil(WINDOW_STEPS);

/// States `k` of window `w`: `w * WINDOW_STEPS + 1 ..= (w + 1) * WINDOW_STEPS`, within
/// `1..=steps`.
#[inline]
fn window_steps(w: usize, steps: usize) -> core::ops::RangeInclusive<usize> {
    (w * WINDOW_STEPS + 1)..=((w + 1) * WINDOW_STEPS).min(steps)
}

/// The box `[s_min, s_max, d_min, d_max]` a track (`[s, d, s', d']` per step) spans in each
/// window of steps, into `out` (at least [`WINDOWS`] entries; windows past `steps` are
/// left empty, an inverted box).
pub fn track_windows(track: &[f32], steps: usize, out: &mut [[f32; 4]]) {
    let steps = steps.min(HORIZON).min((track.len() / 4).saturating_sub(1));
    for (w, b) in out.iter_mut().enumerate().take(WINDOWS) {
        let mut bx = [
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        for k in window_steps(w, steps) {
            let (s, d) = (track[k * 4], track[k * 4 + 1]);
            bx = [bx[0].min(s), bx[1].max(s), bx[2].min(d), bx[3].max(d)];
        }
        *b = bx;
    }
}

/// Neighbours (indices into [`BestResponse::neighbours`]) that can add to the cost of the
/// steps of one window.
#[derive(Clone, Copy, Debug)]
struct Active {
    idx: [u8; MAX_NEIGHBOURS],
    len: usize,
}

/// Capacity of the neighbour list of one best response (neighbours past it are ignored).
pub const MAX_NEIGHBOURS: usize = crate::MAX_VEHICLES * crate::MAX_CANDIDATES;
const _: () = assert!(MAX_NEIGHBOURS <= u8::MAX as usize + 1);

impl Active {
    /// Every one of the first `n` neighbours.
    fn all(n: usize) -> Self {
        let len = n.min(MAX_NEIGHBOURS);
        Self {
            idx: core::array::from_fn(|i| i as u8),
            len,
        }
    }

    fn indices(&self) -> &[u8] {
        &self.idx[..self.len.min(MAX_NEIGHBOURS)]
    }
}

/// Everything a best response needs besides the initial state.
#[derive(Clone, Copy, Debug)]
pub struct BestResponse<'a> {
    /// The vehicle's behaviour (C3).
    pub behaviour: Behaviour,
    /// Cost weights (C14).
    pub weights: CostWeights,
    /// C1 limits.
    pub limits: StateLimits,
    /// Input box.
    pub bounds: InputBounds,
    /// Step, s.
    pub dt: f32,
    /// Steps of the horizon.
    pub steps: usize,
    /// Target lane centre, m.
    pub target_d: f32,
    /// Inputs not optimised for the first steps: the vehicle goes on with what it was
    /// doing for its reaction delay (C3); they are kept as given in the initial inputs.
    pub frozen_steps: usize,
    /// Unified potential of the vehicle's view.
    pub potential: Potential<'a>,
    /// Neighbours within reach.
    pub neighbours: &'a [Neighbour<'a>],
    /// The vehicle's own risk table and amplitude (for the social term).
    pub own_table: &'a ResponseTable<'a>,
    /// Own emitted risk amplitude.
    pub own_amplitude: f32,
    /// Risk speed factor options (C8).
    pub risk_speed: RiskSpeed,
    /// 1 / v_ref_risk^2.
    pub inv_vr2: f32,
    /// Grid spacings (table lookups).
    pub hs: f32,
    /// Lateral spacing.
    pub hd: f32,
    /// Reach of the risk tables along s and d, m (beyond it a neighbour is skipped).
    pub reach: (f32, f32),
    /// The vehicle's own body's half length and half width, m (C24). With a neighbour's
    /// ([`Neighbour::half`]) they sum to the centre offsets below which the bodies overlap
    /// (the contact term, C14, `weights.contact`) and to the footprint the per-step risk
    /// terms subtract from the offsets.
    pub half: (f32, f32),
    /// Whether the per-step risk terms are taken at the clearance between the bodies
    /// (C14) or at the centre offsets (`control.risk_offset = "centre"`,
    /// [`crate::config::RiskOffset`]).
    pub risk_at_clearance: bool,
    /// The safe gap the safety layer will ask of this vehicle's plan, if it is the host
    /// (C22): the plan keeps it as a cost, so that the check rarely has to override it.
    pub safe_gap: Option<SafeGap>,
}

/// The gap to a vehicle ahead in the same lane that the safety layer's check needs
/// (C22): the host stops from speed `v` (the committed time at constant speed, then its
/// emergency braking reached at its jerk bound) no further than the vehicle ahead would
/// if it braked as hard as the check assumes, with a margin. Its square, where the gap is
/// shorter, weighted by how much the bodies overlap laterally, is the `gap` cost term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafeGap {
    /// Weight, per m^2 of missing gap and second.
    pub weight: f32,
    /// Time the plan is followed before the emergency continuation, s.
    pub commit_s: f32,
    /// The host's emergency jerk and deceleration.
    pub host: (f32, f32),
    /// The other's braking jerk and deceleration.
    pub other: (f32, f32),
    /// Over this much more lateral offset than the two half widths (below which the
    /// bodies are fully in conflict) the conflict fades out, m.
    pub fade: f32,
    /// Gap kept beyond the stopping distances, m.
    pub margin: f32,
    /// The vehicle ahead brakes from the acceleration its prediction has at the step, as
    /// the check's does from its present one (`control.gap_leader_acceleration`, C22);
    /// false: from none (the form before).
    pub leader_accel: bool,
}

impl SafeGap {
    /// Distance to stop from `v` with a jerk-limited onset `(jerk, decel)` after `delay`
    /// seconds at constant speed, and its derivative in `v`.
    pub fn stopping(v: f32, (jerk, decel): (f32, f32), delay: f32) -> (f32, f32) {
        let v = v.max(0.0);
        let t1 = decel / jerk;
        let ramp_loss = 0.5 * decel * t1;
        if v <= ramp_loss {
            // The ramp stops the car: t = sqrt(2 v / J), distance 2/3 v t.
            let t = libm::sqrtf(2.0 * v / jerk);
            (v * delay + 2.0 / 3.0 * v * t, delay + t)
        } else {
            let v1 = v - ramp_loss;
            let d = v * delay + v * t1 - jerk * t1 * t1 * t1 / 6.0 + v1 * v1 / (2.0 * decel);
            (d, delay + t1 + v1 / decel)
        }
    }

    /// Distance to stop from speed `v` and acceleration `a0`, braking toward `-decel` at
    /// `jerk` and holding it: the check's law for a vehicle ahead (C20). From `a0 = 0` it
    /// is [`Self::stopping`] without the delay.
    pub fn stopping_from(v: f32, a0: f32, (jerk, decel): (f32, f32)) -> f32 {
        crate::safety::braking_distance(v, a0, jerk, decel, f32::INFINITY)
    }

    /// The gap the host at speed `v` needs behind a vehicle at speed `v_other` with
    /// acceleration `a_other` (taken only with `leader_accel`), and its derivative in `v`.
    pub fn needed(&self, v: f32, v_other: f32, a_other: f32) -> (f32, f32) {
        let (host, dhost) = Self::stopping(v, self.host, self.commit_s);
        let other = if self.leader_accel {
            Self::stopping_from(v_other, a_other, self.other)
        } else {
            Self::stopping(v_other, self.other, 0.0).0
        };
        (host - other + self.margin, dhost)
    }

    /// How much a lateral centre offset `dd` is in conflict (1 within `width`, the sum
    /// of the two half widths, 0 beyond `width + fade`, smooth between) and its derivative
    /// in `dd`.
    fn conflict(&self, dd: f32, width: f32) -> (f32, f32) {
        let a = dd.abs();
        if a <= width {
            return (1.0, 0.0);
        }
        let t = 1.0 - (a - width) / self.fade;
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        let s = t * t * (3.0 - 2.0 * t);
        let ds = 6.0 * t * (1.0 - t) * (-1.0 / self.fade) * dd.signum();
        (s, ds)
    }
}

/// A neighbour at one step, as the per-step terms see it.
#[derive(Clone, Copy, Debug)]
struct Other<'t> {
    /// Its `[s, d, s', d']`.
    t: &'t [f32],
    /// The two bodies' half lengths and half widths, summed (C24): the centre offsets
    /// below which they overlap.
    both: (f32, f32),
    /// Its candidate's probability.
    p: f32,
    /// Its acceleration along the road at this step (the track's speed difference to the
    /// next step, to the previous one at the last), m/s^2; 0 when the safe gap does not
    /// take it (C22).
    a: f32,
}

/// `sign(x) max(0, |x| - extent)` and its derivative.
#[inline]
fn clearance(x: f32, extent: f32) -> (f32, f32) {
    if x > extent {
        (x - extent, 1.0)
    } else if x < -extent {
        (x + extent, 1.0)
    } else {
        (0.0, 0.0)
    }
}

/// Per-step cost with gradient and a positive diagonal Hessian approximation.
#[derive(Clone, Copy, Debug, Default)]
struct StepCost {
    terms: [f32; N_COST_TERMS],
    grad: State,
    hess: State,
}

impl StepCost {
    /// Adds `value` to term `t`, `grad` to the gradient along state index `i` and `hess`
    /// to its curvature.
    #[inline]
    fn add(&mut self, t: usize, value: f32, i: usize, grad: f32, hess: f32) {
        self.terms[t] += value;
        self.grad[i] += grad;
        self.hess[i] += hess;
    }
}

/// The neighbours' per-step risk at the vehicle and the social risk on them, accumulated
/// before they are weighted, with their weights (C14, C3).
#[derive(Clone, Copy, Debug, Default)]
struct NeighbourRisk {
    /// Weight of the raw risk (times the C3 multiplier on the risk avoided).
    wr: f32,
    /// Weight of the social risk (times the social awareness).
    ws: f32,
    risk: f32,
    social: f32,
    /// The risk tables' inverse spacings.
    scale: TableScale,
}

impl BestResponse<'_> {
    /// Running cost of state `x` at step `k` (1..=steps), terminal terms included at the
    /// last step.
    fn state_cost(&self, x: &State, k: usize, derivs: bool, active: &Active) -> StepCost {
        let mut c = StepCost::default();
        self.potential_cost(x, k, derivs, &mut c);
        let w = &self.weights;
        let dt = self.dt;
        // Desired speed.
        let ev = x[VS] - self.behaviour.desired_speed;
        c.terms[term::SPEED] = w.speed * ev * ev * dt;
        c.grad[VS] += 2.0 * w.speed * ev * dt;
        c.hess[VS] += 2.0 * w.speed * dt;
        // Lane centre.
        let ed = x[D] - self.target_d;
        c.terms[term::LANE] = w.lane * ed * ed * dt;
        c.grad[D] += 2.0 * w.lane * ed * dt;
        c.hess[D] += 2.0 * w.lane * dt;
        self.limit_cost(x, &mut c);
        self.neighbour_cost(x, k, derivs, active, &mut c);
        if k == self.steps {
            self.terminal_cost(x, ed, &mut c);
        }
        c
    }

    /// The unified potential (the paper's -Phi).
    #[inline]
    fn potential_cost(&self, x: &State, k: usize, derivs: bool, c: &mut StepCost) {
        let w = self.weights.potential;
        if w == 0.0 {
            return;
        }
        let dt = self.dt;
        let (phi, ps, pd, pss, pdd) = self.potential.sample(x[S], x[D], k);
        c.terms[term::POTENTIAL] = -w * phi * dt;
        if derivs {
            c.grad[S] -= w * ps * dt;
            c.grad[D] -= w * pd * dt;
            c.hess[S] += (-w * pss * dt).max(0.0);
            c.hess[D] += (-w * pdd * dt).max(0.0);
        }
    }

    /// C1 limits: the road edges, then speed, accelerations and heading.
    #[inline]
    fn limit_cost(&self, x: &State, c: &mut StepCost) {
        let w = &self.weights;
        let dt = self.dt;
        if w.road_edge != 0.0 {
            let (p, g) = self.limits.edge_penalty(x);
            if p > 0.0 {
                c.add(
                    term::LIMITS,
                    w.road_edge * p * dt,
                    D,
                    w.road_edge * g * dt,
                    2.0 * w.road_edge * dt,
                );
            }
        }
        if w.limits != 0.0 {
            let (p, g) = self.limits.penalty(x);
            c.terms[term::LIMITS] += w.limits * p * dt;
            if p > 0.0 {
                for i in 0..6 {
                    c.grad[i] += w.limits * g[i] * dt;
                    if g[i] != 0.0 {
                        c.hess[i] += 2.0 * w.limits * dt;
                    }
                }
            }
        }
    }

    /// Raw risk at the vehicle, social risk on the others (per step, C14, C3) and the
    /// contact term.
    fn neighbour_cost(&self, x: &State, k: usize, derivs: bool, active: &Active, c: &mut StepCost) {
        let w = &self.weights;
        let wr = w.risk * self.behaviour.avoid_risk;
        let ws = w.social * self.behaviour.social;
        let wc = w.contact;
        let wg = self.safe_gap.map_or(0.0, |g| g.weight);
        if (wr == 0.0 && ws == 0.0 && wc == 0.0 && wg == 0.0) || self.neighbours.is_empty() {
            return;
        }
        let mut acc = NeighbourRisk {
            wr,
            ws,
            scale: TableScale::of(self.hs, self.hd),
            ..NeighbourRisk::default()
        };
        let kk = k.min(self.steps);
        // The steps whose speeds give a neighbour's acceleration at `kk` (C22).
        let leader_accel = self.safe_gap.is_some_and(|g| g.leader_accel) && self.steps > 0;
        let (k0, k1) = if kk < self.steps {
            (kk, kk + 1)
        } else {
            (kk.saturating_sub(1), kk)
        };
        for &i in active.indices() {
            let Some(n) = self.neighbours.get(i as usize) else {
                continue;
            };
            let a = if leader_accel {
                (n.track[k1 * 4 + 2] - n.track[k0 * 4 + 2]) / self.dt
            } else {
                0.0
            };
            let o = Other {
                t: &n.track[kk * 4..kk * 4 + 4],
                both: (self.half.0 + n.half.0, self.half.1 + n.half.1),
                p: n.p,
                a,
            };
            if wc != 0.0 {
                self.contact(x, &o, derivs, c);
            }
            if let Some(g) = &self.safe_gap {
                self.gap(g, x, &o, derivs, c);
            }
            if wr == 0.0 && ws == 0.0 {
                continue;
            }
            self.risk_of(x, &o, n, derivs, &mut acc, c);
        }
        c.terms[term::RISK] = wr * acc.risk * self.dt;
        c.terms[term::SOCIAL] = ws * acc.social * self.dt;
    }

    /// Contact: penetration of the bodies along the shallower axis, pushed out along that
    /// axis (C14 with footprints, C24).
    #[inline]
    fn contact(&self, x: &State, o: &Other<'_>, derivs: bool, c: &mut StepCost) {
        let (t, both, p) = (o.t, o.both, o.p);
        let (rs, rd) = (x[S] - t[0], x[D] - t[1]);
        let (ps, pd) = (both.0 - rs.abs(), both.1 - rd.abs());
        if ps > 0.0 && pd > 0.0 {
            let (pen, axis, sign) = if pd <= ps {
                (pd, D, if rd < 0.0 { 1.0 } else { -1.0 })
            } else {
                (ps, S, if rs < 0.0 { 1.0 } else { -1.0 })
            };
            let f = self.weights.contact * p * self.dt;
            c.terms[term::CONTACT] += f * pen * pen;
            if derivs {
                c.grad[axis] += 2.0 * f * pen * sign;
                c.hess[axis] += 2.0 * f;
            }
        }
    }

    /// The safe gap to a neighbour ahead (C22, bumper to bumper with both bodies, C24).
    #[inline]
    fn gap(&self, g: &SafeGap, x: &State, o: &Other<'_>, derivs: bool, c: &mut StepCost) {
        let (t, both, p) = (o.t, o.both, o.p);
        if t[0] <= x[S] || g.weight == 0.0 {
            return;
        }
        let (phi, dphi) = g.conflict(x[D] - t[1], both.1);
        if phi == 0.0 {
            return;
        }
        let (need, dneed) = g.needed(x[VS], t[2], o.a);
        let viol = need - (t[0] - x[S] - both.0);
        if viol <= 0.0 {
            return;
        }
        let f = g.weight * p * self.dt;
        c.terms[term::GAP] += f * phi * viol * viol;
        if derivs {
            c.grad[S] += 2.0 * f * phi * viol;
            c.grad[VS] += 2.0 * f * phi * viol * dneed;
            c.grad[D] += f * dphi * viol * viol;
            c.hess[S] += 2.0 * f * phi;
            c.hess[VS] += 2.0 * f * phi * dneed * dneed;
        }
    }

    /// One neighbour's risk at the vehicle and the vehicle's own risk at it, at the
    /// clearance between the footprints: the response is even with a zero slope at the
    /// origin, so `U(clearance)` stays C1 where the clearance starts.
    #[inline]
    fn risk_of(
        &self,
        x: &State,
        o: &Other<'_>,
        n: &Neighbour<'_>,
        derivs: bool,
        acc: &mut NeighbourRisk,
        c: &mut StepCost,
    ) {
        let t = o.t;
        let footprint = if self.risk_at_clearance {
            o.both
        } else {
            (0.0, 0.0)
        };
        let (wr, ws) = (acc.wr, acc.ws);
        let dt = self.dt;
        let (ds, fs) = clearance(x[S] - t[0], footprint.0);
        let (dd, fd) = clearance(x[D] - t[1], footprint.1);
        if ds.abs() > self.reach.0 || dd.abs() > self.reach.1 {
            return;
        }
        let (dvs, dvd) = match self.risk_speed {
            RiskSpeed::Relative => (t[2] - x[VS], t[3] - x[VD]),
            RiskSpeed::Absolute => (t[2], t[3]),
        };
        let h = 1.0 + (dvs * dvs + dvd * dvd) * self.inv_vr2;
        let rel = matches!(self.risk_speed, RiskSpeed::Relative);
        // The neighbour's response at the vehicle; the vehicle's own response at the
        // neighbour is the same lookup when both share a table (U is even).
        let same = core::ptr::eq(n.table, self.own_table);
        // One stencil for both tables (zero beyond them).
        let st = Stencil::at(ds, dd, &acc.scale);
        let look = |t: &ResponseTable<'_>| st.as_ref().map_or((0.0, 0.0, 0.0), |st| t.eval_at(st));
        let (u, us, ud) = if wr != 0.0 || same {
            look(n.table)
        } else {
            (0.0, 0.0, 0.0)
        };
        let (us, ud) = (us * fs, ud * fd);
        let push = |f: f32, u: f32, us: f32, ud: f32, c: &mut StepCost| {
            c.grad[S] += f * h * us;
            c.grad[D] += f * h * ud;
            if rel {
                c.grad[VS] += f * u * (-2.0 * dvs * self.inv_vr2);
                c.grad[VD] += f * u * (-2.0 * dvd * self.inv_vr2);
            }
        };
        if wr != 0.0 {
            let a = n.amplitude * n.p;
            acc.risk += a * h * u;
            if derivs && u != 0.0 {
                push(wr * dt * a, u, us, ud, c);
            }
        }
        if ws != 0.0 {
            // d/dx U_own(x_j - x) = (grad U_own)(x - x_j): the gradient is odd.
            let (u, us, ud) = if same {
                (u, us, ud)
            } else {
                let (u, us, ud) = look(self.own_table);
                (u, us * fs, ud * fd)
            };
            let a = self.own_amplitude * n.p;
            acc.social += a * h * u;
            if derivs && u != 0.0 {
                push(ws * dt * a, u, us, ud, c);
            }
        }
    }

    /// Terminal: in the candidate lane, settled (`ed` the offset from the lane centre).
    #[inline]
    fn terminal_cost(&self, x: &State, ed: f32, c: &mut StepCost) {
        let w = &self.weights;
        let t = w.terminal_lane * ed * ed
            + w.terminal_lateral_speed * x[VD] * x[VD]
            + w.terminal_lateral_acc * x[AD] * x[AD];
        c.terms[term::TERMINAL] = t;
        c.grad[D] += 2.0 * w.terminal_lane * ed;
        c.grad[VD] += 2.0 * w.terminal_lateral_speed * x[VD];
        c.grad[AD] += 2.0 * w.terminal_lateral_acc * x[AD];
        c.hess[D] += 2.0 * w.terminal_lane;
        c.hess[VD] += 2.0 * w.terminal_lateral_speed;
        c.hess[AD] += 2.0 * w.terminal_lateral_acc;
    }

    fn control_cost(&self, u: &Input) -> f32 {
        0.5 * (self.behaviour.r_s * u[0] * u[0] + self.behaviour.r_d * u[1] * u[1]) * self.dt
    }
}

/// A candidate trajectory: inputs, states and cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Inputs per step.
    pub u: [Input; HORIZON],
    /// States per step, `x[0]` the initial state.
    pub x: [State; HORIZON + 1],
    /// Cost terms.
    pub terms: [f32; N_COST_TERMS],
    /// Total cost.
    pub cost: f32,
    /// Iterations the optimiser used.
    pub iterations: u32,
}

impl Candidate {
    /// All zero.
    pub const ZERO: Self = Self {
        u: [[0.0; 2]; HORIZON],
        x: [[0.0; 6]; HORIZON + 1],
        terms: [0.0; N_COST_TERMS],
        cost: 0.0,
        iterations: 0,
    };
}

fn total(terms: &[f32; N_COST_TERMS]) -> f32 {
    terms.iter().sum()
}

/// The cold-start feedback law (C13's initial guess): a critically damped pull of `d` to
/// the target lane's centre and, longitudinally, IDM toward the desired speed behind the
/// nearest vehicle ahead in that lane (extrapolated at constant speed; Treiber et al.
/// 2000 with a 1.5 s headway, 2 m jam gap, 1.5 / 2 m/s^2), through the jerks, projected on
/// the box; zero jerk for the first `frozen` steps. An obstacle-aware cold start seeds the
/// equilibrium with plausible predictions.
#[derive(Clone, Copy, Debug)]
pub struct FeedbackLaw<'b> {
    /// The vehicle's behaviour (desired speed).
    pub behaviour: &'b Behaviour,
    /// Input box.
    pub bounds: InputBounds,
    /// Step, s.
    pub dt: f32,
    /// Steps of the horizon.
    pub steps: usize,
    /// Target lane centre, m.
    pub target_d: f32,
    /// Steps of zero jerk first (reaction delay, C3).
    pub frozen: usize,
    /// Half the vehicle's length, m (the bumper gap is the centre distance less the two
    /// half lengths, C24).
    pub half_length: f32,
}

impl FeedbackLaw<'_> {
    /// The law's inputs from `x0` behind `leader` (`(s, s', half length)` now of the
    /// nearest vehicle ahead in the target lane).
    pub fn inputs(&self, x0: &State, leader: Option<(f32, f32, f32)>, u: &mut [Input; HORIZON]) {
        let idm = crate::traffic::IdmParams {
            desired_speed: self.behaviour.desired_speed.max(0.1),
            time_headway_s: 1.5,
            min_gap_m: 2.0,
            max_accel: 1.5,
            comfort_decel: 2.0,
            exponent: 4.0,
            max_decel: 6.0,
            coolness: 0.0,
        };
        let (dt, steps) = (self.dt, self.steps);
        let mut x = *x0;
        for k in 0..HORIZON {
            if k >= steps {
                u[k] = [0.0; 2];
                continue;
            }
            let (js, jd) = if k < self.frozen {
                (0.0, 0.0)
            } else {
                let t = k as f32 * dt;
                let lead = leader.map(|(s, v, hl)| (s + v * t - x[S] - (self.half_length + hl), v));
                let a_des = crate::traffic::idm_acceleration(&idm, x[VS], lead).clamp(-4.0, 1.5);
                let wn = 0.9f32;
                let ad_des = -2.0 * wn * x[VD] - wn * wn * (x[D] - self.target_d);
                (1.5 * (a_des - x[AS]), 1.8 * (ad_des - x[AD]))
            };
            u[k] = self.bounds.project([js, jd]);
            x = dynamics::step(&x, &u[k], dt);
            if x[VS] < 0.0 {
                x[VS] = 0.0;
            }
        }
    }
}

/// The Riccati gains of one backward pass: feedback on the axis state (3) and feedforward,
/// per step and axis.
type Gains = [[[f32; 4]; 2]; HORIZON];

/// The two axes of the triple integrator, as state indices (position, speed, acceleration).
const AXES: [[usize; 3]; 2] = [[S, VS, AS], [D, VD, AD]];

impl BestResponse<'_> {
    /// Rolls `u` out from `x0` into `x` and returns the cost terms.
    pub fn evaluate(
        &self,
        x0: &State,
        u: &[Input; HORIZON],
        x: &mut [State; HORIZON + 1],
    ) -> [f32; N_COST_TERMS] {
        self.rollout(x0, u, x);
        self.cost_terms(u, x)
    }

    fn rollout(&self, x0: &State, u: &[Input; HORIZON], x: &mut [State; HORIZON + 1]) {
        x[0] = *x0;
        for k in 0..self.steps {
            x[k + 1] = dynamics::step(&x[k], &u[k], self.dt);
        }
    }

    /// Cost terms of a rolled-out trajectory.
    fn cost_terms(&self, u: &[Input; HORIZON], x: &[State; HORIZON + 1]) -> [f32; N_COST_TERMS] {
        let mut terms = [0.0; N_COST_TERMS];
        for w in 0..WINDOWS {
            let active = self.active_in(x, w);
            for k in window_steps(w, self.steps) {
                terms[term::CONTROL] += self.control_cost(&u[k - 1]);
                let c = self.state_cost(&x[k], k, false, &active);
                for t in 0..N_COST_TERMS {
                    terms[t] += c.terms[t];
                }
            }
        }
        terms
    }

    /// Cost terms of a rolled-out trajectory, keeping each step's derivatives in
    /// `steps_out` (entry k for state k; entry 0 unused) for the next backward pass.
    fn cost_terms_derivs(
        &self,
        u: &[Input; HORIZON],
        x: &[State; HORIZON + 1],
        steps_out: &mut [StepCost; HORIZON + 1],
    ) -> [f32; N_COST_TERMS] {
        let mut terms = [0.0; N_COST_TERMS];
        for w in 0..WINDOWS {
            let active = self.active_in(x, w);
            for k in window_steps(w, self.steps) {
                terms[term::CONTROL] += self.control_cost(&u[k - 1]);
                let c = self.state_cost(&x[k], k, true, &active);
                for t in 0..N_COST_TERMS {
                    terms[t] += c.terms[t];
                }
                steps_out[k] = c;
            }
        }
        terms
    }

    /// The neighbours that can add to the cost of the states of window `w` of `x`: those
    /// whose track's box in the window comes within reach of the box of `x` (the risk
    /// reach beyond the footprint, the bodies, and ahead the safe gap at the window's
    /// highest speed), with a metre to spare. A window with a NaN state keeps every
    /// neighbour (whatever they add, it is what the unculled sum adds).
    fn active_in(&self, x: &[State; HORIZON + 1], w: usize) -> Active {
        let mut a = Active {
            idx: [0; MAX_NEIGHBOURS],
            len: 0,
        };
        let n = self.neighbours.len().min(MAX_NEIGHBOURS);
        let (mut s0, mut s1, mut d0, mut d1) = (
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
        );
        let mut vmax = f32::NEG_INFINITY;
        let mut nan = false;
        for k in window_steps(w, self.steps) {
            let xk = &x[k];
            nan |= xk[S].is_nan() || xk[D].is_nan() || xk[VS].is_nan();
            s0 = s0.min(xk[S]);
            s1 = s1.max(xk[S]);
            d0 = d0.min(xk[D]);
            d1 = d1.max(xk[D]);
            vmax = vmax.max(xk[VS]);
        }
        let (behind, ahead, side) = self.reach_bounds(vmax);
        for (i, nb) in self.neighbours[..n].iter().enumerate() {
            // The bounds grow by the neighbour's own half extents (C24).
            let (hl, hw) = nb.half;
            let out = !nan
                && nb.windows.get(w).is_some_and(|b| {
                    b[0] - s1 >= ahead + hl
                        || b[1] - s0 <= -(behind + hl)
                        || b[2] - d1 >= side + hw
                        || b[3] - d0 <= -(side + hw)
                });
            if !out {
                a.idx[a.len] = i as u8;
                a.len += 1;
            }
        }
        a
    }

    /// How far behind, ahead and to the side (centre offsets, m) a neighbour can add to
    /// the cost of a state at speed up to `vmax`, less the neighbour's own half extents
    /// (which [`Self::active_in`] adds per neighbour: every term reaches at most that much
    /// further for a larger body); infinite where a parameter is not finite.
    fn reach_bounds(&self, vmax: f32) -> (f32, f32, f32) {
        const SLACK: f32 = 1.0;
        let finite = |v: f32| if v.is_finite() { v } else { f32::INFINITY };
        let (hl, hw) = self.half;
        let behind = finite(self.reach.0 + hl + SLACK);
        let mut side = finite(self.reach.1 + hw + SLACK);
        let mut ahead = behind;
        if let Some(g) = self.safe_gap.as_ref().filter(|g| g.weight != 0.0) {
            let stop = SafeGap::stopping(vmax.max(0.0), g.host, g.commit_s).0;
            ahead = ahead.max(finite(hl + g.margin + stop + SLACK));
            side = side.max(finite(hw + g.fade + SLACK));
        }
        (behind, ahead, side)
    }

    /// Exact gradient `dJ/du` by the adjoint (C13): `y_H = grad l_H` (terminal included),
    /// `y_k = grad l_k + A' y_{k+1}`, `dJ/du_k = dt R u_k + B' y_{k+1}`. Returns J.
    pub fn gradient(&self, x0: &State, u: &[Input; HORIZON], grad: &mut [Input; HORIZON]) -> f32 {
        let mut x = [[0.0f32; 6]; HORIZON + 1];
        let terms = self.evaluate(x0, u, &mut x);
        let dt = self.dt;
        let h = 0.5 * dt * dt;
        let c3 = h * dt / 3.0;
        let all = Active::all(self.neighbours.len());
        let mut y = self.state_cost(&x[self.steps], self.steps, true, &all).grad;
        for k in (0..self.steps).rev() {
            // dJ/du_k = dt R u_k + B' y_{k+1}
            grad[k] = [
                dt * self.behaviour.r_s * u[k][0] + c3 * y[S] + h * y[VS] + dt * y[AS],
                dt * self.behaviour.r_d * u[k][1] + c3 * y[D] + h * y[VD] + dt * y[AD],
            ];
            if k == 0 {
                break;
            }
            // y_k = grad l_k + A' y_{k+1}
            let g = self.state_cost(&x[k], k, true, &all).grad;
            let yn = [
                g[S] + y[S],
                g[D] + y[D],
                g[VS] + dt * y[S] + y[VS],
                g[VD] + dt * y[D] + y[VD],
                g[AS] + h * y[S] + dt * y[VS] + y[AS],
                g[AD] + h * y[D] + dt * y[VD] + y[AD],
            ];
            y = yn;
        }
        total(&terms)
    }

    /// Initial inputs of a candidate: the [`FeedbackLaw`] toward `target_d` without a
    /// leader.
    pub fn initial_guess(&self, x0: &State, u: &mut [Input; HORIZON]) {
        FeedbackLaw {
            behaviour: &self.behaviour,
            bounds: self.bounds,
            dt: self.dt,
            steps: self.steps,
            target_d: self.target_d,
            frozen: self.frozen_steps,
            half_length: self.half.0,
        }
        .inputs(x0, None, u);
    }

    /// Minimises J over the inputs from the initial inputs in `cand.u` with at most
    /// `max_iterations` iLQR iterations; fills `cand` (inputs within the box, states, cost).
    pub fn optimise(
        &self,
        x0: &State,
        config: &ControlConfig,
        max_iterations: u32,
        cand: &mut Candidate,
    ) {
        self.optimise_from(x0, config, max_iterations, cand, None);
    }

    /// [`Self::optimise`] starting from the cheaper of the inputs in `cand.u` and
    /// `alternative` (both projected on the box; `alternative` keeps `cand.u`'s frozen
    /// steps).
    pub fn optimise_from(
        &self,
        x0: &State,
        config: &ControlConfig,
        max_iterations: u32,
        cand: &mut Candidate,
        alternative: Option<&[Input; HORIZON]>,
    ) {
        let mut derivs = [StepCost::default(); HORIZON + 1];
        let mut scratch = [StepCost::default(); HORIZON + 1];
        let (mut terms, mut j) = self.start(x0, cand, alternative, &mut derivs, &mut scratch);
        let mut mu = config.regularisation.max(1e-6);
        let mut iterations = 0;
        let mut gain: Gains = [[[0.0f32; 4]; 2]; HORIZON];
        for _ in 0..max_iterations {
            iterations += 1;
            self.backward_pass(cand, &derivs, mu, &mut gain);
            match self.line_search(x0, config, cand, &gain, j, &mut scratch) {
                Some((t, jn)) => {
                    let decrease = j - jn;
                    derivs[..=self.steps].copy_from_slice(&scratch[..=self.steps]);
                    terms = t;
                    let rel = decrease / j.abs().max(1.0);
                    j = jn;
                    mu = (mu * 0.5).max(config.regularisation.max(1e-6));
                    if rel < config.tolerance {
                        break;
                    }
                }
                None => {
                    mu *= 10.0;
                    if mu > 1e6 {
                        break;
                    }
                }
            }
        }
        cand.terms = terms;
        cand.cost = j;
        cand.iterations = iterations;
    }

    /// The starting point of the optimisation: `cand.u` projected on the box, or the
    /// alternative if it is cheaper, or the feedback guess if neither is finite. Leaves
    /// the states in `cand.x` and their derivatives in `derivs`; returns the terms and J.
    fn start(
        &self,
        x0: &State,
        cand: &mut Candidate,
        alternative: Option<&[Input; HORIZON]>,
        derivs: &mut [StepCost; HORIZON + 1],
        scratch: &mut [StepCost; HORIZON + 1],
    ) -> ([f32; N_COST_TERMS], f32) {
        let n = self.steps;
        for k in 0..HORIZON {
            cand.u[k] = if k >= n {
                [0.0; 2]
            } else {
                self.bounds.project(cand.u[k])
            };
        }
        self.rollout(x0, &cand.u, &mut cand.x);
        let mut terms = self.cost_terms_derivs(&cand.u, &cand.x, derivs);
        let mut j = total(&terms);
        if let Some(alt) = alternative {
            let mut u_new = [[0.0f32; 2]; HORIZON];
            let mut x_new = [[0.0f32; 6]; HORIZON + 1];
            for k in 0..HORIZON {
                u_new[k] = if k >= n {
                    [0.0; 2]
                } else if k < self.frozen_steps {
                    cand.u[k]
                } else {
                    self.bounds.project(alt[k])
                };
            }
            self.rollout(x0, &u_new, &mut x_new);
            let t = self.cost_terms_derivs(&u_new, &x_new, scratch);
            let ja = total(&t);
            if ja < j || (!j.is_finite() && ja.is_finite()) {
                cand.u = u_new;
                cand.x = x_new;
                *derivs = *scratch;
                terms = t;
                j = ja;
            }
        }
        if !j.is_finite() {
            // A non-finite start: fall back to the feedback guess.
            self.initial_guess(x0, &mut cand.u);
            self.rollout(x0, &cand.u, &mut cand.x);
            terms = self.cost_terms_derivs(&cand.u, &cand.x, derivs);
            j = total(&terms);
        }
        (terms, j)
    }

    /// The backward pass: one 3x3 Riccati recursion per axis on the Gauss-Newton model of
    /// the cost (control-limited: a saturated input gets no feedback, Tassa, Mansard,
    /// Todorov 2014), regularised by `mu`; writes the gains.
    fn backward_pass(
        &self,
        cand: &Candidate,
        derivs: &[StepCost; HORIZON + 1],
        mu: f32,
        gain: &mut Gains,
    ) {
        let dt = self.dt;
        let h = 0.5 * dt * dt;
        let bvec = [h * dt / 3.0, h, dt];
        let last = derivs[self.steps];
        let mut pm = [[[0.0f32; 3]; 3]; 2];
        let mut pv = [[0.0f32; 3]; 2];
        for (ax, idx) in AXES.iter().enumerate() {
            for i in 0..3 {
                pm[ax][i][i] = last.hess[idx[i]];
                pv[ax][i] = last.grad[idx[i]];
            }
        }
        let r = [self.behaviour.r_s * dt, self.behaviour.r_d * dt];
        let bound = [self.bounds.jerk_s, self.bounds.jerk_d];
        for k in (0..self.steps).rev() {
            let lk = if k > 0 {
                derivs[k]
            } else {
                StepCost::default()
            };
            for (ax, idx) in AXES.iter().enumerate() {
                let (qxx, qx, qux) = q_terms(&pm[ax], &pv[ax], &lk, idx, dt, &bvec);
                if k < self.frozen_steps {
                    gain[k][ax] = [0.0; 4];
                    pm[ax] = qxx;
                    pv[ax] = qx;
                    continue;
                }
                let (pmat, pvec) = (&pm[ax], &pv[ax]);
                let pb = mat_vec(pmat, &bvec);
                let bpb = bvec[0] * pb[0] + bvec[1] * pb[1] + bvec[2] * pb[2];
                let quu = r[ax] + bpb + mu;
                let qu = r[ax] * cand.u[k][ax]
                    + bvec[0] * pvec[0]
                    + bvec[1] * pvec[1]
                    + bvec[2] * pvec[2];
                let (g, qxx, qx) = riccati_step(qxx, qx, qux, quu, qu, cand.u[k][ax], bound[ax]);
                gain[k][ax] = g;
                pm[ax] = qxx;
                pv[ax] = qx;
            }
        }
    }

    /// The forward pass with backtracking on J from the gains: the first step length that
    /// lowers J is accepted into `cand` (its derivatives in `scratch`); `None` if none does.
    fn line_search(
        &self,
        x0: &State,
        config: &ControlConfig,
        cand: &mut Candidate,
        gain: &Gains,
        j: f32,
        scratch: &mut [StepCost; HORIZON + 1],
    ) -> Option<([f32; N_COST_TERMS], f32)> {
        let n = self.steps;
        let mut x_new = [[0.0f32; 6]; HORIZON + 1];
        let mut u_new = [[0.0f32; 2]; HORIZON];
        let mut alpha = 1.0f32;
        for _ in 0..config.line_search_steps {
            x_new[0] = *x0;
            for k in 0..n {
                if k < self.frozen_steps {
                    u_new[k] = cand.u[k];
                } else {
                    let mut uk = cand.u[k];
                    for (ax, idx) in AXES.iter().enumerate() {
                        let g = &gain[k][ax];
                        let dx = [
                            x_new[k][idx[0]] - cand.x[k][idx[0]],
                            x_new[k][idx[1]] - cand.x[k][idx[1]],
                            x_new[k][idx[2]] - cand.x[k][idx[2]],
                        ];
                        uk[ax] += alpha * g[3] + g[0] * dx[0] + g[1] * dx[1] + g[2] * dx[2];
                    }
                    u_new[k] = self.bounds.project(uk);
                }
                x_new[k + 1] = dynamics::step(&x_new[k], &u_new[k], self.dt);
            }
            let t = self.cost_terms_derivs(&u_new, &x_new, scratch);
            let jn = total(&t);
            if jn.is_finite() && jn < j {
                cand.u[..n].copy_from_slice(&u_new[..n]);
                cand.x[..=n].copy_from_slice(&x_new[..=n]);
                return Some((t, jn));
            }
            alpha *= 0.5;
        }
        None
    }
}

/// `P v` for a 3x3 `P`.
#[inline]
fn mat_vec(p: &[[f32; 3]; 3], v: &[f32; 3]) -> [f32; 3] {
    [
        p[0][0] * v[0] + p[0][1] * v[1] + p[0][2] * v[2],
        p[1][0] * v[0] + p[1][1] * v[1] + p[1][2] * v[2],
        p[2][0] * v[0] + p[2][1] * v[1] + p[2][2] * v[2],
    ]
}

/// The state terms of one axis' Q-function at a step: `Q_xx = l_xx + A' P A`,
/// `Q_x = l_x + A' p`, `Q_ux = B' P A` with `A = [[1,dt,h],[0,1,dt],[0,0,1]]`.
#[inline]
fn q_terms(
    pmat: &[[f32; 3]; 3],
    pvec: &[f32; 3],
    lk: &StepCost,
    idx: &[usize; 3],
    dt: f32,
    bvec: &[f32; 3],
) -> ([[f32; 3]; 3], [f32; 3], [f32; 3]) {
    let h = 0.5 * dt * dt;
    let apply_a = |v: [f32; 3]| [v[0] + dt * v[1] + h * v[2], v[1] + dt * v[2], v[2]];
    let at = |v: [f32; 3]| [v[0], dt * v[0] + v[1], h * v[0] + dt * v[1] + v[2]];
    let pb = mat_vec(pmat, bvec);
    // B' P A = (A' P B)'
    let qux = at(pb);
    // A' P A: columns A' (P A e_j)
    let mut apa = [[0.0f32; 3]; 3];
    for jcol in 0..3 {
        let mut e = [0.0f32; 3];
        e[jcol] = 1.0;
        let col = at(mat_vec(pmat, &apply_a(e)));
        for i in 0..3 {
            apa[i][jcol] = col[i];
        }
    }
    let mut qxx = apa;
    let mut qx = at(*pvec);
    for i in 0..3 {
        qxx[i][i] += lk.hess[idx[i]];
        qx[i] += lk.grad[idx[i]];
    }
    (qxx, qx, qux)
}

/// One control-limited Riccati step of a scalar input `u` within `[-bound, bound]`:
/// the gains `[K (3), k]` and the value function's `(P, p)` for the step before.
#[inline]
fn riccati_step(
    mut qxx: [[f32; 3]; 3],
    mut qx: [f32; 3],
    qux: [f32; 3],
    quu: f32,
    qu: f32,
    u: f32,
    bound: f32,
) -> ([f32; 4], [[f32; 3]; 3], [f32; 3]) {
    let inv = 1.0 / quu;
    let target = u - qu * inv;
    if target.abs() > bound {
        // The input sits on the box, no feedback, and the value function keeps Q_xx.
        let kc = target.clamp(-bound, bound) - u;
        for i in 0..3 {
            qx[i] += qux[i] * kc;
        }
        ([0.0, 0.0, 0.0, kc], qxx, qx)
    } else {
        for i in 0..3 {
            for jj in 0..3 {
                qxx[i][jj] -= qux[i] * qux[jj] * inv;
            }
            qx[i] -= qux[i] * qu * inv;
        }
        (
            [-qux[0] * inv, -qux[1] * inv, -qux[2] * inv, -qu * inv],
            qxx,
            qx,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GRID_D;
    use crate::config::{DynamicsConfig, PlannerConfig, RoadConfig};
    use crate::grid::Block;
    use crate::styles::Behaviour;
    use crate::wire::StyleCode;

    const COLS: usize = 60;

    fn problem<'a>(
        phi: &'a [f32],
        neighbours: &'a [Neighbour<'a>],
        table: &'a ResponseTable<'a>,
    ) -> BestResponse<'a> {
        let cfg = PlannerConfig::default();
        let geom = GridGeometry::around(200.0, &cfg.grid);
        let block = Block {
            data: phi,
            col0: 70,
            cols: COLS,
        };
        let mut blocks = [Block {
            data: phi,
            col0: 70,
            cols: COLS,
        }; MAX_KNOTS];
        blocks[0] = block;
        let mut knot_steps = [0; MAX_KNOTS];
        knot_steps[1] = 80;
        BestResponse {
            behaviour: Behaviour::of(
                &cfg.styles,
                StyleCode::Cooperative,
                0.5,
                0.0,
                0.5,
                30.0,
                0.1,
            ),
            weights: cfg.control.weights,
            limits: StateLimits::from_config(&DynamicsConfig::default(), &RoadConfig::default()),
            bounds: InputBounds::from_config(&cfg.dynamics),
            dt: 0.1,
            steps: 80,
            target_d: 3.75,
            frozen_steps: 0,
            potential: Potential {
                blocks,
                knot_steps,
                knots: 2,
                geom,
            },
            neighbours,
            own_table: table,
            own_amplitude: 1.0,
            risk_speed: RiskSpeed::Relative,
            inv_vr2: 1.0 / 1600.0,
            hs: geom.hs,
            hd: geom.hd,
            reach: (60.0, 8.0),
            half: (2.4, 0.9),
            risk_at_clearance: true,
            safe_gap: None,
        }
    }

    fn smooth_phi() -> [f32; COLS * GRID_D] {
        let mut phi = [0.0; COLS * GRID_D];
        for l in 0..GRID_D {
            for i in 0..COLS {
                phi[l * COLS + i] = libm::sinf(0.1 * i as f32) * libm::cosf(0.3 * l as f32);
            }
        }
        phi
    }

    /// A neighbour's predicted `[s, d, s', d']` per step: constant speed `v` along s from
    /// `s0`, at lateral position `d`.
    fn straight_track(s0: f32, d: f32, v: f32) -> [f32; 4 * (HORIZON + 1)] {
        core::array::from_fn(|i| {
            let k = (i / 4) as f32;
            match i % 4 {
                0 => s0 + v * 0.1 * k,
                1 => d,
                2 => v,
                _ => 0.0,
            }
        })
    }

    fn neighbour<'a>(
        track: &'a [f32],
        table: &'a ResponseTable<'a>,
        windows: &'a mut [[f32; 4]; WINDOWS],
    ) -> Neighbour<'a> {
        track_windows(track, 80, windows);
        Neighbour {
            track,
            p: 0.8,
            amplitude: 1.0,
            table,
            windows,
            half: (2.4, 0.9),
        }
    }

    #[test]
    fn adjoint_gradient_matches_finite_differences() {
        let phi = smooth_phi();
        // A neighbour in reach (risk and social terms) besides the potential, speed,
        // lane, limits and terminal terms.
        let mut store = [0.0f32; crate::fields::TABLE_LEN];
        let table = ResponseTable::tabulate(&mut store, 8.0, 1.0, 8.0, 2.4096, 0.8421).unwrap();
        let track = straight_track(215.0, 2.0, 20.0);
        let mut windows = [[0.0f32; 4]; WINDOWS];
        let neighbours = [neighbour(&track, &table, &mut windows)];
        let mut p = problem(&phi, &neighbours, &table);
        // The contact term has its own test (its stiff default swamps f32 differences).
        p.weights.contact = 0.0;
        assert_gradient_matches(&p);
    }

    /// The contact term (C14): a neighbour overtaking the vehicle one metre to its side
    /// overlaps it for a stretch of the horizon; adjoint against finite differences, with a
    /// weight small enough for f32 differences.
    #[test]
    fn contact_gradient_matches_finite_differences() {
        let phi = smooth_phi();
        let mut store = [0.0f32; crate::fields::TABLE_LEN];
        let table = ResponseTable::tabulate(&mut store, 8.0, 1.0, 8.0, 2.4096, 0.8421).unwrap();
        let track = straight_track(180.0, 1.5, 26.0);
        let mut windows = [[0.0f32; 4]; WINDOWS];
        let neighbours = [neighbour(&track, &table, &mut windows)];
        let mut p = problem(&phi, &neighbours, &table);
        p.weights.contact = 20.0;
        p.weights.risk = 0.0;
        p.weights.social = 0.0;
        let x0 = [200.0, 0.5, 22.0, 0.1, 0.2, 0.0];
        let mut x = [[0.0f32; 6]; HORIZON + 1];
        let u = [[0.0f32; 2]; HORIZON];
        let c = p.evaluate(&x0, &u, &mut x);
        assert!(
            c[term::CONTACT] > 1.0,
            "the bodies overlap along the way: {c:?}"
        );
        assert_gradient_matches(&p);
    }

    fn assert_gradient_matches(p: &BestResponse<'_>) {
        assert_gradient_matches_from(p, [200.0, 0.5, 22.0, 0.1, 0.2, 0.0]);
    }

    /// The adjoint against central differences of J in f32, from `x0` (a small `s` keeps
    /// the last steps' position effects above f32 resolution).
    fn assert_gradient_matches_from(p: &BestResponse<'_>, x0: State) {
        let mut u = [[0.0f32; 2]; HORIZON];
        for k in 0..HORIZON {
            u[k] = [
                0.5 * libm::sinf(0.2 * k as f32),
                0.3 * libm::cosf(0.15 * k as f32),
            ];
        }
        let mut g = [[0.0f32; 2]; HORIZON];
        p.gradient(&x0, &u, &mut g);
        let mut x = [[0.0f32; 6]; HORIZON + 1];
        let mut worst = 0.0f32;
        for &k in &[0usize, 5, 20, 40, 60, 79] {
            for ax in 0..2 {
                let e = 1e-2;
                let mut up = u;
                let mut um = u;
                up[k][ax] += e;
                um[k][ax] -= e;
                let jp = total(&p.evaluate(&x0, &up, &mut x));
                let jm = total(&p.evaluate(&x0, &um, &mut x));
                let fd = (jp - jm) / (2.0 * e);
                let err = (fd - g[k][ax]).abs() / (1e-2 + fd.abs().max(g[k][ax].abs()));
                worst = worst.max(err);
                assert!(
                    err < 0.05,
                    "step {k} axis {ax}: adjoint {} vs fd {fd}",
                    g[k][ax]
                );
            }
        }
        assert!(worst < 0.05);
    }

    #[test]
    fn optimiser_decreases_cost_and_respects_the_box() {
        let phi = smooth_phi();
        let mut store = [0.0f32; crate::fields::TABLE_LEN];
        let table = ResponseTable::tabulate(&mut store, 8.0, 1.0, 8.0, 2.4096, 0.8421).unwrap();
        let p = problem(&phi, &[], &table);
        let x0 = [200.0, 0.0, 22.0, 0.0, 0.0, 0.0];
        let mut cand = Candidate::ZERO;
        p.initial_guess(&x0, &mut cand.u);
        let mut x = [[0.0f32; 6]; HORIZON + 1];
        let j0 = total(&p.evaluate(&x0, &cand.u, &mut x));
        p.optimise(&x0, &ControlConfig::default(), 20, &mut cand);
        assert!(cand.cost <= j0, "{} > {j0}", cand.cost);
        for u in &cand.u {
            assert!(p.bounds.contains(u));
        }
        // It reaches the target lane and settles there.
        assert!(
            (cand.x[80][D] - 3.75).abs() < 0.3,
            "d_H = {}",
            cand.x[80][D]
        );
        assert!(cand.x.iter().all(|x| x.iter().all(|v| v.is_finite())));
    }

    #[test]
    fn the_safe_gap_matches_a_numerical_stop_and_its_gradient() {
        // Stopping distance with a jerk-limited onset against a fine integration.
        for (v, jerk, decel, delay) in [
            (25.0f32, 3.0f32, 6.0f32, 0.3f32),
            (4.0, 3.0, 6.0, 0.3),
            (30.0, 10.0, 8.0, 0.0),
        ] {
            let (d, dv) = SafeGap::stopping(v, (jerk, decel), delay);
            let (mut s, mut vv, mut a, h) = (v as f64 * delay as f64, v as f64, 0.0f64, 1e-5f64);
            while vv > 0.0 {
                a = (a - jerk as f64 * h).max(-(decel as f64));
                s += vv * h;
                vv += a * h;
            }
            assert!((d as f64 - s).abs() < 0.05, "v {v}: {d} vs {s}");
            let (d2, _) = SafeGap::stopping(v + 0.01, (jerk, decel), delay);
            assert!(
                ((d2 - d) / 0.01 - dv).abs() < 0.05 * dv.abs().max(1.0),
                "{v}"
            );
        }
        // From an acceleration (the check's law for a vehicle ahead, C20): against a fine
        // integration, braking already, accelerating, beyond the limit, stopped by the
        // ramp; from none it is the stop without delay.
        for (v, a0, jerk, decel) in [
            (25.0f32, -6.0f32, 10.0f32, 8.0f32),
            (25.0, 1.5, 10.0, 8.0),
            (25.0, -9.0, 10.0, 8.0),
            (1.0, -2.0, 10.0, 8.0),
            (0.2, 1.0, 10.0, 8.0),
            (30.0, 0.0, 10.0, 8.0),
        ] {
            let d = SafeGap::stopping_from(v, a0, (jerk, decel));
            let (mut s, mut vv, h) = (0.0f64, v as f64, 1e-5f64);
            let mut a = (a0 as f64).max(-(decel as f64));
            while vv > 0.0 {
                s += vv * h;
                vv += a * h;
                a = (a - jerk as f64 * h).max(-(decel as f64));
            }
            assert!((d as f64 - s).abs() < 0.05, "v {v}, a0 {a0}: {d} vs {s}");
        }
        let (d0, _) = SafeGap::stopping(30.0, (10.0, 8.0), 0.0);
        assert!((SafeGap::stopping_from(30.0, 0.0, (10.0, 8.0)) - d0).abs() < 1e-3);
        // With the term on, the adjoint gradient still matches finite differences.
        let phi = smooth_phi();
        let mut store = [0.0f32; crate::fields::TABLE_LEN];
        let table = ResponseTable::tabulate(&mut store, 8.0, 1.0, 8.0, 2.4096, 0.8421).unwrap();
        // Near s = 0, so that the last steps' effect on position is above f32 resolution.
        let track = straight_track(45.0, 0.6, 18.0);
        let mut windows = [[0.0f32; 4]; WINDOWS];
        let neighbours = [neighbour(&track, &table, &mut windows)];
        let mut p = problem(&phi, &neighbours, &table);
        p.weights.contact = 0.0;
        p.weights.risk = 0.0;
        p.weights.social = 0.0;
        p.safe_gap = Some(test_gap(0.05, true));
        let x0 = [0.0, 0.5, 22.0, 0.1, 0.2, 0.0];
        let mut x = [[0.0f32; 6]; HORIZON + 1];
        let u = [[0.0f32; 2]; HORIZON];
        let terms = p.evaluate(&x0, &u, &mut x);
        assert!(terms[term::GAP] > 0.0, "the gap is short: {terms:?}");
        assert_gradient_matches_from(&p, x0);
    }

    /// The safe gap with the defaults' parameters (C22), weight and leader acceleration
    /// as given.
    fn test_gap(weight: f32, leader_accel: bool) -> SafeGap {
        SafeGap {
            weight,
            commit_s: 0.3,
            host: (3.0, 6.0),
            other: (10.0, 8.0),
            fade: 0.6,
            margin: 1.0,
            leader_accel,
        }
    }

    #[test]
    fn the_safe_gap_takes_a_leader_braking_already() {
        // A leader 60 m ahead at 25 m/s braking at 6 m/s^2 (its predicted speeds fall by
        // 0.6 m/s a step): it stops about 9 m shorter than one that first ramps its
        // braking up, and the host's missing gap grows by that (C22).
        let phi = smooth_phi();
        let mut store = [0.0f32; crate::fields::TABLE_LEN];
        let table = ResponseTable::tabulate(&mut store, 8.0, 1.0, 8.0, 2.4096, 0.8421).unwrap();
        let track: [f32; 4 * (HORIZON + 1)] = core::array::from_fn(|i| {
            let t = 0.1 * (i / 4) as f32;
            let v = (25.0 - 6.0 * t).max(0.0);
            let tv = t.min(25.0 / 6.0);
            match i % 4 {
                0 => 60.0 + 25.0 * tv - 3.0 * tv * tv,
                1 => 0.0,
                2 => v,
                _ => 0.0,
            }
        });
        let mut windows = [[0.0f32; 4]; WINDOWS];
        let neighbours = [neighbour(&track, &table, &mut windows)];
        let mut p = problem(&phi, &neighbours, &table);
        p.weights.contact = 0.0;
        p.weights.risk = 0.0;
        p.weights.social = 0.0;
        let gap = |leader_accel: bool| {
            let mut q = p;
            q.safe_gap = Some(test_gap(1.0, leader_accel));
            let mut x = [[0.0f32; 6]; HORIZON + 1];
            q.evaluate(
                &[0.0, 0.0, 25.0, 0.0, 0.0, 0.0],
                &[[0.0; 2]; HORIZON],
                &mut x,
            )[term::GAP]
        };
        let (with, without) = (gap(true), gap(false));
        assert!(
            without > 0.0 && with > 1.03 * without,
            "with {with}, without {without}"
        );
        // The needed gap itself, at the first step.
        let (g, off) = (test_gap(1.0, true), test_gap(1.0, false));
        let more = g.needed(25.0, 25.0, -6.0).0 - off.needed(25.0, 25.0, -6.0).0;
        // 48.85 m from a fresh ramp (0.8 s to 8 m/s^2), 39.68 m from 6 m/s^2 (0.2 s).
        assert!((more - 9.17).abs() < 0.05, "{more}");
    }
}
