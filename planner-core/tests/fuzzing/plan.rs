//! The plan target: a byte string as a short stream of samples whose every value is
//! clamped into the admitted physical bounds of `ValidationConfig` (extreme but
//! admitted: positions at the bounds and on the road edges, speeds from the admitted
//! -0.5 to 100 m/s, accelerations at +-15 m/s^2, vehicles on top of each other, 1 to 64
//! vehicles, times near the ends of the i64 range, `now` mostly at the sample or up to
//! 10 s after it, rarely any time later), planned by every planner in turn (each from a
//! fresh state, then warm over a stream of up to five samples).
//!
//! Invariants of every plan (each a [`Violation`] if broken): `plan_into` returns `Ok`;
//! every published float is finite (states, controls, `dt`, every `f32` of the
//! diagnostics, the probabilities and positions of every published prediction); every
//! control lies in the input box; the states are the plant's rollout
//! (`dynamics::step_held`) of the controls from the host's state at `now`; the codes
//! decode (status, fallback reason, safety verdict) and agree with the returned status;
//! lane indices lie on the road; probabilities lie in [0, 1] and sum to 1 (the host's
//! manoeuvres, each prediction's candidates); the header, answers and
//! `valid_until_sim_ns >= header.sim_time_ns` are as stated.

use super::bytes::Bytes;
use super::{Kind, Violation, ensure};
use planner_core::config::{FusionMode, PlannerConfig, ValidationConfig};
use planner_core::dynamics::{self, InputBounds, S, State, VS};
use planner_core::safety::SafetyVerdict;
use planner_core::wire::{
    BODY_LENGTH_M, BODY_WIDTH_M, FallbackReason, LAYOUT_VERSION, PlannerKind, StatusCode,
    Trajectory, VehicleStates, WireVehicle,
};
use planner_core::{HORIZON, MAX_VEHICLES, PlanStatus, Planner, SimTime};
use std::time::Instant;

/// What was planned.
#[derive(Clone, Debug, Default)]
pub struct PlanStats {
    /// Inputs (cases) run.
    pub cases: u64,
    /// `plan_into` calls.
    pub plans: u64,
    /// Per planner (index = `PlannerKind as usize`).
    pub per_planner: [u64; 4],
    /// Per wire status code.
    pub status: [u64; 5],
    /// Per safety verdict code.
    pub verdict: [u64; 5],
    /// Per fallback reason code (0: not a fallback).
    pub fallback: [u64; 8],
    /// Vehicles in the planned samples, summed.
    pub vehicles: u64,
    /// Wall time in `plan_into`, s.
    pub plan_secs: f64,
    /// The slowest plan, s.
    pub slowest_secs: f64,
}

impl PlanStats {
    /// Adds `o`.
    pub fn add(&mut self, o: &PlanStats) {
        self.cases += o.cases;
        self.plans += o.plans;
        self.vehicles += o.vehicles;
        self.plan_secs += o.plan_secs;
        self.slowest_secs = self.slowest_secs.max(o.slowest_secs);
        for i in 0..4 {
            self.per_planner[i] += o.per_planner[i];
        }
        for i in 0..5 {
            self.status[i] += o.status[i];
        }
        for i in 0..5 {
            self.verdict[i] += o.verdict[i];
        }
        for i in 0..8 {
            self.fallback[i] += o.fallback[i];
        }
    }
}

/// Modes of a picked value (one byte, then the mode's parameters).
pub mod pick {
    /// The lower end.
    pub const LO: usize = 0;
    /// The upper end.
    pub const HI: usize = 1;
    /// A special value of the field (`u8` index; uniform if the field has none).
    pub const SPECIAL: usize = 2;
    /// Raw bits clamped into the range, NaN to the lower end (`u32`).
    pub const RAW: usize = 3;
    /// Uniform (`u16`); modes 4-7.
    pub const UNIFORM: usize = 4;
}

/// A value in `[lo, hi]`: an end, a special value, raw bits clamped into the range (the
/// issue's 3.4e38 and -1e30 land on the bounds), or uniform.
fn pick(b: &mut Bytes<'_>, lo: f32, hi: f32, specials: &[f32]) -> f32 {
    match b.below(8) {
        pick::LO => lo,
        pick::HI => hi,
        pick::SPECIAL if !specials.is_empty() => specials[b.below(specials.len())].clamp(lo, hi),
        pick::RAW => {
            let x = b.f32_bits();
            if x.is_nan() { lo } else { x.clamp(lo, hi) }
        }
        _ => b.uniform(lo, hi),
    }
}

