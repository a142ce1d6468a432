//! The safety layer (C18-C20) through the planner, for every planner: the road as a hard
//! boundary, recovery of an off-road host, the verified fail-safe against the others'
//! possible behaviour, and what it does not answer for (a follower in the host's lane).

use planner_core::config::PlannerConfig;
use planner_core::dynamics::{self, D, S, VD, VS};
use planner_core::safety::SafetyVerdict;
use planner_core::wire::{
    LAYOUT_VERSION, NO_VEHICLE, PlannerKind, StatusCode, StyleCode, Trajectory, VehicleStates,
    WireVehicle,
};
use planner_core::{PlanStatus, Planner, SimTime, paper};
use proptest::prelude::*;
use std::sync::Mutex;

fn planner(config: &PlannerConfig) -> Planner<'static> {
    let slab: &'static mut [f32] = Box::leak(vec![0.0f32; Planner::F32_LEN].into_boxed_slice());
    Planner::new(slab, config).expect("planner")
}

static SHARED: Mutex<Option<Planner<'static>>> = Mutex::new(None);

/// Plans `states` with `config` on a shared planner (built once), fresh state.
fn plan(config: &PlannerConfig, states: &VehicleStates) -> (PlanStatus, Box<Trajectory>) {
    let mut g = SHARED.lock().unwrap_or_else(|e| e.into_inner());
    let p = g.get_or_insert_with(|| planner(&PlannerConfig::default()));
    p.reconfigure(config).expect("config");
    let mut out = Box::new(Trajectory::ZERO);
    let status = p
        .plan_into(states.header.sim_time(), states, &mut out)
        .expect("admitted");
    (status, out)
}

fn vehicle(id: u32, s: f32, d: f32, v: f32) -> WireVehicle {
    WireVehicle {
        id,
        style: StyleCode::Cooperative.code(),
        aggressiveness: 0.5,
        reaction_time: 0.0,
        social_awareness: 0.5,
        desired_speed: if v > 0.0 { v } else { 0.0 },
        state: [s, d, v, 0.0, 0.0, 0.0],
        length: 0.0,
        width: 0.0,
    }
}

fn states(host: WireVehicle, others: &[WireVehicle]) -> VehicleStates {
    let mut st = VehicleStates::ZERO;
    st.header.layout_version = LAYOUT_VERSION;
    st.header.epoch = 1;
    st.host_id = host.id;
    st.push(host).unwrap();
    for v in others {
        st.push(*v).unwrap();
    }
    st
}

/// The body's lateral half extent with the heading of its velocity.
fn half_width_with_heading(x: &[f32; 6], c: &PlannerConfig) -> f32 {
    body_half_width_with_heading(x, c, (c.dynamics.car_length, c.dynamics.car_width))
}

/// [`half_width_with_heading`] of a body `(length, width)`.
fn body_half_width_with_heading(x: &[f32; 6], c: &PlannerConfig, (l, w): (f32, f32)) -> f32 {
    let n = (x[VS] * x[VS] + x[VD] * x[VD]).sqrt();
    let (cos, sin) = if n > c.safety.min_heading_speed {
        ((x[VS] / n).abs(), (x[VD] / n).abs())
    } else {
        (1.0, 0.0)
    };
    0.5 * (l * sin + w * cos)
}

/// Every published trajectory: inputs in the box, states the plant's rollout of them, all
/// finite.
fn assert_well_formed(t: &Trajectory, c: &PlannerConfig) {
    let n = t.steps as usize;
    for k in 0..n {
        assert!(t.controls[k][0].abs() <= c.dynamics.jerk_s_max + 1e-6);
        assert!(t.controls[k][1].abs() <= c.dynamics.jerk_d_max + 1e-6);
        assert_eq!(
            t.states[k + 1],
            dynamics::step_held(&t.states[k], &t.controls[k], t.dt),
            "step {k}"
        );
        assert!(t.states[k + 1].iter().all(|v| v.is_finite()));
    }
}

/// The largest excursion of the body beyond a road edge over the trajectory, m.
fn worst_off_road(t: &Trajectory, c: &PlannerConfig) -> f32 {
    let edge = c.road.half_width();
    t.states[..=t.steps as usize]
        .iter()
        .map(|x| x[D].abs() + half_width_with_heading(x, c) - edge)
        .fold(f32::NEG_INFINITY, f32::max)
}

