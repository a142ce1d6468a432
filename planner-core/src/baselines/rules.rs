//! `idm-mobil`: the host driven by the traffic models, as the simulator drives its
//! traffic ([`crate::traffic`]: the enhanced IDM of Kesting, Treiber, Helbing 2010 for
//! car-following, MOBIL of Kesting, Treiber, Helbing 2007 for lane changes).
//!
//! **Decision.** The surrounding vehicles are predicted at constant velocity (their
//! acceleration set to zero, so the enhanced IDM's leader acceleration is zero too), with
//! the lane they are visibly moving into as their signal ([`lateral_intent`]). The target
//! lane is
//! 1. the lane the host is visibly moving into, if any ([`lateral_intent`]): a change
//!    under way is finished (the planner keeps no state across cycles, so this is how a
//!    change decided in an earlier cycle is continued);
//! 2. otherwise MOBIL's choice ([`choose_lane`]) from the lane the host is in;
//! 3. otherwise the host's lane.
//!
//! **Trajectory.** The host is simulated over the horizon against the constant-velocity
//! predictions with the traffic module's jerk laws: longitudinally
//! [`longitudinal_jerk`] toward [`following_acceleration`] (which watches the leaders of
//! every lane the body is in and of the target lane), laterally [`lateral_jerk`] toward
//! the target lane's centre; both bounded by the paper's input box (eq. 2; the simulated
//! drivers' emergency jerk is not available to a planned vehicle). The host is the
//! planned vehicle: no reaction delay (C3's delay is for predictions of the others).
//! The lane is decided once, at the start: MOBIL is not re-run along the horizon.
//!
//! Every value is finite whatever the input (the traffic functions return 0 or a bounded
//! acceleration on non-finite input), the work is one pass over the vehicles per step.

use super::{
    constant_velocity, driver_of, finish_trajectory, one_hot, write_constant_velocity_predictions,
};
use crate::MAX_VEHICLES;
use crate::config::{BaselineConfig, PlannerConfig};
use crate::derived::Derived;
use crate::dynamics::{self, AD, AS, D};
use crate::scene::Scene;
use crate::status::PlanStatus;
use crate::traffic::{
    Lanes, TrafficAgent, choose_lane, following_acceleration, lateral_intent, lateral_jerk,
    longitudinal_jerk,
};
use crate::wire::Trajectory;

/// The target lane of the host (`agents[0]`): see the module doc.
pub(crate) fn target_lane(agents: &[TrafficAgent], lanes: &Lanes) -> usize {
    let Some(host) = agents.first() else { return 0 };
    if let Some(l) = lateral_intent(&host.state, lanes) {
        return l;
    }
    match choose_lane(agents, 0, lanes) {
        Some(m) => m.to_lane,
        None => lanes.lane_of(host.state[D]),
    }
}

/// Plans the host with IDM + MOBIL; always [`PlanStatus::Converged`] (nothing iterates).
pub(crate) fn plan(
    scene: &Scene,
    (config, derived): (&PlannerConfig, &Derived),
    bc: &BaselineConfig,
    out: &mut Trajectory,
) -> PlanStatus {
    let (steps, dt) = (derived.horizon.steps, derived.horizon.dt);
    let bounds = derived.bounds;
    let lanes = Lanes::new(config.road);
    let table = &bc.traffic;
    let mut agents: heapless::Vec<TrafficAgent, MAX_VEHICLES> = heapless::Vec::new();
    for (i, a) in scene.agents.iter().enumerate() {
        let mut state = a.state;
        if i > 0 {
            // Constant velocity: no acceleration.
            state[AS] = 0.0;
            state[AD] = 0.0;
        }
        let signal = if i > 0 {
            lateral_intent(&state, &lanes)
        } else {
            None
        };
        let _ = agents.push(TrafficAgent {
            id: a.id,
            state,
            driver: driver_of(table, a),
            signal,
            body: a.body,
        });
    }
    let target = target_lane(&agents, &lanes);
    let target_d = config.road.lane_center(target);
    let tau = table.accel_time_constant_s.max(dt);
    let mut x = scene.agents[0].state;
    out.states[0] = x;
    for k in 0..steps {
        let t = k as f32 * dt;
        for (i, ag) in agents.iter_mut().enumerate().skip(1) {
            let p = constant_velocity(&scene.agents[i].state, t);
            ag.state = [p[0], p[1], p[2], p[3], 0.0, 0.0];
        }
        agents[0].state = x;
        let a = following_acceleration(&agents, 0, Some(target), &lanes);
        let js = longitudinal_jerk(&x, a, tau, bounds.jerk_s);
        let jd = lateral_jerk(&x, target_d, &table.lateral, bounds.jerk_d);
        let u = bounds.project([js, jd]);
        x = dynamics::step(&x, &u, dt);
        out.controls[k] = u;
        out.states[k + 1] = x;
    }
    finish_trajectory(out, steps, dt);
    let d = &mut out.diagnostics;
    d.target_lane = target as u32;
    d.maneuver_probabilities = one_hot(target);
    write_constant_velocity_predictions(scene, (config, derived), out);
    PlanStatus::Converged
}