/// Clamps a state into the admitted bounds.
pub fn clamp_admitted(x: &mut State, v: &ValidationConfig) {
    let b = [
        (-v.max_abs_s_m, v.max_abs_s_m),
        (-v.max_abs_d_m, v.max_abs_d_m),
        (v.min_speed, v.max_speed),
        (-v.max_lateral_speed, v.max_lateral_speed),
        (-v.max_acceleration, v.max_acceleration),
        (-v.max_acceleration, v.max_acceleration),
    ];
    for (x, (lo, hi)) in x.iter_mut().zip(b) {
        *x = if x.is_nan() {
            0.0f32.clamp(lo, hi)
        } else {
            x.clamp(lo, hi)
        };
    }
}

/// Simulation times of the header: the ends of the range, 2^62, raw.
const SIM_TIMES: [i64; 10] = [
    0,
    1 << 62,
    i64::MAX,
    i64::MAX - 1,
    i64::MAX - 3_000_000_000,
    i64::MIN,
    i64::MIN + 1,
    -1,
    1_000_000_000,
    0, // raw
];

fn sim_time(b: &mut Bytes<'_>) -> i64 {
    let i = b.below(SIM_TIMES.len());
    if i == SIM_TIMES.len() - 1 {
        b.i64()
    } else {
        SIM_TIMES[i]
    }
}

/// Planning time after the sample, ns: 0 (the host plans at the sample's time), within
/// the staleness limit, up to 10 s (the gate's time jump), 1 ns; rarely up to an hour or
/// any time at all (`plan_into` admits any `now` not before the sample).
fn tau_ns(b: &mut Bytes<'_>) -> i64 {
    match b.below(10) {
        0..=3 => 0,
        4 | 5 => (b.unit() as f64 * 0.3e9) as i64,
        6 => (b.unit() as f64 * 10e9) as i64,
        7 => 1,
        8 => (b.unit() as f64 * 3600e9) as i64,
        _ => b.i64() & i64::MAX,
    }
}

/// One vehicle with every value admitted; `host_s` places the others around the host.
fn vehicle(b: &mut Bytes<'_>, c: &PlannerConfig, id: u32, host_s: Option<f32>) -> WireVehicle {
    let v = &c.validation;
    let r = &c.road;
    let hw = r.half_width();
    let w = 0.5 * c.dynamics.car_width;
    let off = hw + w + v.off_road_margin;
    let mut d_specials = vec![
        0.0,
        hw,
        -hw,
        hw - w,
        w - hw,
        off,
        -off,
        off.next_up(),
        -off.next_up(),
    ];
    d_specials.extend((0..r.lanes as usize).map(|i| r.lane_center(i)));
    d_specials.extend([8.0, -8.0, hw + w, -hw - w]);
    let s = match host_s {
        None => pick(
            b,
            -v.max_abs_s_m,
            v.max_abs_s_m,
            &[0.0, 200.0, 1.0e6 - 1.0, -1.0e6 + 1.0],
        ),
        Some(hs) => match b.below(4) {
            0 => pick(b, -v.max_abs_s_m, v.max_abs_s_m, &[]),
            // On top of the host or just beside it.
            1 => hs + b.uniform(-c.dynamics.car_length, c.dynamics.car_length),
            // Within the grid window and a little beyond.
            _ => hs + b.uniform(-c.grid.behind_m - 10.0, c.grid.ahead_m + 10.0),
        }
        .clamp(-v.max_abs_s_m, v.max_abs_s_m),
    };
    let mut state = [
        s,
        pick(b, -v.max_abs_d_m, v.max_abs_d_m, &d_specials),
        pick(
            b,
            v.min_speed,
            v.max_speed,
            &[0.0, c.dynamics.v_max, c.safety.min_heading_speed, 22.0],
        ),
        pick(
            b,
            -v.max_lateral_speed,
            v.max_lateral_speed,
            &[0.0, 0.3, -0.3],
        ),
        pick(
            b,
            -v.max_acceleration,
            v.max_acceleration,
            &[0.0, -c.dynamics.a_brake, c.dynamics.a_acc],
        ),
        pick(
            b,
            -v.max_acceleration,
            v.max_acceleration,
            &[0.0, c.dynamics.a_lat, -c.dynamics.a_lat],
        ),
    ];
    clamp_admitted(&mut state, v);
    // The body from bits already drawn (not from the input's bytes, so that the cases of
    // `fuzz_regressions` decode as they did before bodies): not given, a truck, and the
    // corners of the admitted box (C24).
    let (length, width) = match (state[0].to_bits() ^ state[2].to_bits() ^ id) % 5 {
        0 | 1 => (0.0, 0.0),
        2 => (16.5, 2.55),
        3 => (BODY_LENGTH_M.1, BODY_WIDTH_M.1),
        _ => (BODY_LENGTH_M.0, BODY_WIDTH_M.0),
    };
    WireVehicle {
        id,
        style: b.below(3) as u32,
        aggressiveness: pick(b, 0.0, 1.0, &[0.5]),
        reaction_time: pick(b, 0.0, 1.0, &[0.5]),
        social_awareness: pick(b, 0.0, 1.0, &[0.5]),
        desired_speed: pick(b, 0.0, c.dynamics.v_max, &[22.0]),
        state,
        length,
        width,
    }
}

