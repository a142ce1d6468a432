//! Mean-field equilibrium (Theorems 1-2, C15-C16): damped best responses of every vehicle
//! to the predictions of all the others.
//!
//! Each iteration (Jacobi: every best response sees the same predictions):
//! 1. the predictions (a mixture of candidates per vehicle, C15) are frozen into a
//!    snapshot; the field sources at the time knots are their candidates' positions,
//!    weighted by probability, and the accumulated fields are rebuilt (C9, C12: fields
//!    are rebuilt in every iteration, freezing them would make the equilibrium trivial);
//! 2. every vehicle, with its own style, builds its view at each knot (its own
//!    contribution left out), fuses it into its unified potential on the patch of the
//!    window its candidates visit around that knot, and optimises one candidate per target
//!    lane (host: every lane; others: their lane and the adjacent ones) against its
//!    potential and the per-step risk of the snapshot;
//! 3. its predictions move toward the best responses with damping beta, per candidate
//!    (inputs and states, which stay dynamically consistent since the dynamics are linear
//!    and the input box convex) and per probability.
//!
//! The iteration stops when the identity-coupling distance between successive
//! predictions, `sqrt(mean over vehicles and knots of |dx|^2)` of the mixture-mean
//! positions (an upper bound of W2 between the empirical measures), is below the tolerance,
//! or at the cap (status `IterationCap`). The contraction factor of the damped map is
//! fitted to the residuals and reported with the factor of the undamped map,
//! `rho = (rho_fit - 1 + beta) / beta` (C16); the paper claims rho < 1.
//!
//! Warm start across cycles: the previous cycle's inputs of each vehicle (by id), shifted by
//! the elapsed steps, and its probabilities; each vehicle's potential starts from its
//! previous solve, shifted with the window (whole cells: the grid sits on a fixed road
//! lattice).

use crate::commitment::{Commitment, HostLane};
use crate::config::PlannerConfig;
use crate::control::{self, BestResponse, Candidate, Neighbour, Potential};
use crate::derived::Derived;
use crate::dynamics::{self, D, S, VD, VS};
use crate::fields::{Emitter, FieldKind, Fields, Observer, Source};
use crate::fusion::{FusionStats, KnotPatch, Report, UnifiedPotential};
use crate::grid::{Block, GridGeometry};
use crate::math::soft_min;
use crate::scene::Scene;
use crate::slab::{Slab, SlabTooSmall};
use crate::status::{Deadline, PlanStatus, Probe, Stage};
use crate::time::SimTime;
use crate::wire::{CandidateCost, FieldGrids, LAYOUT_VERSION, N_COST_TERMS, StyleCode, Trajectory};
use crate::{
    GRID_D, GRID_S, HORIZON, MAX_CANDIDATES, MAX_EQUILIBRIUM_ITERATIONS, MAX_KNOTS, MAX_VEHICLES,
};

const U_LEN: usize = HORIZON * 2;
const X_LEN: usize = (HORIZON + 1) * 6;
const TRACK_LEN: usize = (HORIZON + 1) * 4;
const SLOTS: usize = MAX_VEHICLES * MAX_CANDIDATES;
/// f32 of the window boxes of one snapshot track (`control::track_windows`).
const WINDOWS_LEN: usize = control::WINDOWS * 4;
/// Candidates less probable than this neither emit field sources nor enter the per-step
/// risk of the others (bounds work; their weight in either would be below 1%).
const NEGLIGIBLE_P: f32 = 1e-2;

#[inline]
fn slot(agent: usize, lane: usize) -> usize {
    agent * MAX_CANDIDATES + lane
}

/// Each vehicle's prediction: one candidate per lane (inputs, states), its probability
/// (C15), and whether the lane is a candidate at all.
#[derive(Debug)]
struct Predictions<'a> {
    u: &'a mut [f32],
    x: &'a mut [f32],
    p: [f32; SLOTS],
    valid: [bool; SLOTS],
}

impl Predictions<'_> {
    fn x(&self, sl: usize) -> &[f32] {
        &self.x[sl * X_LEN..(sl + 1) * X_LEN]
    }

    /// Mixture-mean (s, d, s', d') of agent `a` at step `k`.
    fn mixture_mean(&self, a: usize, k: usize) -> [f32; 4] {
        let mut m = [0.0f32; 4];
        let mut w = 0.0f32;
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(a, lane);
            if !self.valid[sl] {
                continue;
            }
            let p = self.p[sl];
            let x = &self.x(sl)[k * 6..k * 6 + 6];
            m[0] += p * x[S];
            m[1] += p * x[D];
            m[2] += p * x[VS];
            m[3] += p * x[VD];
            w += p;
        }
        if w > 0.0 {
            for v in &mut m {
                *v /= w;
            }
        }
        m
    }

    /// Columns `[c0, c0 + cols)` of the window the candidates of `a` visit between steps
    /// `k_lo` and `k_hi`, with the margin.
    fn patch_range(
        &self,
        a: usize,
        (k_lo, k_hi): (usize, usize),
        geom: &GridGeometry,
        margin: usize,
    ) -> (usize, usize) {
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(a, lane);
            if !self.valid[sl] {
                continue;
            }
            let x = self.x(sl);
            for k in k_lo..=k_hi {
                let s = x[k * 6 + S];
                lo = lo.min(s);
                hi = hi.max(s);
            }
        }
        if !lo.is_finite() || !hi.is_finite() {
            return (0, 0);
        }
        let c_lo = (libm::floorf(geom.col_of(lo)) as i64 - margin as i64 - 1)
            .clamp(0, GRID_S as i64 - 2) as usize;
        let c_hi = (libm::ceilf(geom.col_of(hi)) as i64 + margin as i64 + 2)
            .clamp(c_lo as i64 + 2, GRID_S as i64) as usize;
        (c_lo, c_hi - c_lo)
    }
}

/// The predictions frozen at the start of an iteration: `[s, d, s', d']` per step of every
/// candidate, and their probabilities (0 for a lane that is no candidate).
#[derive(Debug)]
struct Snapshot<'a> {
    track: &'a mut [f32],
    /// The box of each track in each culling window of the neighbour terms.
    windows: &'a mut [f32],
    p: [f32; SLOTS],
}

