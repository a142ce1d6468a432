//! The planning call on the paper's states and on random and garbage input.

use planner_core::config::{
    BenefitSource, FusionMode, KernelShape, PlannerConfig, RiskOffset, RiskSign, RiskSpeed,
};
use planner_core::dynamics::InputBounds;
use planner_core::grid::Block;
use planner_core::scene::{InputError, VehicleEntry};
use planner_core::wire::{
    FieldGrids, LAYOUT_VERSION, StatusCode, Trajectory, VehicleStates, WireVehicle,
};
use planner_core::{GRID_S, PlanStatus, Planner, paper};
use proptest::prelude::*;
use std::sync::Mutex;

/// Plans with `config`, switching the planner to it first if it plans with another.
fn plan_with(
    p: &mut Planner<'_>,
    config: &PlannerConfig,
    now_ns: i64,
    states: &VehicleStates,
    out: &mut Trajectory,
) -> Result<PlanStatus, InputError> {
    if p.config() != config {
        p.reconfigure(config).expect("a valid configuration");
    }
    p.plan_into(planner_core::SimTime(now_ns), states, out)
}

fn workspace(config: &PlannerConfig) -> Planner<'static> {
    let slab: &'static mut [f32] = Box::leak(vec![0.0f32; Planner::F32_LEN].into_boxed_slice());
    Planner::new(slab, config).expect("workspace")
}

/// One shared workspace for the property tests (building one takes a few hundred ms).
static SHARED: Mutex<Option<Planner<'static>>> = Mutex::new(None);

