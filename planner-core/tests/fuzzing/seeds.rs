//! The seeds: the crashes of the issue "Hardening" written in the byte format of each
//! target. `fuzz/seeds/{gate,plan}/` holds them as files (the stable harness checks that
//! the files are these bytes and runs them first; `FUZZ_WRITE_SEEDS=1` rewrites them).
//!
//! Gate: a surrounding vehicle with d'' = -1e30 and one with speeds and accelerations of
//! 3.4e38 (both rejected, `out_of_range`), a simulation time of 2^62, a sequence jump of
//! 50,000, another epoch for one sample (from another publisher, and from the same one),
//! times near i64::MAX (simulation time, host clock and capture stamp); a stray sample of
//! the feeder's own epoch from another publisher; bodies beyond their ranges (C24).
//! Plan: the same values clamped into the admitted bounds (d'' = -15, speeds 100 m/s,
//! accelerations +-15 m/s^2), planned at 2^62, near i64::MAX and i64::MIN, 64 vehicles at
//! the bounds, vehicles stacked on the host, a host off the road at full lateral speed;
//! and what the fuzzers found (a lone host at a tiny speed; the files `found-*`).

use super::bytes::Writer;
use super::gate::op;
use super::plan::pick;
use planner_core::paper;
use planner_core::wire::{LAYOUT_VERSION, VehicleStates, WireVehicle};

// ---------------------------------------------------------------------------------------
// Gate.

/// `n` samples of feeder 0, 100 ms apart.
fn feed(w: &mut Writer, n: usize) {
    for _ in 0..n {
        w.u8(op::NEXT).u8(100);
    }
}

/// A `VehicleStates` sample through `validate`, every value written raw; `now` is
/// `now_after_ns` after the sample's time.
fn validate_op(w: &mut Writer, st: &VehicleStates, now_after_ns: u64) {
    w.u8(op::VALIDATE);
    w.u8(255).u32(st.header.layout_version); // layout raw
    w.u8(2).i64(st.header.sim_time_ns); // sim raw
    w.u8(2).u64(now_after_ns); // now = sim + this
    w.u8(255).u32(st.count); // count raw
    w.u32(0); // base (unused: ids raw)
    for v in st.active() {
        w.u8(255).u32(v.id); // id raw
        w.u8(255); // every field raw
        let x = [
            v.state[0],
            v.state[1],
            v.state[2],
            v.state[3],
            v.state[4],
            v.state[5],
            v.aggressiveness,
            v.reaction_time,
            v.social_awareness,
            v.desired_speed,
        ];
        for x in x {
            w.u8(15).f32(x);
        }
        w.u32(v.style);
        for x in [v.length, v.width] {
            w.u8(15).f32(x);
        }
    }
    w.u8(255).u32(st.host_id); // host raw
}

fn lane_change_at(sim_ns: i64) -> VehicleStates {
    let mut st = paper::lane_change();
    st.header.sim_time_ns = sim_ns;
    st
}

