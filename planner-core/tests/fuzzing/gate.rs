//! The gate target: a byte string as a stream of headers and arrivals through one
//! [`Gate`], and `VehicleStates` samples through [`validate`].
//!
//! Invariants (each a [`Violation`] if broken):
//!
//! * the gate's decision equals that of [`Model`], a reference written from the module
//!   doc of `planner_core::admission` (layout; epoch adopted from the same publisher at
//!   once, from another only once the current one is gone and `confirm` consistent
//!   samples came; sequence above the last and within the rate; time not backwards and
//!   within the jump; staleness);
//! * a rejected sample does not change the current epoch, sequence or time (probed on a
//!   copy of the gate: the last admitted sequence number is still repeated, the next one
//!   is not);
//! * admitted sequence numbers strictly increase within an epoch, admitted times do not
//!   go back; a new run names the epoch it replaced, which is then old;
//! * `validate` admits a sample if and only if every rule of the content holds (layout,
//!   count, `now` not before the sample, every value finite and within its bound of
//!   `ValidationConfig`, a known style, unique ids, the host present), rejecting with the
//!   first broken rule's reason; an admitted sample's scene has the host first, counts
//!   every vehicle once and holds only finite states within the physical bounds (speed
//!   >= 0), also after the coast to a `now` long after the sample.

use super::bytes::Bytes;
use super::{Kind, Violation, ensure};
use planner_core::admission::{Admission, Arrival, Gate, GateConfig, NewRun, RejectReason};
use planner_core::config::PlannerConfig;
use planner_core::scene::validate;
use planner_core::wire::{
    BODY_LENGTH_M, BODY_WIDTH_M, FLAG_LOCKSTEP, LAYOUT_VERSION, SampleHeader, StyleCode,
    VehicleStates, WireVehicle,
};
use planner_core::{MAX_VEHICLES, MonoTime, SimTime};

/// Samples one input may feed through the gate at most.
pub const MAX_EVENTS: usize = 4096;

/// What went through.
#[derive(Clone, Debug, Default)]
pub struct GateStats {
    /// Headers through `Gate::admit`.
    pub gate_inputs: u64,
    /// Of those admitted as the next sample of the run.
    pub continues: u64,
    /// Of those admitted as a new run.
    pub new_runs: u64,
    /// Rejections per reason index.
    pub rejected: [u64; RejectReason::COUNT],
    /// Samples through `scene::validate`.
    pub validate_inputs: u64,
    /// Of those admitted.
    pub validate_ok: u64,
    /// Rejections of `validate` per reason index.
    pub validate_rejected: [u64; RejectReason::COUNT],
}

impl GateStats {
    /// Adds `o`.
    pub fn add(&mut self, o: &GateStats) {
        self.gate_inputs += o.gate_inputs;
        self.continues += o.continues;
        self.new_runs += o.new_runs;
        self.validate_inputs += o.validate_inputs;
        self.validate_ok += o.validate_ok;
        for i in 0..RejectReason::COUNT {
            self.rejected[i] += o.rejected[i];
            self.validate_rejected[i] += o.validate_rejected[i];
        }
    }
}

// ---------------------------------------------------------------------------------------
// The reference model of the gate.