fn with_shared<R>(f: impl FnOnce(&mut Planner<'static>) -> R) -> R {
    let mut g = SHARED.lock().unwrap_or_else(|e| e.into_inner());
    let ws = g.get_or_insert_with(|| workspace(&PlannerConfig::default()));
    ws.reset();
    f(ws)
}

fn assert_valid_output(t: &Trajectory, config: &PlannerConfig) {
    let bounds = InputBounds::from_config(&config.dynamics);
    let n = t.steps as usize;
    assert_eq!(n, config.horizon.steps);
    for u in &t.controls[..n] {
        assert!(bounds.contains(u), "input {u:?} outside the box");
    }
    for x in &t.states[..=n] {
        assert!(x.iter().all(|v| v.is_finite()), "non-finite state {x:?}");
    }
    assert!(StatusCode::from_code(t.status).is_some());
}

#[test]
fn paper_lane_change_prefers_the_left_lane_and_equilibrium_residuals_shrink() {
    // The plan as IUPF makes it (the safety layer's fail-safe brakes after the commit
    // time; tests/safety.rs checks that the layer keeps this plan).
    let mut config = PlannerConfig::default();
    config.safety.enabled = false;
    let mut ws = workspace(&config);
    let states = paper::lane_change();
    let mut out = Box::new(Trajectory::ZERO);
    let status = plan_with(&mut ws, &config, 0, &states, &mut out).unwrap();
    assert_valid_output(&out, &config);
    let d = &out.diagnostics;
    println!(
        "status {status:?} probabilities {:?} residuals {:?} rho {}",
        d.maneuver_probabilities,
        &d.mfg_residuals[..d.mfg_iterations as usize],
        d.rho
    );
    assert_eq!(d.target_lane, 2, "the paper's outcome: the left lane");
    assert!(d.maneuver_probabilities[2] > 0.5);
    // C16: the residuals shrink.
    let r = &d.mfg_residuals[..d.mfg_iterations as usize];
    assert!(r.len() >= 2);
    assert!(r[r.len() - 1] < 0.2 * r[0], "residuals {r:?}");
    // Fusion of the host view at the first knot meets eq. 18 at the default caps.
    assert!(
        d.fusion_residual < 1e-2,
        "eq. 18 residual {}",
        d.fusion_residual
    );
    // The trajectory heads for the left lane.
    assert!(out.states[80][1] > 2.5, "end d = {}", out.states[80][1]);
}

#[test]
fn paper_overtaking_keeps_the_lane() {
    let config = PlannerConfig::default();
    let mut ws = workspace(&config);
    let mut out = Box::new(Trajectory::ZERO);
    plan_with(&mut ws, &config, 0, &paper::overtaking(), &mut out).unwrap();
    assert_valid_output(&out, &config);
    assert_eq!(
        out.diagnostics.target_lane, 1,
        "probabilities {:?}",
        out.diagnostics.maneuver_probabilities
    );
}

/// Mean of a field along a lane centre over `ahead` m ahead of the host.
fn lane_mean(grid: &[f32], f: &FieldGrids, host_s: f32, d: f32, ahead: f32) -> f32 {
    let b = Block {
        data: grid,
        col0: 0,
        cols: GRID_S,
    };
    let mut sum = 0.0;
    let n = 40;
    for k in 1..=n {
        let s = host_s + ahead * k as f32 / n as f32;
        sum += b.sample((s - f.s0) / f.ds, (d - f.d0) / f.dd).v;
    }
    sum / n as f32
}

#[test]
fn host_view_ranks_the_left_lane_above_the_centre_and_mirrors() {
    let config = PlannerConfig::default();
    let mut ws = workspace(&config);
    let mut out = Box::new(Trajectory::ZERO);
    let mut grids = Box::new(FieldGrids::ZERO);
    for (states, better, worse) in [
        (paper::lane_change(), 3.75f32, 0.0f32),
        (paper::mirrored(&paper::lane_change()), -3.75, 0.0),
    ] {
        ws.reset();
        plan_with(&mut ws, &config, 0, &states, &mut out).unwrap();
        ws.export_fields(0, &mut grids).unwrap();
        let b_better = lane_mean(&grids.benefit, &grids, 200.0, better, 100.0);
        let b_worse = lane_mean(&grids.benefit, &grids, 200.0, worse, 100.0);
        let p_better = lane_mean(&grids.potential, &grids, 200.0, better, 100.0);
        let p_worse = lane_mean(&grids.potential, &grids, 200.0, worse, 100.0);
        println!(
            "lane d={better}: B {b_better} Phi {p_better}; lane d={worse}: B {b_worse} Phi {p_worse}"
        );
        assert!(
            b_better > b_worse,
            "benefit ranks d={better} above d={worse}"
        );
        assert!(
            p_better > p_worse,
            "potential ranks d={better} above d={worse}"
        );
        assert!(
            grids
                .benefit
                .iter()
                .chain(&grids.risk)
                .chain(&grids.potential)
                .all(|v| v.is_finite())
        );
    }
}

#[test]
fn same_input_gives_the_same_bits() {
    let config = PlannerConfig::default();
    let states = paper::lane_change();
    let mut a = Box::new(Trajectory::ZERO);
    let mut b = Box::new(Trajectory::ZERO);
    let mut wa = workspace(&config);
    let mut wb = workspace(&config);
    for k in 0..3 {
        let mut s = states;
        s.header.sim_time_ns = k * 100_000_000;
        s.header.sequence = k as u64;
        plan_with(&mut wa, &config, s.header.sim_time_ns, &s, &mut a).unwrap();
        plan_with(&mut wb, &config, s.header.sim_time_ns, &s, &mut b).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "cycle {k} differs");
    }
}

