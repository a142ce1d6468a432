//! `ibr`: a game-theoretic planner without the mean field: iterated best responses
//! between the host and each surrounding vehicle, with pairwise collision costs (in the
//! manner of Wang, Spica, Schwager, "Game-theoretic planning for self-driving cars in
//! multivehicle competitive scenarios", IEEE T-RO 2021, and Williams et al., "Best response
//! model predictive control for agile interactions between autonomous ground vehicles",
//! ICRA 2018).
//!
//! Everything that is not the game is IUPF's: the dynamics (eq. 1-5), the input box
//! (eq. 2), the optimiser ([`BestResponse::optimise`], the iLQR on the adjoint of C13), the
//! cost weights of C14 with the potential term removed (`weights.potential = 0`,
//! [`Potential`] with no knots), one candidate per target lane (C15; the host every lane,
//! a surrounding vehicle its own and the adjacent ones), the reaction delay of the others
//! (C3), the IDM-aware cold start ([`control::FeedbackLaw`] behind the nearest vehicle
//! ahead in the target lane) and the iteration counts of `config.control`. The collision
//! cost is the per-step raw risk of C14: the others' predicted tracks as [`Neighbour`]s,
//! read from the risk tables of their styles ([`RiskField::table`]) in units of
//! the peak of the cooperative table, and the social term on the risk the vehicle's plan
//! puts on them.
//!
//! **The game.** The players are the host and every surrounding vehicle whose cold-start
//! track comes within the risk reach (+ 30 m) of the host's (the same screen as IUPF's
//! neighbour search); the others keep their cold start and take no part. Each round
//! 1. every surrounding player best-responds to the host's current prediction alone
//!    (pairwise: it does not see the other surrounding vehicles),
//! 2. the host best-responds to the current predictions of all the others,
//!
//! a best response being the cheapest of the vehicle's candidates (no mixture, no
//! probabilities), and each prediction moves toward it with damping `damping` (1: plain
//! best responses; inputs and states alike, which keeps them consistent since the dynamics
//! are linear). The rounds stop when the residual, `sqrt(mean over players and steps of
//! |d(s, d)|^2)` of the predictions' change, is below `tolerance_m` ([`PlanStatus::Converged`])
//! or at the cap ([`PlanStatus::IterationCap`]): `max_iterations` rounds, and at most
//! `max_best_responses` best responses per plan (rounds capped at
//! `max_best_responses / players`, at least one) as IUPF bounds its equilibrium. The
//! first round's best responses are cold (`control.max_iterations` for the host,
//! `others_cold_iterations` for the others), later ones warm from the previous round's
//! candidates (`warm_iterations`, `others_warm_iterations`). Nothing is kept across cycles.
//!
//! **Output.** The host's last best response; its candidates' costs with their C14 terms;
//! one-hot probabilities; `mfg_iterations` and `mfg_residuals` are the rounds and their
//! residuals, `rho`/`rho_fit` their fitted contraction ([`crate::equilibrium::contraction`]);
//! `control_iterations_total` the iLQR iterations; `vehicles_in_fields` the players (host
//! included); the predictions are the players' final
//! predictions (the others' cold starts), each in the lane of its best candidate.

use super::{finish_trajectory, one_hot};
use crate::config::{IbrConfig, PlannerConfig};
use crate::control::{self, BestResponse, Candidate, Neighbour, Potential};
use crate::derived::Derived;
use crate::dynamics::{self, D, S, VD, VS};
use crate::fields::RiskField;
use crate::grid::{Block, GridGeometry};
use crate::scene::Scene;
use crate::slab::{Slab, SlabTooSmall};
use crate::status::PlanStatus;
use crate::wire::{CandidateCost, N_COST_TERMS, Trajectory};
use crate::{HORIZON, MAX_CANDIDATES, MAX_EQUILIBRIUM_ITERATIONS, MAX_KNOTS, MAX_VEHICLES};

const U_LEN: usize = HORIZON * 2;
const X_LEN: usize = (HORIZON + 1) * 6;
const TRACK_LEN: usize = (HORIZON + 1) * 4;