#[derive(Clone, Copy, Debug, PartialEq)]
struct Stream {
    epoch: u32,
    origin: u64,
    sequence: u64,
    sim: SimTime,
    newest: SimTime,
    at: MonoTime,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Candidate {
    epoch: u32,
    origin: u64,
    count: u32,
    sequence: u64,
    sim: SimTime,
}

/// The gate's rules as its module doc states them, written out again.
#[derive(Clone, Debug)]
pub struct Model {
    config: GateConfig,
    current: Option<Stream>,
    candidate: Option<Candidate>,
    /// The last four replaced epochs (the gate remembers four).
    replaced: [Option<u32>; 4],
    next: usize,
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl Model {
    /// Nothing seen.
    pub fn new(config: GateConfig) -> Self {
        Self {
            config,
            current: None,
            candidate: None,
            replaced: [None; 4],
            next: 0,
        }
    }

    fn is_replaced(&self, epoch: u32) -> bool {
        self.replaced.contains(&Some(epoch))
    }

    fn start(&mut self, h: &SampleHeader, a: Arrival) -> Admission {
        let replaced = self.current.map(|c| c.epoch);
        if let Some(old) = replaced {
            self.replaced[self.next] = Some(old);
            self.next = (self.next + 1) % 4;
        }
        self.candidate = None;
        self.current = Some(Stream {
            epoch: h.epoch,
            origin: a.origin,
            sequence: h.sequence,
            sim: h.sim_time(),
            newest: h.sim_time(),
            at: a.at,
        });
        // The new run is adopted even if its first sample is then stale (realtime: its
        // capture stamp too old; in lockstep a first sample is never behind itself).
        let stale = h.flags & FLAG_LOCKSTEP == 0
            && h.capture_mono_ns > 0
            && secs(a.at.0.saturating_sub(h.capture_mono_ns)) > self.config.stale_after_s;
        Admission {
            new_run: Some(NewRun { replaced }),
            verdict: if stale {
                Err(RejectReason::Stale)
            } else {
                Ok(())
            },
        }
    }

    /// The decision on `h` arriving as `a`, and the model's new state.
    pub fn decide(&mut self, h: &SampleHeader, a: Arrival) -> Admission {
        let rej = |r: RejectReason| Admission {
            new_run: None,
            verdict: Err(r),
        };
        let c = self.config;
        // 1. Layout.
        if h.layout_version != LAYOUT_VERSION {
            return rej(RejectReason::LayoutVersion);
        }
        // 2. Epoch.
        let Some(cur) = self.current else {
            return self.start(h, a);
        };
        let elapsed = secs(a.at.0.saturating_sub(cur.at.0));
        if h.epoch != cur.epoch {
            if self.is_replaced(h.epoch) {
                return rej(RejectReason::OldEpoch);
            }
            if a.origin == cur.origin {
                return self.start(h, a);
            }
            let count = match self.candidate {
                Some(k)
                    if k.epoch == h.epoch
                        && k.origin == a.origin
                        && h.sequence > k.sequence
                        && h.sim_time() >= k.sim =>
                {
                    k.count.saturating_add(1)
                }
                _ => 1,
            };
            self.candidate = Some(Candidate {
                epoch: h.epoch,
                origin: a.origin,
                count,
                sequence: h.sequence,
                sim: h.sim_time(),
            });
            // A publisher known gone is replaced at once; one still there only after
            // silence and consistent samples.
            if a.publisher_gone || (elapsed > c.silence_s && count >= c.confirm.max(1)) {
                return self.start(h, a);
            }
            return rej(RejectReason::EpochUnconfirmed);
        }
        // The current epoch from another publisher: only once the current one is gone or
        // silent (then the run continues from it).
        if a.origin != cur.origin && !(a.publisher_gone || elapsed > c.silence_s) {
            return rej(RejectReason::EpochUnconfirmed);
        }
        // A sample of the current run ends a candidate's run of consecutive samples.
        self.candidate = None;
        // 3. Sequence.
        if h.sequence <= cur.sequence {
            return rej(RejectReason::RepeatedSequence);
        }
        let allowed = c.sequence_slack as f64 + elapsed * c.max_rate_hz;
        if (h.sequence - cur.sequence) as f64 > allowed {
            return rej(RejectReason::SequenceJump);
        }
        // 4. Time.
        let sim = h.sim_time();
        if sim < cur.sim {
            return rej(RejectReason::TimeBackwards);
        }
        let ahead = sim.0.saturating_sub(cur.sim.0) as f64 * 1e-9;
        if ahead > elapsed + c.max_sim_jump_s {
            return rej(RejectReason::TimeJump);
        }
        let stale = if h.flags & FLAG_LOCKSTEP != 0 {
            cur.newest.0.saturating_sub(sim.0) as f64 * 1e-9 > c.stale_after_s
        } else {
            h.capture_mono_ns > 0
                && secs(a.at.0.saturating_sub(h.capture_mono_ns)) > c.stale_after_s
        };
        if stale {
            return rej(RejectReason::Stale);
        }
        self.current = Some(Stream {
            origin: a.origin,
            sequence: h.sequence,
            sim,
            newest: cur.newest.max(sim),
            at: a.at,
            ..cur
        });
        Admission {
            new_run: None,
            verdict: Ok(()),
        }
    }
}

// ---------------------------------------------------------------------------------------
// The stream the bytes describe.

#[derive(Clone, Copy, Debug)]
struct Feeder {
    epoch: u32,
    origin: u64,
    sequence: u64,
    sim_ns: i64,
    lockstep: bool,
}

/// Op codes of the gate input (one byte each, then the op's parameters).
pub mod op {
    /// The next sample of a feeder (`u8` ms later); codes 0-4 and 17-31.
    pub const NEXT: u8 = 0;
    /// The next sample after a gap of `u8` dropped sequence numbers.
    pub const NEXT_AFTER_GAP: u8 = 5;
    /// A sequence jump (`u8` table index, `u64` if raw, `u8` persist).
    pub const SEQUENCE_JUMP: u8 = 6;
    /// An extreme simulation time (`u8` table index, `i64` if raw, `u8` persist).
    pub const SIM_TIME: u8 = 7;
    /// One sample of another epoch (`u8` epoch choice, `u32`, `u8` origin choice, `u64`,
    /// `u64` sequence).
    pub const STRAY: u8 = 8;
    /// The feeder restarts its run (`u8` flags, `u32` epoch if raw).
    pub const RESTART: u8 = 9;
    /// The feeder's publisher changes (`u8` flags: 1 known gone, 2 raw origin; `u64`).
    pub const NEW_PUBLISHER: u8 = 10;
    /// A sample of the history again (`u8` index, `u8` flags: 1 at the original time).
    pub const REPLAY: u8 = 11;
    /// The next sample with another layout version (`u32`).
    pub const LAYOUT: u8 = 12;
    /// The host clock jumps (`u8` table index, `u64`), then the next sample.
    pub const CLOCK: u8 = 13;
    /// The next sample with a capture stamp and flags (`u8` table, `u64`, `u32` flags).
    pub const CAPTURE: u8 = 14;
    /// A raw header and arrival (`u32 u32 u64 i64 u64 u64 u32`, `u64 u64 u8`).
    pub const RAW: u8 = 15;
    /// A `VehicleStates` sample through `scene::validate`.
    pub const VALIDATE: u8 = 16;
    /// One past the last op code.
    pub const COUNT: u8 = 17;
}

const SEQUENCE_JUMPS: [u64; 8] = [
    50_000,
    65,
    1 << 32,
    u64::MAX,
    u64::MAX / 2,
    1_000_000,
    1 << 63,
    0, // raw
];

const SIM_TIMES: [i64; 12] = [
    1 << 62,
    i64::MAX,
    i64::MAX - 1,
    i64::MAX - 100_000_000,
    i64::MIN,
    i64::MIN + 1,
    0,
    -1,
    1 << 40,
    -(1 << 62),
    i64::MAX / 2,
    0, // raw
];

const CLOCKS: [u64; 6] = [
    0,
    u64::MAX,
    u64::MAX - 1,
    1 << 63,
    0, /* back */
    0, /* raw */
];

/// The gate's limits from the first byte: the default, or values from small tables (a
/// confirm count of 0 and 1, no slack, an unbounded slack, slow and fast rates).
pub fn decode_config(b: &mut Bytes<'_>) -> GateConfig {
    let k = b.u8();
    if k < 128 {
        return GateConfig::default();
    }
    const SECS: [f64; 5] = [0.0, 0.05, 0.3, 10.0, 1e6];
    const RATES: [f64; 5] = [0.0, 1.0, 10.0, 1000.0, 1e9];
    const SLACKS: [u64; 5] = [0, 1, 64, 1 << 40, u64::MAX];
    GateConfig {
        stale_after_s: SECS[b.below(5)],
        silence_s: SECS[b.below(5)],
        confirm: b.below(5) as u32,
        max_rate_hz: RATES[b.below(5)],
        sequence_slack: SLACKS[b.below(5)],
        max_sim_jump_s: SECS[b.below(5)],
    }
}

struct Driver {
    feeders: [Feeder; 4],
    clock: u64,
    history: [(SampleHeader, Arrival); 8],
    next_history: usize,
}

impl Driver {
    fn new() -> Self {
        let f = |i: u64| Feeder {
            epoch: i as u32 + 1,
            origin: 100 + i,
            sequence: 0,
            sim_ns: 0,
            lockstep: true,
        };
        Self {
            feeders: [f(0), f(1), f(2), f(3)],
            clock: 1_000_000_000,
            history: [(
                SampleHeader::ZERO,
                Arrival {
                    at: MonoTime(0),
                    origin: 0,
                    publisher_gone: false,
                },
            ); 8],
            next_history: 0,
        }
    }