/// The paper's pure cost: every C14 weight but the potential's 0.
fn cost_ignoring_the_road() -> PlannerConfig {
    let mut c = PlannerConfig::default();
    let w = &mut c.control.weights;
    (
        w.speed,
        w.lane,
        w.limits,
        w.road_edge,
        w.risk,
        w.social,
        w.contact,
    ) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    (
        w.terminal_lane,
        w.terminal_lateral_speed,
        w.terminal_lateral_acc,
    ) = (0.0, 0.0, 0.0);
    c
}

#[test]
fn the_road_is_a_hard_boundary_even_for_a_cost_that_ignores_it() {
    // The paper's pure cost (every C14 weight but the potential 0) leaves the road for
    // seconds per run (README); with the layer, no step of a published plan does.
    let c = cost_ignoring_the_road();
    // Toward the edge as fast as the host can still stop its lateral motion on the road.
    for (d, vd) in [(3.75f32, 0.8f32), (4.4, 0.3), (-4.4, -0.3), (0.0, 1.2)] {
        let mut host = vehicle(0, 200.0, d, 25.0);
        host.state[VD] = vd;
        let st = states(host, &paper::lane_change().active()[1..]);
        let (_, t) = plan(&c, &st);
        assert_well_formed(&t, &c);
        let off = worst_off_road(&t, &c);
        assert!(
            off <= 1e-3,
            "d0 = {d}: the body reaches {off} m beyond the edge"
        );
        // It ends laterally at rest within the road (viable).
        let end = t.states[t.steps as usize];
        assert!(end[VD].abs() < 0.3, "d0 = {d}: ends with d' = {}", end[VD]);
    }
}

#[test]
fn an_off_road_host_is_brought_back_by_every_planner() {
    for kind in PlannerKind::ALL {
        let c = PlannerConfig {
            planner: kind,
            ..Default::default()
        };
        let host = vehicle(0, 200.0, 6.4, 22.0);
        let st = states(host, &[vehicle(1, 300.0, 0.0, 20.0)]);
        let (_, t) = plan(&c, &st);
        assert_well_formed(&t, &c);
        let edge = c.road.half_width();
        let back = t.states[..=t.steps as usize]
            .iter()
            .position(|x| x[D].abs() + half_width_with_heading(x, &c) <= edge + 1e-3);
        let k = back.unwrap_or_else(|| panic!("{kind:?} never brings the host back"));
        assert!(k <= 60, "{kind:?}: back on the road only at step {k}");
        // Once back, it stays.
        let later = &t.states[k..=t.steps as usize];
        assert!(
            later
                .iter()
                .all(|x| x[D].abs() + half_width_with_heading(x, &c) <= edge + 1e-3),
            "{kind:?} leaves the road again"
        );
    }
}

#[test]
fn a_slow_host_does_not_slide_sideways_in_any_plan() {
    // Walking speed, off the lane centre, and (second case) already moving sideways as
    // the process noise leaves it: every published step keeps to the heading limit of C1
    // (`|d'| <= s' tan(psi_max)` plus the slack), or, from beyond it, brings the lateral
    // speed down at once. Without the bound a plan crept sideways at 0.3 m/s with 0.5 m/s
    // forward (C18, `safety.enforce_heading`).
    for kind in PlannerKind::ALL {
        let c = PlannerConfig {
            planner: kind,
            ..Default::default()
        };
        let tan = c.dynamics.psi_max_deg.to_radians().tan();
        let allow = |x: &[f32; 6]| x[VS].max(0.0) * tan + c.safety.heading_slack_mps + 0.02;
        for vd in [0.0f32, 0.3] {
            let mut host = vehicle(0, 200.0, -2.0, 1.0);
            host.desired_speed = 25.0;
            host.state[VD] = vd;
            let st = states(host, &[vehicle(1, 260.0, -3.75, 0.0)]);
            let (_, t) = plan(&c, &st);
            assert_well_formed(&t, &c);
            let n = t.steps as usize;
            if vd == 0.0 {
                for (k, x) in t.states[..=n].iter().enumerate() {
                    assert!(
                        x[VD].abs() <= allow(x),
                        "{kind:?} step {k}: d' {} at s' {}",
                        x[VD],
                        x[VS]
                    );
                }
            } else {
                // From 0.3 m/s sideways at 1 m/s: the lateral speed only falls until it
                // is within the limit.
                let k = t.states[..=n]
                    .iter()
                    .position(|x| x[VD].abs() <= allow(x))
                    .unwrap_or_else(|| panic!("{kind:?} keeps sliding"));
                assert!(
                    t.states[..=k]
                        .windows(2)
                        .all(|w| w[1][VD] <= w[0][VD] + 1e-4),
                    "{kind:?} slides faster first"
                );
            }
        }
    }
}