/// An admitted sample and its planning time.
fn sample(b: &mut Bytes<'_>, c: &PlannerConfig) -> (Box<VehicleStates>, SimTime) {
    let mut st = Box::new(VehicleStates::ZERO);
    st.header.layout_version = LAYOUT_VERSION;
    st.header.epoch = b.u32();
    st.header.sequence = b.u64();
    st.header.sim_time_ns = sim_time(b);
    let now = SimTime(st.header.sim_time_ns.saturating_add(tau_ns(b)));
    let k = b.u8();
    let count = match k >> 6 {
        0 => 1 + k as usize % 4,
        1 => 1 + k as usize % 16,
        2 => 1 + k as usize % MAX_VEHICLES,
        _ => MAX_VEHICLES,
    };
    let host = b.below(count);
    let base = b.u32();
    let stride = b.u32() | 1; // odd: the ids of 64 vehicles differ
    let hv = vehicle(
        b,
        c,
        base.wrapping_add((host as u32).wrapping_mul(stride)),
        None,
    );
    for i in 0..count {
        let id = base.wrapping_add((i as u32).wrapping_mul(stride));
        let v = if i == host {
            hv
        } else {
            vehicle(b, c, id, Some(hv.state[S]))
        };
        let _ = st.push(v);
    }
    st.host_id = hv.id;
    (st, now)
}

/// How the next sample of a case follows from the last.
#[derive(Debug)]
enum Next {
    /// The host where its plan put it, the others coasted, `advance` ns later.
    Follow { advance: i64, tau: i64 },
    /// Like `Follow`, then one vehicle's state drawn again.
    Perturb {
        advance: i64,
        tau: i64,
        vehicle: usize,
        fresh: WireVehicle,
    },
    /// Another sample, `advance` ns later.
    Fresh {
        advance: i64,
        states: Box<VehicleStates>,
        tau: i64,
    },
}

fn advance(b: &mut Bytes<'_>) -> i64 {
    match b.below(6) {
        0 | 1 => 100_000_000,
        2 => 0,
        3 => 1,
        4 => 10_000_000_000,
        _ => b.u32() as i64,
    }
}

/// One input of the plan target.
#[derive(Debug)]
pub struct Case {
    /// The configuration (road, caps) the planners plan with.
    pub config: PlannerConfig,
    first: (Box<VehicleStates>, SimTime),
    next: Vec<Next>,
    /// What the output buffer holds before each plan: 0 zeros (as the host's loans),
    /// 1 NaN everywhere, 2 the previous plan.
    prefill: u8,
}

impl Case {
    /// The first sample and its planning time.
    pub fn first_sample(&self) -> (&VehicleStates, SimTime) {
        (&self.first.0, self.first.1)
    }

    /// Samples after the first.
    pub fn next_len(&self) -> usize {
        self.next.len()
    }
}

/// Samples a case may hold at most.
pub const MAX_SAMPLES: usize = 5;

