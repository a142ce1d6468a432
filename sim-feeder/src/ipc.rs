//! The IPC transport: planner-host over iceoryx2, through planner-ipc's ports, services
//! and QoS (`iupf/vehicle_states` and its event out; `iupf/trajectory`,
//! `iupf/diagnostics` and `iupf/fields` in), under one isolation prefix.
//!
//! [`IpcLink::connect`] creates the feeder's node and ports and waits until a host is up
//! on the prefix (its trajectory publisher exists and it has published diagnostics, which
//! it does from its first cycle on). Per published sample it stamps `capture_mono_ns`,
//! maps the feeder's epoch onto a fresh one for the wire (so that a feeder started again
//! is a new run to a host that keeps running), publishes and notifies the event.
//!
//! What the host made of each sample is its own word: after answering a sample it takes,
//! the host publishes its verdict on `iupf/verdicts` (admitted, or the admission gate's
//! or the planner's reject reason with the vehicle it names, and what answered it), and
//! the link records exactly that. A sample is then planned, refused and answered by a
//! fallback of the host's (recorded as the rejection it is; the vehicle does not execute
//! it), or refused without an answer (`old_epoch`, `repeated_sequence`, nothing to fall
//! back on). No rule of the host is re-implemented here.
//!
//! Modes:
//!
//! - **lockstep** (`FLAG_LOCKSTEP` in every header): `publish` returns once the host's
//!   verdict on the sample (and its answer, if any) has arrived, so the host sees every
//!   sample, alone and in order, and the run is a pure function of the seed; in-process
//!   and lockstep record the same bits. Waiting ends with an error, not a hang, when the host is gone (its process
//!   exited, or no host node is alive on the prefix) or after the answer timeout.
//! - **realtime**: [`Transport::pace`] holds step k to tick k of planner-rt's absolute
//!   `Ticker` (`t0 + k * dt` on the monotonic clock, no drift; every step is served, a
//!   late one at once). `collect` waits for the answer to the step's
//!   sample until `deadline` after the step's start; without it the step is late (counted)
//!   and the vehicle follows the newest valid trajectory it has (the late answer, when it
//!   comes, is taken then). A lost host is an event, not an error: the vehicle follows its
//!   last trajectory while valid, then stops in lane, until a host answers again.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use planner_core::PlannerConfig;
use planner_core::admission::RejectReason;
use planner_core::wire::{
    FLAG_LOCKSTEP, FallbackReason, FieldGrids, NO_VEHICLE, PlannerKind, SampleVerdict, StatusCode,
    Trajectory, VehicleStates,
};
use planner_ipc::node::scan_nodes;
use planner_ipc::{
    FieldGridsMsg, HostDiagnostics, IpcNode, Prefix, Publisher, Role, SampleVerdictMsg,
    StatesNotifier, Subscriber, TrajectoryMsg, VehicleStatesMsg,
};
use planner_rt::clock::{fresh_epoch, monotonic_ns};
use planner_rt::ticker::{Tick, Ticker};
use serde_json::{Value, json};

use crate::digest::Digest;
use crate::link::{
    Answer, Collected, FieldsUnavailable, LinkError, LinkEvent, Outcome, PlannerLink, SampleId,
    Transport, reject_message,
};

/// How the feeder and the host keep time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// The world is paced by the wall clock; a missing answer is late.
    Realtime,
    /// Step k waits for the answer to sample k: deterministic.
    Lockstep,
}