#[test]
fn every_literal_option_plans() {
    let base = PlannerConfig::default();
    let variants: Vec<(&str, PlannerConfig)> = vec![
        (
            "C5 literal risk sign",
            PlannerConfig {
                fields: planner_core::config::FieldConfig {
                    risk_sign: RiskSign::Literal,
                    ..base.fields
                },
                ..base
            },
        ),
        (
            "C6 isotropic",
            PlannerConfig {
                fields: planner_core::config::FieldConfig {
                    kernel: KernelShape::Isotropic,
                    ..base.fields
                },
                ..base
            },
        ),
        (
            "C7 literal benefit",
            PlannerConfig {
                fields: planner_core::config::FieldConfig {
                    benefit_source: BenefitSource::Literal,
                    ..base.fields
                },
                ..base
            },
        ),
        (
            "C8 absolute speed",
            PlannerConfig {
                fields: planner_core::config::FieldConfig {
                    risk_speed: RiskSpeed::Absolute,
                    ..base.fields
                },
                ..base
            },
        ),
        (
            "C10 conserved",
            PlannerConfig {
                fusion: planner_core::config::FusionConfig {
                    mode: FusionMode::Conserved,
                    ..base.fusion
                },
                ..base
            },
        ),
        (
            "C14 centre offsets",
            PlannerConfig {
                control: planner_core::config::ControlConfig {
                    risk_offset: RiskOffset::Centre,
                    ..base.control
                },
                ..base
            },
        ),
        ("C14 paper's pure cost", {
            let mut c = base;
            let w = &mut c.control.weights;
            (w.speed, w.lane, w.limits, w.road_edge, w.risk, w.social) =
                (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            w.contact = 0.0;
            w.gap = 0.0;
            (
                w.terminal_lane,
                w.terminal_lateral_speed,
                w.terminal_lateral_acc,
            ) = (0.0, 0.0, 0.0);
            c
        }),
    ];
    for (name, cfg) in variants {
        let mut ws = workspace(&cfg);
        let mut out = Box::new(Trajectory::ZERO);
        let status = plan_with(&mut ws, &cfg, 0, &paper::lane_change(), &mut out);
        assert!(status.is_ok(), "{name}: {status:?}");
        assert_valid_output(&out, &cfg);
        println!(
            "{name}: target lane {} status {:?}",
            out.diagnostics.target_lane, status
        );
    }
}

fn base_states() -> VehicleStates {
    paper::lane_change()
}

#[test]
fn each_bad_input_is_its_own_error() {
    let config = PlannerConfig::default();
    with_shared(|ws| {
        let mut out = Box::new(Trajectory::ZERO);
        let sentinel = format!("{out:?}");
        let mut check = |s: VehicleStates, now: i64, want: &dyn Fn(&InputError) -> bool| {
            let r = plan_with(ws, &config, now, &s, &mut out);
            match r {
                Err(e) => assert!(want(&e), "unexpected error {e:?} ({e})"),
                Ok(st) => panic!("accepted bad input: {st:?}"),
            }
            assert_eq!(format!("{out:?}"), sentinel, "out was modified on error");
        };
        let mut s = base_states();
        s.header.layout_version = 99;
        check(s, 0, &|e| {
            matches!(e, InputError::LayoutVersion { found: 99 })
        });
        let mut s = base_states();
        s.count = 65;
        check(s, 0, &|e| {
            matches!(e, InputError::TooManyVehicles { count: 65 })
        });
        let mut s = base_states();
        s.vehicles[2].state[3] = f32::NAN;
        check(s, 0, &|e| {
            matches!(
                e,
                InputError::NonFinite {
                    id: 2,
                    field: VehicleEntry::State(3)
                }
            )
        });
        let mut s = base_states();
        s.vehicles[1].state[0] = f32::INFINITY;
        check(s, 0, &|e| {
            matches!(
                e,
                InputError::NonFinite {
                    id: 1,
                    field: VehicleEntry::State(0)
                }
            )
        });
        let mut s = base_states();
        s.vehicles[3].state[1] = 60.0;
        check(s, 0, &|e| {
            matches!(
                e,
                InputError::OutOfRange {
                    id: 3,
                    field: VehicleEntry::State(1),
                    ..
                }
            )
        });
        let mut s = base_states();
        s.vehicles[2].id = 1;
        check(s, 0, &|e| matches!(e, InputError::DuplicateId { id: 1 }));
        let mut s = base_states();
        s.vehicles[1].state[2] = -2.0;
        check(s, 0, &|e| {
            matches!(
                e,
                InputError::OutOfRange {
                    id: 1,
                    field: VehicleEntry::State(2),
                    ..
                }
            )
        });
        let mut s = base_states();
        s.vehicles[1].style = 7;
        check(s, 0, &|e| {
            matches!(e, InputError::UnknownStyle { id: 1, code: 7 })
        });
        let mut s = base_states();
        s.vehicles[1].aggressiveness = 1.5;
        check(s, 0, &|e| {
            matches!(
                e,
                InputError::OutOfRange {
                    id: 1,
                    field: VehicleEntry::Aggressiveness,
                    ..
                }
            )
        });
        let mut s = base_states();
        s.host_id = 42;
        check(s, 0, &|e| {
            matches!(e, InputError::HostMissing { host_id: 42 })
        });
        let mut s = base_states();
        s.header.sim_time_ns = 100;
        check(s, 50, &|e| matches!(e, InputError::NowBeforeSample { .. }));
        // Small negative speeds from noise are clamped, not rejected.
        let mut s = base_states();
        s.header.epoch = 3;
        s.vehicles[1].state[2] = -0.3;
        assert!(plan_with(ws, &config, 0, &s, &mut out).is_ok());
        // A host off the road still gets a plan, back toward the road.
        let mut s = base_states();
        s.header.epoch = 5;
        s.vehicles[0].state[1] = 6.5;
        assert!(plan_with(ws, &config, 0, &s, &mut out).is_ok());
        assert!(
            out.states[40][1] < 6.0,
            "back toward the road: {}",
            out.states[40][1]
        );
        // A vehicle outside the window is counted, not rejected.
        let mut s = base_states();
        s.header.epoch = 4;
        s.vehicles[1].state[0] = 2000.0;
        plan_with(ws, &config, 0, &s, &mut out).unwrap();
        assert_eq!(out.diagnostics.vehicles_outside_window, 1);
        assert_eq!(out.diagnostics.vehicles_in_fields, 3);
    });
}

fn arb_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -50.0f32..50.0,
        1 => any::<u32>().prop_map(f32::from_bits),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
    ]
}