/// Buffers of the iterated best responses: each vehicle's prediction (inputs, states,
/// track) and the inputs of each of its candidates (warm starts across rounds).
#[derive(Debug)]
pub(crate) struct IbrBuffers<'a> {
    pred_u: &'a mut [f32],
    pred_x: &'a mut [f32],
    track: &'a mut [f32],
    cand_u: &'a mut [f32],
}

impl<'a> IbrBuffers<'a> {
    pub(crate) const F32_LEN: usize =
        MAX_VEHICLES * (U_LEN + X_LEN + TRACK_LEN + MAX_CANDIDATES * U_LEN);

    pub(crate) fn carve(s: &mut Slab<'a>) -> Result<Self, SlabTooSmall> {
        Ok(Self {
            pred_u: s.take(MAX_VEHICLES * U_LEN)?,
            pred_x: s.take(MAX_VEHICLES * X_LEN)?,
            track: s.take(MAX_VEHICLES * TRACK_LEN)?,
            cand_u: s.take(MAX_VEHICLES * MAX_CANDIDATES * U_LEN)?,
        })
    }
}

/// s-range of a track.
fn s_range(track: &[f32], steps: usize) -> (f32, f32) {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for k in 0..=steps {
        lo = lo.min(track[k * 4]);
        hi = hi.max(track[k * 4]);
    }
    (lo, hi)
}

/// Writes the track `[s, d, s', d']` of the states of agent `a`.
fn write_track(b: &mut IbrBuffers<'_>, a: usize, steps: usize) {
    for k in 0..=steps {
        let x = &b.pred_x[a * X_LEN + k * 6..a * X_LEN + k * 6 + 6];
        let t = &mut b.track[a * TRACK_LEN + k * 4..a * TRACK_LEN + k * 4 + 4];
        t.copy_from_slice(&[x[S], x[D], x[VS], x[VD]]);
    }
}

/// The constants of one plan.
#[derive(Clone, Copy, Debug)]
struct Game<'c> {
    scene: &'c Scene,
    config: &'c PlannerConfig,
    derived: &'c Derived,
    risk: &'c RiskField<'c>,
    geom: GridGeometry,
    u_ref: f32,
    reach: (f32, f32),
    /// Candidate lanes of every vehicle.
    lanes_of: [[bool; MAX_CANDIDATES]; MAX_VEHICLES],
}

impl Game<'_> {
    fn steps(&self) -> usize {
        self.derived.horizon.steps
    }

    fn amplitude(&self, a: usize) -> f32 {
        self.derived.risk_sign * self.scene.agents[a].behaviour.risk_amplitude / self.u_ref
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

    /// The candidate inputs of agent `a` for `lane` in the candidate buffer.
    fn cand_range(a: usize, lane: usize) -> core::ops::Range<usize> {
        (a * MAX_CANDIDATES + lane) * U_LEN..(a * MAX_CANDIDATES + lane + 1) * U_LEN
    }
}

/// What the rounds leave of the host and the others.
#[derive(Clone, Copy, Debug)]
struct Rounds {
    residuals: [f32; MAX_EQUILIBRIUM_ITERATIONS],
    iterations: usize,
    converged: bool,
    control_iterations: u32,
    host_cands: [Candidate; MAX_CANDIDATES],
    host_best: usize,
    /// The lane of each vehicle's best candidate.
    likely: [usize; MAX_VEHICLES],
}

/// Plans the host by iterated best responses (see the module doc).
pub(crate) fn plan(
    scene: &Scene,
    (config, derived): (&PlannerConfig, &Derived),
    c: &IbrConfig,
    risk: &RiskField<'_>,
    b: &mut IbrBuffers<'_>,
    out: &mut Trajectory,
) -> PlanStatus {
    let mut game = Game {
        scene,
        config,
        derived,
        risk,
        geom: GridGeometry::around(scene.agents[0].state[S], &config.grid),
        u_ref: risk.unit(),
        reach: risk.reach(),
        lanes_of: [[false; MAX_CANDIDATES]; MAX_VEHICLES],
    };
    for (a, ag) in scene.agents.iter().enumerate() {
        game.lanes_of[a] = crate::equilibrium::candidate_lanes(config, ag.state[D], a == 0);
    }
    for a in 0..scene.agents.len() {
        cold_start(&game, a, b);
    }
    let players = players(&game, b);
    let r = play(&game, c, &players, b);
    write_plan(&game, c, &r, players.len(), out);
    write_predictions(&game, &r, b, out);
    if r.converged {
        PlanStatus::Converged
    } else {
        PlanStatus::IterationCap
    }
}

