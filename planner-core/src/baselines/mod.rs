//! Baseline planners behind the same planning interface as IUPF (`--planner`): the
//! comparison of the paper's claim that IUPF "outperforms traditional optimization and
//! game-theoretic baselines". All are no_std, allocation-free, bounded, obey the same
//! input box and write the same [`Trajectory`].
//!
//! * [`PlannerKind::IdmMobil`] ([`rules`]): rule-based, IDM + MOBIL (the `traffic` module,
//!   the same code as the simulator's traffic);
//! * [`PlannerKind::Lattice`] ([`lattice`]): optimal Frenet trajectories after Werling,
//!   Ziegler, Kammel, Thrun 2010;
//! * [`PlannerKind::Ibr`] ([`ibr`]): iterated pairwise best responses with collision costs,
//!   the dynamics and optimiser of IUPF (`control`) but no fields and no mean field.
//!
//! What every baseline writes besides the host trajectory (model.md section 7, as far as
//! it applies): `target_lane`, one-hot `maneuver_probabilities` (they are deterministic),
//! `candidate_costs` where a baseline has costs per lane (lattice, ibr),
//! `vehicles_in_fields` (the vehicles the baseline considered, host included: every
//! vehicle in the window, for `ibr` the players of its game) and the
//! predictions it assumed of the others (constant velocity for `idm-mobil` and `lattice`,
//! the iterated best responses for `ibr`), each as one candidate of probability 1 in the
//! lane it ends in. The field diagnostics (`host_b`, ..., fusion counters) stay zero, and
//! `rho`/`rho_fit` are NaN except for `ibr`, whose iteration has residuals.
//!
//! None keeps state across cycles: a baseline's plan is a function of the sample alone.

pub mod ibr;
pub mod lattice;
pub mod rules;

use crate::config::{PlannerConfig, TrafficTable};
use crate::derived::Derived;
use crate::dynamics::{D, S, State, VD, VS};
use crate::fields::RiskField;
use crate::scene::{Agent, Scene};
use crate::slab::{Slab, SlabTooSmall};
use crate::status::PlanStatus;
use crate::traffic::Driver;
use crate::wire::{PlanDiagnostics, PlannerKind, Trajectory};
use crate::{HORIZON, MAX_CANDIDATES};

pub use crate::config::{BaselineConfig, IbrConfig, LatticeConfig};

/// The baseline stage: the buffers of the lattice and of the iterated best responses.
#[derive(Debug)]
pub struct Baselines<'a> {
    lattice: lattice::LatticeBuffers<'a>,
    ibr: ibr::IbrBuffers<'a>,
}

impl<'a> Baselines<'a> {
    /// Slab elements needed.
    pub const F32_LEN: usize = lattice::LatticeBuffers::F32_LEN + ibr::IbrBuffers::F32_LEN;

    pub(crate) fn carve(s: &mut Slab<'a>) -> Result<Self, SlabTooSmall> {
        let lattice = lattice::LatticeBuffers::carve(s)?;
        let ibr = ibr::IbrBuffers::carve(s)?;
        Ok(Self { lattice, ibr })
    }

    /// Plans with baseline `kind` (not [`PlannerKind::Iupf`]); `risk` holds the risk
    /// tables `ibr` reads its collision costs from.
    pub(crate) fn plan(
        &mut self,
        kind: PlannerKind,
        scene: &Scene,
        (config, derived): (&PlannerConfig, &Derived),
        risk: &RiskField<'_>,
        out: &mut Trajectory,
    ) -> PlanStatus {
        let bc = &config.baselines;
        out.diagnostics = PlanDiagnostics::ZERO;
        out.diagnostics.vehicles_in_fields = scene.agents.len() as u32;
        out.prediction_count = 0;
        let cd = (config, derived);
        match kind {
            PlannerKind::IdmMobil => rules::plan(scene, cd, bc, out),
            PlannerKind::Lattice => lattice::plan(scene, cd, &bc.lattice, &mut self.lattice, out),
            PlannerKind::Ibr => ibr::plan(scene, cd, &bc.ibr, risk, &mut self.ibr, out),
            // Not a baseline: the planner never sends it here; a plain lane-keeping IDM
            // plan rather than a panic if it ever does.
            PlannerKind::Iupf => rules::plan(scene, cd, bc, out),
        }
    }
}