impl Snapshot<'_> {
    fn track(&self, sl: usize) -> &[f32] {
        &self.track[sl * TRACK_LEN..(sl + 1) * TRACK_LEN]
    }

    fn windows(&self, sl: usize) -> &[[f32; 4]] {
        self.windows[sl * WINDOWS_LEN..(sl + 1) * WINDOWS_LEN]
            .as_chunks::<4>()
            .0
    }
}

/// The previous cycle's predictions, by vehicle id (the warm start).
#[derive(Debug)]
struct PreviousCycle<'a> {
    u: &'a mut [f32],
    p: [f32; SLOTS],
    valid: [bool; SLOTS],
    ids: [u32; MAX_VEHICLES],
    count: usize,
    time: SimTime,
}

/// Field values at the host, first knot.
#[derive(Clone, Copy, Debug, Default)]
struct HostDiag {
    b: f32,
    r: f32,
    b_bar: f32,
    r_bar: f32,
    phi: f32,
    grad: [f32; 2],
}

/// What the iteration keeps of the host for the output: its last best response.
#[derive(Clone, Copy, Debug)]
struct HostResult {
    best: [Candidate; MAX_CANDIDATES],
    p: [f32; MAX_CANDIDATES],
    valid: [bool; MAX_CANDIDATES],
    fusion: FusionStats,
    diag: HostDiag,
}

/// What the iteration reports.
#[derive(Clone, Copy, Debug)]
struct IterationReport {
    /// Completed iterations.
    iterations: usize,
    residuals: [f32; MAX_EQUILIBRIUM_ITERATIONS],
    converged: bool,
    /// The caller's deadline stopped the iteration.
    budget_stop: bool,
    control_iterations: u32,
}

/// The constants of one planning call.
#[derive(Clone, Copy, Debug)]
struct Call<'c> {
    scene: &'c Scene,
    config: &'c PlannerConfig,
    derived: &'c Derived,
    /// The window around the host.
    geom: GridGeometry,
    /// The unit of the per-step risk terms (C14).
    u_ref: f32,
    /// Reach of the risk tables, m.
    reach: (f32, f32),
    /// Steps since the previous cycle's plan, if its predictions can warm-start this one.
    elapsed: Option<usize>,
}

impl Call<'_> {
    fn steps(&self) -> usize {
        self.derived.horizon.steps
    }

    fn frozen(&self, a: usize) -> usize {
        if a == 0 {
            0
        } else {
            self.scene.agents[a]
                .behaviour
                .reaction_steps
                .min(self.steps())
        }
    }
}

/// Why fields could not be exported.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportError {
    /// No plan has been made with this planner yet.
    NoPlan,
    /// The knot index is not below the configured knot count.
    NoSuchKnot {
        /// Knot asked for.
        knot: usize,
    },
}

/// The equilibrium stage: every vehicle's prediction, the snapshot of an iteration, the
/// previous cycle's predictions, and what the fields need to know of each agent.
#[derive(Debug)]
pub struct Equilibrium<'a> {
    pred: Predictions<'a>,
    snap: Snapshot<'a>,
    prev: PreviousCycle<'a>,
    /// Host observer per knot of the last plan (for the field export).
    host_obs: [Observer; MAX_KNOTS],
    /// C3 multipliers (benefit sought, risk avoided) per agent.
    mult: [(f32, f32); MAX_VEHICLES],
    emitters: [Emitter; MAX_VEHICLES],
    planned: bool,
    /// The host's lane commitment (C21).
    commitment: Commitment,
    /// Per agent, whether its best response is optimised in a cold first iteration (the
    /// cold-start bound: the host and the vehicles nearest it).
    cold_optimised: [bool; MAX_VEHICLES],
}

impl<'a> Equilibrium<'a> {
    /// Slab elements needed.
    pub const F32_LEN: usize = SLOTS * (2 * U_LEN + X_LEN + TRACK_LEN + WINDOWS_LEN);

    pub(crate) fn carve(s: &mut Slab<'a>) -> Result<Self, SlabTooSmall> {
        let emitter = Emitter {
            style: StyleCode::Cooperative,
            benefit_amplitude: 0.0,
            risk_amplitude: 0.0,
        };
        Ok(Self {
            pred: Predictions {
                u: s.take(SLOTS * U_LEN)?,
                x: s.take(SLOTS * X_LEN)?,
                p: [0.0; SLOTS],
                valid: [false; SLOTS],
            },
            snap: Snapshot {
                track: s.take(SLOTS * TRACK_LEN)?,
                windows: s.take(SLOTS * WINDOWS_LEN)?,
                p: [0.0; SLOTS],
            },
            prev: PreviousCycle {
                u: s.take(SLOTS * U_LEN)?,
                p: [0.0; SLOTS],
                valid: [false; SLOTS],
                ids: [0; MAX_VEHICLES],
                count: 0,
                time: SimTime(0),
            },
            host_obs: [Observer {
                agent: 0,
                vs: 0.0,
                vd: 0.0,
            }; MAX_KNOTS],
            mult: [(1.0, 1.0); MAX_VEHICLES],
            emitters: [emitter; MAX_VEHICLES],
            planned: false,
            commitment: Commitment::new(),
            cold_optimised: [true; MAX_VEHICLES],
        })
    }

    /// The last plan was not IUPF's: its fields cannot be exported.
    pub(crate) fn forget_plan(&mut self) {
        self.planned = false;
    }

    /// Forgets every warm start (a new run).
    pub(crate) fn reset(&mut self) {
        self.prev.count = 0;
        self.planned = false;
        self.commitment = Commitment::new();
    }