/// Decodes a case.
pub fn decode(data: &[u8]) -> Case {
    let mut b = Bytes::new(data);
    let mut config = PlannerConfig::default();
    let k = b.u8();
    if k >= 160 {
        config.road.lanes = 1 + k as u32 % 3;
        config.road.lane_width = [3.75, 3.0, 3.5, 5.0][(k as usize >> 2) % 4];
    }
    // Rarely: every solver at its cap, the conserved fusion, the safety layer off (each
    // planner's trajectory published as made).
    let k = b.u8();
    if k >= 240 {
        config = config.with_caps_forced();
    }
    if k % 8 == 3 {
        config.fusion.mode = FusionMode::Conserved;
    }
    if k % 16 == 5 {
        config.safety.enabled = false;
    }
    let prefill = b.u8() % 3;
    let extra = b.below(MAX_SAMPLES);
    let first = sample(&mut b, &config);
    let mut next = Vec::with_capacity(extra);
    for _ in 0..extra {
        let n = match b.below(4) {
            0 | 1 => Next::Follow {
                advance: advance(&mut b),
                tau: tau_ns(&mut b),
            },
            2 => {
                let advance = advance(&mut b);
                let tau = tau_ns(&mut b);
                let vehicle = b.below(MAX_VEHICLES);
                let fresh = vehicle_any(&mut b, &config);
                Next::Perturb {
                    advance,
                    tau,
                    vehicle,
                    fresh,
                }
            }
            _ => {
                let advance = advance(&mut b);
                let (states, _) = sample(&mut b, &config);
                Next::Fresh {
                    advance,
                    states,
                    tau: tau_ns(&mut b),
                }
            }
        };
        next.push(n);
    }
    Case {
        config,
        first,
        next,
        prefill,
    }
}

fn vehicle_any(b: &mut Bytes<'_>, c: &PlannerConfig) -> WireVehicle {
    vehicle(b, c, 0, None)
}

/// The host's state at `now` as the scene makes it (speed clamped at 0, coasted with
/// zero jerk from the sample's time, then within the physical bounds).
pub fn host_at(st: &VehicleStates, now: SimTime, v: &ValidationConfig) -> State {
    let host = st
        .active()
        .iter()
        .find(|v| v.id == st.host_id)
        .expect("host");
    let mut x = host.state;
    x[VS] = x[VS].max(0.0);
    let tau = now.secs_since(st.header.sim_time()) as f32;
    if tau > 0.0 {
        x = dynamics::coast(&x, tau);
        clamp_admitted(&mut x, v);
        x[VS] = x[VS].max(0.0);
    }
    x
}

/// The next sample of the stream after `prev` planned at `prev_now` as `out`.
fn follow(
    prev: &VehicleStates,
    prev_now: SimTime,
    out: &Trajectory,
    n: &Next,
    c: &PlannerConfig,
) -> (Box<VehicleStates>, SimTime) {
    let (adv, tau) = match n {
        Next::Follow { advance, tau } | Next::Perturb { advance, tau, .. } => (*advance, *tau),
        Next::Fresh {
            advance,
            states,
            tau,
        } => {
            let mut st = states.clone();
            st.header.epoch = prev.header.epoch;
            st.header.sequence = prev.header.sequence.wrapping_add(1);
            st.header.sim_time_ns = prev.header.sim_time_ns.saturating_add(*advance);
            let now = SimTime(st.header.sim_time_ns.saturating_add(*tau));
            return (st, now);
        }
    };
    let mut st = Box::new(*prev);
    st.header.sequence = st.header.sequence.wrapping_add(1);
    st.header.sim_time_ns = prev.header.sim_time_ns.saturating_add(adv);
    let dt_since_sample = SimTime(st.header.sim_time_ns).secs_since(prev.header.sim_time()) as f32;
    let since_plan = SimTime(st.header.sim_time_ns).secs_since(prev_now);
    let k = (since_plan / out.dt as f64)
        .round()
        .clamp(0.0, out.valid_steps() as f64) as usize;
    let host_id = st.host_id;
    let count = st.active().len();
    for v in &mut st.vehicles[..count] {
        if v.id == host_id {
            v.state = out.states[k];
        } else {
            v.state = dynamics::coast(&v.state, dt_since_sample);
        }
        clamp_admitted(&mut v.state, &c.validation);
    }
    if let Next::Perturb { vehicle, fresh, .. } = n {
        let i = vehicle % count;
        let keep_id = st.vehicles[i].id;
        let mut f = *fresh;
        f.id = keep_id;
        if keep_id == host_id {
            // Keep the host near where it was so the stream stays a stream.
            f.state[S] = st.vehicles[i].state[S];
        }
        st.vehicles[i] = f;
    }
    let now = SimTime(st.header.sim_time_ns.saturating_add(tau));
    (st, now)
}