#[test]
fn a_slow_host_at_the_edge_turning_back_keeps_its_rear_on_the_road() {
    // A slow host 0.65-0.67 m right of the right lane's centre (its body within 0.3 m of
    // the edge), a stopped car 10 m ahead in its lane, braking or pulling away, moving
    // sideways a little either way: every published step keeps the whole body, at the
    // heading of its velocity, on the road. The form before (`heading_along_stop`
    // false) took the extent at the present heading only and its lateral projection
    // assumed that steering away from an edge never brings the body closer to it; at
    // 0.9 m/s and 1.6 m/s^2 of braking it steered back at the whole jerk bound and the
    // rear corner went beyond the edge (`stopped_both_blocked` seeds 27, 35, 54, 85).
    let mut worst = (f32::NEG_INFINITY, String::new());
    let mut checked = 0;
    for kind in PlannerKind::ALL {
        let c = PlannerConfig {
            planner: kind,
            ..Default::default()
        };
        for d in [-4.30f32, -4.40, -4.43] {
            for vs in [0.1f32, 0.4, 0.9, 1.9] {
                for a_s in [-1.6f32, 0.0, 1.0] {
                    for (vd, ad) in [(0.031f32, 0.26f32), (0.0, 0.25), (-0.01, 0.08), (0.02, 0.3)] {
                        let mut host = vehicle(0, 350.0, d, vs);
                        host.desired_speed = 22.0;
                        host.state[VD] = vd;
                        host.state[4] = a_s;
                        host.state[5] = ad;
                        // Already beyond the edge at its heading: the recovery test's.
                        let x0 = host.state;
                        if x0[D].abs() + half_width_with_heading(&x0, &c) > c.road.half_width() {
                            continue;
                        }
                        checked += 1;
                        let st = states(host, &[vehicle(1, 360.0, -3.75, 0.0)]);
                        let (_, t) = plan(&c, &st);
                        assert_well_formed(&t, &c);
                        let off = worst_off_road(&t, &c);
                        if off > worst.0 {
                            worst = (
                                off,
                                format!("{kind:?} d {d} s' {vs} s'' {a_s} d' {vd} d'' {ad}"),
                            );
                        }
                    }
                }
            }
        }
    }
    println!("worst: {} m ({}), {checked} starts", worst.0, worst.1);
    assert!(checked >= 200, "only {checked} starts on the road");
    assert!(
        worst.0 <= 1e-3,
        "the body reaches {} m beyond the edge: {}",
        worst.0,
        worst.1
    );
}

#[test]
fn a_stopped_car_ahead_is_never_run_into_by_any_planner() {
    // A car standing in the host's lane 100 m ahead, both other lanes blocked alongside:
    // whatever the planner wants, what is published stops behind it (at 25 m/s the host
    // needs about 76 m with its 3 m/s^3 jerk bound and 6 m/s^2).
    let others = [
        vehicle(1, 300.0, 0.0, 0.0),
        vehicle(2, 205.0, 3.75, 25.0),
        vehicle(3, 205.0, -3.75, 25.0),
        vehicle(4, 240.0, 3.75, 25.0),
        vehicle(5, 240.0, -3.75, 25.0),
    ];
    for kind in PlannerKind::ALL {
        let c = PlannerConfig {
            planner: kind,
            ..Default::default()
        };
        let st = states(vehicle(0, 200.0, 0.0, 25.0), &others);
        let (status, t) = plan(&c, &st);
        assert_well_formed(&t, &c);
        let d = &t.diagnostics.safety;
        assert_eq!(d.published_conflict_vehicle, NO_VEHICLE, "{kind:?}: {d:?}");
        let end = t.states[t.steps as usize];
        assert!(end[VS] < 0.5, "{kind:?} still at {} m/s", end[VS]);
        assert!(
            end[S] + 0.5 * c.dynamics.car_length < 300.0 - 0.5 * c.dynamics.car_length,
            "{kind:?} ends at s = {}",
            end[S]
        );
        println!("{kind:?}: {status:?}, safety {d:?}");
    }
}