    /// Plans the host of `scene` at the equilibrium and writes its trajectory, the
    /// predictions of the others and the diagnostics into `out`.
    pub(crate) fn solve(
        &mut self,
        scene: &Scene,
        (config, derived): (&PlannerConfig, &Derived),
        (fields, potential): (&mut Fields<'_>, &mut UnifiedPotential<'_>),
        out: &mut Trajectory,
        (probe, deadline): (&mut impl Probe, &mut impl Deadline),
    ) -> PlanStatus {
        let geom = GridGeometry::around(scene.agents[0].state[S], &config.grid);
        fields.set_window(geom);
        let call = Call {
            scene,
            config,
            derived,
            geom,
            u_ref: fields.risk.unit(),
            reach: fields.risk.reach(),
            elapsed: self.elapsed(scene.now, derived),
        };
        self.seed_agents(scene);
        self.choose_cold_optimised(scene, config.equilibrium.max_cold_best_responses as usize);
        potential.assign_warm_blocks(scene.agents.iter().map(|a| a.id));
        for a in 0..scene.agents.len() {
            self.seed_prediction(a, &call);
        }
        potential.start_plan();
        let mut host = HostResult {
            best: [Candidate::ZERO; MAX_CANDIDATES],
            p: [0.0; MAX_CANDIDATES],
            valid: [false; MAX_CANDIDATES],
            fusion: FusionStats::default(),
            diag: HostDiag::default(),
        };
        let report = self.iterate(&call, (fields, potential), &mut host, (probe, deadline));
        let best = self.executed_lane(&call, &host);
        write_host_plan(&call, &host, &report, potential, best, out);
        self.write_predictions(&call, out);
        self.remember(scene);
        if report.budget_stop {
            PlanStatus::BudgetStop
        } else if report.converged {
            PlanStatus::Converged
        } else {
            PlanStatus::IterationCap
        }
    }

    /// The host candidate to execute (C21): the lane commitment's choice among the host's
    /// candidates of its last best response.
    fn executed_lane(&mut self, call: &Call<'_>, host: &HostResult) -> usize {
        let costs: [f32; MAX_CANDIDATES] = core::array::from_fn(|l| host.best[l].cost);
        let x = &call.scene.agents[0].state;
        let road = &call.config.road;
        let lane = road.lane_of(x[D]);
        let settled = (x[D] - road.lane_center(lane)).abs() < 0.5 && x[VD].abs() < 0.3;
        self.commitment.choose(
            &costs,
            &host.valid,
            HostLane { lane, settled },
            call.scene.now,
            &call.config.control,
        )
    }

    /// Steps since the previous plan, if its predictions can warm-start this one.
    fn elapsed(&self, now: SimTime, derived: &Derived) -> Option<usize> {
        if self.prev.count == 0 || now < self.prev.time {
            return None;
        }
        let e = libm::round(now.steps_since(self.prev.time, derived.horizon.dt));
        (e.is_finite() && e >= 0.0 && (e as usize) < derived.horizon.steps).then_some(e as usize)
    }

    /// What the fields and the fusion need of each agent: its emitter and its C3
    /// multipliers.
    fn seed_agents(&mut self, scene: &Scene) {
        for (a, ag) in scene.agents.iter().enumerate() {
            self.emitters[a] = Emitter {
                style: ag.behaviour.style,
                benefit_amplitude: ag.behaviour.benefit_amplitude,
                risk_amplitude: ag.behaviour.risk_amplitude,
            };
            self.mult[a] = (ag.behaviour.seek_benefit, ag.behaviour.avoid_risk);
        }
    }

    /// The cold-start bound: the host and the `max - 1` vehicles nearest it along s (ties by
    /// index) are optimised in a cold first iteration.
    fn choose_cold_optimised(&mut self, scene: &Scene, max: usize) {
        let n = scene.agents.len();
        let s0 = scene.agents[0].state[S];
        let dist = |a: usize| (scene.agents[a].state[S] - s0).abs();
        for a in 0..n {
            let closer = (1..n)
                .filter(|&b| b != a && (dist(b) < dist(a) || (dist(b) == dist(a) && b < a)))
                .count();
            self.cold_optimised[a] = a == 0 || closer + 1 < max;
        }
    }

