//! Inputs the fuzz harness found (docs/fuzzing.md), minimised, as plain tests: each is
//! planned by every planner and every published float must be finite, the probabilities
//! of the host's manoeuvres and of each prediction must sum to 1.

use planner_core::config::PlannerConfig;
use planner_core::wire::{
    LAYOUT_VERSION, PlannerKind, StyleCode, Trajectory, VehicleStates, WireVehicle,
};
use planner_core::{Planner, SimTime};

fn planner() -> Planner<'static> {
    let slab: &'static mut [f32] = Box::leak(vec![0.0f32; Planner::F32_LEN].into_boxed_slice());
    Planner::new(slab, &PlannerConfig::default()).expect("planner")
}

fn sample(vehicles: &[WireVehicle]) -> VehicleStates {
    let mut st = VehicleStates::ZERO;
    st.header.layout_version = LAYOUT_VERSION;
    st.header.epoch = 1;
    st.host_id = vehicles[0].id;
    for v in vehicles {
        st.push(*v).unwrap();
    }
    st
}

fn vehicle(id: u32, style: StyleCode, state: [f32; 6]) -> WireVehicle {
    WireVehicle {
        id,
        style: style.code(),
        aggressiveness: 0.0,
        reaction_time: 0.0,
        social_awareness: 0.0,
        desired_speed: 40.0,
        state,
        length: 0.0,
        width: 0.0,
    }
}

/// Every float the trajectory publishes is finite and every probability vector sums to 1.
fn assert_published_finite(t: &Trajectory, what: &str) {
    let d = &t.diagnostics;
    let mut floats = vec![
        d.rho,
        d.rho_fit,
        d.fusion_residual,
        d.fusion_energy,
        d.host_b,
        d.host_r,
        d.host_b_bar,
        d.host_r_bar,
        d.host_phi,
        d.host_grad_phi[0],
        d.host_grad_phi[1],
    ];
    floats.extend(d.mfg_residuals);
    floats.extend(d.maneuver_probabilities);
    for c in &d.candidate_costs {
        floats.push(c.total);
        floats.extend(c.terms);
    }
    let n = t.steps as usize;
    floats.extend(t.states[..=n].iter().flatten());
    floats.extend(t.controls[..n].iter().flatten());
    for p in &t.predictions[..t.prediction_count as usize] {
        floats.extend(p.probabilities);
        floats.extend(p.positions.iter().flatten().flatten());
        let sum: f32 = p.probabilities.iter().sum();
        assert!(
            (sum - 1.0).abs() < 1e-3,
            "{what}: prediction of {} sums to {sum}",
            p.id
        );
    }
    assert!(
        floats.iter().all(|x| x.is_finite()),
        "{what}: a published float is not finite: {d:?}"
    );
    let sum: f32 = d.maneuver_probabilities.iter().sum();
    assert!(
        (sum - 1.0).abs() < 1e-3,
        "{what}: the manoeuvre probabilities {:?} sum to {sum}",
        d.maneuver_probabilities
    );
}

#[test]
fn a_vehicle_alone_with_a_tiny_speed_has_a_finite_potential() {
    // Found by `cargo fuzz run plan` and the stable harness (seed 7): a vehicle's view
    // without its own contribution is, with nobody else in the window, rounding noise;
    // with s' = 1e-30 and d' = -15 its span was 3e-45, whose inverse overflowed to
    // infinity, so the minimum normalised to 0 * inf = NaN: the host's potential, its
    // gradient, the fusion energy and every candidate's potential cost were NaN and its
    // manoeuvre probabilities 0, 0, 0 (with 64 vehicles near i64::MAX ns, a surrounding
    // vehicle's prediction probabilities decayed to 0.0081 in the same way).
    let mut p = planner();
    let mut out = Box::new(Trajectory::ZERO);
    for style in StyleCode::ALL {
        for state in [
            [200.0, 0.0, 1e-30, -15.0, 0.0, 0.0],
            [200.0, 0.0, 3.761582e-37, -15.0, -15.0, -15.0],
        ] {
            let st = sample(&[vehicle(1, style, state)]);
            for kind in PlannerKind::ALL {
                let c = PlannerConfig {
                    planner: kind,
                    ..Default::default()
                };
                p.reconfigure(&c).unwrap();
                p.plan_into(SimTime(0), &st, &mut out).expect("admitted");
                assert_published_finite(&out, &format!("{} {style:?} {state:?}", kind.name()));
            }
        }
    }
}

#[test]
fn a_plan_an_era_after_its_sample_is_finite() {
    // Found by the stable harness (seed 3): `plan_into` admits any `now` not before the
    // sample, and the states were coasted to `now` with zero jerk without a bound: at
    // i64::MAX ns after a sample at 0 (or 30 years, or an hour: the same), the host stood
    // at s = d = 6.4e20 m at 1.4e11 m/s and IUPF's and IBR's candidate costs were
    // infinite (and a prediction's probabilities decayed to 7e-4).
    let mut p = planner();
    let mut out = Box::new(Trajectory::ZERO);
    let mut st = planner_core::paper::lane_change();
    for v in &mut st.vehicles[..4] {
        v.state[2] = 100.0;
        v.state[4] = 15.0;
        v.state[5] = 15.0;
    }
    let b = PlannerConfig::default().validation;
    for (sim, now) in [
        (0, i64::MAX),
        (i64::MIN, i64::MAX),
        (100_000_000, 2_931_052_156_513_628_548),
    ] {
        st.header.sim_time_ns = sim;
        for kind in PlannerKind::ALL {
            let c = PlannerConfig {
                planner: kind,
                ..Default::default()
            };
            p.reconfigure(&c).unwrap();
            p.plan_into(SimTime(now), &st, &mut out).expect("admitted");
            let what = format!("{} at {now} ns for a sample at {sim} ns", kind.name());
            assert_published_finite(&out, &what);
            let x = out.states[0];
            assert!(
                x[0].abs() <= b.max_abs_s_m && x[1].abs() <= b.max_abs_d_m && x[2] <= b.max_speed,
                "{what}: the plan starts at {x:?}"
            );
        }
    }
}