#[test]
fn a_car_that_may_brake_hard_is_followed_at_a_safe_distance_or_overridden() {
    // 15 m behind a car at the same speed: if it brakes at 8 m/s^2 the host cannot stop
    // in time at 6 m/s^2 with its jerk bound, so no plan that keeps following passes.
    let c = PlannerConfig::default();
    let st = states(
        vehicle(0, 200.0, 0.0, 25.0),
        &[
            vehicle(1, 215.0 + 4.8, 0.0, 25.0),
            vehicle(2, 195.0, 3.75, 25.0),
            vehicle(3, 195.0, -3.75, 25.0),
        ],
    );
    let (status, t) = plan(&c, &st);
    assert_well_formed(&t, &c);
    let v = SafetyVerdict::from_code(t.diagnostics.safety.verdict).unwrap();
    assert!(v.overrides(), "{status:?} {v:?}");
    assert_eq!(t.status_code(), Some(StatusCode::SafetyOverride));
    assert_eq!(t.diagnostics.safety.plan_conflict_vehicle, 1);
    // At a long gap the same plan is verified.
    let far = states(
        vehicle(0, 200.0, 0.0, 25.0),
        &[vehicle(1, 300.0, 0.0, 25.0)],
    );
    let (_, t) = plan(&c, &far);
    assert_eq!(
        SafetyVerdict::from_code(t.diagnostics.safety.verdict),
        Some(SafetyVerdict::Verified)
    );
}

/// The shortest centre distance (on a 0.5 m grid) at which the host at 25 m/s behind a
/// vehicle of `length` at 25 m/s, in its lane, gets its plan verified.
fn shortest_verified_centre_distance(c: &PlannerConfig, length: f32) -> f32 {
    (0..=160)
        .map(|i| 10.0 + 0.5 * i as f32)
        .find(|&gap| {
            let mut ahead = vehicle(1, 200.0 + gap, 0.0, 25.0);
            ahead.length = length;
            ahead.width = 2.55;
            let (_, t) = plan(c, &states(vehicle(0, 200.0, 0.0, 25.0), &[ahead]));
            assert_well_formed(&t, c);
            SafetyVerdict::from_code(t.diagnostics.safety.verdict) == Some(SafetyVerdict::Verified)
        })
        .expect("verified within 90 m")
}

#[test]
fn a_long_vehicle_ahead_is_judged_by_its_rear() {
    // C24: the same check behind a 16.5 m truck needs its half length less the car's
    // (5.85 m) more centre distance than behind a 4.8 m car, for every planner.
    for kind in PlannerKind::ALL {
        let c = PlannerConfig {
            planner: kind,
            ..Default::default()
        };
        let car = shortest_verified_centre_distance(&c, 4.8);
        let truck = shortest_verified_centre_distance(&c, 16.5);
        assert!(
            (truck - car - 5.85).abs() <= 1.0,
            "{kind:?}: verified from {car} m behind a car, {truck} m behind a truck"
        );
    }
}