    /// The initial prediction of agent `a`: warm from the previous cycle by id, else the
    /// feedback guess of each candidate lane; probabilities renormalised.
    fn seed_prediction(&mut self, a: usize, call: &Call<'_>) {
        let (config, ag) = (call.config, &call.scene.agents[a]);
        let steps = call.steps();
        let lanes = candidate_lanes(config, ag.state[D], a == 0);
        let own_lane = config.road.lane_of(ag.state[D]);
        let prev = call.elapsed.and_then(|e| {
            self.prev.ids[..self.prev.count]
                .iter()
                .position(|id| *id == ag.id)
                .map(|i| (i, e))
        });
        let mut psum = 0.0;
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(a, lane);
            self.pred.valid[sl] = lanes[lane];
            if !lanes[lane] {
                self.pred.p[sl] = 0.0;
                continue;
            }
            let mut u = [[0.0f32; 2]; HORIZON];
            match prev {
                Some((pi, e)) if self.prev.valid[slot(pi, lane)] => {
                    let ps = slot(pi, lane);
                    let src = &self.prev.u[ps * U_LEN..(ps + 1) * U_LEN];
                    for k in 0..steps {
                        if k + e < steps {
                            u[k] = [src[(k + e) * 2], src[(k + e) * 2 + 1]];
                        }
                    }
                    self.pred.p[sl] = self.prev.p[ps];
                }
                _ => {
                    cold_guess(call, a, lane, &mut u);
                    self.pred.p[sl] = if lane == own_lane { 1.0 } else { 0.0 };
                }
            }
            psum += self.pred.p[sl];
            let ub = &mut self.pred.u[sl * U_LEN..(sl + 1) * U_LEN];
            for k in 0..HORIZON {
                ub[k * 2] = u[k][0];
                ub[k * 2 + 1] = u[k][1];
            }
            let xb = &mut self.pred.x[sl * X_LEN..(sl + 1) * X_LEN];
            let mut x = ag.state;
            xb[..6].copy_from_slice(&x);
            for k in 0..steps {
                x = dynamics::step(&x, &u[k], call.derived.horizon.dt);
                xb[(k + 1) * 6..(k + 2) * 6].copy_from_slice(&x);
            }
        }
        // Renormalise (a warm vehicle may have changed its candidate set).
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(a, lane);
            if self.pred.valid[sl] {
                self.pred.p[sl] = if psum > 0.0 {
                    self.pred.p[sl] / psum
                } else if lane == own_lane {
                    1.0
                } else {
                    0.0
                };
            }
        }
    }

    /// The damped best-response iteration (see the module doc), stopped by `deadline`
    /// between best responses: `host` is the host's best response of the last completed
    /// iteration, or of the first one (which always completes the host's) if none did.
    fn iterate(
        &mut self,
        call: &Call<'_>,
        (fields, potential): (&mut Fields<'_>, &mut UnifiedPotential<'_>),
        host: &mut HostResult,
        (probe, deadline): (&mut impl Probe, &mut impl Deadline),
    ) -> IterationReport {
        let n = call.scene.agents.len();
        let config = call.config;
        let mut report = IterationReport {
            iterations: 0,
            residuals: [0.0; MAX_EQUILIBRIUM_ITERATIONS],
            converged: false,
            budget_stop: false,
            control_iterations: 0,
        };
        // Work bound: at most `max_best_responses` best responses per plan (whole
        // iterations, at least one), so the cost of a cycle stays bounded as the vehicle
        // count grows; the warm start carries the iteration on across cycles.
        let budget_it = (config.equilibrium.max_best_responses as usize / n).max(1);
        let max_it = (config.equilibrium.max_iterations as usize)
            .min(MAX_EQUILIBRIUM_ITERATIONS)
            .min(budget_it);
        let mut pending = *host;
        for it in 0..max_it {
            if it > 0 && deadline.expired() {
                report.budget_stop = true;
                break;
            }
            self.take_snapshot(n, call.steps());
            probe.enter(Stage::Fields);
            self.build_fields(call, fields);
            probe.enter(Stage::Equilibrium);
            let mut dist2 = 0.0f64;
            for o in 0..n {
                if o > 0 && deadline.expired() {
                    report.budget_stop = true;
                    break;
                }
                let diag = if o == 0 {
                    Some(&mut pending.diag)
                } else {
                    None
                };
                let st = self.build_potential(o, call, fields, potential, diag, probe);
                probe.enter(Stage::Equilibrium);
                if o == 0 {
                    pending.fusion = st;
                }
                let mut cands = [Candidate::ZERO; MAX_CANDIDATES];
                let (costs, valid, iterations) =
                    self.best_response((o, it), call, fields, potential, &mut cands, probe);
                report.control_iterations += iterations;
                let mut p_br = [0.0f32; MAX_CANDIDATES];
                soft_min(
                    &costs,
                    &valid,
                    config.control.temperature * config.control.cost_scale,
                    &mut p_br,
                );
                if o == 0 {
                    pending.best = cands;
                    pending.p = p_br;
                    pending.valid = valid;
                }
                dist2 += self.damped_update(o, call, &cands, &valid, &p_br);
            }
            if report.budget_stop {
                if it == 0 {
                    *host = pending;
                }
                break;
            }
            *host = pending;
            let r = libm::sqrt(dist2 / (n * call.derived.horizon.knots) as f64) as f32;
            report.residuals[it] = r;
            report.iterations = it + 1;
            if r < config.equilibrium.tolerance_m {
                report.converged = true;
                break;
            }
        }
        report
    }

    /// Freezes the predictions into the snapshot of this iteration.
    fn take_snapshot(&mut self, n: usize, steps: usize) {
        for a in 0..n {
            for lane in 0..MAX_CANDIDATES {
                let sl = slot(a, lane);
                self.snap.p[sl] = if self.pred.valid[sl] {
                    self.pred.p[sl]
                } else {
                    0.0
                };
                if !self.pred.valid[sl] {
                    continue;
                }
                for k in 0..=steps {
                    let xk = sl * X_LEN + k * 6;
                    let t = sl * TRACK_LEN + k * 4;
                    self.snap.track[t] = self.pred.x[xk + S];
                    self.snap.track[t + 1] = self.pred.x[xk + D];
                    self.snap.track[t + 2] = self.pred.x[xk + VS];
                    self.snap.track[t + 3] = self.pred.x[xk + VD];
                }
                let track = &self.snap.track[sl * TRACK_LEN..(sl + 1) * TRACK_LEN];
                let windows = &mut self.snap.windows[sl * WINDOWS_LEN..(sl + 1) * WINDOWS_LEN];
                control::track_windows(track, steps, windows.as_chunks_mut::<4>().0);
            }
        }
    }

    /// The sources of the snapshot at every knot and the accumulated fields (C9, C12).
    fn build_fields(&self, call: &Call<'_>, fields: &mut Fields<'_>) {
        let n = call.scene.agents.len();
        let h = &call.derived.horizon;
        for m in 0..h.knots {
            fields.clear_sources(m);
            let k = h.knot_steps[m];
            for a in 0..n {
                for lane in 0..MAX_CANDIDATES {
                    let sl = slot(a, lane);
                    let p = self.snap.p[sl];
                    if p < NEGLIGIBLE_P {
                        continue;
                    }
                    let t = &self.snap.track(sl)[k * 4..k * 4 + 4];
                    fields.push_source(
                        m,
                        Source {
                            s: t[0],
                            d: t[1],
                            vs: t[2],
                            vd: t[3],
                            p,
                            agent: a,
                        },
                    );
                }
            }
            fields.accumulate_knot(m, &self.emitters[..n], &call.config.fields);
        }
    }

    /// Builds observer `o`'s unified potential at every knot (C9-C12) and returns the stats
    /// of the first knot's solve (and, for the host, the field values at it).
    fn build_potential(
        &mut self,
        o: usize,
        call: &Call<'_>,
        fields: &mut Fields<'_>,
        potential: &mut UnifiedPotential<'_>,
        mut diag: Option<&mut HostDiag>,
        probe: &mut impl Probe,
    ) -> FusionStats {
        let n = call.scene.agents.len();
        let (config, h) = (call.config, &call.derived.horizon);
        let mut first = FusionStats::default();
        for m in 0..h.knots {
            let mm = self.pred.mixture_mean(o, h.knot_steps[m]);
            let obs = Observer {
                agent: o,
                vs: mm[2],
                vd: mm[3],
            };
            if o == 0 {
                self.host_obs[m] = obs;
            }
            probe.enter(Stage::Fields);
            let range = fields.observer_view(m, &obs, &self.emitters[..n], &config.fields);
            let k_lo = if m == 0 { 0 } else { h.knot_steps[m - 1] };
            let k_hi = if m + 1 < h.knots {
                h.knot_steps[m + 1]
            } else {
                h.steps
            };
            let (col0, cols) = self.pred.patch_range(
                o,
                (k_lo, k_hi),
                &call.geom,
                config.fusion.patch_margin_cells as usize,
            );
            let (seek, avoid) = self.mult[o];
            let patch = KnotPatch {
                knot: m,
                col0,
                cols,
                seek,
                avoid,
                max_iterations: if o == 0 {
                    config.fusion.max_iterations
                } else {
                    config.fusion.others_max_iterations
                },
                report: if o == 0 && m == 0 {
                    Report::Full
                } else {
                    Report::Iterations
                },
            };
            let st = potential.fuse_knot(o, &patch, fields, &range, &config.fusion, probe);
            if m == 0 {
                first = st;
                if let Some(d) = diag.as_deref_mut() {
                    *d = self.host_diag(call, fields, potential, &range);
                }
            }
        }
        first
    }

    /// The fields and the potential at the host's mixture mean, first knot.
    fn host_diag(
        &self,
        call: &Call<'_>,
        fields: &Fields<'_>,
        potential: &UnifiedPotential<'_>,
        range: &crate::fields::ViewRange,
    ) -> HostDiag {
        let geom = call.geom;
        let hx = self.pred.mixture_mean(0, 0);
        let u = geom.col_of(hx[0]);
        let w = geom.row_of(hx[1]);
        let sp = potential.knot_block(0).sample(u, w);
        let full = |data: &[f32]| {
            Block {
                data,
                col0: 0,
                cols: GRID_S,
            }
            .sample(u, w)
            .v
        };
        let b = full(&fields.view_benefit()[..]);
        let r = full(&fields.view_risk()[..]);
        HostDiag {
            b,
            r,
            b_bar: range.b_bar(b),
            r_bar: range.r_bar(r),
            phi: sp.v,
            grad: [sp.ds / geom.hs, sp.dd / geom.hd],
        }
    }

    /// The neighbours of observer `o` in the snapshot: every other vehicle's candidate
    /// likely enough to matter whose track comes within the risk reach (+ 30 m) of `o`'s.
    fn neighbours<'s>(
        &'s self,
        o: usize,
        call: &Call<'_>,
        fields: &'s Fields<'_>,
    ) -> heapless::Vec<Neighbour<'s>, { MAX_VEHICLES * MAX_CANDIDATES }> {
        let n = call.scene.agents.len();
        let steps = call.steps();
        let mut neighbours = heapless::Vec::new();
        let (mut olo, mut ohi) = (f32::INFINITY, f32::NEG_INFINITY);
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(o, lane);
            if self.pred.valid[sl] {
                for k in 0..=steps {
                    let s = self.snap.track[sl * TRACK_LEN + k * 4];
                    olo = olo.min(s);
                    ohi = ohi.max(s);
                }
            }
        }
        let slack = call.reach.0 + 30.0;
        for j in 0..n {
            if j == o {
                continue;
            }
            for lane in 0..MAX_CANDIDATES {
                let sl = slot(j, lane);
                let p = self.snap.p[sl];
                if p < NEGLIGIBLE_P {
                    continue;
                }
                let tr = self.snap.track(sl);
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for k in 0..=steps {
                    lo = lo.min(tr[k * 4]);
                    hi = hi.max(tr[k * 4]);
                }
                if hi + slack < olo || lo - slack > ohi {
                    continue;
                }
                let e = &self.emitters[j];
                let _ = neighbours.push(Neighbour {
                    track: tr,
                    p,
                    amplitude: call.derived.risk_sign * e.risk_amplitude / call.u_ref,
                    table: fields.table(FieldKind::Risk, e.style),
                    windows: self.snap.windows(sl),
                    half: call.scene.agents[j].body.half(),
                });
            }
        }
        neighbours
    }

    /// Observer `o`'s best response in iteration `it`: one candidate per lane optimised
    /// against its potential and the snapshot's per-step risk (C13-C15). Returns the
    /// candidates' costs, which lanes are candidates, and the iLQR iterations used.
    fn best_response(
        &self,
        (o, it): (usize, usize),
        call: &Call<'_>,
        fields: &Fields<'_>,
        potential: &UnifiedPotential<'_>,
        cands: &mut [Candidate; MAX_CANDIDATES],
        probe: &mut impl Probe,
    ) -> ([f32; MAX_CANDIDATES], [bool; MAX_CANDIDATES], u32) {
        let (config, derived) = (call.config, call.derived);
        let h = &derived.horizon;
        let ag = &call.scene.agents[o];
        let neighbours = self.neighbours(o, call, fields);
        let mut blocks = [Block {
            data: &[],
            col0: 0,
            cols: 0,
        }; MAX_KNOTS];
        for (m, b) in blocks.iter_mut().enumerate().take(h.knots) {
            *b = potential.knot_block(m);
        }
        let field = Potential {
            blocks,
            knot_steps: h.knot_steps,
            knots: h.knots,
            geom: call.geom,
        };
        let own = &self.emitters[o];
        let frozen = call.frozen(o);
        let mut costs = [f32::INFINITY; MAX_CANDIDATES];
        let mut valid = [false; MAX_CANDIDATES];
        let mut iterations = 0;
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(o, lane);
            valid[lane] = self.pred.valid[sl];
            if !valid[lane] {
                continue;
            }
            let problem = BestResponse {
                behaviour: ag.behaviour,
                weights: config.control.weights,
                limits: derived.limits.for_body(&ag.body, &config.road),
                bounds: derived.bounds,
                dt: h.dt,
                steps: h.steps,
                target_d: config.road.lane_center(lane),
                frozen_steps: frozen,
                potential: field,
                neighbours: &neighbours,
                own_table: fields.table(FieldKind::Risk, own.style),
                own_amplitude: derived.risk_sign * own.risk_amplitude / call.u_ref,
                risk_speed: config.fields.risk_speed,
                inv_vr2: derived.inv_vr2,
                hs: call.geom.hs,
                hd: call.geom.hd,
                reach: call.reach,
                half: ag.body.half(),
                risk_at_clearance: derived.risk_at_clearance,
                safe_gap: if o == 0 { derived.safe_gap } else { None },
            };
            let c = &mut cands[lane];
            let ub = &self.pred.u[sl * U_LEN..(sl + 1) * U_LEN];
            for k in 0..HORIZON {
                c.u[k] = [ub[k * 2], ub[k * 2 + 1]];
            }
            // A warm start shifted from the last cycle can be worse than a fresh guess
            // once the world has moved on (e.g. the lane it aimed for is taken): the
            // first iteration of a cycle starts from the cheaper of the two.
            let mut fresh = [[0.0f32; 2]; HORIZON];
            let try_fresh =
                it == 0 && call.elapsed.is_some() && (o == 0 || self.pred.p[sl] >= NEGLIGIBLE_P);
            if try_fresh {
                cold_guess(call, o, lane, &mut fresh);
            }
            let iters = self.iteration_cap(o, it, sl, call);
            probe.enter(Stage::Control);
            problem.optimise_from(
                &ag.state,
                &config.control,
                iters,
                c,
                try_fresh.then_some(&fresh),
            );
            iterations += c.iterations;
            probe.enter(Stage::Equilibrium);
            costs[lane] = c.cost;
        }
        (costs, valid, iterations)
    }

    /// iLQR iterations of candidate slot `sl` of agent `o` in iteration `it`: a cold first
    /// iteration optimises fully (within the cold-start bound: a vehicle beyond it is only
    /// evaluated), later ones refine (warm); a surrounding vehicle's unlikely candidate is
    /// only re-evaluated (its cost still moves its probability, and it is optimised again
    /// once likely).
    fn iteration_cap(&self, o: usize, it: usize, sl: usize, call: &Call<'_>) -> u32 {
        let c = &call.config.control;
        if it == 0 && call.elapsed.is_none() {
            if o == 0 {
                c.max_iterations
            } else if self.cold_optimised[o] {
                c.others_cold_iterations
            } else {
                0
            }
        } else if o == 0 {
            c.warm_iterations
        } else if self.pred.p[sl] < NEGLIGIBLE_P {
            0
        } else {
            c.others_warm_iterations
        }
    }

    /// Moves agent `o`'s prediction toward its best response with damping beta and
    /// returns its contribution to the squared residual (the mixture means at the knots).
    fn damped_update(
        &mut self,
        o: usize,
        call: &Call<'_>,
        cands: &[Candidate; MAX_CANDIDATES],
        valid: &[bool; MAX_CANDIDATES],
        p_br: &[f32; MAX_CANDIDATES],
    ) -> f64 {
        let h = &call.derived.horizon;
        let beta = call.config.equilibrium.damping;
        let mut before = [[0.0f32; 2]; MAX_KNOTS];
        for m in 0..h.knots {
            let mm = self.pred.mixture_mean(o, h.knot_steps[m]);
            before[m] = [mm[0], mm[1]];
        }
        for lane in 0..MAX_CANDIDATES {
            let sl = slot(o, lane);
            if !valid[lane] {
                continue;
            }
            let c = &cands[lane];
            let ub = &mut self.pred.u[sl * U_LEN..(sl + 1) * U_LEN];
            for k in 0..HORIZON {
                ub[k * 2] += beta * (c.u[k][0] - ub[k * 2]);
                ub[k * 2 + 1] += beta * (c.u[k][1] - ub[k * 2 + 1]);
            }
            let xb = &mut self.pred.x[sl * X_LEN..(sl + 1) * X_LEN];
            for k in 0..=h.steps {
                for i in 0..6 {
                    xb[k * 6 + i] += beta * (c.x[k][i] - xb[k * 6 + i]);
                }
            }
            self.pred.p[sl] += beta * (p_br[lane] - self.pred.p[sl]);
        }
        let mut dist2 = 0.0f64;
        for m in 0..h.knots {
            let mm = self.pred.mixture_mean(o, h.knot_steps[m]);
            let (ds, dd) = (mm[0] - before[m][0], mm[1] - before[m][1]);
            dist2 += (ds * ds + dd * dd) as f64;
        }
        dist2
    }

    /// The predictions of the other vehicles, into `out`.
    fn write_predictions(&self, call: &Call<'_>, out: &mut Trajectory) {
        let scene = call.scene;
        let steps = call.steps();
        let n = scene.agents.len();
        out.prediction_count = (n - 1) as u32;
        for a in 1..n {
            let pr = &mut out.predictions[a - 1];
            pr.id = scene.agents[a].id;
            let mut likely = 0;
            for lane in 0..MAX_CANDIDATES {
                let sl = slot(a, lane);
                let valid = self.pred.valid[sl];
                pr.probabilities[lane] = if valid { self.pred.p[sl] } else { 0.0 };
                if pr.probabilities[lane] > pr.probabilities[likely] {
                    likely = lane;
                }
                let x = self.pred.x(sl);
                for k in 0..=HORIZON {
                    let kk = k.min(steps);
                    pr.positions[lane][k] = if valid {
                        [x[kk * 6 + S], x[kk * 6 + D]]
                    } else {
                        [0.0; 2]
                    };
                }
            }
            pr.likely_lane = likely as u32;
        }
    }

    /// Keeps this cycle's predictions for the next one's warm start.
    fn remember(&mut self, scene: &Scene) {
        let n = scene.agents.len();
        for a in 0..n {
            self.prev.ids[a] = scene.agents[a].id;
            for lane in 0..MAX_CANDIDATES {
                let sl = slot(a, lane);
                self.prev.valid[sl] = self.pred.valid[sl];
                self.prev.p[sl] = self.pred.p[sl];
                self.prev.u[sl * U_LEN..(sl + 1) * U_LEN]
                    .copy_from_slice(&self.pred.u[sl * U_LEN..(sl + 1) * U_LEN]);
            }
        }
        self.prev.count = n;
        self.prev.time = scene.now;
        self.planned = true;
    }

    /// Fills `out` with the benefit, risk and unified potential grids of the host's view at
    /// knot `knot` of the last plan (for figures (a) and (b)).
    pub(crate) fn export_fields(
        &self,
        (config, derived): (&PlannerConfig, &Derived),
        fields: &mut Fields<'_>,
        potential: &mut UnifiedPotential<'_>,
        knot: usize,
        out: &mut FieldGrids,
    ) -> Result<(), ExportError> {
        if !self.planned {
            return Err(ExportError::NoPlan);
        }
        if knot >= derived.horizon.knots {
            return Err(ExportError::NoSuchKnot { knot });
        }
        let n = self.prev.count;
        let obs = self.host_obs[knot];
        let range = fields.observer_view(knot, &obs, &self.emitters[..n], &config.fields);
        potential.fuse_window(
            fields,
            &range,
            self.mult[0],
            &config.fusion,
            &mut out.potential,
        );
        let geom = fields.geometry();
        out.benefit.copy_from_slice(&fields.view_benefit()[..]);
        out.risk.copy_from_slice(&fields.view_risk()[..]);
        out.header.layout_version = LAYOUT_VERSION;
        out.knot_time_s = config.horizon.knot_step(knot) as f32 * config.horizon.dt;
        out.ns = GRID_S as u32;
        out.nd = GRID_D as u32;
        out.s0 = geom.s0;
        out.ds = geom.hs;
        out.d0 = geom.d0;
        out.dd = geom.hd;
        Ok(())
    }
}