fn arb_vehicle() -> impl Strategy<Value = WireVehicle> {
    (
        0u32..8,
        0u32..4,
        prop::array::uniform6(arb_f32()),
        0.0f32..1.0,
        -0.1f32..1.1,
        0.0f32..40.0,
        prop_oneof![Just((0.0f32, 0.0f32)), (0.5f32..31.0, 0.3f32..3.7)],
    )
        .prop_map(
            |(id, style, noise, aggr, react, vdes, (length, width))| WireVehicle {
                id,
                style,
                aggressiveness: aggr,
                reaction_time: react,
                social_awareness: 0.5,
                desired_speed: vdes,
                state: [
                    200.0 + 4.0 * noise[0],
                    noise[1] * 0.15,
                    20.0 + noise[2] * 0.3,
                    noise[3] * 0.02,
                    noise[4] * 0.05,
                    noise[5] * 0.02,
                ],
                length,
                width,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, .. ProptestConfig::default() })]

    /// Random plausible and garbage input: never a panic; either an error or a finite
    /// trajectory within the input box.
    #[test]
    fn random_and_garbage_input_never_panics(vs in prop::collection::vec(arb_vehicle(), 1..10), host in 0u32..8, count_extra in 0u32..3, version_ok in prop::bool::weighted(0.9)) {
        let config = PlannerConfig::default();
        let mut s = VehicleStates::ZERO;
        s.header.layout_version = if version_ok { LAYOUT_VERSION } else { 2 };
        s.host_id = host;
        for v in vs {
            let _ = s.push(v);
        }
        s.count += count_extra; // entries past the real ones are zeros, or exceed the count
        with_shared(|ws| {
            let mut out = Box::new(Trajectory::ZERO);
            match plan_with(ws, &config, 0, &s, &mut out) {
                Ok(st) => {
                    assert_valid_output(&out, &config);
                    if let PlanStatus::Fallback(_) = st {
                        assert_eq!(out.status, StatusCode::Fallback as u32);
                    }
                }
                Err(e) => { let _ = e.reason(); }
            }
        });
    }
}