/// Cold start of agent `a`: every candidate from IUPF's feedback law; its prediction its
/// own lane's candidate.
fn cold_start(game: &Game<'_>, a: usize, b: &mut IbrBuffers<'_>) {
    let (config, derived) = (game.config, game.derived);
    let (steps, dt) = (game.steps(), derived.horizon.dt);
    let ag = &game.scene.agents[a];
    let own = config.road.lane_of(ag.state[D]).min(MAX_CANDIDATES - 1);
    for lane in 0..MAX_CANDIDATES {
        if !game.lanes_of[a][lane] {
            continue;
        }
        let target = config.road.lane_center(lane);
        let leader =
            crate::equilibrium::leader_in_lane(game.scene, a, target, config.road.lane_width);
        let mut u = [[0.0f32; 2]; HORIZON];
        control::FeedbackLaw {
            behaviour: &ag.behaviour,
            bounds: derived.bounds,
            dt,
            steps,
            target_d: target,
            frozen: game.frozen(a),
            half_length: ag.body.half().0,
        }
        .inputs(&ag.state, leader, &mut u);
        let cu = &mut b.cand_u[Game::cand_range(a, lane)];
        for k in 0..HORIZON {
            cu[2 * k] = u[k][0];
            cu[2 * k + 1] = u[k][1];
        }
        if lane == own {
            b.pred_u[a * U_LEN..(a + 1) * U_LEN].copy_from_slice(cu);
        }
    }
    let mut x = ag.state;
    b.pred_x[a * X_LEN..a * X_LEN + 6].copy_from_slice(&x);
    for k in 0..steps {
        let u = [b.pred_u[a * U_LEN + 2 * k], b.pred_u[a * U_LEN + 2 * k + 1]];
        x = dynamics::step(&x, &u, dt);
        b.pred_x[a * X_LEN + (k + 1) * 6..a * X_LEN + (k + 2) * 6].copy_from_slice(&x);
    }
    write_track(b, a, steps);
}

/// The surrounding players: the vehicles whose cold-start track can come within reach
/// of the host's.
fn players(game: &Game<'_>, b: &IbrBuffers<'_>) -> heapless::Vec<usize, MAX_VEHICLES> {
    let steps = game.steps();
    let slack = game.reach.0 + 30.0;
    let (hlo, hhi) = s_range(&b.track[..TRACK_LEN], steps);
    let mut players = heapless::Vec::new();
    for a in 1..game.scene.agents.len() {
        let (lo, hi) = s_range(&b.track[a * TRACK_LEN..(a + 1) * TRACK_LEN], steps);
        if hi + slack >= hlo && lo - slack <= hhi {
            let _ = players.push(a);
        }
    }
    players
}

/// The rounds of the game (see the module doc).
fn play(game: &Game<'_>, c: &IbrConfig, players: &[usize], b: &mut IbrBuffers<'_>) -> Rounds {
    let config = game.config;
    let mut r = Rounds {
        residuals: [0.0; MAX_EQUILIBRIUM_ITERATIONS],
        iterations: 0,
        converged: false,
        control_iterations: 0,
        host_cands: [Candidate::ZERO; MAX_CANDIDATES],
        host_best: config
            .road
            .lane_of(game.scene.agents[0].state[D])
            .min(MAX_CANDIDATES - 1),
        likely: [0; MAX_VEHICLES],
    };
    for (a, ag) in game.scene.agents.iter().enumerate() {
        r.likely[a] = config.road.lane_of(ag.state[D]).min(MAX_CANDIDATES - 1);
    }
    let budget = (c.max_best_responses as usize / (players.len() + 1)).max(1);
    let rounds = (c.max_iterations as usize)
        .clamp(1, MAX_EQUILIBRIUM_ITERATIONS)
        .min(budget);
    let beta = damping(c);
    for round in 0..rounds {
        let mut dist2 = 0.0f64;
        // 1. Each surrounding player against the host; 2. the host against them all.
        for &o in players.iter().chain(core::iter::once(&0usize)) {
            let mut cands = [Candidate::ZERO; MAX_CANDIDATES];
            let Some(best) = best_response(game, o, round, b, &mut cands, &mut r) else {
                continue;
            };
            r.likely[o] = best;
            dist2 += damped_update(game, o, &cands[best], beta, b);
            if o == 0 {
                r.host_cands = cands;
                r.host_best = best;
            }
        }
        let res = libm::sqrt(dist2 / ((players.len() + 1) * (game.steps() + 1)) as f64) as f32;
        r.residuals[round] = res;
        r.iterations = round + 1;
        if res < c.tolerance_m {
            r.converged = true;
            break;
        }
    }
    r
}