#[test]
fn a_wide_host_keeps_its_own_body_on_the_road() {
    // C24: a 2.55 m wide, 16.5 m long host drifting toward an edge from states it can
    // still stop in on the road (its body 0.35 m inside the edge at 0.3 m/s, or 3.2 m
    // from the centre at 0.8 m/s): every planner's published plan, and the cost that
    // ignores the road, keeps the wide body, at its heading, on the road.
    let body = (16.5, 2.55);
    let mut configs: Vec<PlannerConfig> = PlannerKind::ALL
        .iter()
        .map(|&kind| PlannerConfig {
            planner: kind,
            ..Default::default()
        })
        .collect();
    // And the cost that ignores the road, so that only the layer keeps the host on it.
    configs.push(cost_ignoring_the_road());
    for c in configs {
        let kind = c.planner;
        for (d, vd) in [(4.0f32, 0.3f32), (-4.0, -0.3), (3.2, 0.8), (0.0, 1.2)] {
            let mut host = vehicle(0, 200.0, d, 22.0);
            host.state[VD] = vd;
            (host.length, host.width) = body;
            let st = states(host, &paper::lane_change().active()[1..]);
            let (_, t) = plan(&c, &st);
            assert_well_formed(&t, &c);
            let edge = c.road.half_width();
            let worst = t.states[..=t.steps as usize]
                .iter()
                .map(|x| x[D].abs() + body_half_width_with_heading(x, &c, body) - edge)
                .fold(f32::NEG_INFINITY, f32::max);
            assert!(
                worst <= 1e-3,
                "{kind:?}, d0 = {d}: the body reaches {worst} m beyond the edge"
            );
        }
    }
}

#[test]
fn a_follower_in_the_host_lane_is_the_follower_s_business() {
    // A car closing fast from behind in the host's lane: RSS makes it responsible; the
    // host's plan is not replaced because of it.
    let c = PlannerConfig::default();
    let st = states(
        vehicle(0, 200.0, 0.0, 25.0),
        &[vehicle(1, 190.0, 0.0, 35.0)],
    );
    let (_, t) = plan(&c, &st);
    assert_eq!(
        SafetyVerdict::from_code(t.diagnostics.safety.verdict),
        Some(SafetyVerdict::Verified),
        "{:?}",
        t.diagnostics.safety
    );
}

#[test]
fn with_no_safe_option_the_host_brakes_in_its_lane_rather_than_swerve_in_front_of_a_follower() {
    // A jam at 15 m/s: a car 5 m ahead (bumper to bumper) cuts in from the left lane at
    // 0.3 m/s sideways and may brake at 8 m/s^2 where the host brakes at 6; the left lane
    // is taken beside the host, and a car 5 m/s faster comes up the right lane 15 m
    // behind. Every candidate conflicts, braking in lane 0.2 s sooner than swerving right.
    // Braking in its lane the conflict is the cutter's doing under RSS; swerving right in
    // front of the follower it would be the host's. The form before (latest conflict
    // first) swerves (C19, `safety.blameless_credit_s`).
    let mut cutter = vehicle(1, 200.0 + 4.8 + 5.0, 3.0, 15.0);
    cutter.state[VD] = -0.3;
    let st = states(
        vehicle(0, 200.0, 0.0, 15.0),
        &[
            cutter,
            vehicle(2, 200.0 - 4.8 - 15.0, -3.75, 20.0),
            vehicle(3, 200.0, 3.75, 15.0),
        ],
    );
    let chosen = |c: &PlannerConfig| {
        let (_, t) = plan(c, &st);
        assert_well_formed(&t, c);
        let s = t.diagnostics.safety;
        assert_eq!(
            SafetyVerdict::from_code(s.verdict),
            Some(SafetyVerdict::NoSafeOption),
            "{s:?}"
        );
        (s.emergency_lane, s.published_conflict_vehicle)
    };
    assert_eq!(
        chosen(&PlannerConfig::default()),
        (1, 1),
        "brakes in its lane"
    );
    let mut literal = PlannerConfig::default();
    literal.safety.blameless_credit_s = 0.0;
    literal.safety.no_safe_option_hysteresis_s = 0.0;
    assert_eq!(chosen(&literal), (0, 2), "the form before swerves right");
}

#[test]
fn switched_off_the_plan_is_published_as_made() {
    let mut c = PlannerConfig::default();
    c.safety.enabled = false;
    let (_, t) = plan(&c, &paper::lane_change());
    assert_eq!(
        t.diagnostics.safety.verdict,
        SafetyVerdict::Unchecked as u32
    );
    // The lane change itself survives the layer: with it, the paper's plan is verified.
    let c = PlannerConfig::default();
    let (status, t) = plan(&c, &paper::lane_change());
    assert!(
        matches!(status, PlanStatus::Converged | PlanStatus::IterationCap),
        "{status:?}"
    );
    assert_eq!(t.diagnostics.target_lane, 2);
}