#[test]
fn a_workspace_built_like_another_plans_the_same_bits() {
    let config = PlannerConfig::default();
    let a = workspace(&config);
    let slab: &'static mut [f32] = Box::leak(vec![0.0f32; Planner::F32_LEN].into_boxed_slice());
    let mut b = Planner::new_like(slab, &a).unwrap();
    let mut a = a;
    let (mut ta, mut tb) = (Box::new(Trajectory::ZERO), Box::new(Trajectory::ZERO));
    plan_with(&mut a, &config, 0, &paper::lane_change(), &mut ta).unwrap();
    plan_with(&mut b, &config, 0, &paper::lane_change(), &mut tb).unwrap();
    assert_eq!(format!("{ta:?}"), format!("{tb:?}"));
}

/// The anytime equilibrium: a deadline that has already expired still gets the host's best
/// response of the first iteration (a valid plan, status `budget_stop`, no iteration
/// completed), one that expires later stops after whole best responses, and `NoDeadline`
/// plans bit for bit like `plan_into`.
#[test]
fn a_deadline_stops_the_equilibrium_with_the_host_plan_so_far() {
    let mut config = PlannerConfig::default();
    // The plan as the equilibrium leaves it (the layer is checked in tests/safety.rs).
    config.safety.enabled = false;
    let states = paper::lane_change();
    let now = planner_core::SimTime(0);
    let mut out = Box::new(Trajectory::ZERO);
    let mut ws = workspace(&config);
    let mut asked = 0u32;
    let status = ws
        .plan_into_within(
            now,
            &states,
            &mut out,
            &mut planner_core::status::NoProbe,
            &mut || {
                asked += 1;
                true
            },
        )
        .unwrap();
    assert_eq!(status, PlanStatus::BudgetStop);
    assert_eq!(out.status, StatusCode::BudgetStop as u32);
    assert_eq!(StatusCode::BudgetStop.name(), "budget_stop");
    assert!(StatusCode::BudgetStop.is_plan());
    assert_valid_output(&out, &config);
    // Asked once, before the second best response of the first iteration.
    assert_eq!(asked, 1);
    let d = &out.diagnostics;
    assert_eq!(d.mfg_iterations, 0);
    assert!(d.candidate_costs.iter().any(|c| c.valid == 1));

    // A budget of k questions: the iterations that completed before it ran out count.
    for k in [3u32, 7, 9] {
        let mut ws = workspace(&config);
        let mut left = k;
        let status = ws
            .plan_into_within(
                now,
                &states,
                &mut out,
                &mut planner_core::status::NoProbe,
                &mut || {
                    if left == 0 {
                        return true;
                    }
                    left -= 1;
                    false
                },
            )
            .unwrap();
        // 4 vehicles: 3 questions in the first iteration, 4 in each later one.
        let completed = if k < 3 { 0 } else { 1 + (k - 3) / 4 };
        assert_eq!(status, PlanStatus::BudgetStop, "budget {k}");
        assert_eq!(out.diagnostics.mfg_iterations, completed, "budget {k}");
        assert_valid_output(&out, &config);
    }

    // NoDeadline is plan_into, bit for bit.
    let mut a = Box::new(Trajectory::ZERO);
    let mut b = Box::new(Trajectory::ZERO);
    let mut wa = workspace(&config);
    let mut wb = workspace(&config);
    for k in 0..3i64 {
        let mut s = states;
        s.header.sim_time_ns = k * 100_000_000;
        s.header.sequence = k as u64;
        let t = planner_core::SimTime(s.header.sim_time_ns);
        let sa = wa.plan_into(t, &s, &mut a).unwrap();
        let sb = wb
            .plan_into_within(
                t,
                &s,
                &mut b,
                &mut planner_core::status::NoProbe,
                &mut planner_core::NoDeadline,
            )
            .unwrap();
        assert_eq!(sa, sb);
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "cycle {k} differs");
    }
}