/// Every `f32` of the diagnostics, named.
fn diagnostics_floats(t: &Trajectory) -> Vec<(String, f32)> {
    let d = &t.diagnostics;
    let mut v = vec![
        ("rho".to_string(), d.rho),
        ("rho_fit".into(), d.rho_fit),
        ("fusion_residual".into(), d.fusion_residual),
        ("fusion_energy".into(), d.fusion_energy),
        ("host_b".into(), d.host_b),
        ("host_r".into(), d.host_r),
        ("host_b_bar".into(), d.host_b_bar),
        ("host_r_bar".into(), d.host_r_bar),
        ("host_phi".into(), d.host_phi),
        ("host_grad_phi[0]".into(), d.host_grad_phi[0]),
        ("host_grad_phi[1]".into(), d.host_grad_phi[1]),
    ];
    for (i, x) in d.mfg_residuals.iter().enumerate() {
        v.push((format!("mfg_residuals[{i}]"), *x));
    }
    for (i, x) in d.maneuver_probabilities.iter().enumerate() {
        v.push((format!("maneuver_probabilities[{i}]"), *x));
    }
    for (i, c) in d.candidate_costs.iter().enumerate() {
        v.push((format!("candidate_costs[{i}].total"), c.total));
        for (j, x) in c.terms.iter().enumerate() {
            v.push((format!("candidate_costs[{i}].terms[{j}]"), *x));
        }
    }
    v
}