    /// The header of the feeder's current sample and its arrival now.
    fn sample(&self, f: usize) -> (SampleHeader, Arrival) {
        let fe = &self.feeders[f];
        let h = SampleHeader {
            layout_version: LAYOUT_VERSION,
            epoch: fe.epoch,
            sequence: fe.sequence,
            sim_time_ns: fe.sim_ns,
            capture_mono_ns: if fe.lockstep {
                0
            } else {
                self.clock.saturating_sub(2_000_000)
            },
            publish_mono_ns: self.clock,
            flags: if fe.lockstep { FLAG_LOCKSTEP } else { 0 },
            reserved: 0,
        };
        let a = Arrival {
            at: MonoTime(self.clock),
            origin: fe.origin,
            publisher_gone: false,
        };
        (h, a)
    }

    /// Advances the feeder by one sample `ms` milliseconds later.
    fn advance(&mut self, f: usize, ms: u64, gap: u64) {
        self.clock = self.clock.saturating_add(ms * 1_000_000);
        let fe = &mut self.feeders[f];
        fe.sequence = fe.sequence.wrapping_add(1).wrapping_add(gap);
        fe.sim_ns = fe.sim_ns.saturating_add(ms as i64 * 1_000_000);
    }

    fn remember(&mut self, e: (SampleHeader, Arrival)) {
        self.history[self.next_history] = e;
        self.next_history = (self.next_history + 1) % self.history.len();
    }
}

/// One event of the stream.
enum Event {
    Sample(SampleHeader, Arrival),
    Content(Box<VehicleStates>, SimTime),
}

fn decode_event(b: &mut Bytes<'_>, d: &mut Driver, config: &PlannerConfig) -> Event {
    // Bits 0-4: the op (codes 0-4 and 17-31 are the next sample of a feeder); bits 5-7:
    // the feeder (0-4 the main one, 5-7 the others).
    let code = b.u8();
    let f = ((code >> 5) as usize).saturating_sub(4);
    let op = match code & 0x1f {
        x @ op::NEXT_AFTER_GAP..op::COUNT => x,
        _ => op::NEXT,
    };
    let e = match op {
        op::NEXT => {
            let ms = b.u8() as u64;
            d.advance(f, ms, 0);
            d.sample(f)
        }
        op::NEXT_AFTER_GAP => {
            let ms = b.u8() as u64;
            let gap = b.u8() as u64;
            d.advance(f, ms, gap);
            d.sample(f)
        }
        op::SEQUENCE_JUMP => {
            let i = b.below(SEQUENCE_JUMPS.len());
            let jump = if i == SEQUENCE_JUMPS.len() - 1 {
                b.u64()
            } else {
                SEQUENCE_JUMPS[i]
            };
            let persist = b.u8() & 1 == 1;
            d.advance(f, 100, 0);
            let (mut h, a) = d.sample(f);
            h.sequence = h.sequence.wrapping_add(jump);
            if persist {
                d.feeders[f].sequence = h.sequence;
            }
            (h, a)
        }
        op::SIM_TIME => {
            let i = b.below(SIM_TIMES.len());
            let t = if i == SIM_TIMES.len() - 1 {
                b.i64()
            } else {
                SIM_TIMES[i]
            };
            let persist = b.u8() & 1 == 1;
            d.advance(f, 100, 0);
            let (mut h, a) = d.sample(f);
            h.sim_time_ns = t;
            if persist {
                d.feeders[f].sim_ns = t;
            }
            (h, a)
        }
        op::STRAY => {
            let fe = d.feeders[f];
            let epoch = match b.below(5) {
                0 => fe.epoch.wrapping_add(1),
                1 => fe.epoch.wrapping_sub(1),
                2 => u32::MAX,
                3 => 0,
                _ => b.u32(),
            };
            let origin = match b.below(3) {
                0 => fe.origin,
                1 => d.feeders[(f + 1) % 4].origin,
                _ => b.u64(),
            };
            let sequence = b.u64() % 1024;
            let (mut h, mut a) = d.sample(f);
            h.epoch = epoch;
            h.sequence = sequence;
            a.origin = origin;
            (h, a)
        }
        op::RESTART => {
            let flags = b.u8();
            let fe = &mut d.feeders[f];
            fe.epoch = if flags & 1 == 1 {
                b.u32()
            } else {
                fe.epoch.wrapping_add(1)
            };
            fe.sequence = 0;
            if flags & 2 == 2 {
                fe.sim_ns = 0;
            }
            d.advance(f, 100, 0);
            d.feeders[f].sequence = 0;
            d.sample(f)
        }
        op::NEW_PUBLISHER => {
            let flags = b.u8();
            let raw = b.u64();
            let fe = &mut d.feeders[f];
            fe.origin = if flags & 2 == 2 {
                raw
            } else {
                fe.origin.wrapping_add(1000)
            };
            d.advance(f, 100, 0);
            let (h, mut a) = d.sample(f);
            a.publisher_gone = flags & 1 == 1;
            (h, a)
        }
        op::REPLAY => {
            let i = b.below(8);
            let original_time = b.u8() & 1 == 1;
            let (h, mut a) = d.history[i];
            if !original_time {
                a.at = MonoTime(d.clock);
            }
            (h, a)
        }
        op::LAYOUT => {
            let v = b.u32();
            d.advance(f, 100, 0);
            let (mut h, a) = d.sample(f);
            h.layout_version = v;
            (h, a)
        }
        op::CLOCK => {
            let i = b.below(CLOCKS.len());
            let raw = b.u64();
            d.clock = match i {
                4 => d.clock.saturating_sub(raw % (1 << 40)),
                5 => raw,
                _ => CLOCKS[i],
            };
            d.advance(f, 0, 0);
            d.sample(f)
        }
        op::CAPTURE => {
            let i = b.below(6);
            let raw = b.u64();
            let flags = b.u32();
            d.advance(f, 100, 0);
            let (mut h, a) = d.sample(f);
            h.capture_mono_ns = match i {
                0 => 0,
                1 => d.clock,
                2 => d.clock.saturating_sub(1_000_000_000),
                3 => u64::MAX,
                4 => d.clock.saturating_add(1_000_000_000),
                _ => raw,
            };
            h.flags = flags;
            if flags & 0x100 != 0 {
                d.feeders[f].lockstep = flags & FLAG_LOCKSTEP != 0;
            }
            (h, a)
        }
        op::RAW => {
            let h = SampleHeader {
                layout_version: if b.u8() < 200 {
                    LAYOUT_VERSION
                } else {
                    b.u32()
                },
                epoch: b.u32(),
                sequence: b.u64(),
                sim_time_ns: b.i64(),
                capture_mono_ns: b.u64(),
                publish_mono_ns: b.u64(),
                flags: b.u32(),
                reserved: b.u32(),
            };
            let a = Arrival {
                at: MonoTime(b.u64()),
                origin: b.u64(),
                publisher_gone: b.u8() & 1 == 1,
            };
            (h, a)
        }
        _ => {
            let (st, now) = wild_states(b, config, d.feeders[f].sim_ns);
            return Event::Content(st, now);
        }
    };
    if op != op::REPLAY {
        d.remember(e);
    }
    Event::Sample(e.0, e.1)
}

// ---------------------------------------------------------------------------------------
// Arbitrary content for `validate`.

/// A value beyond every bound or at one (NaN, infinities, the 3.4e38 and -1e30,
/// the bound and the float just beyond it, zeros, subnormals, raw bits).
fn wild_f32(b: &mut Bytes<'_>, bound: f32) -> f32 {
    match b.below(16) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => f32::NEG_INFINITY,
        3 => 3.4e38,
        4 => -3.4e38,
        5 => -1e30,
        6 => 1e30,
        7 => bound,
        8 => -bound,
        9 => bound.next_up(),
        10 => (-bound).next_down(),
        11 => -0.0,
        12 => f32::MIN_POSITIVE,
        13 => f32::from_bits(1),
        14 => f32::from_bits(0x7fc0_0001 | (b.u32() & 0x803f_ffff)),
        _ => b.f32_bits(),
    }
}

/// A sample of mostly plausible vehicles, each with a rare value beyond its bound, bad
/// codes, duplicate or missing ids, a bad count or layout, `now` before the sample.
fn wild_states(
    b: &mut Bytes<'_>,
    config: &PlannerConfig,
    sim_ns: i64,
) -> (Box<VehicleStates>, SimTime) {
    let v = &config.validation;
    let mut st = Box::new(VehicleStates::ZERO);
    st.header.layout_version = if b.u8() < 250 {
        LAYOUT_VERSION
    } else {
        b.u32()
    };
    st.header.epoch = 1;
    st.header.sim_time_ns = match b.below(4) {
        0 => sim_ns,
        1 => SIM_TIMES[b.below(SIM_TIMES.len() - 1)],
        _ => b.i64(),
    };
    let now = match b.below(16) {
        0 => st.header.sim_time_ns.saturating_sub(1 + b.u8() as i64),
        1 => i64::MAX,
        2 => st
            .header
            .sim_time_ns
            .saturating_add(b.u64() as i64 & i64::MAX),
        _ => st.header.sim_time_ns.saturating_add(b.u32() as i64),
    };
    let k = b.u8();
    st.count = match k {
        0..240 => 1 + k as u32 % MAX_VEHICLES as u32,
        240..245 => 0,
        245..250 => MAX_VEHICLES as u32 + 1 + k as u32 % 8,
        _ => b.u32(),
    };
    let base = b.u32();
    let n = (st.count as usize).min(MAX_VEHICLES);
    let mut ids = [0u32; MAX_VEHICLES];
    for i in 0..n {
        let mode = b.u8();
        ids[i] = match mode {
            0..252 => base.wrapping_add(i as u32),
            252..254 if i > 0 => ids[b.below(i)],
            _ => b.u32(),
        };
        let w = b.u8();
        let wild_field = if w < 251 {
            None
        } else if w == 255 {
            Some(usize::MAX)
        } else {
            Some(b.below(13))
        };
        let is_wild = |k: usize| wild_field == Some(k) || wild_field == Some(usize::MAX);
        let bounds = [
            (-v.max_abs_s_m, v.max_abs_s_m),
            (-v.max_abs_d_m, v.max_abs_d_m),
            (v.min_speed, v.max_speed),
            (-v.max_lateral_speed, v.max_lateral_speed),
            (-v.max_acceleration, v.max_acceleration),
            (-v.max_acceleration, v.max_acceleration),
            (0.0, 1.0),
            (0.0, 1.0),
            (0.0, 1.0),
            (0.0, config.dynamics.v_max),
        ];
        let mut x = [0.0f32; 10];
        for (j, &(lo, hi)) in bounds.iter().enumerate() {
            x[j] = if is_wild(j) {
                wild_f32(b, hi)
            } else if b.u8() < 16 {
                if b.u8() & 1 == 0 { lo } else { hi }
            } else {
                b.uniform(lo, hi)
            };
        }
        let style = if is_wild(10) {
            b.u32()
        } else {
            b.below(3) as u32
        };
        // The body (fields 11 and 12): 0 (not given) a quarter of the time, else within
        // its range or at its ends (C24).
        let mut body = [0.0f32; 2];
        for (j, (lo, hi)) in [BODY_LENGTH_M, BODY_WIDTH_M].into_iter().enumerate() {
            body[j] = if is_wild(11 + j) {
                wild_f32(b, hi)
            } else {
                match b.u8() {
                    0..64 => 0.0,
                    64..80 => {
                        if b.u8() & 1 == 0 {
                            lo
                        } else {
                            hi
                        }
                    }
                    _ => b.uniform(lo, hi),
                }
            };
        }
        st.vehicles[i] = WireVehicle {
            id: ids[i],
            style,
            aggressiveness: x[6],
            reaction_time: x[7],
            social_awareness: x[8],
            desired_speed: x[9],
            state: [x[0], x[1], x[2], x[3], x[4], x[5]],
            length: body[0],
            width: body[1],
        };
    }
    st.host_id = match b.u8() {
        0..250 if n > 0 => ids[b.below(n)],
        _ => b.u32(),
    };
    (st, SimTime(now))
}

/// The content rules of `validate`, in its order, written out again from the doc of
/// `ValidationConfig` and `InputError`.
pub fn content_rules(
    now: SimTime,
    st: &VehicleStates,
    config: &PlannerConfig,
) -> Result<(), RejectReason> {
    let v = &config.validation;
    if st.header.layout_version != LAYOUT_VERSION {
        return Err(RejectReason::LayoutVersion);
    }
    if st.count as usize > MAX_VEHICLES {
        return Err(RejectReason::TooManyVehicles);
    }
    if now.0 < st.header.sim_time_ns {
        return Err(RejectReason::NowBeforeSample);
    }
    let vs = &st.vehicles[..st.count as usize];
    for (i, w) in vs.iter().enumerate() {
        if w.state.iter().any(|x| !x.is_finite()) {
            return Err(RejectReason::NonFinite);
        }
        let [s, d, vs_, vd, acc_s, acc_d] = w.state;
        let inside = s.abs() <= v.max_abs_s_m
            && d.abs() <= v.max_abs_d_m
            && vs_ >= v.min_speed
            && vs_ <= v.max_speed
            && vd.abs() <= v.max_lateral_speed
            && acc_s.abs() <= v.max_acceleration
            && acc_d.abs() <= v.max_acceleration;
        if !inside {
            return Err(RejectReason::OutOfRange);
        }
        for (x, hi) in [
            (w.aggressiveness, 1.0),
            (w.reaction_time, 1.0),
            (w.social_awareness, 1.0),
            (w.desired_speed, config.dynamics.v_max),
        ] {
            if !x.is_finite() {
                return Err(RejectReason::NonFinite);
            }
            if !(0.0..=hi).contains(&x) {
                return Err(RejectReason::OutOfRange);
            }
        }
        for (x, (lo, hi)) in [(w.length, BODY_LENGTH_M), (w.width, BODY_WIDTH_M)] {
            if !x.is_finite() {
                return Err(RejectReason::NonFinite);
            }
            if x != 0.0 && !(lo..=hi).contains(&x) {
                return Err(RejectReason::OutOfRange);
            }
        }
        if StyleCode::from_code(w.style).is_none() {
            return Err(RejectReason::UnknownStyle);
        }
        if vs[..i].iter().any(|u| u.id == w.id) {
            return Err(RejectReason::DuplicateId);
        }
    }
    if !vs.iter().any(|w| w.id == st.host_id) {
        return Err(RejectReason::HostMissing);
    }
    Ok(())
}

/// One sample through `validate`, checked against [`content_rules`].
pub fn check_content(
    now: SimTime,
    st: &VehicleStates,
    config: &PlannerConfig,
    stats: &mut GateStats,
) -> Result<(), Violation> {
    stats.validate_inputs += 1;
    let expected = content_rules(now, st, config);
    let got = validate(now, st, config);
    let got_reason = got.as_ref().map(|_| ()).map_err(|e| e.reject_reason());
    ensure(got_reason == expected, Kind::Invariant, || {
        format!(
            "validate: {:?}, the content rules: {expected:?} (now {}, header {:?}, host {}, count {})",
            got.as_ref().map(|_| ()),
            now.0,
            st.header,
            st.host_id,
            st.count
        )
    })?;
    match got {
        Ok(scene) => {
            stats.validate_ok += 1;
            let n = st.count as usize;
            ensure(
                scene.agents.first().map(|a| a.id) == Some(st.host_id),
                Kind::Invariant,
                || "validate: the host is not agents[0]".into(),
            )?;
            let counted =
                scene.agents.len() + scene.outside_window as usize + scene.off_road as usize;
            ensure(counted == n, Kind::Invariant, || {
                format!(
                    "validate: {} agents + {} outside + {} off road != {n} vehicles",
                    scene.agents.len(),
                    scene.outside_window,
                    scene.off_road
                )
            })?;
            let v = &config.validation;
            for a in &scene.agents {
                let x = a.state;
                ensure(x.iter().all(|x| x.is_finite()), Kind::NonFinite, || {
                    format!("validate: agent {} has the state {x:?}", a.id)
                })?;
                let inside = x[0].abs() <= v.max_abs_s_m
                    && x[1].abs() <= v.max_abs_d_m
                    && (0.0..=v.max_speed).contains(&x[2])
                    && x[3].abs() <= v.max_lateral_speed
                    && x[4].abs() <= v.max_acceleration
                    && x[5].abs() <= v.max_acceleration;
                ensure(inside, Kind::OutOfBounds, || {
                    format!(
                        "validate: agent {} at now has the state {x:?}, beyond a bound",
                        a.id
                    )
                })?;
                ensure(
                    a.aggressiveness.is_finite() && a.social_awareness.is_finite(),
                    Kind::NonFinite,
                    || format!("validate: agent {} has non-finite style parameters", a.id),
                )?;
            }
        }
        Err(e) => stats.validate_rejected[e.reject_reason().index()] += 1,
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The checks of one header.

/// The last admitted sample as seen from outside the gate.
#[derive(Clone, Copy, Debug)]
struct Last {
    epoch: u32,
    sequence: u64,
    sim: SimTime,
}

fn probe(gate: &Gate, h: SampleHeader, a: Arrival) -> Result<(), RejectReason> {
    let mut g = gate.clone();
    g.admit(&h, a).verdict
}

fn check_sample(
    gate: &mut Gate,
    model: &mut Model,
    last: &mut Option<Last>,
    h: &SampleHeader,
    a: Arrival,
    stats: &mut GateStats,
) -> Result<(), Violation> {
    stats.gate_inputs += 1;
    let before_epoch = gate.current_epoch();
    let expected = model.decide(h, a);
    let got = gate.admit(h, a);
    ensure(got == expected, Kind::Invariant, || {
        format!("gate: {got:?}, the module doc's rules: {expected:?} for {h:?} arriving as {a:?}")
    })?;
    match (got.new_run, got.verdict) {
        (None, Ok(())) => {
            stats.continues += 1;
            let l = last.ok_or_else(|| Violation {
                kind: Kind::Invariant,
                what: "gate: a first sample continues a run".into(),
            })?;
            ensure(
                h.epoch == l.epoch && h.sequence > l.sequence && h.sim_time() >= l.sim,
                Kind::Invariant,
                || format!("gate: {h:?} continues the run of {l:?}"),
            )?;
        }
        (Some(NewRun { replaced }), verdict) => {
            stats.new_runs += 1;
            if let Err(r) = verdict {
                // Adopted, its first sample stale: the run starts at it all the same.
                ensure(r == RejectReason::Stale, Kind::Invariant, || {
                    format!("gate: a new run opened by a sample rejected for {r:?}")
                })?;
                stats.rejected[r.index()] += 1;
            }
            ensure(replaced == last.map(|l| l.epoch), Kind::Invariant, || {
                format!("gate: a new run replaced {replaced:?}, the last run was {last:?}")
            })?;
            if let Some(old) = replaced {
                ensure(
                    old != h.epoch && gate.is_replaced(old),
                    Kind::Invariant,
                    || format!("gate: epoch {old} replaced by {} is not old", h.epoch),
                )?;
            }
        }
        (None, Err(r)) => {
            stats.rejected[r.index()] += 1;
            ensure(
                gate.current_epoch() == before_epoch,
                Kind::Invariant,
                || {
                    format!(
                        "gate: rejected ({r:?}) {h:?} changed the epoch {before_epoch:?} -> {:?}",
                        gate.current_epoch()
                    )
                },
            )?;
            if let Some(l) = *last {
                // The stream still ends at the last admitted sample: its sequence number
                // is a repeat, the next one is not.
                let p = SampleHeader {
                    layout_version: LAYOUT_VERSION,
                    epoch: l.epoch,
                    sequence: l.sequence,
                    sim_time_ns: l.sim.0,
                    flags: FLAG_LOCKSTEP,
                    ..SampleHeader::ZERO
                };
                // From the current run's own publisher (another one's sample of the current
                // epoch is not a repeat but epoch_unconfirmed).
                let pa = Arrival {
                    at: a.at,
                    origin: gate.current_origin().unwrap_or(a.origin),
                    publisher_gone: false,
                };
                let repeat = probe(gate, p, pa);
                ensure(
                    repeat == Err(RejectReason::RepeatedSequence),
                    Kind::Invariant,
                    || {
                        format!(
                            "gate: after rejecting ({r:?}) {h:?}, the last admitted {l:?} is {repeat:?}"
                        )
                    },
                )?;
                if l.sequence < u64::MAX {
                    let next = SampleHeader {
                        sequence: l.sequence + 1,
                        ..p
                    };
                    let r2 = probe(gate, next, pa);
                    ensure(
                        r2 != Err(RejectReason::RepeatedSequence),
                        Kind::Invariant,
                        || {
                            format!(
                                "gate: after rejecting ({r:?}) {h:?}, the one after {l:?} is a repeat"
                            )
                        },
                    )?;
                }
            }
            return Ok(());
        }
    }
    *last = Some(Last {
        epoch: h.epoch,
        sequence: h.sequence,
        sim: h.sim_time(),
    });
    ensure(
        gate.current_epoch() == Some(h.epoch),
        Kind::Invariant,
        || {
            format!(
                "gate: admitted {h:?} but the epoch is {:?}",
                gate.current_epoch()
            )
        },
    )
}

/// Runs one input: the gate's limits, then events until the bytes end.
pub fn run(data: &[u8], config: &PlannerConfig, stats: &mut GateStats) -> Result<(), Violation> {
    let mut b = Bytes::new(data);
    let gc = decode_config(&mut b);
    let mut gate = Gate::new(gc);
    let mut model = Model::new(gc);
    let mut last = None;
    let mut d = Driver::new();
    let mut events = 0;
    while !b.is_empty() && events < MAX_EVENTS {
        events += 1;
        match decode_event(&mut b, &mut d, config) {
            Event::Sample(h, a) => check_sample(&mut gate, &mut model, &mut last, &h, a, stats)?,
            Event::Content(st, now) => check_content(now, &st, config, stats)?,
        }
    }
    Ok(())
}