/// The feedback guess of agent `a` for `lane` (C13's cold start): toward the lane centre,
/// IDM behind the nearest vehicle ahead in that lane.
fn cold_guess(call: &Call<'_>, a: usize, lane: usize, u: &mut [[f32; 2]; HORIZON]) {
    let (config, derived) = (call.config, call.derived);
    let ag = &call.scene.agents[a];
    let target = config.road.lane_center(lane);
    let leader = leader_in_lane(call.scene, a, target, config.road.lane_width);
    control::FeedbackLaw {
        behaviour: &ag.behaviour,
        bounds: derived.bounds,
        dt: derived.horizon.dt,
        steps: derived.horizon.steps,
        target_d: target,
        frozen: call.frozen(a),
        half_length: ag.body.half().0,
    }
    .inputs(&ag.state, leader, u);
}

/// The host's best candidate of its last best response, with the diagnostics of the plan.
fn write_host_plan(
    call: &Call<'_>,
    host: &HostResult,
    report: &IterationReport,
    potential: &UnifiedPotential<'_>,
    best: usize,
    out: &mut Trajectory,
) {
    let h = &call.derived.horizon;
    let steps = h.steps;
    let c = &host.best[best];
    out.steps = steps as u32;
    out.dt = h.dt;
    out.states[..=steps].copy_from_slice(&c.x[..=steps]);
    out.controls[..steps].copy_from_slice(&c.u[..steps]);
    for k in steps..HORIZON {
        out.controls[k] = [0.0; 2];
        out.states[k + 1] = out.states[steps];
    }
    let d = &mut out.diagnostics;
    d.mfg_iterations = report.iterations as u32;
    d.mfg_residuals = report.residuals;
    d.knots = h.knots as u32;
    let work = potential.work();
    d.fusion_solves = work.solves;
    d.fusion_iterations_total = work.iterations;
    d.fusion_point_iterations = work.point_iterations;
    d.control_iterations_total = report.control_iterations;
    d.vehicles_in_fields = call.scene.agents.len() as u32;
    d.target_lane = best as u32;
    d.maneuver_probabilities = host.p;
    for lane in 0..MAX_CANDIDATES {
        let hc = &host.best[lane];
        let valid = host.valid[lane];
        d.candidate_costs[lane] = CandidateCost {
            total: if valid { hc.cost } else { 0.0 },
            terms: if valid { hc.terms } else { [0.0; N_COST_TERMS] },
            valid: valid as u32,
            iterations: hc.iterations,
        };
    }
    d.fusion_iterations = host.fusion.iterations;
    d.fusion_residual = host.fusion.residual;
    d.fusion_energy = host.fusion.energy;
    d.host_b = host.diag.b;
    d.host_r = host.diag.r;
    d.host_b_bar = host.diag.b_bar;
    d.host_r_bar = host.diag.r_bar;
    d.host_phi = host.diag.phi;
    d.host_grad_phi = host.diag.grad;
    d.set_contraction(contraction(
        &report.residuals[..report.iterations],
        call.config.equilibrium.damping,
    ));
}