/// Checks one plan of `st` at `now` by the planner `kind` with `config`.
pub fn check_plan(
    kind: PlannerKind,
    config: &PlannerConfig,
    st: &VehicleStates,
    now: SimTime,
    result: Result<PlanStatus, planner_core::InputError>,
    t: &Trajectory,
) -> Result<(), Violation> {
    let ctx = || {
        format!(
            "{} at now {} ns, sample time {} ns, {} vehicles",
            kind.name(),
            now.0,
            st.header.sim_time_ns,
            st.count
        )
    };
    let status = result.map_err(|e| Violation {
        kind: Kind::PlanError,
        what: format!("{}: an admitted sample was refused: {e}", ctx()),
    })?;
    let n = config.horizon.steps;
    let lanes = config.road.lanes;
    // Finite.
    for (k, x) in t.states[..=n].iter().enumerate() {
        ensure(x.iter().all(|v| v.is_finite()), Kind::NonFinite, || {
            format!("{}: state {k} = {x:?}", ctx())
        })?;
    }
    for (k, u) in t.controls[..n].iter().enumerate() {
        ensure(u.iter().all(|v| v.is_finite()), Kind::NonFinite, || {
            format!("{}: control {k} = {u:?}", ctx())
        })?;
    }
    ensure(t.dt.is_finite(), Kind::NonFinite, || {
        format!("{}: dt {}", ctx(), t.dt)
    })?;
    for (name, x) in diagnostics_floats(t) {
        ensure(x.is_finite(), Kind::NonFinite, || {
            format!("{}: diagnostics.{name} = {x}", ctx())
        })?;
    }
    let others = st.count.saturating_sub(1);
    ensure(t.prediction_count <= others, Kind::OutOfBounds, || {
        format!(
            "{}: {} predictions of {others} others",
            ctx(),
            t.prediction_count
        )
    })?;
    let count = (t.prediction_count as usize).min(MAX_VEHICLES);
    for (i, p) in t.predictions[..count].iter().enumerate() {
        for (j, x) in p.probabilities.iter().enumerate() {
            ensure(x.is_finite(), Kind::NonFinite, || {
                format!("{}: predictions[{i}].probabilities[{j}] = {x}", ctx())
            })?;
            ensure((0.0..=1.0).contains(x), Kind::OutOfBounds, || {
                format!("{}: predictions[{i}].probabilities[{j}] = {x}", ctx())
            })?;
        }
        let sum: f32 = p.probabilities.iter().sum();
        ensure((sum - 1.0).abs() <= 1e-3, Kind::OutOfBounds, || {
            format!(
                "{}: predictions[{i}].probabilities {:?} sum to {sum}",
                ctx(),
                p.probabilities
            )
        })?;
        for (j, cand) in p.positions.iter().enumerate() {
            for (k, x) in cand.iter().enumerate() {
                ensure(x.iter().all(|v| v.is_finite()), Kind::NonFinite, || {
                    format!("{}: predictions[{i}].positions[{j}][{k}] = {x:?}", ctx())
                })?;
            }
        }
        ensure(
            p.id != st.host_id && st.active().iter().any(|v| v.id == p.id),
            Kind::OutOfBounds,
            || {
                format!(
                    "{}: predictions[{i}] of vehicle {} not among the others",
                    ctx(),
                    p.id
                )
            },
        )?;
        ensure(
            !t.predictions[..i].iter().any(|q| q.id == p.id),
            Kind::OutOfBounds,
            || format!("{}: vehicle {} predicted twice", ctx(), p.id),
        )?;
        ensure(p.likely_lane < lanes, Kind::OutOfBounds, || {
            format!(
                "{}: predictions[{i}].likely_lane = {}",
                ctx(),
                p.likely_lane
            )
        })?;
    }
    // The input box and the plant.
    let bounds = InputBounds::from_config(&config.dynamics);
    for (k, u) in t.controls[..n].iter().enumerate() {
        ensure(bounds.contains(u), Kind::OutOfBounds, || {
            format!(
                "{}: control {k} = {u:?} outside the input box {bounds:?}",
                ctx()
            )
        })?;
    }
    let x0 = host_at(st, now, &config.validation);
    ensure(t.states[0] == x0, Kind::OutOfBounds, || {
        format!(
            "{}: state 0 = {:?}, the host at now is {x0:?}",
            ctx(),
            t.states[0]
        )
    })?;
    // With the safety layer off a planner's trajectory is published as made: the rollout
    // of its own model, which may roll backwards (`dynamics::step`, no standstill).
    let unchecked = !config.safety.enabled;
    for k in 0..n {
        let y = dynamics::step_held(&t.states[k], &t.controls[k], t.dt);
        let model = dynamics::step(&t.states[k], &t.controls[k], t.dt);
        let ok = t.states[k + 1] == y || (unchecked && t.states[k + 1] == model);
        ensure(ok, Kind::OutOfBounds, || {
            format!(
                "{}: state {} = {:?} is not the plant's step {y:?} of control {k}",
                ctx(),
                k + 1,
                t.states[k + 1]
            )
        })?;
    }
    // Codes, header, answers.
    let code = StatusCode::from_code(t.status);
    ensure(code == Some(status.code()), Kind::OutOfBounds, || {
        format!("{}: status {} on the wire for {status:?}", ctx(), t.status)
    })?;
    let reason = FallbackReason::from_code(t.fallback_reason);
    let expected_reason = match status {
        PlanStatus::Fallback(r) => r,
        _ => FallbackReason::None,
    };
    ensure(reason == Some(expected_reason), Kind::OutOfBounds, || {
        format!(
            "{}: fallback reason {} for {status:?}",
            ctx(),
            t.fallback_reason
        )
    })?;
    let verdict = SafetyVerdict::from_code(t.diagnostics.safety.verdict);
    ensure(
        verdict.is_some() && (verdict == Some(SafetyVerdict::Unchecked)) != config.safety.enabled,
        Kind::OutOfBounds,
        || format!("{}: safety verdict {}", ctx(), t.diagnostics.safety.verdict),
    )?;
    if let PlanStatus::SafetyOverride(v) = status {
        ensure(verdict == Some(v), Kind::OutOfBounds, || {
            format!("{}: {status:?} with verdict {:?}", ctx(), verdict)
        })?;
    }
    let s = &t.diagnostics.safety;
    ensure(
        s.emergency_lane < lanes && s.committed_steps as usize <= n,
        Kind::OutOfBounds,
        || format!("{}: safety diagnostics {s:?}", ctx()),
    )?;
    ensure(t.diagnostics.target_lane < lanes, Kind::OutOfBounds, || {
        format!("{}: target lane {}", ctx(), t.diagnostics.target_lane)
    })?;
    let mp = &t.diagnostics.maneuver_probabilities;
    for (i, p) in mp.iter().enumerate() {
        ensure((0.0..=1.0).contains(p), Kind::OutOfBounds, || {
            format!("{}: maneuver_probabilities[{i}] = {p}", ctx())
        })?;
    }
    let sum: f32 = mp.iter().sum();
    ensure((sum - 1.0).abs() <= 1e-3, Kind::OutOfBounds, || {
        format!("{}: maneuver_probabilities {mp:?} sum to {sum}", ctx())
    })?;
    ensure(
        t.steps as usize == n && t.dt == config.horizon.dt && t.planner == kind as u32,
        Kind::OutOfBounds,
        || {
            format!(
                "{}: steps {}, dt {}, planner {}",
                ctx(),
                t.steps,
                t.dt,
                t.planner
            )
        },
    )?;
    ensure(
        t.header.layout_version == LAYOUT_VERSION
            && t.header.sim_time_ns == now.0
            && t.answers_epoch == st.header.epoch
            && t.answers_sequence == st.header.sequence
            && t.host_id == st.host_id,
        Kind::OutOfBounds,
        || {
            format!(
                "{}: header {:?} answering {}/{}",
                ctx(),
                t.header,
                t.answers_epoch,
                t.answers_sequence
            )
        },
    )?;
    ensure(
        t.valid_until_sim_ns >= t.header.sim_time_ns
            && t.valid_until_sim_ns == now.plus_secs(config.horizon.validity_s as f64).0,
        Kind::OutOfBounds,
        || {
            format!(
                "{}: valid until {} ns from {} ns",
                ctx(),
                t.valid_until_sim_ns,
                t.header.sim_time_ns
            )
        },
    )?;
    Ok(())
}