impl Mode {
    /// Name in records.
    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// Tells whether the host process is still there (a spawned child); `Err` describes how
/// it ended.
pub type HostWatch = Box<dyn FnMut() -> Result<(), String>>;

/// Options of an [`IpcLink`].
#[derive(Debug, Clone)]
pub struct IpcOptions {
    /// Isolation prefix of the host.
    pub prefix: Prefix,
    /// Mode.
    pub mode: Mode,
    /// The planner configuration the host plans with (its validation is mirrored).
    pub config: PlannerConfig,
    /// World step, ns.
    pub dt_ns: i64,
    /// Realtime: an answer is in time if it arrives within this of its step's start.
    pub deadline: Duration,
    /// Lockstep: longest wait for a due answer before the run ends with an error.
    pub answer_timeout: Duration,
    /// Longest wait for the host at the start.
    pub connect_timeout: Duration,
    /// Set by the signal handler: the run ends cleanly after the step.
    pub stop: Arc<AtomicBool>,
    /// Expect `iupf/fields` after every plan (the host publishes them every cycle), for
    /// the snapshots.
    pub fields: bool,
    /// Lockstep: longest wait for the field grids of a snapshot (realtime: 20 ms).
    pub fields_wait: Duration,
}

#[derive(Debug, Clone)]
struct Pending {
    local: SampleId,
    wire_epoch: u32,
    /// The sample itself (for the message of a refusal).
    sample: Box<VehicleStates>,
    sent: Instant,
    /// The host's verdict, once it came (waiting for its trajectory).
    verdict: Option<SampleVerdict>,
}

/// Counters of the exchange (`ipc` in the summary and `run.json`).
#[derive(Debug, Clone, Default)]
pub struct IpcStats {
    /// Samples published.
    pub published: u64,
    /// Trajectories received that answer a published sample.
    pub answered: u64,
    /// ... of which plans taken by the vehicle.
    pub plans: u64,
    /// ... of which fallbacks of the host for a refused sample (not executed).
    pub host_rejections: u64,
    /// ... of which fallbacks replacing a plan over its compute budget (executed).
    pub budget_fallbacks: u64,
    /// Samples the host refused without an answer (its verdict says so).
    pub refused_unanswered: u64,
    /// Samples the host took no verdict on (realtime: overwritten before it took them, or
    /// lost with the host).
    pub unanswered: u64,
    /// Realtime steps whose answer missed the deadline.
    pub late: u64,
    /// ... whose answer arrived later.
    pub late_arrived: u64,
    /// Trajectories the host published again for an answered sample (its stale-input or
    /// feeder-lost fallbacks), not executed.
    pub host_republished: u64,
    /// Trajectories answering nothing this run published (another run's, or unexpected).
    pub foreign: u64,
    /// Realtime steps that started more than half a step behind schedule.
    pub feeder_overruns: u64,
    /// Times the host was found gone.
    pub host_lost: u64,
    /// Field grids taken at snapshots.
    pub fields_received: u64,
    /// Round trips (publish to answer received), ns.
    pub rtt_ns: Vec<u64>,
}

fn pct(sorted: &[u64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    Some(sorted[i] as f64 * 1e-6)
}

impl IpcStats {
    /// Round-trip percentiles, ms: p50, p99, max.
    pub fn rtt_ms(&self) -> (Option<f64>, Option<f64>, Option<f64>) {
        let mut v = self.rtt_ns.clone();
        v.sort_unstable();
        (pct(&v, 0.5), pct(&v, 0.99), pct(&v, 1.0))
    }

    /// As JSON.
    pub fn to_json(&self) -> Value {
        let (p50, p99, max) = self.rtt_ms();
        json!({
            "published": self.published,
            "answered": self.answered,
            "plans": self.plans,
            "host_rejections": self.host_rejections,
            "budget_fallbacks": self.budget_fallbacks,
            "refused_unanswered": self.refused_unanswered,
            "unanswered": self.unanswered,
            "late": self.late,
            "late_arrived": self.late_arrived,
            "host_republished": self.host_republished,
            "foreign": self.foreign,
            "feeder_overruns": self.feeder_overruns,
            "host_lost": self.host_lost,
            "fields_received": self.fields_received,
            "round_trip_ms": { "p50": p50, "p99": p99, "max": max },
        })
    }
}

/// What the host said about itself when the link connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HostInfo {
    /// Its planner.
    pub planner: Option<PlannerKind>,
    /// `periodic` (0) or `triggered` (1).
    pub trigger: u32,
    /// Its cycle period, ns.
    pub period_ns: u64,
}

/// The IPC [`PlannerLink`] (see the module doc).
pub struct IpcLink {
    opts: IpcOptions,
    node: IpcNode,
    states: Publisher<VehicleStatesMsg>,
    notifier: StatesNotifier,
    traj: Subscriber<TrajectoryMsg>,
    diag: Subscriber<HostDiagnostics>,
    fields: Subscriber<FieldGridsMsg>,
    verdicts: Subscriber<SampleVerdictMsg>,
    watch: Option<HostWatch>,
    host: HostInfo,
    epoch_base: u32,
    pending: Vec<Pending>,
    /// The newest trajectory taken that answers a pending sample, until its verdict.
    answer_in_hand: Option<Box<Trajectory>>,
    newest_answered: Option<SampleId>,
    answers: Vec<Answer>,
    events: Vec<LinkEvent>,
    last: Box<Trajectory>,
    last_plan_sim_ns: Option<i64>,
    fresh: bool,
    late_outstanding: Option<SampleId>,
    /// Realtime: the schedule of the steps, from the first paced one.
    ticker: Option<Ticker>,
    /// Realtime: the start of the current step on the schedule, `CLOCK_MONOTONIC` ns.
    step_start_ns: Option<u64>,
    step_sample: Option<SampleId>,
    last_scan: Instant,
    host_gone: Option<String>,
    stats: IpcStats,
}

impl std::fmt::Debug for IpcLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcLink")
            .field("prefix", &self.opts.prefix)
            .field("mode", &self.opts.mode)
            .field("epoch_base", &self.epoch_base)
            .finish_non_exhaustive()
    }
}

