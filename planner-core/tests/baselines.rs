//! The baseline planners (`idm-mobil`, `lattice`, `ibr`) through `plan_into`: the paper's
//! states, their own checks, determinism, no allocation, random input.

use planner_core::config::BaselineConfig;
use planner_core::config::PlannerConfig;
use planner_core::config::TrafficTable;
use planner_core::dynamics::{self, InputBounds, StateLimits};
use planner_core::scene::InputError;
use planner_core::traffic::{self, Driver, Lanes, TrafficAgent};
use planner_core::wire::{
    FallbackReason, LAYOUT_VERSION, PlannerKind, StatusCode, StyleCode, Trajectory, VehicleStates,
    WireVehicle,
};
use planner_core::{PlanStatus, Planner, paper};
use proptest::prelude::*;
use rand::SeedableRng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Mutex;

/// Plans with `config`, switching the planner to it first if it plans with another.
fn switch_and_plan(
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

const BASELINES: [PlannerKind; 3] = [
    PlannerKind::IdmMobil,
    PlannerKind::Lattice,
    PlannerKind::Ibr,
];

// ---- allocation counting, per thread (the test harness allocates on other threads) ----

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count_allocation() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: forwards to the system allocator unchanged; only counts calls (a const-initialised
// thread local of a `Cell<usize>` neither allocates nor registers a destructor).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_allocation();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

// ---- helpers ----

fn workspace(config: &PlannerConfig) -> Planner<'static> {
    let slab: &'static mut [f32] = Box::leak(vec![0.0f32; Planner::F32_LEN].into_boxed_slice());
    Planner::new(slab, config).expect("workspace")
}

/// The planner `kind` as it plans, without the safety layer (its own tests are in
/// `tests/safety.rs`): these tests are about what each planner makes.
fn config(kind: PlannerKind) -> PlannerConfig {
    let mut c = PlannerConfig {
        planner: kind,
        ..Default::default()
    };
    c.safety.enabled = false;
    c
}

/// One shared workspace for the property tests (building one takes a few hundred ms).
static SHARED: Mutex<Option<Planner<'static>>> = Mutex::new(None);

fn with_shared<R>(f: impl FnOnce(&mut Planner<'static>) -> R) -> R {
    let mut g = SHARED.lock().unwrap_or_else(|e| e.into_inner());
    let ws = g.get_or_insert_with(|| workspace(&PlannerConfig::default()));
    ws.reset();
    f(ws)
}

fn plan(
    kind: PlannerKind,
    states: &VehicleStates,
    ws: &mut Planner<'_>,
) -> (PlanStatus, Box<Trajectory>) {
    plan_with(&config(kind), states, ws)
}

fn plan_with(
    cfg: &PlannerConfig,
    states: &VehicleStates,
    ws: &mut Planner<'_>,
) -> (PlanStatus, Box<Trajectory>) {
    let mut out = Box::new(Trajectory::ZERO);
    ws.reset();
    let status =
        switch_and_plan(ws, cfg, states.header.sim_time_ns, states, &mut out).expect("valid input");
    (status, out)
}

/// What every baseline plan must be: the configured horizon, inputs within the box, states
/// finite and exactly the rollout of the inputs from the host's state, one-hot
/// probabilities of the target lane, a prediction per other vehicle.
fn assert_valid(kind: PlannerKind, states: &VehicleStates, t: &Trajectory) {
    assert_valid_with(&config(kind), states, t);
}

fn assert_valid_with(cfg: &PlannerConfig, states: &VehicleStates, t: &Trajectory) {
    let kind = cfg.planner;
    let bounds = InputBounds::from_config(&cfg.dynamics);
    let n = t.steps as usize;
    assert_eq!(n, cfg.horizon.steps);
    assert_eq!(t.dt, cfg.horizon.dt);
    assert_eq!(t.planner, kind as u32);
    assert!(StatusCode::from_code(t.status).is_some());
    let host = states
        .active()
        .iter()
        .find(|v| v.id == states.host_id)
        .unwrap();
    let mut x0 = host.state;
    x0[2] = x0[2].max(0.0);
    assert_eq!(t.states[0], x0, "state 0 is the host's");
    for k in 0..n {
        assert!(
            bounds.contains(&t.controls[k]),
            "{kind:?}: input {k} {:?} outside the box",
            t.controls[k]
        );
        assert!(
            t.states[k + 1].iter().all(|v| v.is_finite()),
            "{kind:?}: state {k} {:?}",
            t.states[k + 1]
        );
        assert_eq!(
            t.states[k + 1],
            if cfg.safety.enabled {
                dynamics::step_held(&t.states[k], &t.controls[k], t.dt)
            } else {
                dynamics::step(&t.states[k], &t.controls[k], t.dt)
            },
            "{kind:?}: state {} is not the rollout",
            k + 1
        );
    }
    let d = &t.diagnostics;
    assert!((d.target_lane as usize) < cfg.road.lanes as usize);
    let p = d.maneuver_probabilities;
    assert_eq!(p[d.target_lane as usize], 1.0, "{kind:?}: {p:?}");
    assert_eq!(p.iter().sum::<f32>(), 1.0);
    assert_eq!(t.prediction_count as usize, states.active().len() - 1);
    for pr in &t.predictions[..t.prediction_count as usize] {
        assert_eq!(pr.probabilities.iter().sum::<f32>(), 1.0);
        assert!(
            pr.positions
                .iter()
                .flatten()
                .flatten()
                .all(|v| v.is_finite())
        );
    }
}

fn summary(kind: PlannerKind, name: &str, status: PlanStatus, t: &Trajectory) -> String {
    let d = &t.diagnostics;
    let x = t.states[t.steps as usize];
    let costs: Vec<String> = d
        .candidate_costs
        .iter()
        .map(|c| {
            if c.valid == 1 {
                format!("{:.2}", c.total)
            } else {
                "-".into()
            }
        })
        .collect();
    format!(
        "{:<9} {name:<11} {status:?}: lane {}, end s {:.1} d {:.2} v {:.2} a {:.2} d' {:.2}, costs [{}], rounds {}",
        kind.name(),
        d.target_lane,
        x[0],
        x[1],
        x[2],
        x[4],
        x[3],
        costs.join(", "),
        d.mfg_iterations
    )
}

/// Overlap of two oriented rectangles, by their corners and edges (independent of the
/// planner's separating-axis test), in f64.
fn rectangles_overlap(a: [f64; 5], b: [f64; 5]) -> bool {
    // [s, d, heading, half length, half width]
    fn corners(r: [f64; 5]) -> [(f64, f64); 4] {
        let (c, s) = (r[2].cos(), r[2].sin());
        let mut out = [(0.0, 0.0); 4];
        for (i, (u, v)) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
            .iter()
            .enumerate()
        {
            let (x, y) = (u * r[3], v * r[4]);
            out[i] = (r[0] + c * x - s * y, r[1] + s * x + c * y);
        }
        out
    }
    fn inside(p: (f64, f64), r: [f64; 5]) -> bool {
        let (c, s) = (r[2].cos(), r[2].sin());
        let (dx, dy) = (p.0 - r[0], p.1 - r[1]);
        (c * dx + s * dy).abs() <= r[3] && (-s * dx + c * dy).abs() <= r[4]
    }
    fn cross(o: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    }
    fn segments_cross(p: (f64, f64), q: (f64, f64), r: (f64, f64), s: (f64, f64)) -> bool {
        let (d1, d2) = (cross(r, s, p), cross(r, s, q));
        let (d3, d4) = (cross(p, q, r), cross(p, q, s));
        d1 * d2 < 0.0 && d3 * d4 < 0.0
    }
    let (ca, cb) = (corners(a), corners(b));
    if ca.iter().any(|p| inside(*p, b)) || cb.iter().any(|p| inside(*p, a)) {
        return true;
    }
    (0..4).any(|i| (0..4).any(|j| segments_cross(ca[i], ca[(i + 1) % 4], cb[j], cb[(j + 1) % 4])))
}

fn heading(vs: f32, vd: f32) -> f64 {
    if ((vs * vs + vd * vd) as f64).sqrt() > 0.1 {
        (vd as f64).atan2(vs as f64)
    } else {
        0.0
    }
}

/// First step at which the host's box (grown by the lattice margins) touches the
/// constant-velocity box of another vehicle.
fn first_collision(states: &VehicleStates, t: &Trajectory) -> Option<(usize, u32)> {
    let cfg = PlannerConfig::default();
    let lc = BaselineConfig::default().lattice;
    let (hl, hw) = (
        0.5 * cfg.dynamics.car_length as f64,
        0.5 * cfg.dynamics.car_width as f64,
    );
    for k in 1..=t.steps as usize {
        let x = t.states[k];
        let host = [
            x[0] as f64,
            x[1] as f64,
            heading(x[2], x[3]),
            hl + lc.margin_lon_m as f64,
            hw + lc.margin_lat_m as f64,
        ];
        let time = k as f64 * t.dt as f64;
        for v in states.active().iter().filter(|v| v.id != states.host_id) {
            let y = v.state;
            let other = [
                y[0] as f64 + y[2] as f64 * time,
                y[1] as f64 + y[3] as f64 * time,
                heading(y[2], y[3]),
                hl,
                hw,
            ];
            if rectangles_overlap(host, other) {
                return Some((k, v.id));
            }
        }
    }
    None
}

fn vehicle(id: u32, style: StyleCode, s: f32, d: f32, v: f32) -> WireVehicle {
    WireVehicle {
        id,
        style: style.code(),
        aggressiveness: 0.5,
        reaction_time: 0.3,
        social_awareness: 0.5,
        desired_speed: 0.0,
        state: [s, d, v, 0.0, 0.0, 0.0],
        length: 0.0,
        width: 0.0,
    }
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

// ---- the paper's states ----

#[test]
fn every_baseline_plans_both_paper_states_within_the_box() {
    let mut ws = workspace(&PlannerConfig::default());
    for kind in BASELINES {
        for (name, st) in [
            ("lane_change", paper::lane_change()),
            ("overtaking", paper::overtaking()),
        ] {
            let (status, out) = plan(kind, &st, &mut ws);
            println!("{}", summary(kind, name, status, &out));
            assert_valid(kind, &st, &out);
            assert!(
                !matches!(status, PlanStatus::Fallback(_)),
                "{kind:?} {name}: no plan ({status:?})"
            );
        }
    }
}

#[test]
fn idm_mobil_changes_to_the_left_lane_behind_the_slow_leader_and_keeps_it_when_overtaking() {
    let mut ws = workspace(&PlannerConfig::default());
    let st = paper::lane_change();
    let (_, out) = plan(PlannerKind::IdmMobil, &st, &mut ws);
    assert_eq!(out.diagnostics.target_lane, 2, "MOBIL sees the slow leader");
    let end = out.states[out.steps as usize];
    assert!(
        (end[1] - 3.75).abs() < 0.2,
        "in the left lane at the end: d = {}",
        end[1]
    );
    let (_, out) = plan(PlannerKind::IdmMobil, &paper::overtaking(), &mut ws);
    assert_eq!(out.diagnostics.target_lane, 1);
    assert!(
        out.states[..=out.steps as usize]
            .iter()
            .all(|x| x[1].abs() < 0.05)
    );
}

#[test]
fn idm_mobil_reuses_the_traffic_models() {
    // The first input is the traffic module's, for the driver of the validated host.
    let mut ws = workspace(&PlannerConfig::default());
    let st = paper::overtaking();
    let (_, out) = plan(PlannerKind::IdmMobil, &st, &mut ws);
    let cfg = PlannerConfig::default();
    let table = TrafficTable::default();
    let lanes = Lanes::new(cfg.road);
    let agents: Vec<TrafficAgent> = st
        .active()
        .iter()
        .map(|v| {
            let style = StyleCode::from_code(v.style).unwrap();
            let b = planner_core::styles::Behaviour::of(
                &cfg.styles,
                style,
                v.aggressiveness,
                v.reaction_time,
                v.social_awareness,
                v.desired_speed,
                cfg.horizon.dt,
            );
            TrafficAgent {
                id: v.id,
                state: v.state,
                driver: Driver::of(&table, &b, v.aggressiveness, v.social_awareness),
                signal: None,
                body: planner_core::dynamics::Body {
                    length: 4.8,
                    width: 1.8,
                },
            }
        })
        .collect();
    let a = traffic::following_acceleration(&agents, 0, Some(1), &lanes);
    let js = traffic::longitudinal_jerk(
        &agents[0].state,
        a,
        table.accel_time_constant_s,
        cfg.dynamics.jerk_s_max,
    );
    assert!(
        (out.controls[0][0] - js).abs() < 1e-5,
        "{} vs {js}",
        out.controls[0][0]
    );
    assert_eq!(out.controls[0][1], 0.0);
}

#[test]
fn lattice_output_obeys_its_own_checks() {
    let mut ws = workspace(&PlannerConfig::default());
    let cfg = PlannerConfig::default();
    let limits = StateLimits::from_config(&cfg.dynamics, &cfg.road);
    let mut states = vec![
        paper::lane_change(),
        paper::overtaking(),
        paper::mirrored(&paper::lane_change()),
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for total in [8, 16, 32] {
        let mut st = paper::lane_change();
        paper::add_random_vehicles(&mut st, total, &cfg.road, &mut rng);
        states.push(st);
    }
    let mut clear = 0;
    for st in &states {
        let (status, out) = plan(PlannerKind::Lattice, st, &mut ws);
        assert_valid(PlannerKind::Lattice, st, &out);
        // The predictions are the constant-velocity ones the checks used.
        for (i, v) in st.active().iter().skip(1).enumerate() {
            let pr = &out.predictions[i];
            let lane = pr.likely_lane as usize;
            let p = pr.positions[lane][40];
            assert!(
                (p[0] - (v.state[0] + 4.0 * v.state[2])).abs() < 1e-3
                    && (p[1] - (v.state[1] + 4.0 * v.state[3])).abs() < 1e-4
            );
        }
        if status == PlanStatus::Converged {
            clear += 1;
            assert_eq!(
                first_collision(st, &out),
                None,
                "a clear lattice plan collides"
            );
            for x in &out.states[1..=out.steps as usize] {
                let tol = 2e-3;
                assert!(x[2] >= -tol && x[2] <= limits.v_max + tol, "speed {}", x[2]);
                assert!(
                    x[4] >= -limits.a_brake - tol && x[4] <= limits.a_acc + tol,
                    "acceleration {}",
                    x[4]
                );
                assert!(
                    x[5].abs() <= limits.a_lat + tol,
                    "lateral acceleration {}",
                    x[5]
                );
                assert!(x[1].abs() <= limits.d_edge + tol, "off the road: {}", x[1]);
                assert!(
                    x[3].abs() <= limits.tan_psi * x[2].max(0.0) + tol,
                    "heading: {x:?}"
                );
            }
            // The executed lane's reported cost is the cheapest of the lanes'.
            let d = &out.diagnostics;
            let exec = d.candidate_costs[d.target_lane as usize];
            assert_eq!(exec.valid, 1);
            for c in d.candidate_costs.iter().filter(|c| c.valid == 1) {
                assert!(exec.total <= c.total);
                assert!(
                    (c.total - c.terms.iter().sum::<f32>()).abs() < 1e-3 * (1.0 + c.total.abs())
                );
            }
        } else {
            assert_eq!(
                status,
                PlanStatus::Fallback(FallbackReason::NoFeasibleTrajectory)
            );
        }
    }
    assert!(clear >= 3, "the paper's states have clear plans");
}

#[test]
fn lattice_boxed_in_executes_the_least_bad_and_says_so() {
    // A stopped car 12 m ahead and cars alongside in both other lanes, close behind the
    // host's front: every combination collides.
    let host = vehicle(0, StyleCode::Cooperative, 200.0, 0.0, 25.0);
    let st = sample(&[
        host,
        vehicle(1, StyleCode::Conservative, 212.0, 0.0, 0.0),
        vehicle(2, StyleCode::Aggressive, 200.0, 3.75, 25.0),
        vehicle(3, StyleCode::Aggressive, 200.0, -3.75, 25.0),
    ]);
    let mut ws = workspace(&PlannerConfig::default());
    let (status, out) = plan(PlannerKind::Lattice, &st, &mut ws);
    println!(
        "{}",
        summary(PlannerKind::Lattice, "boxed_in", status, &out)
    );
    assert_eq!(
        status,
        PlanStatus::Fallback(FallbackReason::NoFeasibleTrajectory)
    );
    assert_eq!(out.status, StatusCode::Fallback as u32);
    assert_valid(PlannerKind::Lattice, &st, &out);
    assert!(first_collision(&st, &out).is_some());
    // The collision ahead is unavoidable: the least bad brakes in lane.
    assert_eq!(out.diagnostics.target_lane, 1);
    assert!(
        out.states[10][2] < 25.0 && out.states[out.steps as usize][2] < 15.0,
        "{:?}",
        out.states[out.steps as usize]
    );
    assert!(out.diagnostics.candidate_costs.iter().all(|c| c.valid == 0));
}

#[test]
fn ibr_iterates_best_responses_and_predicts_the_players() {
    let mut ws = workspace(&PlannerConfig::default());
    for st in [paper::lane_change(), paper::overtaking()] {
        let (status, out) = plan(PlannerKind::Ibr, &st, &mut ws);
        assert_valid(PlannerKind::Ibr, &st, &out);
        let d = &out.diagnostics;
        let rounds = d.mfg_iterations as usize;
        assert!(rounds >= 1 && rounds <= BaselineConfig::default().ibr.max_iterations as usize);
        assert!(
            d.mfg_residuals[..rounds]
                .iter()
                .all(|r| r.is_finite() && *r >= 0.0)
        );
        assert_eq!(
            status == PlanStatus::Converged,
            d.mfg_residuals[rounds - 1] < BaselineConfig::default().ibr.tolerance_m
        );
        assert!(d.control_iterations_total > 0);
        assert_eq!(d.vehicles_in_fields, 4, "every paper vehicle plays");
        // Costs per lane, the potential term absent; the executed lane is the cheapest.
        let exec = d.candidate_costs[d.target_lane as usize].total;
        for c in &d.candidate_costs {
            assert_eq!(c.valid, 1);
            assert_eq!(c.terms[0], 0.0, "no potential");
            assert!(exec <= c.total);
        }
        // Every surrounding vehicle's prediction starts where it is.
        for (i, v) in st.active().iter().skip(1).enumerate() {
            let pr = &out.predictions[i];
            assert_eq!(pr.id, v.id);
            let p0 = pr.positions[pr.likely_lane as usize][0];
            assert_eq!(p0, [v.state[0], v.state[1]]);
        }
    }
}

#[test]
fn same_inputs_give_the_same_bits() {
    fn bits(t: &Trajectory) -> Vec<u32> {
        let mut v: Vec<u32> = t
            .states
            .iter()
            .flatten()
            .chain(t.controls.iter().flatten())
            .map(|x| x.to_bits())
            .collect();
        let d = &t.diagnostics;
        v.extend([
            d.target_lane,
            d.mfg_iterations,
            d.control_iterations_total,
            t.status,
            t.prediction_count,
        ]);
        v.extend(
            d.candidate_costs
                .iter()
                .flat_map(|c| c.terms.iter().chain([&c.total]).map(|x| x.to_bits())),
        );
        v.extend(d.mfg_residuals.iter().map(|x| x.to_bits()));
        v.extend(
            t.predictions
                .iter()
                .flat_map(|p| p.positions.iter().flatten().flatten().map(|x| x.to_bits())),
        );
        v
    }
    let mut a = workspace(&PlannerConfig::default());
    let mut b = workspace(&PlannerConfig::default());
    for kind in BASELINES {
        for st in [paper::lane_change(), paper::overtaking()] {
            let (_, first) = plan(kind, &st, &mut a);
            // Something else in between, and a fresh workspace.
            let _ = plan(kind, &paper::mirrored(&st), &mut a);
            let _ = plan(PlannerKind::Iupf, &st, &mut a);
            let (_, again) = plan(kind, &st, &mut a);
            let (_, fresh) = plan(kind, &st, &mut b);
            assert_eq!(bits(&first), bits(&again), "{kind:?}");
            assert_eq!(bits(&first), bits(&fresh), "{kind:?}");
        }
    }
}

#[test]
fn planning_with_a_baseline_allocates_nothing() {
    let mut slab = vec![0.0f32; Planner::F32_LEN];
    let mut ws = Planner::new(&mut slab, &PlannerConfig::default()).unwrap();
    let mut out = Box::new(Trajectory::ZERO);
    let mut states = paper::lane_change();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    paper::add_random_vehicles(&mut states, 24, &PlannerConfig::default().road, &mut rng);
    let configs: Vec<PlannerConfig> = BASELINES.iter().map(|k| config(*k)).collect();
    let before = ALLOCATIONS.with(Cell::get);
    for (k, cfg) in configs.iter().enumerate() {
        states.header.sim_time_ns = k as i64 * 100_000_000;
        switch_and_plan(&mut ws, cfg, states.header.sim_time_ns, &states, &mut out).unwrap();
    }
    assert_eq!(ALLOCATIONS.with(Cell::get) - before, 0);
}

#[test]
fn dense_random_traffic_gives_valid_plans() {
    let mut ws = workspace(&PlannerConfig::default());
    let road = PlannerConfig::default().road;
    for seed in 0..4u64 {
        let mut st = paper::lane_change();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        paper::add_random_vehicles(&mut st, 16 + 16 * seed as usize, &road, &mut rng);
        for kind in BASELINES {
            let (_, out) = plan(kind, &st, &mut ws);
            assert_valid(kind, &st, &out);
        }
    }
}

#[test]
fn a_shorter_horizon_and_two_lanes_are_honoured() {
    let mut ws = workspace(&PlannerConfig::default());
    for kind in BASELINES {
        let mut cfg = config(kind);
        cfg.horizon.steps = 45;
        cfg.road.lanes = 2;
        cfg.validate().unwrap();
        let host = vehicle(0, StyleCode::Cooperative, 200.0, -1.875, 22.0);
        let st = sample(&[
            host,
            vehicle(1, StyleCode::Conservative, 260.0, -1.875, 15.0),
            vehicle(2, StyleCode::Aggressive, 150.0, 1.875, 28.0),
        ]);
        let (status, out) = plan_with(&cfg, &st, &mut ws);
        println!("{}", summary(kind, "two_lanes", status, &out));
        assert_valid_with(&cfg, &st, &out);
        assert!(
            out.diagnostics.candidate_costs[2].valid == 0,
            "no third lane"
        );
        assert!(out.states[46..].iter().all(|x| *x == out.states[45]));
    }
}

// ---- random plausible states ----

fn plausible_vehicle() -> impl Strategy<Value = (f32, f32, f32, f32, f32, u32, f32, f32, f32, f32)>
{
    (
        -120.0f32..220.0,                         // s offset from the host
        -5.6f32..5.6,                             // d
        0.0f32..40.0,                             // s'
        -1.0f32..1.0,                             // d'
        -3.0f32..2.0,                             // s''
        0u32..3,                                  // style
        0.0f32..=1.0,                             // aggressiveness
        0.0f32..=1.0,                             // reaction time
        0.0f32..=1.0,                             // social awareness
        prop_oneof![Just(0.0f32), 10.0f32..40.0], // desired speed
    )
}

fn to_vehicle(
    id: u32,
    host_s: f32,
    p: (f32, f32, f32, f32, f32, u32, f32, f32, f32, f32),
) -> WireVehicle {
    WireVehicle {
        id,
        style: p.5,
        aggressiveness: p.6,
        reaction_time: p.7,
        social_awareness: p.8,
        desired_speed: p.9,
        state: [host_s + p.0, p.1, p.2, p.3, p.4, 0.0],
        length: 0.0,
        width: 0.0,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn baselines_never_panic_on_plausible_states(
        host in plausible_vehicle(),
        host_ad in -0.5f32..0.5,
        others in proptest::collection::vec(plausible_vehicle(), 0..10),
        kind in 0usize..3,
    ) {
        let mut vs = vec![to_vehicle(0, 0.0, (0.0, host.1, host.2, host.3, host.4, host.5, host.6, host.7, host.8, host.9))];
        vs[0].state[0] = 300.0;
        vs[0].state[5] = host_ad;
        for (i, o) in others.into_iter().enumerate() {
            vs.push(to_vehicle(i as u32 + 1, 300.0, o));
        }
        let st = sample(&vs);
        let kind = BASELINES[kind];
        with_shared(|ws| {
            let (_, out) = plan(kind, &st, ws);
            assert_valid(kind, &st, &out);
        });
    }
}

// ---- measurements (not assertions): `--ignored --nocapture` ----

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Time per plan of every planner on the paper's states and on random traffic, and a
/// closed loop of 15 s on both paper states (the others on IDM in their lane).
#[test]
#[ignore]
fn measure() {
    println!(
        "workspace {} f32 ({:.2} MB), of which baselines {} f32 ({:.2} MB)",
        Planner::F32_LEN,
        Planner::BYTES as f64 / 1e6,
        planner_core::baselines::Baselines::F32_LEN,
        planner_core::baselines::Baselines::F32_LEN as f64 * 4e-6
    );
    let mut ws = workspace(&PlannerConfig::default());
    let road = PlannerConfig::default().road;
    let mut cases = vec![
        ("lane_change".to_string(), paper::lane_change()),
        ("overtaking".to_string(), paper::overtaking()),
    ];
    for total in [16, 32, 64] {
        let mut st = paper::lane_change();
        paper::add_random_vehicles(
            &mut st,
            total,
            &road,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(7),
        );
        cases.push((format!("random_{total}"), st));
    }
    for kind in [
        PlannerKind::Iupf,
        PlannerKind::IdmMobil,
        PlannerKind::Lattice,
        PlannerKind::Ibr,
    ] {
        for (name, st) in &cases {
            let cfg = config(kind);
            let mut out = Box::new(Trajectory::ZERO);
            let mut times = Vec::new();
            for _ in 0..30 {
                ws.reset();
                let t0 = std::time::Instant::now();
                switch_and_plan(&mut ws, &cfg, 0, st, &mut out).unwrap();
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            println!(
                "{:<9} {name:<12} cold plan ms: p50 {:.3} max {:.3}",
                kind.name(),
                percentile(&mut times, 0.5),
                percentile(&mut times, 1.0)
            );
        }
    }
    // Closed loop.
    let cfg = PlannerConfig::default();
    let lanes = Lanes::new(cfg.road);
    let table = TrafficTable::default();
    for kind in [
        PlannerKind::Iupf,
        PlannerKind::IdmMobil,
        PlannerKind::Lattice,
        PlannerKind::Ibr,
    ] {
        for (name, st0) in &cases[..2] {
            let pc = config(kind);
            let mut st = *st0;
            let drivers: Vec<Driver> = st
                .active()
                .iter()
                .map(|v| {
                    let style = StyleCode::from_code(v.style).unwrap();
                    let b = planner_core::styles::Behaviour::of(
                        &pc.styles,
                        style,
                        v.aggressiveness,
                        v.reaction_time,
                        v.social_awareness,
                        v.desired_speed,
                        pc.horizon.dt,
                    );
                    Driver::of(&table, &b, v.aggressiveness, v.social_awareness)
                })
                .collect();
            ws.reset();
            let mut out = Box::new(Trajectory::ZERO);
            let mut times = Vec::new();
            let mut min_gap = f32::INFINITY;
            let mut statuses = [0usize; 3];
            for k in 0..150 {
                st.header.sim_time_ns = k * 100_000_000;
                st.header.sequence = k as u64;
                let t0 = std::time::Instant::now();
                switch_and_plan(&mut ws, &pc, st.header.sim_time_ns, &st, &mut out).unwrap();
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                statuses[(out.status as usize).min(2)] += 1;
                let n = st.count as usize;
                let agents: Vec<TrafficAgent> = (0..n)
                    .map(|i| TrafficAgent {
                        id: st.vehicles[i].id,
                        state: st.vehicles[i].state,
                        driver: drivers[i],
                        signal: None,
                        body: planner_core::dynamics::Body {
                            length: 4.8,
                            width: 1.8,
                        },
                    })
                    .collect();
                let mut next = st;
                for i in 0..n {
                    let x = st.vehicles[i].state;
                    let u = if i == 0 {
                        out.controls[0]
                    } else {
                        let a = traffic::following_acceleration(&agents, i, None, &lanes);
                        [
                            traffic::longitudinal_jerk(
                                &x,
                                a,
                                table.accel_time_constant_s,
                                cfg.dynamics.jerk_s_max,
                            ),
                            traffic::lateral_jerk(
                                &x,
                                cfg.road.lane_center(lanes.lane_of(x[1])),
                                &table.lateral,
                                cfg.dynamics.jerk_d_max,
                            ),
                        ]
                    };
                    let mut y = dynamics::step(&x, &u, cfg.horizon.dt);
                    y[2] = y[2].max(0.0);
                    next.vehicles[i].state = y;
                }
                st = next;
                let h = st.vehicles[0].state;
                for v in &st.vehicles[1..n] {
                    let (ds, dd) = (
                        (v.state[0] - h[0]).abs() - cfg.dynamics.car_length,
                        (v.state[1] - h[1]).abs() - cfg.dynamics.car_width,
                    );
                    min_gap = min_gap.min(ds.max(dd));
                }
            }
            let h = st.vehicles[0].state;
            println!(
                "{:<9} {name:<12} closed loop 15 s: end s {:.1} d {:.2} v {:.2}, min footprint clearance {:.2} m, status (converged, cap, fallback) {:?}, plan ms p50 {:.3} p99 {:.3} max {:.3}",
                kind.name(),
                h[0],
                h[1],
                h[2],
                min_gap,
                statuses,
                percentile(&mut times, 0.5),
                percentile(&mut times, 0.99),
                percentile(&mut times, 1.0)
            );
        }
    }
}