/// Lanes a vehicle considers: the host every lane, the others their own and the
/// adjacent ones (a two-lane move within the 8 s horizon is possible but not a plausible
/// prediction of a surrounding driver).
pub(crate) fn candidate_lanes(
    config: &PlannerConfig,
    d: f32,
    host: bool,
) -> [bool; MAX_CANDIDATES] {
    let lanes = config.road.lanes as usize;
    let own = config.road.lane_of(d);
    let mut v = [false; MAX_CANDIDATES];
    for (l, ok) in v.iter_mut().enumerate().take(lanes) {
        *ok = host || l.abs_diff(own) <= 1;
    }
    v
}

/// `(s, s', half length)` of the nearest vehicle ahead of agent `a` whose centre lies in
/// the lane centred at `lane_d`.
pub(crate) fn leader_in_lane(
    scene: &Scene,
    a: usize,
    lane_d: f32,
    lane_width: f32,
) -> Option<(f32, f32, f32)> {
    let me = scene.agents[a].state;
    scene
        .agents
        .iter()
        .enumerate()
        .filter(|(j, o)| {
            *j != a && (o.state[D] - lane_d).abs() < 0.5 * lane_width && o.state[S] > me[S]
        })
        .map(|(_, o)| (o.state[S], o.state[VS], o.body.half().0))
        .min_by(|x, y| x.0.total_cmp(&y.0))
}