/// `[s, d, s', d']` of a vehicle at `t` seconds under the constant-velocity prediction
/// (its acceleration ignored).
#[inline]
pub(crate) fn constant_velocity(x: &State, t: f32) -> [f32; 4] {
    [x[S] + x[VS] * t, x[D] + x[VD] * t, x[VS], x[VD]]
}

/// The traffic-model driver of `agent` (C3: [`Driver::of`]).
pub(crate) fn driver_of(table: &TrafficTable, agent: &Agent) -> Driver {
    Driver::of(
        table,
        &agent.behaviour,
        agent.aggressiveness,
        agent.social_awareness,
    )
}

/// Pads a trajectory of `steps` steps to the capacity (zero inputs, the last state) and
/// sets `steps` and `dt`.
pub(crate) fn finish_trajectory(out: &mut Trajectory, steps: usize, dt: f32) {
    out.steps = steps as u32;
    out.dt = dt;
    for k in steps..HORIZON {
        out.controls[k] = [0.0; 2];
        out.states[k + 1] = out.states[steps];
    }
}

/// One-hot maneuver probabilities of the executed lane.
pub(crate) fn one_hot(lane: usize) -> [f32; MAX_CANDIDATES] {
    let mut p = [0.0; MAX_CANDIDATES];
    p[lane.min(MAX_CANDIDATES - 1)] = 1.0;
    p
}

/// Writes the constant-velocity predictions of every vehicle but the host: one candidate
/// of probability 1, in the lane its prediction ends in.
pub(crate) fn write_constant_velocity_predictions(
    scene: &Scene,
    (config, derived): (&PlannerConfig, &Derived),
    out: &mut Trajectory,
) {
    let (steps, dt) = (derived.horizon.steps, derived.horizon.dt);
    let n = scene.agents.len();
    for a in 1..n {
        let x = &scene.agents[a].state;
        let end = constant_velocity(x, steps as f32 * dt);
        let lane = config.road.lane_of(end[1]).min(MAX_CANDIDATES - 1);
        let pr = &mut out.predictions[a - 1];
        pr.id = scene.agents[a].id;
        pr.likely_lane = lane as u32;
        pr.probabilities = one_hot(lane);
        pr.positions = [[[0.0; 2]; HORIZON + 1]; MAX_CANDIDATES];
        for k in 0..=HORIZON {
            let p = constant_velocity(x, k.min(steps) as f32 * dt);
            pr.positions[lane][k] = [p[0], p[1]];
        }
    }
    out.prediction_count = (n - 1) as u32;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_their_key() {
        BaselineConfig::default().validate().unwrap();
        let mut c = BaselineConfig::default();
        c.lattice.durations = 9;
        assert_eq!(c.validate().unwrap_err().key, "baselines.lattice.durations");
        let mut c = BaselineConfig::default();
        c.lattice.margin_lat_m = f32::NAN;
        assert_eq!(
            c.validate().unwrap_err().key,
            "baselines.lattice.margin_lat_m"
        );
        let mut c = BaselineConfig::default();
        c.lattice.t_max_s = 1.0;
        assert_eq!(c.validate().unwrap_err().key, "baselines.lattice.t_max_s");
        let mut c = BaselineConfig::default();
        c.ibr.damping = 0.0;
        assert_eq!(c.validate().unwrap_err().key, "baselines.ibr.damping");
        let mut c = BaselineConfig::default();
        c.traffic.coolness = 2.0;
        assert_eq!(c.validate().unwrap_err().key, "baselines.traffic.coolness");
        let mut c = BaselineConfig::default();
        c.traffic.aggressive.min_gap_m = 1e30;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "baselines.traffic.aggressive.min_gap_m");
        assert_eq!(e.problem, "must be in [0, 20]");
    }

    #[test]
    fn the_driver_takes_the_received_continuous_parameters() {
        let config = PlannerConfig::default();
        let table = TrafficTable::default();
        for (a, s) in [(0.5, 0.5), (0.0, 1.0), (1.0, 0.0), (0.3, 0.8)] {
            let b = crate::styles::Behaviour::of(
                &config.styles,
                crate::wire::StyleCode::Aggressive,
                a,
                0.4,
                s,
                0.0,
                0.1,
            );
            let agent = Agent {
                id: 1,
                state: [0.0; 6],
                behaviour: b,
                aggressiveness: a,
                social_awareness: s,
                body: crate::dynamics::Body::of_config(&config.dynamics),
            };
            let got = driver_of(&table, &agent);
            let want = Driver::of(&table, &b, a, s);
            assert_eq!(got, want);
        }
    }
}