fn prefill(t: &mut Trajectory, mode: u8) {
    match mode {
        0 => *t = Trajectory::ZERO,
        1 => {
            let nan = f32::NAN;
            t.states = [[nan; 6]; HORIZON + 1];
            t.controls = [[nan; 2]; HORIZON];
            t.dt = nan;
            let d = &mut t.diagnostics;
            (d.rho, d.rho_fit, d.fusion_residual, d.fusion_energy) = (nan, nan, nan, nan);
            (d.host_b, d.host_r, d.host_b_bar, d.host_r_bar, d.host_phi) =
                (nan, nan, nan, nan, nan);
            d.host_grad_phi = [nan; 2];
            d.mfg_residuals = [nan; 16];
            d.maneuver_probabilities = [nan; 3];
            for c in &mut d.candidate_costs {
                c.total = nan;
                c.terms = [nan; 10];
            }
            for p in &mut t.predictions {
                p.probabilities = [nan; 3];
                p.positions = [[[nan; 2]; HORIZON + 1]; 3];
            }
            t.prediction_count = u32::MAX;
            t.steps = u32::MAX;
            t.status = u32::MAX;
            t.valid_until_sim_ns = i64::MIN;
        }
        _ => {}
    }
}

/// Runs one case through every planner of `kinds` on `planner` (reconfigured to each in
/// turn, which forgets every warm start).
pub fn run_case(
    case: &Case,
    kinds: &[PlannerKind],
    planner: &mut Planner<'_>,
    out: &mut Trajectory,
    stats: &mut PlanStats,
) -> Result<(), Violation> {
    stats.cases += 1;
    for &kind in kinds {
        let mut c = case.config;
        c.planner = kind;
        planner.reconfigure(&c).map_err(|e| Violation {
            kind: Kind::PlanError,
            what: format!("reconfigure: {e}"),
        })?;
        let mut st = case.first.0.clone();
        let mut now = case.first.1;
        for j in 0..=case.next.len() {
            if j > 0 {
                (st, now) = follow(&st, now, out, &case.next[j - 1], &c);
            }
            prefill(out, case.prefill);
            let t0 = Instant::now();
            let result = planner.plan_into(now, &st, out);
            let secs = t0.elapsed().as_secs_f64();
            stats.plans += 1;
            stats.per_planner[kind as usize] += 1;
            stats.vehicles += st.count as u64;
            stats.plan_secs += secs;
            stats.slowest_secs = stats.slowest_secs.max(secs);
            check_plan(kind, &c, &st, now, result, out)?;
            stats.status[(out.status as usize).min(4)] += 1;
            stats.verdict[(out.diagnostics.safety.verdict as usize).min(4)] += 1;
            stats.fallback[(out.fallback_reason as usize).min(7)] += 1;
        }
    }
    Ok(())
}

/// Runs one input.
pub fn run(
    data: &[u8],
    kinds: &[PlannerKind],
    planner: &mut Planner<'_>,
    out: &mut Trajectory,
    stats: &mut PlanStats,
) -> Result<(), Violation> {
    run_case(&decode(data), kinds, planner, out, stats)
}