/// The gate's seeds, named.
pub fn gate_seeds() -> Vec<(&'static str, Vec<u8>)> {
    let mut out = Vec::new();
    let mut seed = |name: &'static str, f: &dyn Fn(&mut Writer)| {
        let mut w = Writer::default();
        w.u8(0); // default limits
        f(&mut w);
        out.push((name, w.data));
    };
    seed("vehicle_dd_minus_1e30", &|w| {
        feed(w, 3);
        let mut st = lane_change_at(300_000_000);
        st.vehicles[2].state[5] = -1e30;
        validate_op(w, &st, 0);
        // The same sample clamped is admitted.
        st.vehicles[2].state[5] = -15.0;
        validate_op(w, &st, 0);
        feed(w, 3);
    });
    seed("bodies_beyond_their_ranges", &|w| {
        // C24: a 31 m body, a NaN width, a 0.4 m width are rejected; 0 (not given), a
        // 30 m x 3.5 m body and a 1 m x 0.5 m one are admitted.
        feed(w, 3);
        let mut st = lane_change_at(300_000_000);
        for (length, width) in [(31.0, 1.8), (4.8, f32::NAN), (4.8, 0.4)] {
            st.vehicles[1].length = length;
            st.vehicles[1].width = width;
            validate_op(w, &st, 0);
        }
        for (length, width) in [(0.0, 0.0), (30.0, 3.5), (1.0, 0.5)] {
            st.vehicles[1].length = length;
            st.vehicles[1].width = width;
            validate_op(w, &st, 0);
        }
        feed(w, 3);
    });
    seed("speeds_accelerations_3_4e38", &|w| {
        feed(w, 3);
        let mut st = lane_change_at(300_000_000);
        for v in &mut st.vehicles[..4] {
            v.state[2] = 3.4e38;
            v.state[4] = 3.4e38;
            v.state[5] = -3.4e38;
        }
        validate_op(w, &st, 0);
        st.vehicles[0].state[2] = 100.0;
        validate_op(w, &st, 1);
    });
    seed("sim_time_2_62", &|w| {
        feed(w, 5);
        w.u8(op::SIM_TIME).u8(0).u8(0); // 2^62, once
        feed(w, 5);
        w.u8(op::SIM_TIME).u8(0).u8(1); // 2^62, the feeder stays there
        feed(w, 5);
        validate_op(w, &lane_change_at(1 << 62), 0);
    });
    seed("sequence_jump_50000", &|w| {
        feed(w, 5);
        w.u8(op::SEQUENCE_JUMP).u8(0).u8(0); // +50,000 once
        feed(w, 5);
        w.u8(op::SEQUENCE_JUMP).u8(0).u8(1); // +50,000, the feeder goes on from there
        feed(w, 20);
    });
    seed("another_epoch_for_one_sample", &|w| {
        feed(w, 5);
        // Another publisher, epoch + 1, one sample: not adopted, the feeder goes on.
        w.u8(op::STRAY).u8(0).u8(2).u64(0xdead_beef).u64(0);
        feed(w, 5);
        // The same publisher, epoch + 1, one sample: a new run at once; the old epoch
        // is old from then on.
        w.u8(op::STRAY).u8(0).u8(0).u64(0);
        feed(w, 5);
        // The feeder moves to another publisher and the old one falls silent: its run is
        // adopted once the old publisher was silent for 0.3 s and two samples came.
        w.u8(op::CLOCK).u8(4).u64(0); // clock unchanged
        w.u8(op::NEW_PUBLISHER).u8(0).u64(0);
        feed(w, 5);
    });
    seed("stray_of_the_same_epoch", &|w| {
        feed(w, 10);
        // Another publisher with the feeder's own epoch, 64 sequence numbers ahead (the
        // slack) at the same time: once admitted as the next sample of the run, which made
        // the live feeder's next 64 samples repeats; now epoch_unconfirmed
        // (docs/fuzzing.md, finding 3).
        w.u8(op::STRAY).u8(4).u32(1).u8(2).u64(0x5eed).u64(10 + 64);
        feed(w, 70);
    });
    seed("times_near_i64_max", &|w| {
        feed(w, 3);
        w.u8(op::SIM_TIME).u8(1).u8(1); // i64::MAX, the feeder stays there
        feed(w, 3);
        w.u8(op::SIM_TIME).u8(2).u8(0); // i64::MAX - 1
        w.u8(op::SIM_TIME).u8(3).u8(1); // i64::MAX - 0.1 s
        feed(w, 3);
        w.u8(op::CLOCK).u8(2).u64(0); // host clock u64::MAX - 1
        feed(w, 3);
        w.u8(op::CAPTURE).u8(3).u64(0).u32(0); // capture stamp u64::MAX, real time
        w.u8(op::RAW)
            .u8(0)
            .u32(0)
            .u64(u64::MAX)
            .i64(i64::MAX)
            .u64(u64::MAX)
            .u64(u64::MAX)
            .u32(u32::MAX)
            .u32(u32::MAX)
            .u64(u64::MAX)
            .u64(u64::MAX)
            .u8(1);
        validate_op(w, &lane_change_at(i64::MAX), 0);
        validate_op(w, &lane_change_at(i64::MAX - 1), u64::MAX);
    });
    let _ = LAYOUT_VERSION;
    out
}

// ---------------------------------------------------------------------------------------
// Plan.

/// A value written raw (clamped into its bound by the decoder).
fn raw(w: &mut Writer, x: f32) {
    w.u8(pick::RAW as u8).f32(x);
}

fn plan_vehicle(w: &mut Writer, v: &WireVehicle, host: bool) {
    if !host {
        w.u8(0); // s absolute
    }
    for x in v.state {
        raw(w, x);
    }
    w.u8(v.style as u8);
    for x in [
        v.aggressiveness,
        v.reaction_time,
        v.social_awareness,
        v.desired_speed,
    ] {
        raw(w, x);
    }
}

/// Time of the sample: an index of `plan::SIM_TIMES`, 9 raw.
enum Time {
    Raw(i64),
}

/// `now` after the sample: 0, 1 ns, or a fraction of 0.3 s.
#[derive(Clone, Copy)]
enum Tau {
    Zero,
    OneNs,
    Within(u16),
}

fn tau(w: &mut Writer, t: Tau) {
    match t {
        Tau::Zero => w.u8(0),
        Tau::OneNs => w.u8(7),
        Tau::Within(f) => w.u8(4).u16(f),
    };
}