fn err(msg: impl Into<String>) -> LinkError {
    LinkError(msg.into())
}

impl IpcLink {
    /// Opens the feeder's ports on `opts.prefix` and waits for the host (up to
    /// `opts.connect_timeout`). `watch` tells whether a spawned host process still runs.
    pub fn connect(opts: IpcOptions, mut watch: Option<HostWatch>) -> Result<Self, LinkError> {
        let p = opts.prefix.as_str().to_string();
        let setup =
            |what: &str, e: planner_ipc::SetupError| err(format!("{what} on prefix {p:?}: {e}"));
        let node =
            IpcNode::create(&opts.prefix, Role::Feeder).map_err(|e| setup("node", e.into()))?;
        let states = Publisher::<VehicleStatesMsg>::create(&node)
            .map_err(|e| setup("vehicle states publisher", e.into()))?;
        let notifier = StatesNotifier::create(&node)
            .map_err(|e| setup("vehicle states notifier", e.into()))?;
        let traj = Subscriber::<TrajectoryMsg>::create(&node)
            .map_err(|e| setup("trajectory subscriber", e.into()))?;
        let diag = Subscriber::<HostDiagnostics>::create(&node)
            .map_err(|e| setup("diagnostics subscriber", e.into()))?;
        let fields = Subscriber::<FieldGridsMsg>::create(&node)
            .map_err(|e| setup("fields subscriber", e.into()))?;
        let verdicts = Subscriber::<SampleVerdictMsg>::create(&node)
            .map_err(|e| setup("verdicts subscriber", e.into()))?;
        let t0 = Instant::now();
        let host = loop {
            if opts.stop.load(Ordering::Relaxed) {
                return Err(err("interrupted while waiting for planner-host"));
            }
            if let Some(w) = watch.as_mut()
                && let Err(how) = w()
            {
                return Err(err(format!("planner-host {how} before it was ready")));
            }
            let mut info = None;
            while let Ok(Some(r)) = diag.receive() {
                if let Ok(d) = r.payload() {
                    info = Some(HostInfo {
                        planner: PlannerKind::from_code(d.planner),
                        trigger: d.trigger,
                        period_ns: d.period_ns,
                    });
                }
            }
            if let Some(i) = info
                && traj.peers().publishers > 0
            {
                break i;
            }
            if t0.elapsed() > opts.connect_timeout {
                // The name the user gave (`--prefix NAME` is the prefix `iupf_NAME_`).
                let name = p
                    .strip_prefix("iupf_")
                    .and_then(|x| x.strip_suffix('_'))
                    .unwrap_or("NAME");
                let flag = if name.is_empty() {
                    String::new()
                } else {
                    format!(" --prefix {name}")
                };
                return Err(err(format!(
                    "no planner-host on prefix {p:?} within {:.0} s (start one with `planner-host --config configs/host.toml{flag}`, or use --spawn-host)",
                    opts.connect_timeout.as_secs_f64()
                )));
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let epoch_base = fresh_epoch() % 0x7fff_0000 + 1;
        Ok(Self {
            node,
            states,
            notifier,
            traj,
            diag,
            fields,
            verdicts,
            watch,
            host,
            epoch_base,
            pending: Vec::new(),
            answer_in_hand: None,
            newest_answered: None,
            answers: Vec::new(),
            events: Vec::new(),
            last: Box::new(Trajectory::ZERO),
            last_plan_sim_ns: None,
            fresh: false,
            late_outstanding: None,
            ticker: None,
            step_start_ns: None,
            step_sample: None,
            last_scan: Instant::now(),
            host_gone: None,
            stats: IpcStats::default(),
            opts,
        })
    }

    /// What the host said about itself.
    pub fn host_info(&self) -> HostInfo {
        self.host
    }

    /// The counters.
    pub fn stats(&self) -> &IpcStats {
        &self.stats
    }

    /// The link's options.
    pub fn options(&self) -> &IpcOptions {
        &self.opts
    }

    /// The newest host diagnostics (about 1 Hz), if any arrived since the last call.
    pub fn latest_diagnostics(&self) -> Option<Box<HostDiagnostics>> {
        let mut newest = None;
        while let Ok(Some(r)) = self.diag.receive() {
            if let Ok(d) = r.payload() {
                newest = Some(Box::new(*d));
            }
        }
        newest
    }

    fn wire_epoch(&self, local: u32) -> u32 {
        self.epoch_base.wrapping_add(local.wrapping_sub(1))
    }

    fn local_epoch(&self, wire: u32) -> u32 {
        wire.wrapping_sub(self.epoch_base).wrapping_add(1)
    }

    /// Checks that the host is still there (at most every 250 ms): the watch of a spawned
    /// process, else an alive host node on the prefix. Returns how it went, if gone.
    fn host_check(&mut self) -> Option<String> {
        if self.last_scan.elapsed() < Duration::from_millis(250) {
            return self.host_gone.clone();
        }
        self.last_scan = Instant::now();
        let gone = match self.watch.as_mut() {
            Some(w) => w().err().map(|how| format!("planner-host {how}")),
            None => None,
        };
        let gone = gone.or_else(|| match scan_nodes(self.node.config()) {
            Ok(scan) if scan.alive_of(Role::Host) == 0 => Some(format!(
                "no planner-host node is alive on prefix {:?}",
                self.opts.prefix.as_str()
            )),
            _ => None,
        });
        match (&self.host_gone, &gone) {
            (None, Some(how)) => {
                self.stats.host_lost += 1;
                self.events.push(LinkEvent {
                    kind: "host_lost",
                    detail: json!({ "how": how }),
                });
            }
            (Some(_), None) => self.events.push(LinkEvent {
                kind: "host_back",
                detail: json!({}),
            }),
            _ => {}
        }
        self.host_gone = gone.clone();
        gone
    }

    /// Takes every trajectory and verdict received so far and turns the verdicts on
    /// pending samples (with their trajectories) into answers.
    fn drain(&mut self) -> Result<(), LinkError> {
        self.take_trajectories()?;
        loop {
            let r = match self.verdicts.receive() {
                Ok(Some(r)) => r,
                Ok(None) => break,
                Err(e) => return Err(err(format!("receiving iupf/verdicts: {e}"))),
            };
            let Ok(v) = r.payload() else { continue };
            let v: SampleVerdict = **v;
            if let Some(p) = self
                .pending
                .iter_mut()
                .find(|p| p.wire_epoch == v.answers_epoch && p.local.sequence == v.answers_sequence)
            {
                p.verdict = Some(v);
            }
        }
        self.take_trajectories()?;
        self.resolve();
        Ok(())
    }

    /// Takes the trajectories received: one answering a pending sample is kept for its
    /// verdict; one answering a sample already answered is the host's republished
    /// fallback (its stale-input or feeder-lost fallbacks), not executed.
    fn take_trajectories(&mut self) -> Result<(), LinkError> {
        loop {
            let r = match self.traj.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return Ok(()),
                Err(e) => return Err(err(format!("receiving iupf/trajectory: {e}"))),
            };
            let Ok(t) = r.payload() else {
                self.stats.foreign += 1;
                continue;
            };
            let id = SampleId {
                epoch: self.local_epoch(t.answers_epoch),
                sequence: t.answers_sequence,
            };
            let pending = self
                .pending
                .iter()
                .any(|p| p.local == id && p.wire_epoch == t.answers_epoch);
            if pending {
                self.answer_in_hand = Some(Box::new(**t));
            } else if self.newest_answered.is_some_and(|n| id <= n) {
                self.stats.host_republished += 1;
                let reason = FallbackReason::from_code(t.fallback_reason)
                    .map_or("unknown", FallbackReason::name);
                self.events.push(LinkEvent {
                    kind: "host_fallback",
                    detail: json!({ "reason": reason, "answers_epoch": id.epoch, "answers_sequence": id.sequence, "executed": false }),
                });
            } else {
                self.stats.foreign += 1;
            }
        }
    }

    /// Turns the pending samples with a verdict into answers, oldest first; older pending
    /// samples without one will never get it (the host never took them).
    fn resolve(&mut self) {
        while let Some(i) = self.pending.iter().position(|p| p.verdict.is_some()) {
            let v = self.pending[i].verdict.unwrap_or(SampleVerdict::ZERO);
            let in_hand = self.answer_in_hand.as_ref().filter(|t| {
                t.answers_epoch == v.answers_epoch && t.answers_sequence == v.answers_sequence
            });
            if v.answered != 0 && in_hand.is_none() {
                // Published before the verdict: it comes with the next drain, unless a
                // newer trajectory already overwrote it.
                let newer = self
                    .answer_in_hand
                    .as_ref()
                    .is_some_and(|t| t.answers_sequence > v.answers_sequence);
                if !newer {
                    return;
                }
            }
            for _ in self.pending.drain(..i) {
                self.stats.unanswered += 1;
            }
            let p = self.pending.remove(0);
            let traj = if v.answered != 0 {
                self.answer_in_hand.take().filter(|t| {
                    t.answers_epoch == v.answers_epoch && t.answers_sequence == v.answers_sequence
                })
            } else {
                None
            };
            self.answer(p, &v, traj);
        }
    }

    /// Records the host's answer to `p`: its verdict and, if it answered, its trajectory.
    fn answer(&mut self, p: Pending, v: &SampleVerdict, traj: Option<Box<Trajectory>>) {
        let id = p.local;
        self.stats.rtt_ns.push(p.sent.elapsed().as_nanos() as u64);
        self.newest_answered = Some(id);
        if self.late_outstanding == Some(id) {
            self.stats.late_arrived += 1;
            self.late_outstanding = None;
        }
        if let Some(reason) = RejectReason::from_code(v.reason) {
            let vehicle = (v.vehicle != NO_VEHICLE).then_some(v.vehicle);
            let message = reject_message(reason, vehicle, &p.sample);
            let host_fallback = traj.as_ref().map(|t| {
                FallbackReason::from_code(t.fallback_reason)
                    .map_or("invalid_input", FallbackReason::name)
            });
            if host_fallback.is_some() {
                self.stats.answered += 1;
                self.stats.host_rejections += 1;
            } else {
                self.stats.refused_unanswered += 1;
            }
            self.answers.push(Answer {
                id,
                outcome: Outcome::Rejected {
                    reason: reason.name(),
                    message,
                },
                compute_ns: None,
                host_fallback,
            });
            return;
        }
        let Some(t) = traj else {
            // Admitted and answered, the trajectory overwritten by a newer one.
            self.stats.unanswered += 1;
            return;
        };
        self.stats.answered += 1;
        let status = StatusCode::from_code(t.status);
        let budget = status == Some(StatusCode::Fallback)
            && FallbackReason::from_code(t.fallback_reason) == Some(FallbackReason::BudgetExceeded);
        if budget {
            self.stats.budget_fallbacks += 1;
        } else {
            self.stats.plans += 1;
        }
        // The feeder's own epoch numbering, as in-process.
        *self.last = *t;
        self.last.answers_epoch = id.epoch;
        self.last_plan_sim_ns = Some(t.header.sim_time_ns);
        self.fresh = true;
        self.answers.push(Answer {
            id,
            outcome: Outcome::Planned {
                status: status.unwrap_or(StatusCode::Fallback),
                digest: Digest::of(&self.last),
            },
            compute_ns: None,
            host_fallback: budget.then_some("budget_exceeded"),
        });
    }

    fn answered(&self, id: SampleId) -> bool {
        self.newest_answered.is_some_and(|n| n >= id)
    }

    /// Lockstep: waits until the host's verdict on the sample just published as `id` has
    /// been recorded. A copy of a sample already answered (a duplicate, a late delivery)
    /// is waited for too: its verdict is the host's word on the copy, and without the wait
    /// the next sample could overwrite it in the host's buffer, which would make the
    /// recording depend on timing.
    fn wait_for(&mut self, id: SampleId, sim_time_ns: i64) -> Result<(), LinkError> {
        let t0 = Instant::now();
        let mut nap = Duration::from_micros(100);
        loop {
            self.drain()?;
            let waiting = self.pending.iter().any(|p| p.local == id);
            if !waiting || self.opts.stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            if let Some(how) = self.host_check() {
                return Err(err(format!(
                    "{how} while the feeder waited for its answer to the sample at t = {:.1} s (epoch {}, sequence {})",
                    sim_time_ns as f64 * 1e-9,
                    id.epoch,
                    id.sequence
                )));
            }
            if t0.elapsed() > self.opts.answer_timeout {
                return Err(err(format!(
                    "no answer from planner-host within {:.0} s to the sample at t = {:.1} s (epoch {}, sequence {}); is the host alive, on prefix {:?}, and planning with this run's configuration? (--answer-timeout-s)",
                    self.opts.answer_timeout.as_secs_f64(),
                    sim_time_ns as f64 * 1e-9,
                    id.epoch,
                    id.sequence,
                    self.opts.prefix.as_str()
                )));
            }
            std::thread::sleep(nap);
            nap = (nap * 2).min(Duration::from_millis(1));
        }
    }
}

impl PlannerLink for IpcLink {
    fn publish(&mut self, states: &VehicleStates) -> Result<(), LinkError> {
        let local = SampleId::of(states);
        let wire_epoch = self.wire_epoch(local.epoch);
        let mut msg = VehicleStatesMsg::new(*states);
        msg.0.header.epoch = wire_epoch;
        msg.0.header.capture_mono_ns = monotonic_ns();
        self.states
            .publish_copy(&msg)
            .map_err(|e| err(format!("publishing iupf/vehicle_states: {e}")))?;
        // A host in periodic mode does not listen; a failed notification is not fatal.
        let _ = self.notifier.notify();
        self.stats.published += 1;
        let sent = Instant::now();
        self.pending.push(Pending {
            local,
            wire_epoch,
            sample: Box::new(*states),
            sent,
            verdict: None,
        });
        self.step_sample = Some(local);
        if self.opts.mode == Mode::Lockstep {
            self.wait_for(local, states.header.sim_time_ns)?;
        }
        Ok(())
    }