fn arb_vehicle(id: u32) -> impl Strategy<Value = WireVehicle> {
    (
        100.0f32..400.0,
        -6.5f32..6.5,
        0.0f32..40.0,
        -2.0f32..2.0,
        -4.0f32..2.0,
        0usize..3,
    )
        .prop_map(move |(s, d, v, vd, a, style)| WireVehicle {
            id,
            style: StyleCode::ALL[style].code(),
            aggressiveness: 0.5,
            reaction_time: 0.3,
            social_awareness: 0.5,
            desired_speed: 0.0,
            state: [s, d, v, vd, a, 0.0],
            length: 0.0,
            width: 0.0,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, failure_persistence: None, ..ProptestConfig::default() })]

    /// Whatever the scene and the planner, what is published is well formed and finite,
    /// and a host that starts on the road with a lateral motion it can still stop there
    /// stays on it at every step.
    #[test]
    fn whatever_comes_in_the_published_plan_is_finite_and_keeps_to_the_road(
        host in (100.0f32..400.0, -4.2f32..4.2, 3.0f32..40.0, -0.3f32..0.3)
            .prop_map(|(s, d, v, vd)| WireVehicle { state: [s, d, v, vd, 0.0, 0.0], ..vehicle(0, s, d, v) }),
        others in proptest::collection::vec(arb_vehicle(1), 0..6),
        kind in 0usize..4,
    ) {
        let c = PlannerConfig {
            planner: PlannerKind::ALL[kind],
            ..Default::default()
        };
        let mut list = others;
        for (i, v) in list.iter_mut().enumerate() {
            v.id = 1 + i as u32;
        }
        let st = states(host, &list);
        let (_, t) = plan(&c, &st);
        assert_well_formed(&t, &c);
        let off = worst_off_road(&t, &c);
        prop_assert!(off <= 1e-3, "the body reaches {} m beyond the edge", off);
        let d = &t.diagnostics;
        prop_assert!(d.rho.is_finite() && d.rho_fit.is_finite());
        prop_assert!(t.valid_until_sim_ns >= t.header.sim_time_ns);
        let _ = SimTime(0);
    }
}

/// The counterexamples the property test below found on 2026-12-18 (IDM + MOBIL): the
/// host between two lanes drifting right at 13.9 m/s with one standing car far behind in
/// the left lane, and at 6.2 m/s beside a fast car on the left edge. The published plan's
/// body reached 0.156 m and 0.125 m beyond the edge.
#[test]
fn the_idm_mobil_plans_the_property_test_found_keep_to_the_road() {
    let c = PlannerConfig {
        planner: PlannerKind::IdmMobil,
        ..Default::default()
    };
    let cases = [
        (
            [215.91985, 1.9487517, 13.92203, -0.2088976, 0.0, 0.0],
            [100.0, 4.2936697, 0.0, 0.0, 0.0, 0.0],
        ),
        (
            [100.0, 2.0403824, 6.1691394, -0.27333415, 0.0, 0.0],
            [100.0, 5.3654494, 26.82439, 0.0, 0.0, 0.0],
        ),
    ];
    for (h, o) in cases {
        let mut host = vehicle(0, h[0], h[1], h[2]);
        host.style = 2;
        host.state = h;
        let mut other = vehicle(1, o[0], o[1], o[2]);
        other.style = 0;
        other.state = o;
        let st = states(host, &[other]);
        let (status, t) = plan(&c, &st);
        assert_well_formed(&t, &c);
        let off = worst_off_road(&t, &c);
        let edge = c.road.half_width();
        let reach = |x: &[f32; 6]| x[D].abs() + half_width_with_heading(x, &c) - edge;
        let worst = t.states[..=t.steps as usize]
            .iter()
            .enumerate()
            .max_by(|a, b| reach(a.1).total_cmp(&reach(b.1)))
            .map(|(k, x)| (k, *x));
        assert!(
            off <= 1e-3,
            "host {h:?}: {status:?}, the body reaches {off} m beyond the edge (at {worst:?}), safety {:?}",
            t.diagnostics.safety
        );
    }
}