/// A case: `extra` follow-up samples (`Follow`, 100 ms later, `now` at the sample), the
/// vehicles with ids 0.. (so the vehicles' ids must be their indices), host index `host`.
fn plan_case(
    prefill: u8,
    extra: u8,
    time: Time,
    t: Tau,
    vs: &[WireVehicle],
    host: usize,
) -> Vec<u8> {
    let mut w = Writer::default();
    w.u8(0).u8(0).u8(prefill).u8(extra);
    w.u32(1).u64(1000); // epoch, sequence
    let Time::Raw(ns) = time;
    w.u8(9).i64(ns);
    tau(&mut w, t);
    assert!((1..=64).contains(&vs.len()));
    w.u8(128 + vs.len() as u8 - 1).u8(host as u8);
    w.u32(0).u32(1); // ids = index
    plan_vehicle(&mut w, &vs[host], true);
    for (i, v) in vs.iter().enumerate() {
        if i != host {
            plan_vehicle(&mut w, v, false);
        }
    }
    for _ in 0..extra {
        w.u8(0).u8(0); // follow, 100 ms later
        tau(&mut w, t);
    }
    w.data
}

fn lane_change_vehicles() -> Vec<WireVehicle> {
    paper::lane_change().active().to_vec()
}

/// The plan target's seeds, named.
pub fn plan_seeds() -> Vec<(&'static str, Vec<u8>)> {
    let mut out = Vec::new();
    let paper_case = lane_change_vehicles();
    // d'' = -1e30 of a surrounding vehicle, clamped to -15 m/s^2.
    let mut v = paper_case.clone();
    v[2].state[5] = -1e30;
    out.push((
        "vehicle_dd_minus_1e30",
        plan_case(0, 2, Time::Raw(0), Tau::Zero, &v, 0),
    ));
    // Speeds and accelerations of 3.4e38 everywhere: 100 m/s, +-15 m/s^2.
    let mut v = paper_case.clone();
    for x in &mut v {
        x.state[2] = 3.4e38;
        x.state[4] = 3.4e38;
        x.state[5] = -3.4e38;
    }
    out.push((
        "speeds_accelerations_3_4e38",
        plan_case(1, 2, Time::Raw(0), Tau::Within(u16::MAX), &v, 0),
    ));
    out.push((
        "sim_time_2_62",
        plan_case(0, 2, Time::Raw(1 << 62), Tau::Zero, &paper_case, 0),
    ));
    out.push((
        "times_near_i64_max",
        plan_case(2, 2, Time::Raw(i64::MAX - 1), Tau::OneNs, &paper_case, 0),
    ));
    out.push((
        "time_i64_min",
        plan_case(0, 1, Time::Raw(i64::MIN), Tau::Within(1000), &paper_case, 0),
    ));
    // 64 vehicles at the bounds around a host at s = 1e6 and 100 m/s, accelerating at
    // 15 m/s^2 toward the left bound.
    let mut v = Vec::new();
    let corners = [-50.0, 50.0, -5.625, 5.625, 0.0, 3.75, -3.75, 7.125];
    for i in 0..64u32 {
        let c = corners[i as usize % corners.len()];
        v.push(WireVehicle {
            id: i,
            style: i % 3,
            aggressiveness: (i % 2) as f32,
            reaction_time: ((i / 2) % 2) as f32,
            social_awareness: ((i / 4) % 2) as f32,
            desired_speed: if i % 5 == 0 { 40.0 } else { 0.0 },
            state: [
                1.0e6 - 10.0 * i as f32,
                c,
                if i % 2 == 0 { 100.0 } else { -0.5 },
                if i % 3 == 0 { 15.0 } else { -15.0 },
                if i % 4 < 2 { 15.0 } else { -15.0 },
                if i % 4 == 1 { -15.0 } else { 15.0 },
            ],
            length: 0.0,
            width: 0.0,
        });
    }
    v[0].state = [1.0e6, 5.625, 100.0, 15.0, 15.0, 15.0];
    out.push((
        "sixty_four_at_the_bounds",
        plan_case(1, 1, Time::Raw(1 << 62), Tau::Zero, &v, 0),
    ));
    // Every vehicle on top of the host, standing and braking.
    let mut v = paper_case.clone();
    for x in &mut v {
        x.state = [200.0, 0.0, -0.5, 0.0, -15.0, 0.0];
    }
    out.push((
        "stacked_on_the_host",
        plan_case(0, 2, Time::Raw(0), Tau::Zero, &v, 1),
    ));
    // The host beyond the road edge at the lateral bound, at the lateral speed bound.
    let mut v = paper_case.clone();
    v[0].state = [-1.0e6, 50.0, 100.0, 15.0, -15.0, 15.0];
    for x in &mut v[1..] {
        x.state[0] -= 1.0e6 + 200.0;
    }
    out.push((
        "host_off_road_at_the_bounds",
        plan_case(1, 2, Time::Raw(-1), Tau::Zero, &v, 0),
    ));
    // Found by the fuzzers (tests/fuzz_regressions.rs): a vehicle alone in the window at
    // a speed of 1e-30 m/s moving sideways at 15 m/s had a NaN potential.
    let lone = [WireVehicle {
        state: [200.0, 0.0, 1e-30, -15.0, 0.0, 0.0],
        ..paper_case[0]
    }];
    out.push((
        "lone_host_at_a_tiny_speed",
        plan_case(1, 2, Time::Raw(0), Tau::Zero, &lone, 0),
    ));
    out
}