    fn collect(&mut self, out: &mut Trajectory) -> Result<Collected, LinkError> {
        let mut late = false;
        if self.opts.mode == Mode::Realtime {
            let start = self.step_start_ns.unwrap_or_else(monotonic_ns);
            let deadline = start.saturating_add(self.opts.deadline.as_nanos() as u64);
            let mut nap = Duration::from_micros(100);
            loop {
                self.drain()?;
                let waiting = self.step_sample.filter(|id| !self.answered(*id));
                let Some(id) = waiting else { break };
                if monotonic_ns() >= deadline || self.opts.stop.load(Ordering::Relaxed) {
                    late = true;
                    self.stats.late += 1;
                    self.late_outstanding = Some(id);
                    break;
                }
                self.host_check();
                std::thread::sleep(nap);
                nap = (nap * 2).min(Duration::from_millis(1));
            }
            self.host_check();
        } else {
            self.drain()?;
        }
        let fresh = std::mem::take(&mut self.fresh);
        if fresh {
            *out = *self.last;
        }
        Ok(Collected {
            answers: std::mem::take(&mut self.answers),
            fresh,
            late,
        })
    }

    fn transport(&mut self) -> Option<&mut dyn Transport> {
        Some(self)
    }
}

impl Transport for IpcLink {
    fn name(&self) -> &'static str {
        match self.opts.mode {
            Mode::Realtime => "ipc-realtime",
            Mode::Lockstep => "ipc-lockstep",
        }
    }