/// Least-squares fit of `log r_k = c + k log rho_fit` and the undamped factor (C16).
pub fn contraction(residuals: &[f32], beta: f32) -> (f32, f32) {
    let pts: heapless::Vec<(f32, f32), MAX_EQUILIBRIUM_ITERATIONS> = residuals
        .iter()
        .enumerate()
        .filter(|(_, r)| **r > 0.0 && r.is_finite())
        .map(|(k, r)| (k as f32, libm::logf(*r)))
        .collect();
    if residuals.len() < 3 || pts.len() < 3 {
        return (f32::NAN, f32::NAN);
    }
    let n = pts.len() as f32;
    let mx = pts.iter().map(|p| p.0).sum::<f32>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f32>() / n;
    let sxx: f32 = pts.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    let sxy: f32 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let rho_fit = libm::expf(slope);
    (rho_fit, (rho_fit - 1.0 + beta) / beta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;
    use crate::scene::validate;
    use crate::time::SimTime;

    #[test]
    fn contraction_recovers_a_geometric_rate_and_the_undamped_factor() {
        let beta = 0.7f32;
        let rho_fit = 0.5f32;
        let residuals: [f32; 6] = core::array::from_fn(|k| 10.0 * libm::powf(rho_fit, k as f32));
        let (fit, rho) = contraction(&residuals, beta);
        assert!((fit - rho_fit).abs() < 1e-4, "{fit}");
        assert!((rho - (rho_fit - 1.0 + beta) / beta).abs() < 1e-4, "{rho}");
        // Fewer than three residuals, or zeros, give no estimate.
        assert!(contraction(&residuals[..2], beta).0.is_nan());
        assert!(contraction(&[1.0, 0.0, 0.0], beta).0.is_nan());
    }

    #[test]
    fn the_host_considers_every_lane_the_others_their_own_and_the_adjacent() {
        let c = PlannerConfig::default();
        assert_eq!(candidate_lanes(&c, 0.0, true), [true, true, true]);
        assert_eq!(candidate_lanes(&c, -3.75, true), [true, true, true]);
        assert_eq!(candidate_lanes(&c, -3.75, false), [true, true, false]);
        assert_eq!(candidate_lanes(&c, 3.75, false), [false, true, true]);
        let mut two = c;
        two.road.lanes = 2;
        assert_eq!(candidate_lanes(&two, 1.875, true), [true, true, false]);
    }

    #[test]
    fn the_leader_is_the_nearest_vehicle_ahead_in_the_lane() {
        let c = PlannerConfig::default();
        let scene = validate(SimTime(0), &crate::paper::lane_change(), &c).unwrap();
        // Host at 200 m in the centre; the slow car 70 m ahead in the centre lane, the
        // aggressive one 50 m ahead in the left lane, nothing ahead in the right lane.
        assert_eq!(
            leader_in_lane(&scene, 0, 0.0, 3.75),
            Some((270.0, 15.0, 2.4))
        );
        assert_eq!(
            leader_in_lane(&scene, 0, 3.75, 3.75),
            Some((250.0, 30.0, 2.4))
        );
        assert_eq!(leader_in_lane(&scene, 0, -3.75, 3.75), None);
    }

    /// Predictions of two agents over a short buffer: agent 0 with two candidates.
    fn predictions<'a>(u: &'a mut [f32], x: &'a mut [f32]) -> Predictions<'a> {
        let mut p = Predictions {
            u,
            x,
            p: [0.0; SLOTS],
            valid: [false; SLOTS],
        };
        for (lane, (prob, d)) in [(0.25f32, -3.75f32), (0.75, 0.0)].into_iter().enumerate() {
            let sl = slot(0, lane);
            p.valid[sl] = true;
            p.p[sl] = prob;
            for k in 0..=HORIZON {
                let xk = &mut p.x[sl * X_LEN + k * 6..sl * X_LEN + k * 6 + 6];
                xk.copy_from_slice(&[100.0 + 2.0 * k as f32, d, 20.0, 0.0, 0.0, 0.0]);
            }
        }
        p
    }

    #[test]
    fn the_mixture_mean_weights_candidates_by_probability() {
        let mut u = [0.0f32; MAX_CANDIDATES * U_LEN];
        let mut x = [0.0f32; MAX_CANDIDATES * X_LEN];
        let p = predictions(&mut u, &mut x);
        let m = p.mixture_mean(0, 10);
        assert_eq!(m[0], 120.0);
        assert!((m[1] - 0.25 * -3.75).abs() < 1e-6);
        assert_eq!(m[2], 20.0);
    }

    #[test]
    fn the_patch_covers_the_candidates_with_the_margin_and_stays_in_the_window() {
        let mut u = [0.0f32; MAX_CANDIDATES * U_LEN];
        let mut x = [0.0f32; MAX_CANDIDATES * X_LEN];
        let p = predictions(&mut u, &mut x);
        let geom = GridGeometry::around(100.0, &PlannerConfig::default().grid);
        let (c0, cols) = p.patch_range(0, (0, 40), &geom, 4);
        let (lo, hi) = (geom.col_of(100.0), geom.col_of(180.0));
        assert!(
            (c0 as f32) <= lo - 4.0 && (c0 + cols) as f32 >= hi + 4.0,
            "{c0} {cols}"
        );
        assert!(c0 + cols <= GRID_S);
        // Far beyond the window: clamped to it, never an empty or inverted range.
        let far = GridGeometry::around(10_000.0, &PlannerConfig::default().grid);
        let (c0, cols) = p.patch_range(0, (0, 40), &far, 4);
        assert!(cols >= 2 && c0 + cols <= GRID_S);
    }
}