/// The damping of the prediction update, sanitised.
fn damping(c: &IbrConfig) -> f32 {
    if c.damping.is_finite() {
        c.damping.clamp(1e-3, 1.0)
    } else {
        1.0
    }
}

/// Player `o`'s best response in `round`: the cheapest of its candidates, each optimised
/// against the current predictions of the players it sees (the host sees every vehicle, a
/// surrounding player only the host). Candidates are warm-started from the previous
/// round's and written back.
fn best_response(
    game: &Game<'_>,
    o: usize,
    round: usize,
    b: &mut IbrBuffers<'_>,
    cands: &mut [Candidate; MAX_CANDIDATES],
    r: &mut Rounds,
) -> Option<usize> {
    let (config, derived) = (game.config, game.derived);
    let n = game.scene.agents.len();
    let steps = game.steps();
    let ag = &game.scene.agents[o];
    let IbrBuffers { track, cand_u, .. } = b;
    let slack = game.reach.0 + 30.0;
    let others = if o == 0 { 1..n } else { 0..1 };
    let mut windows = [[[0.0f32; 4]; control::WINDOWS]; MAX_VEHICLES];
    let mut neighbours: heapless::Vec<Neighbour<'_>, MAX_VEHICLES> = heapless::Vec::new();
    let (olo, ohi) = s_range(&track[o * TRACK_LEN..(o + 1) * TRACK_LEN], steps);
    for j in others.clone() {
        control::track_windows(
            &track[j * TRACK_LEN..(j + 1) * TRACK_LEN],
            steps,
            &mut windows[j],
        );
    }
    for j in others {
        let tr = &track[j * TRACK_LEN..(j + 1) * TRACK_LEN];
        let (lo, hi) = s_range(tr, steps);
        if hi + slack < olo || lo - slack > ohi {
            continue;
        }
        let _ = neighbours.push(Neighbour {
            track: tr,
            p: 1.0,
            amplitude: game.amplitude(j),
            table: game.risk.table(game.scene.agents[j].behaviour.style),
            windows: &windows[j],
            half: game.scene.agents[j].body.half(),
        });
    }
    let mut weights = config.control.weights;
    weights.potential = 0.0;
    let potential = Potential {
        blocks: [Block {
            data: &[],
            col0: 0,
            cols: 0,
        }; MAX_KNOTS],
        knot_steps: [0; MAX_KNOTS],
        knots: 0,
        geom: game.geom,
    };
    let mut best: Option<usize> = None;
    for lane in 0..MAX_CANDIDATES {
        if !game.lanes_of[o][lane] {
            continue;
        }
        let problem = BestResponse {
            behaviour: ag.behaviour,
            weights,
            limits: derived.limits.for_body(&ag.body, &config.road),
            bounds: derived.bounds,
            dt: derived.horizon.dt,
            steps,
            target_d: config.road.lane_center(lane),
            frozen_steps: game.frozen(o),
            potential,
            neighbours: &neighbours,
            own_table: game.risk.table(ag.behaviour.style),
            own_amplitude: game.amplitude(o),
            risk_speed: config.fields.risk_speed,
            inv_vr2: derived.inv_vr2,
            hs: game.geom.hs,
            hd: game.geom.hd,
            reach: game.reach,
            half: ag.body.half(),
            risk_at_clearance: derived.risk_at_clearance,
            safe_gap: if o == 0 { derived.safe_gap } else { None },
        };
        let cu = &mut cand_u[Game::cand_range(o, lane)];
        let cand = &mut cands[lane];
        for k in 0..HORIZON {
            cand.u[k] = [cu[2 * k], cu[2 * k + 1]];
        }
        let iters = match (round, o) {
            (0, 0) => config.control.max_iterations,
            (0, _) => config.control.others_cold_iterations,
            (_, 0) => config.control.warm_iterations,
            _ => config.control.others_warm_iterations,
        };
        problem.optimise(&ag.state, &config.control, iters, cand);
        r.control_iterations += cand.iterations;
        for k in 0..HORIZON {
            cu[2 * k] = cand.u[k][0];
            cu[2 * k + 1] = cand.u[k][1];
        }
        let cost = cand.cost;
        let better = match best {
            None => true,
            Some(bl) => cost < cands[bl].cost || (!cands[bl].cost.is_finite() && cost.is_finite()),
        };
        if better {
            best = Some(lane);
        }
    }
    best
}