    fn sample_flags(&self) -> u32 {
        match self.opts.mode {
            Mode::Realtime => 0,
            Mode::Lockstep => FLAG_LOCKSTEP,
        }
    }

    fn interrupted(&self) -> bool {
        self.opts.stop.load(Ordering::Relaxed)
    }

    fn pace(&mut self, sim_time_ns: i64) -> Result<(), LinkError> {
        self.step_sample = None;
        if self.opts.mode == Mode::Lockstep {
            return Ok(());
        }
        let dt = self.opts.dt_ns.max(1) as u64;
        let ticker = self
            .ticker
            .get_or_insert_with(|| Ticker::starting_at(monotonic_ns(), dt));
        // Step k (at simulation time k * dt) is tick k: every step is served, late or not.
        let step = sim_time_ns.max(0) as u64 / dt;
        let due = ticker.due_ns(step);
        if monotonic_ns() > due.saturating_add(dt / 2) {
            self.stats.feeder_overruns += 1;
        }
        // A signal ends the wait for the step only when it asked the run to stop.
        while ticker.wait(step) == Tick::Interrupted && !self.opts.stop.load(Ordering::Relaxed) {}
        self.step_start_ns = Some(due);
        Ok(())
    }

    fn export_fields(
        &mut self,
        knot: usize,
        out: &mut FieldGrids,
    ) -> Result<(), FieldsUnavailable> {
        if knot != 0 {
            return Err(FieldsUnavailable(format!(
                "planner-host publishes the fields of knot 0 only (asked for knot {knot})"
            )));
        }
        if !self.opts.fields {
            return Err(FieldsUnavailable(
                "planner-host does not publish iupf/fields (publish.fields_every_cycles = 0)"
                    .into(),
            ));
        }
        // The host stamps its field grids with the simulation time of the plan they were
        // exported from (planner-host `maybe_publish_fields`).
        let Some(want) = self.last_plan_sim_ns else {
            return Err(FieldsUnavailable("no plan received yet".into()));
        };
        let wait = match self.opts.mode {
            Mode::Lockstep => self.opts.fields_wait,
            Mode::Realtime => Duration::from_millis(20),
        };
        let t0 = Instant::now();
        loop {
            while let Ok(Some(r)) = self.fields.receive() {
                if let Ok(g) = r.payload()
                    && g.header.sim_time_ns == want
                {
                    *out = **g;
                    self.stats.fields_received += 1;
                    return Ok(());
                }
            }
            if t0.elapsed() > wait || self.opts.stop.load(Ordering::Relaxed) {
                return Err(FieldsUnavailable(format!(
                    "no iupf/fields for the plan at t = {:.3} s within {} ms",
                    want as f64 * 1e-9,
                    wait.as_millis()
                )));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }

    fn take_link_events(&mut self) -> Vec<LinkEvent> {
        std::mem::take(&mut self.events)
    }
}