/// Moves player `o`'s prediction toward its best response `br` with damping `beta`;
/// returns its contribution to the squared residual.
fn damped_update(
    game: &Game<'_>,
    o: usize,
    br: &Candidate,
    beta: f32,
    b: &mut IbrBuffers<'_>,
) -> f64 {
    let steps = game.steps();
    let mut dist2 = 0.0f64;
    let ub = &mut b.pred_u[o * U_LEN..(o + 1) * U_LEN];
    for k in 0..HORIZON {
        ub[2 * k] += beta * (br.u[k][0] - ub[2 * k]);
        ub[2 * k + 1] += beta * (br.u[k][1] - ub[2 * k + 1]);
    }
    let xb = &mut b.pred_x[o * X_LEN..(o + 1) * X_LEN];
    for k in 0..=steps {
        let (ds, dd) = (
            beta * (br.x[k][S] - xb[k * 6 + S]),
            beta * (br.x[k][D] - xb[k * 6 + D]),
        );
        dist2 += (ds * ds + dd * dd) as f64;
        for i in 0..6 {
            xb[k * 6 + i] += beta * (br.x[k][i] - xb[k * 6 + i]);
        }
    }
    write_track(b, o, steps);
    dist2
}

/// The host's last best response, with the diagnostics of the game.
fn write_plan(game: &Game<'_>, c: &IbrConfig, r: &Rounds, players: usize, out: &mut Trajectory) {
    let (steps, dt) = (game.steps(), game.derived.horizon.dt);
    let best = &r.host_cands[r.host_best];
    out.states[..=steps].copy_from_slice(&best.x[..=steps]);
    out.controls[..steps].copy_from_slice(&best.u[..steps]);
    finish_trajectory(out, steps, dt);
    let d = &mut out.diagnostics;
    d.target_lane = r.host_best as u32;
    d.maneuver_probabilities = one_hot(r.host_best);
    d.mfg_iterations = r.iterations as u32;
    d.mfg_residuals = r.residuals;
    d.control_iterations_total = r.control_iterations;
    d.vehicles_in_fields = (players + 1) as u32;
    d.set_contraction(crate::equilibrium::contraction(
        &r.residuals[..r.iterations],
        damping(c),
    ));
    for lane in 0..MAX_CANDIDATES {
        let hc = &r.host_cands[lane];
        let valid = game.lanes_of[0][lane];
        d.candidate_costs[lane] = CandidateCost {
            total: if valid { hc.cost } else { 0.0 },
            terms: if valid { hc.terms } else { [0.0; N_COST_TERMS] },
            valid: valid as u32,
            iterations: hc.iterations,
        };
    }
}

/// Each vehicle's final prediction, in the lane of its best candidate.
fn write_predictions(game: &Game<'_>, r: &Rounds, b: &IbrBuffers<'_>, out: &mut Trajectory) {
    let n = game.scene.agents.len();
    let steps = game.steps();
    for a in 1..n {
        let pr = &mut out.predictions[a - 1];
        let lane = r.likely[a];
        pr.id = game.scene.agents[a].id;
        pr.likely_lane = lane as u32;
        pr.probabilities = one_hot(lane);
        pr.positions = [[[0.0; 2]; HORIZON + 1]; MAX_CANDIDATES];
        for k in 0..=HORIZON {
            let kk = k.min(steps);
            pr.positions[lane][k] = [
                b.pred_x[a * X_LEN + kk * 6 + S],
                b.pred_x[a * X_LEN + kk * 6 + D],
            ];
        }
    }
    out.prediction_count = (n - 1) as u32;
}
