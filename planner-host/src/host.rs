//! The real-time loop (issue 3, architecture.md "The loop").
//!
//! One thread owns every port and buffer; everything it needs is obtained before the
//! first cycle (iceoryx2 node and ports, the planner workspace, the last-trajectory
//! buffer, the histograms, the log queue). Each cycle:
//!
//! 1. wake: on the absolute schedule t0 + k * period (`periodic`), or on the feeder's
//!    event / the staleness deadline through an iceoryx2 WaitSet (`triggered`);
//! 2. take the newest states sample (older ones count as superseded, and so do the
//!    samples the newest-wins buffer overwrote, see [`crate::accounting`]);
//! 3. admit it through the core's admission gate (`planner_core::admission::Gate`:
//!    layout version, feeder run, sequence, time, age; the same gate the feeder's
//!    in-process link uses), then the planner validates its content;
//! 4. plan straight into a loaned, zeroed trajectory sample (`plan_into`), supervised by
//!    the [`crate::monitor::DeadlineMonitor`];
//! 5. publish: the plan, or a fallback (the last published trajectory shifted in time,
//!    then a comfortable stop in lane) whose status says why: `budget_exceeded`,
//!    `stale_input`, `invalid_input`, `feeder_lost`; then the verdict on the sample
//!    (`iupf/verdicts`: admitted or the reject reason, and what answered it), so that no
//!    other process guesses what the host decided. In the feeder's lockstep mode
//!    (`FLAG_LOCKSTEP`) budget overruns are counted but never replace the plan.
//!
//! Without a fresh sample a cycle publishes only if the input went stale or the feeder's
//! node died (then a fallback each cycle); otherwise the last trajectory stands.
//!
//! The decisions are pure functions of the headers and the time passed in, apart from
//! the IPC around them, and tested as such: the core's gate (with [`gate_config`]; what
//! answers a rejection is `RejectReason::answer`), [`no_input_fallback`] (which fallback
//! a cycle without input publishes), [`sim_now_estimate`] (where a fallback starts),
//! [`fallback_base`] and [`budget_replaces_plan`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder, ipc};
use planner_core::admission::{Arrival, Gate, GateConfig, RejectReason};
use planner_core::fallback::{comfortable_stop, shifted_or_stop};
use planner_core::wire::{
    FLAG_LOCKSTEP, FallbackReason, LAYOUT_VERSION, NO_VEHICLE, SampleHeader, StatusCode, Trajectory,
};
use planner_core::{MonoTime, Planner, PlannerConfig, PlannerError, SimTime};
use planner_ipc::messages::{MAX_FALLBACK_REASONS, boxed_zeroed};
use planner_ipc::{
    FeederState, FieldGridsMsg, HostDiagnostics, IpcNode, Loan, MonitorState, Prefix, Publisher,
    Received, Role, SampleVerdictMsg, SetupError, StatesListener, Subscriber, TrajectoryMsg,
    VehicleStatesMsg, WaitSetError,
};
use planner_rt::alloc_count::{
    RtThread, counting_allocator_installed, rt_allocations, rt_pool_allocations,
};
use planner_rt::clock::{fresh_epoch, monotonic_ns};
use planner_rt::config::ConfigFileError;
use planner_rt::ticker::{Tick, Ticker, sleep_until};

use crate::accounting::SampleAccounting;

/// Share of the compute budget after which a realtime plan starts no further best
/// response (`Planner::plan_into_within`, status `budget_stop`): the response under way,
/// the safety check (0.1-0.4 ms in the cycle bench) and the publication are meant to fit
/// in the rest. A choice, not yet measured in the host: the time a single best response
/// takes at 64 vehicles has not been profiled against it.
pub const ANYTIME_FRACTION: f64 = 0.6;
use crate::monitor::{DeadlineMonitor, MonitorConfig};
use crate::settings::{HostSettings, Trigger};
use crate::stats::{HostReport, LoopStats};
use crate::supervisor::{self, Health};

/// Cycles before allocations count as steady-state.
pub const WARMUP_CYCLES: u64 = 3;
/// Cycles after a change of the peers (a feeder or subscriber joining, leaving, dying or
/// being cleaned up) during which iceoryx2 rebuilds its connections: allocations there
/// are counted in `allocations_all_cycles` but are not steady-state.
pub const SETTLE_CYCLES: u64 = 3;

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct HostOptions {
    /// RT settings, command-line overrides applied.
    pub settings: HostSettings,
    /// Planner parameters (`--planner` applied).
    pub planner: PlannerConfig,
    /// Isolation prefix.
    pub prefix: Prefix,
    /// Set to stop the loop (SIGINT/SIGTERM, or a test).
    pub stop: Arc<AtomicBool>,
    /// Set by the loop just before its first cycle.
    pub ready: Arc<AtomicBool>,
}

impl HostOptions {
    /// Options with fresh stop and ready flags.
    pub fn new(settings: HostSettings, planner: PlannerConfig, prefix: Prefix) -> Self {
        Self {
            settings,
            planner,
            prefix,
            stop: Arc::default(),
            ready: Arc::default(),
        }
    }
}

/// Why a run could not start (or ended early).
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// A configuration file or value is bad.
    #[error("bad configuration: {0}")]
    Config(#[from] ConfigFileError),
    /// iceoryx2 set-up failed.
    #[error("IPC set-up failed on prefix {prefix:?}: {error}")]
    Ipc {
        /// The iceoryx2 global prefix.
        prefix: String,
        /// What failed.
        error: SetupError,
    },
    /// The planner could not be built.
    #[error("planner: {0}")]
    Workspace(PlannerError),
    /// Anything else (a thread could not start, the loop panicked).
    #[error("{0}")]
    Other(String),
}

impl HostError {
    /// Process exit code: 2 configuration, 3 IPC, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_) | Self::Workspace(_) => 2,
            Self::Ipc { .. } => 3,
            Self::Other(_) => 1,
        }
    }

    /// An IPC set-up failure on `prefix`.
    pub fn ipc(prefix: &Prefix, error: impl Into<SetupError>) -> Self {
        Self::Ipc {
            prefix: prefix.as_str().to_string(),
            error: error.into(),
        }
    }
}

/// Runs the host until `opts.stop` is set or the cycle limit is reached: starts the
/// supervisor, runs the loop on its own thread, returns the final statistics.
pub fn run(opts: HostOptions) -> Result<HostReport, HostError> {
    let iox_config = opts
        .prefix
        .iceoryx_config()
        .map_err(|e| HostError::ipc(&opts.prefix, e))?;
    let health = Arc::new(Health::default());
    // Before our own node exists: clean what a killed predecessor left behind.
    supervisor::scan_once(&iox_config, &health);
    let sup_stop = Arc::new(AtomicBool::new(false));
    let sup = supervisor::spawn(
        iox_config,
        Duration::from_millis(opts.settings.supervision.node_scan_interval_ms),
        health.clone(),
        opts.ready.clone(),
        sup_stop.clone(),
    )
    .map_err(|e| HostError::Other(format!("cannot start the supervisor thread: {e}")))?;
    let loop_thread = std::thread::Builder::new()
        .name("iupf-rt".into())
        .stack_size(planner_rt::rt::LOOP_STACK_KIB * 1024)
        .spawn(move || -> Result<HostReport, HostError> { Host::new(opts, health)?.run() })
        .map_err(|e| HostError::Other(format!("cannot start the loop thread: {e}")));
    let result = match loop_thread {
        Ok(h) => h
            .join()
            .unwrap_or_else(|_| Err(HostError::Other("the loop thread panicked".into()))),
        Err(e) => Err(e),
    };
    sup_stop.store(true, Ordering::Relaxed);
    let _ = sup.join();
    result
}

/// What the host remembers of the last planned sample.
#[derive(Clone, Copy, Debug)]
struct LastInput {
    header: SampleHeader,
}

/// The gate's limits from the host's settings: staleness and publisher silence at
/// `stale_after_ms`, the rest the core's defaults.
pub fn gate_config(s: &HostSettings) -> GateConfig {
    let stale = s.stale_ns() as f64 * 1e-9;
    GateConfig {
        stale_after_s: stale,
        silence_s: stale,
        ..GateConfig::default()
    }
}

/// Simulation time at `now_ns`, estimated from the last planned sample `last`: its time
/// plus the wall time since its capture, or just its time in lockstep (or without a
/// capture stamp).
pub fn sim_now_estimate(last: &SampleHeader, now_ns: u64) -> i64 {
    if last.flags & FLAG_LOCKSTEP != 0 || last.capture_mono_ns == 0 {
        last.sim_time_ns
    } else {
        last.sim_time_ns + now_ns.saturating_sub(last.capture_mono_ns) as i64
    }
}

/// The fallback a cycle without a fresh sample publishes, if any, `last` being the last
/// planned sample: `feeder_lost` once the feeder's node is dead, `stale_input` once the
/// last sample is older than `stale_ns` on the wall clock (never in lockstep, where
/// simulation time stands still while the feeder waits), else none (the last trajectory
/// stands).
pub fn no_input_fallback(
    last: &SampleHeader,
    feeder: FeederState,
    now_ns: u64,
    stale_ns: u64,
) -> Option<FallbackReason> {
    let lockstep = last.flags & FLAG_LOCKSTEP != 0;
    if feeder == FeederState::Dead {
        Some(FallbackReason::FeederLost)
    } else if !lockstep
        && last.capture_mono_ns > 0
        && now_ns.saturating_sub(last.capture_mono_ns) > stale_ns
    {
        Some(FallbackReason::StaleInput)
    } else {
        None
    }
}

/// What a fallback is made from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FallbackBase {
    /// The last published trajectory, shifted in time (then a stop, when it runs out).
    Shift,
    /// A comfortable stop in lane from this host state.
    Stop([f32; 6]),
    /// Nothing to fall back on: no trajectory published in this epoch, no usable state.
    Nothing,
}

/// The base of a fallback: the last trajectory if one was published in this epoch
/// (`have_last`), else a stop from the host vehicle's state `x`, if known.
pub fn fallback_base(have_last: bool, x: Option<[f32; 6]>) -> FallbackBase {
    match (have_last, x) {
        (true, _) => FallbackBase::Shift,
        (false, Some(x)) => FallbackBase::Stop(x),
        (false, None) => FallbackBase::Nothing,
    }
}

/// Whether a plan the deadline monitor judged `v` is replaced by a `budget_exceeded`
/// fallback: never in lockstep, where overruns are only counted.
pub fn budget_replaces_plan(lockstep: bool, v: &crate::monitor::Verdict) -> bool {
    !lockstep && v.replaces_plan()
}

struct Host {
    s: HostSettings,
    cfg: PlannerConfig,
    planner: Planner<'static>,
    _node: IpcNode,
    states: Subscriber<VehicleStatesMsg>,
    traj: Publisher<TrajectoryMsg>,
    diag: Publisher<HostDiagnostics>,
    fields: Publisher<FieldGridsMsg>,
    verdicts: Publisher<SampleVerdictMsg>,
    verdict_seq: u64,
    listener: Option<StatesListener>,
    last_pub: Box<TrajectoryMsg>,
    have_last_pub: bool,
    last_input: Option<LastInput>,
    gate: Gate,
    monitor: DeadlineMonitor,
    acct: SampleAccounting,
    stats: LoopStats,
    health: Arc<Health>,
    stop: Arc<AtomicBool>,
    ready: Arc<AtomicBool>,
    host_epoch: u32,
    publish_seq: u64,
    diag_seq: u64,
    fields_seq: u64,
    next_diag_ns: u64,
    period_ns: u64,
    stale_ns: u64,
    spin_ns: u64,
    /// Publish time of the newest sample taken (the triggered mode's arrival prediction).
    last_publish_seen_ns: Option<u64>,
    no_input_mode: Option<FallbackReason>,
    waiting_logged: bool,
    fields_failed_logged: bool,
    allocations_counted: bool,
    peers: [usize; 6],
    peers_changed_at: u64,
}

impl core::fmt::Debug for Host {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Host")
            .field("host_epoch", &self.host_epoch)
            .finish_non_exhaustive()
    }
}

fn host_state(msg: &VehicleStatesMsg) -> Option<[f32; 6]> {
    msg.active()
        .iter()
        .find(|v| v.id == msg.host_id)
        .map(|v| v.state)
        .filter(|x| x.iter().all(|v| v.is_finite()))
}

/// Copies what a later fallback needs (everything but the predictions).
fn copy_plan(src: &Trajectory, dst: &mut Trajectory) {
    dst.header = src.header;
    dst.answers_epoch = src.answers_epoch;
    dst.host_id = src.host_id;
    dst.answers_sequence = src.answers_sequence;
    dst.valid_until_sim_ns = src.valid_until_sim_ns;
    dst.status = src.status;
    dst.fallback_reason = src.fallback_reason;
    dst.planner = src.planner;
    dst.steps = src.steps;
    dst.dt = src.dt;
    dst.prediction_count = 0;
    dst.states = src.states;
    dst.controls = src.controls;
    dst.diagnostics = src.diagnostics;
}

impl Host {
    fn new(opts: HostOptions, health: Arc<Health>) -> Result<Self, HostError> {
        let s = opts.settings;
        let p = &opts.prefix;
        let node = IpcNode::create(p, Role::Host).map_err(|e| HostError::ipc(p, e))?;
        let states =
            Subscriber::<VehicleStatesMsg>::create(&node).map_err(|e| HostError::ipc(p, e))?;
        let traj = Publisher::<TrajectoryMsg>::create(&node).map_err(|e| HostError::ipc(p, e))?;
        let diag = Publisher::<HostDiagnostics>::create(&node).map_err(|e| HostError::ipc(p, e))?;
        let fields = Publisher::<FieldGridsMsg>::create(&node).map_err(|e| HostError::ipc(p, e))?;
        let verdicts =
            Publisher::<SampleVerdictMsg>::create(&node).map_err(|e| HostError::ipc(p, e))?;
        let listener = match s.cycle.trigger {
            Trigger::Triggered => {
                Some(StatesListener::create(&node).map_err(|e| HostError::ipc(p, e))?)
            }
            Trigger::Periodic => None,
        };
        let t0 = monotonic_ns();
        let planner =
            planner_rt::workspace::leak_planner(&opts.planner).map_err(HostError::Workspace)?;
        log::info!(
            "planner built: {} MiB in {:.0} ms",
            Planner::BYTES >> 20,
            (monotonic_ns() - t0) as f64 * 1e-6
        );
        let monitor = DeadlineMonitor::new(MonitorConfig {
            budget_ns: s.budget_ns(),
            max_consecutive_misses: s.monitor.max_consecutive_misses,
            recovery_cycles: s.monitor.recovery_cycles,
        });
        Ok(Self {
            period_ns: s.period_ns(),
            stale_ns: s.stale_ns(),
            spin_ns: s.cycle.spin_us.saturating_mul(1000),
            last_publish_seen_ns: None,
            cfg: opts.planner,
            planner,
            _node: node,
            states,
            traj,
            diag,
            fields,
            verdicts,
            verdict_seq: 0,
            listener,
            last_pub: boxed_zeroed(),
            have_last_pub: false,
            last_input: None,
            gate: Gate::new(gate_config(&s)),
            monitor,
            acct: SampleAccounting::default(),
            stats: LoopStats::default(),
            health,
            stop: opts.stop,
            ready: opts.ready,
            host_epoch: fresh_epoch(),
            publish_seq: 0,
            diag_seq: 0,
            fields_seq: 0,
            next_diag_ns: 0,
            no_input_mode: None,
            waiting_logged: false,
            fields_failed_logged: false,
            allocations_counted: false,
            peers: [0; 6],
            peers_changed_at: 0,
            s,
        })
    }

    fn run(mut self) -> Result<HostReport, HostError> {
        let _rt = planner_rt::rt::apply(&self.s.rt, "loop thread");
        if self.s.rt.prefault {
            self.prefault();
        }
        self.allocations_counted = counting_allocator_installed();
        if !self.allocations_counted {
            log::warn!(
                "the counting allocator is not installed: allocations_in_loop is not measured"
            );
        }
        log::info!(
            "loop ready: trigger {}, period {} ms, budget {:.1} ms, stale after {} ms, planner {}, prefix {}, host epoch {}",
            self.s.cycle.trigger.name(),
            self.s.cycle.period_ms,
            self.s.budget_ns() as f64 * 1e-6,
            self.s.cycle.stale_after_ms,
            self.cfg.planner.name(),
            self._node.prefix().as_str(),
            self.host_epoch
        );
        self.next_diag_ns = monotonic_ns();
        self.ready.store(true, Ordering::Release);
        let mark = RtThread::enter();
        let result = match self.s.cycle.trigger {
            Trigger::Periodic => {
                self.run_periodic();
                Ok(())
            }
            Trigger::Triggered => self.run_triggered(),
        };
        drop(mark);
        result?;
        Ok(self.finish())
    }

    /// Touches every buffer the loop writes, so that no page fault happens in a cycle
    /// (mlockall, when granted, also faults in the mapped shared memory).
    fn prefault(&mut self) {
        *self.last_pub = TrajectoryMsg::ZERO;
        for h in [
            &mut self.stats.wake_latency,
            &mut self.stats.compute,
            &mut self.stats.ipc,
            &mut self.stats.sample_age,
            &mut self.stats.e2e,
        ] {
            h.prefault();
        }
        // One loan of each sample type, written and returned unsent.
        if let Ok(mut l) = self.traj.loan() {
            l.0.states[0][0] = 0.0;
        }
        if let Ok(mut l) = self.fields.loan() {
            l.0.benefit[0] = 0.0;
        }
        if let Ok(mut l) = self.diag.loan() {
            l.cycles = 0;
        }
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn cycle_limit_reached(&self) -> bool {
        self.s.cycle.cycles > 0 && self.stats.cycles >= self.s.cycle.cycles
    }

    fn run_periodic(&mut self) {
        // A cycle that ran past whole periods skips them rather than bursting.
        let mut ticker = Ticker::new(self.period_ns);
        while !self.stop_requested() {
            let tick = ticker.next();
            self.stats.skipped_periods = ticker.skipped();
            let Tick::Due {
                due_ns, woke_ns, ..
            } = tick
            else {
                continue; // a signal: look at the stop flag, then sleep on to the same deadline
            };
            if self.stop_requested() {
                break;
            }
            self.cycle(Some(due_ns), woke_ns);
            if self.cycle_limit_reached() {
                break;
            }
        }
    }

    fn run_triggered(&mut self) -> Result<(), HostError> {
        let listener = self
            .listener
            .take()
            .ok_or_else(|| HostError::Other("no listener".into()))?;
        let prefix = self._node.prefix().clone();
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| HostError::ipc(&prefix, WaitSetError::Create(e)))?;
        let deadline = Duration::from_nanos(self.stale_ns);
        let guard = waitset
            .attach_deadline(listener.listener(), deadline)
            .map_err(|e| HostError::ipc(&prefix, WaitSetError::Attach(e)))?;
        // Bounded waits, so that a stop request is seen within 200 ms.
        let timeout = deadline.min(Duration::from_millis(200));
        // Spin-then-block: near the expected arrival of the next sample the subscriber and
        // the WaitSet are polled with a zero timeout instead of blocking (the wake-up
        // through the kernel costs about 100 us across cores on this kind of machine).
        let mut expected_ns: Option<u64> = None;
        // The expectation the subscriber was last polled for: one fast path per expected
        // sample, so that a sample the cycle could not take (a receive error) does not
        // run cycle after cycle; a second sample in the window comes through the WaitSet.
        let mut spun_for: Option<u64> = None;
        while !self.stop_requested() {
            let now = monotonic_ns();
            let wait_for = match expected_ns {
                Some(e)
                    if self.spin_ns > 0 && now + self.spin_ns >= e && now < e + self.spin_ns =>
                {
                    Duration::ZERO
                }
                Some(e) if self.spin_ns > 0 && now + self.spin_ns < e => {
                    timeout.min(Duration::from_nanos(e - self.spin_ns - now))
                }
                _ => timeout,
            };
            // In the spin window the subscriber itself is polled first: a sample is there
            // as soon as the feeder's send returns, before its notification has gone
            // through the kernel (the notification is drained with the cycle).
            let spun = wait_for.is_zero()
                && spun_for != expected_ns
                && matches!(self.states.has_samples(), Ok(true));
            if spun {
                spun_for = expected_ns;
            } else {
                let mut fired = false;
                let mut deadline_missed = false;
                let r = waitset.wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&guard) {
                            fired = true;
                        }
                        if id.has_missed_deadline(&guard) {
                            fired = true;
                            deadline_missed = true;
                        }
                        CallbackProgression::Continue
                    },
                    wait_for,
                );
                if r.is_err() {
                    log::error!("WaitSet wait failed; retrying after one period");
                    sleep_until(monotonic_ns() + self.period_ns);
                    continue;
                }
                if !fired || self.stop_requested() {
                    continue;
                }
                // A notification whose sample a spin already took: nothing to do (a
                // missed deadline still runs the cycle, which judges staleness).
                if !deadline_missed && matches!(self.states.has_samples(), Ok(false)) {
                    let _ = listener.drain();
                    continue;
                }
            }
            let woke = monotonic_ns();
            let _ = listener.drain();
            self.cycle(None, woke);
            // The next sample is expected one period after this one was published.
            expected_ns = self.last_publish_seen_ns.map(|p| p + self.period_ns);
            if self.cycle_limit_reached() {
                break;
            }
        }
        Ok(())
    }

    /// Who is connected: a change starts a settling period (see [`SETTLE_CYCLES`]).
    fn peer_fingerprint(&self) -> [usize; 6] {
        let s = self.states.peers();
        [
            s.publishers,
            self.traj.peers().subscribers,
            self.diag.peers().subscribers,
            self.fields.peers().subscribers,
            self.health.dead_nodes_cleaned() as usize,
            s.subscribers,
        ]
    }

    fn cycle(&mut self, scheduled_ns: Option<u64>, woke_ns: u64) {
        let allocations_before = rt_allocations();
        let pool_before = rt_pool_allocations();
        self.stats.cycles += 1;
        let peers = self.peer_fingerprint();
        if peers != self.peers {
            self.peers = peers;
            self.peers_changed_at = self.stats.cycles;
        }
        if let Some(s) = scheduled_ns {
            self.stats.wake_latency.record(woke_ns.saturating_sub(s));
        }
        let newest = self.take_newest();
        match newest {
            Some(r) => {
                if scheduled_ns.is_none() {
                    let p = r.header().publish_mono_ns;
                    if p > 0 {
                        self.stats.wake_latency.record(woke_ns.saturating_sub(p));
                    }
                }
                self.on_sample(r);
            }
            None => self.on_no_input(woke_ns),
        }
        let now = monotonic_ns();
        if now >= self.next_diag_ns {
            self.publish_diagnostics(now);
            self.next_diag_ns = now + self.s.publish.diagnostics_interval_ms * 1_000_000;
        }
        let allocations = rt_allocations() - allocations_before;
        self.stats.allocations_all_cycles += allocations;
        self.stats.pool_allocations += rt_pool_allocations() - pool_before;
        let settling = self.stats.cycles <= WARMUP_CYCLES
            || self.stats.cycles < self.peers_changed_at + SETTLE_CYCLES;
        if settling {
            self.stats.settling_cycles += 1;
        } else if allocations > 0 {
            self.stats.allocations_in_loop += allocations;
            log::warn!(allocations = allocations, cycle = self.stats.cycles; "heap allocation in a steady-state cycle");
        }
    }

    fn take_newest(&mut self) -> Option<Received<VehicleStatesMsg>> {
        let mut newest = None;
        loop {
            match self.states.receive() {
                Ok(Some(r)) => {
                    // The header's layout is the same in every version: sequence numbers
                    // of a sample with another layout version count too.
                    let h = r.header();
                    if h.publish_mono_ns > 0 {
                        self.last_publish_seen_ns = Some(h.publish_mono_ns);
                    }
                    self.acct.taken(h.epoch, h.sequence);
                    self.stats.ipc.record(r.ipc_latency_ns());
                    if newest.replace(r).is_some() {
                        self.acct.superseded();
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    log::error!("receiving from iupf/vehicle_states failed");
                    break;
                }
            }
        }
        newest
    }

    fn reject(&mut self, reason: RejectReason) {
        self.acct.rejected(reason);
    }

    /// Publishes the host's verdict on a sample it took: admitted (`reason` None) or why
    /// not, the vehicle a content rejection names, and what answered it.
    fn publish_verdict(
        &mut self,
        h: &SampleHeader,
        reason: Option<RejectReason>,
        vehicle: Option<u32>,
        answer: Option<(u32, u32)>,
    ) {
        let Ok(mut v) = self.verdicts.loan() else {
            log::error!("no verdict sample could be loaned");
            return;
        };
        self.verdict_seq += 1;
        v.header.layout_version = LAYOUT_VERSION;
        v.header.epoch = self.host_epoch;
        v.header.sequence = self.verdict_seq;
        v.header.sim_time_ns = h.sim_time_ns;
        v.header.capture_mono_ns = h.capture_mono_ns;
        v.header.flags = h.flags & FLAG_LOCKSTEP;
        v.answers_epoch = h.epoch;
        v.answers_sequence = h.sequence;
        v.reason = reason.map_or(0, |r| r.code() as u32);
        v.vehicle = vehicle.unwrap_or(NO_VEHICLE);
        let (status, fallback) = answer.unwrap_or((0, 0));
        v.answered = answer.is_some() as u32;
        v.status = status;
        v.fallback_reason = fallback;
        if v.send().is_err() {
            log::error!("publishing iupf/verdicts failed");
        }
    }

    /// Simulation time now, estimated from the last planned sample ([`sim_now_estimate`]).
    fn sim_now(&self, now_ns: u64) -> Option<i64> {
        self.last_input.map(|l| sim_now_estimate(&l.header, now_ns))
    }

    /// Writes a fallback into `out` ([`fallback_base`]): the last published trajectory
    /// shifted to `start_ns`, or, before any, a comfortable stop from `x`. Returns whether
    /// anything was written.
    fn fill_fallback(
        &self,
        out: &mut Trajectory,
        start_ns: i64,
        reason: FallbackReason,
        x: Option<[f32; 6]>,
    ) -> bool {
        match fallback_base(self.have_last_pub, x) {
            FallbackBase::Shift => {
                shifted_or_stop(&self.last_pub, SimTime(start_ns), reason, &self.cfg, out);
                true
            }
            FallbackBase::Stop(x) => {
                comfortable_stop(&x, SimTime(start_ns), reason, &self.cfg, out);
                true
            }
            FallbackBase::Nothing => false,
        }
    }

    /// Answers a rejected sample with a fallback (if there is anything to fall back on);
    /// returns the answer's (status, fallback reason) codes.
    fn answer_with_fallback(
        &mut self,
        h: &SampleHeader,
        host_id: u32,
        reason: FallbackReason,
        x: Option<[f32; 6]>,
    ) -> Option<(u32, u32)> {
        let start = self.sim_now(monotonic_ns()).unwrap_or(h.sim_time_ns);
        let Ok(mut loan) = self.traj.loan() else {
            log::error!("no trajectory sample could be loaned for a fallback");
            return None;
        };
        if self.fill_fallback(&mut loan, start, reason, x) {
            loan.answers_epoch = h.epoch;
            loan.answers_sequence = h.sequence;
            loan.host_id = host_id;
            let answer = (loan.status, loan.fallback_reason);
            self.publish(loan, h, false);
            Some(answer)
        } else {
            None
        }
    }

    fn on_sample(&mut self, r: Received<VehicleStatesMsg>) {
        let h = *r.header();
        let start = monotonic_ns();
        let arrival = Arrival {
            at: MonoTime(start),
            origin: r.origin(),
            publisher_gone: self.health.feeder() == FeederState::Dead
                || self
                    .gate
                    .current_origin()
                    .is_some_and(|o| o != r.origin() && !self.states.publisher_connected(o)),
        };
        let admission = self.gate.admit(&h, arrival);
        if let Some(run) = admission.new_run {
            let lockstep = h.flags & FLAG_LOCKSTEP != 0;
            match run.replaced {
                None => {
                    log::info!(epoch = h.epoch, lockstep = lockstep; "first vehicle states sample")
                }
                Some(old) => {
                    log::warn!(epoch = h.epoch, replaced = old; "new feeder run: planning for it");
                    self.planner.reset();
                }
            }
            self.have_last_pub = false;
            self.last_input = None;
        }
        let msg = r.payload().ok();
        if let Err(reason) = admission.verdict {
            self.reject(reason);
            let answer = match reason.answer() {
                Some(why) => {
                    let host_id = msg.map_or(self.last_pub.host_id, |m| m.host_id);
                    let x = msg.and_then(host_state);
                    self.answer_with_fallback(&h, host_id, why, x)
                }
                None => {
                    drop(r);
                    self.on_no_input(monotonic_ns());
                    None
                }
            };
            self.publish_verdict(&h, Some(reason), None, answer);
            return;
        }
        self.acct.admitted(h.epoch, h.sequence);
        let Some(msg) = msg else {
            // The gate checks the layout version first: not reached.
            return;
        };
        self.plan_admitted(&h, msg, start);
    }

    /// Plans an admitted sample into a loaned trajectory and publishes it (or the
    /// fallback that replaces it), then the verdict.
    fn plan_admitted(&mut self, h: &SampleHeader, msg: &VehicleStatesMsg, start: u64) {
        let lockstep = h.flags & FLAG_LOCKSTEP != 0;
        let Ok(mut loan) = self.traj.loan() else {
            self.reject(RejectReason::OutputUnavailable);
            log::error!("no trajectory sample could be loaned: sample not planned");
            self.publish_verdict(h, Some(RejectReason::OutputUnavailable), None, None);
            return;
        };
        if h.capture_mono_ns > 0 {
            self.stats
                .sample_age
                .record(start.saturating_sub(h.capture_mono_ns));
        }
        let t0 = monotonic_ns();
        let result = if lockstep {
            // Lockstep runs are a pure function of the seed: no clock in the plan.
            self.planner.plan_into(h.sim_time(), msg, &mut loan)
        } else {
            // The anytime equilibrium: no best response is started after
            // ANYTIME_FRACTION of the compute budget; the one under way, the rest of the
            // call and the safety check use what is left.
            let budget = self.monitor.config().budget_ns as f64;
            let stop_at = t0.saturating_add((budget * ANYTIME_FRACTION) as u64);
            let mut deadline = || monotonic_ns() >= stop_at;
            self.planner.plan_into_within(
                h.sim_time(),
                msg,
                &mut loan,
                &mut planner_core::status::NoProbe,
                &mut deadline,
            )
        };
        let t1 = monotonic_ns();
        self.stats.compute.record(t1 - t0);
        let status = match result {
            Err(e) => {
                let reason = e.reject_reason();
                self.reject(reason);
                let start = self.sim_now(t1).unwrap_or(h.sim_time_ns);
                let why = reason.answer().unwrap_or(FallbackReason::InvalidInput);
                let answer = if self.fill_fallback(&mut loan, start, why, host_state(msg)) {
                    loan.answers_epoch = h.epoch;
                    loan.answers_sequence = h.sequence;
                    loan.host_id = msg.host_id;
                    let answer = (loan.status, loan.fallback_reason);
                    self.publish(loan, h, false);
                    Some(answer)
                } else {
                    None
                };
                self.publish_verdict(h, Some(reason), e.vehicle(), answer);
                return;
            }
            Ok(status) => status,
        };
        let _ = status;
        self.acct.planned();
        let v = self.monitor.checkpoint(t0, t1);
        self.log_monitor(&v, lockstep);
        if budget_replaces_plan(lockstep, &v) {
            let x = loan.states[0];
            self.fill_fallback(
                &mut loan,
                h.sim_time_ns,
                FallbackReason::BudgetExceeded,
                Some(x),
            );
            loan.answers_epoch = h.epoch;
            loan.answers_sequence = h.sequence;
            loan.host_id = msg.host_id;
        }
        self.last_input = Some(LastInput { header: *h });
        if self.no_input_mode.take().is_some() {
            log::info!("fresh input again: planning");
        }
        let answer = (loan.status, loan.fallback_reason);
        self.publish(loan, h, true);
        self.publish_verdict(h, None, None, Some(answer));
        self.maybe_publish_fields();
    }

    /// Logs what the deadline monitor said of the last cycle.
    fn log_monitor(&mut self, v: &crate::monitor::Verdict, lockstep: bool) {
        if v.missed {
            self.stats.deadline_misses += 1;
            log::warn!(
                compute_us = v.elapsed_ns / 1000,
                budget_us = self.monitor.config().budget_ns / 1000,
                lockstep = lockstep;
                "planning overran its compute budget"
            );
        }
        if v.changed_from.is_some() {
            match v.state {
                MonitorState::Ok => log::info!("deadline monitor: ok again"),
                MonitorState::Failed => {
                    log::warn!("deadline monitor: failed (misses within tolerance)")
                }
                MonitorState::Expired => {
                    log::error!("deadline monitor: expired (consecutive misses): degraded mode")
                }
            }
        }
    }

    fn fields_due(&self) -> bool {
        let k = self.s.publish.fields_every_cycles;
        k > 0 && self.acct.planned.is_multiple_of(k)
    }

    fn maybe_publish_fields(&mut self) {
        if !self.fields_due() {
            return;
        }
        let Ok(mut loan) = self.fields.loan() else {
            return;
        };
        match self.planner.export_fields(0, &mut loan.0) {
            Ok(()) => {
                self.fields_seq += 1;
                let h = &mut loan.header;
                h.layout_version = LAYOUT_VERSION;
                h.epoch = self.host_epoch;
                h.sequence = self.fields_seq;
                h.sim_time_ns = self.last_pub.header.sim_time_ns;
                h.capture_mono_ns = monotonic_ns();
                if loan.send().is_err() {
                    log::error!("publishing iupf/fields failed");
                }
            }
            Err(_) => {
                if !self.fields_failed_logged {
                    log::warn!(
                        "the planner exported no fields (not implemented yet?): iupf/fields stays silent"
                    );
                    self.fields_failed_logged = true;
                }
            }
        }
    }

    fn on_no_input(&mut self, now_ns: u64) {
        let Some(last) = self.last_input else {
            if !self.waiting_logged {
                log::info!("waiting for the first vehicle states sample");
                self.waiting_logged = true;
            }
            return;
        };
        let Some(reason) =
            no_input_fallback(&last.header, self.health.feeder(), now_ns, self.stale_ns)
        else {
            return;
        };
        if self.no_input_mode != Some(reason) {
            match reason {
                FallbackReason::FeederLost => {
                    log::error!("feeder lost: publishing feeder_lost fallbacks")
                }
                _ => {
                    log::warn!(stale_after_ms = self.s.cycle.stale_after_ms; "input stale: publishing stale_input fallbacks")
                }
            }
            self.no_input_mode = Some(reason);
        }
        let start = sim_now_estimate(&last.header, now_ns);
        if !self.have_last_pub {
            return;
        }
        let Ok(mut loan) = self.traj.loan() else {
            return;
        };
        shifted_or_stop(&self.last_pub, SimTime(start), reason, &self.cfg, &mut loan);
        loan.answers_epoch = last.header.epoch;
        loan.answers_sequence = last.header.sequence;
        loan.host_id = self.last_pub.host_id;
        self.publish(loan, &last.header, false);
    }

    /// Stamps the header, remembers the trajectory for later fallbacks, counts, sends.
    /// `fresh`: it answers a sample taken this cycle (end-to-end latency is recorded).
    fn publish(&mut self, mut loan: Loan<TrajectoryMsg>, answers: &SampleHeader, fresh: bool) {
        self.publish_seq += 1;
        let h = &mut loan.header;
        h.layout_version = LAYOUT_VERSION;
        h.epoch = self.host_epoch;
        h.sequence = self.publish_seq;
        h.capture_mono_ns = answers.capture_mono_ns;
        h.flags = answers.flags & FLAG_LOCKSTEP;
        copy_plan(&loan.0, &mut self.last_pub.0);
        self.have_last_pub = true;
        if loan.status == StatusCode::Fallback as u32 {
            self.stats.fallbacks += 1;
            let i = (loan.fallback_reason as usize).min(MAX_FALLBACK_REASONS - 1);
            self.stats.fallbacks_by_reason[i] += 1;
        }
        match loan.send() {
            Ok(sent) => {
                self.stats.published += 1;
                if fresh && answers.capture_mono_ns > 0 {
                    self.stats
                        .e2e
                        .record(sent.publish_mono_ns.saturating_sub(answers.capture_mono_ns));
                }
            }
            Err(_) => log::error!("publishing the trajectory failed"),
        }
    }

    fn publish_diagnostics(&mut self, now_ns: u64) {
        let Ok(mut d) = self.diag.loan() else { return };
        self.diag_seq += 1;
        d.header.layout_version = LAYOUT_VERSION;
        d.header.epoch = self.host_epoch;
        d.header.sequence = self.diag_seq;
        d.header.sim_time_ns = self.last_pub.header.sim_time_ns;
        d.header.capture_mono_ns = now_ns;
        d.planner = self.cfg.planner as u32;
        d.trigger = self.s.cycle.trigger as u32;
        d.monitor_state = self.monitor.state() as u32;
        d.feeder_state = self.health.feeder() as u32;
        d.feeder_epoch = self.gate.current_epoch().unwrap_or(0);
        d.lockstep = self
            .last_input
            .map_or(0, |l| (l.header.flags & FLAG_LOCKSTEP != 0) as u32);
        d.period_ns = self.period_ns;
        d.budget_ns = self.monitor.config().budget_ns;
        d.cycles = self.stats.cycles;
        d.deadline_misses = self.stats.deadline_misses;
        d.fallbacks = self.stats.fallbacks;
        d.allocations_in_loop = self.stats.allocations_in_loop;
        d.log_drops = crate::rtlog::dropped();
        d.dead_nodes_cleaned = self.health.dead_nodes_cleaned();
        d.received = self.acct.received;
        d.planned = self.acct.planned;
        d.rejected = self.acct.rejected;
        d.superseded = self.acct.superseded;
        d.pending = self.acct.pending;
        d.rejected_by_reason = self.acct.rejected_by_reason;
        d.fallbacks_by_reason = self.stats.fallbacks_by_reason;
        d.wake_latency_us = self.stats.wake_latency.summary(1e3);
        d.compute_ms = self.stats.compute.summary(1e6);
        d.ipc_us = self.stats.ipc.summary(1e3);
        d.sample_age_ms = self.stats.sample_age.summary(1e6);
        d.e2e_ms = self.stats.e2e.summary(1e6);
        if d.send().is_err() {
            log::error!("publishing iupf/diagnostics failed");
        }
    }

    /// Samples still buffered at shutdown are counted as received and pending.
    fn finish(mut self) -> HostReport {
        while let Ok(Some(r)) = self.states.receive() {
            let h = r.header();
            self.acct.taken(h.epoch, h.sequence);
            self.acct.left_pending(1);
        }
        self.publish_diagnostics(monotonic_ns());
        debug_assert!(self.acct.balanced(), "{:?}", self.acct);
        HostReport {
            stats: self.stats.clone(),
            samples: self.acct.clone(),
            monitor_state: self.monitor.state(),
            log_drops: crate::rtlog::dropped(),
            dead_nodes_cleaned: self.health.dead_nodes_cleaned(),
            allocations_counted: self.allocations_counted,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use planner_core::WireVehicle;
    use planner_core::wire::VehicleStates;

    const MS: u64 = 1_000_000;

    fn header(epoch: u32, sequence: u64, capture_mono_ns: u64) -> SampleHeader {
        SampleHeader {
            layout_version: LAYOUT_VERSION,
            epoch,
            sequence,
            sim_time_ns: sequence as i64 * 100 * MS as i64,
            capture_mono_ns,
            ..SampleHeader::ZERO
        }
    }

    fn lockstep(mut h: SampleHeader) -> SampleHeader {
        h.flags = FLAG_LOCKSTEP;
        h
    }

    #[test]
    fn the_gate_takes_the_host_settings_and_a_stray_epoch_is_not_answered() {
        let mut s = HostSettings::default();
        s.cycle.stale_after_ms = 250;
        let c = gate_config(&s);
        assert_eq!((c.stale_after_s, c.silence_s), (0.25, 0.25));
        // What answers a rejection: a fallback for the current run's unusable samples,
        // nothing for strays and duplicates.
        assert_eq!(
            RejectReason::Stale.answer(),
            Some(FallbackReason::StaleInput)
        );
        assert_eq!(
            RejectReason::OutOfRange.answer(),
            Some(FallbackReason::InvalidInput)
        );
        for r in [
            RejectReason::EpochUnconfirmed,
            RejectReason::OldEpoch,
            RejectReason::SequenceJump,
            RejectReason::TimeJump,
        ] {
            assert_eq!(r.answer(), None, "{r:?}");
        }
        let mut g = Gate::new(c);
        let at = |ms: u64| Arrival {
            at: MonoTime(ms * MS),
            origin: 1,
            publisher_gone: false,
        };
        assert!(g.admit(&lockstep(header(1, 0, 0)), at(0)).verdict.is_ok());
        let stray = Arrival {
            origin: 2,
            ..at(50)
        };
        assert_eq!(
            g.admit(&lockstep(header(9, 0, 0)), stray).verdict,
            Err(RejectReason::EpochUnconfirmed)
        );
        assert!(g.admit(&lockstep(header(1, 1, 0)), at(100)).verdict.is_ok());
    }

    #[test]
    fn a_cycle_without_input_falls_back_only_when_stale_or_the_feeder_is_dead() {
        let stale = 300 * MS;
        let last = header(1, 5, 1_000 * MS);
        let alive = FeederState::Alive;
        assert_eq!(no_input_fallback(&last, alive, 1_300 * MS, stale), None);
        assert_eq!(
            no_input_fallback(&last, alive, 1_301 * MS, stale),
            Some(FallbackReason::StaleInput)
        );
        // A dead feeder comes first, fresh or not.
        for now in [1_000 * MS, 5_000 * MS] {
            assert_eq!(
                no_input_fallback(&last, FeederState::Dead, now, stale),
                Some(FallbackReason::FeederLost)
            );
        }
        // Never stale in lockstep (the feeder waits for the host), nor without a stamp.
        assert_eq!(
            no_input_fallback(&lockstep(last), alive, 9_000 * MS, stale),
            None
        );
        assert_eq!(
            no_input_fallback(&header(1, 5, 0), FeederState::Absent, 9_000 * MS, stale),
            None
        );
        assert_eq!(
            no_input_fallback(&lockstep(last), FeederState::Dead, 9_000 * MS, stale),
            Some(FallbackReason::FeederLost)
        );
    }

    #[test]
    fn simulation_time_is_estimated_from_the_last_sample() {
        let last = header(1, 3, 2_000 * MS); // sim time 300 ms
        assert_eq!(sim_now_estimate(&last, 2_000 * MS), 300 * MS as i64);
        assert_eq!(sim_now_estimate(&last, 2_250 * MS), 550 * MS as i64);
        // A clock that went back does not move simulation time back.
        assert_eq!(sim_now_estimate(&last, 1_000 * MS), 300 * MS as i64);
        // Lockstep, or no capture stamp: the sample's own time.
        assert_eq!(
            sim_now_estimate(&lockstep(last), 9_000 * MS),
            300 * MS as i64
        );
        assert_eq!(
            sim_now_estimate(&header(1, 3, 0), 9_000 * MS),
            300 * MS as i64
        );
    }

    #[test]
    fn a_fallback_shifts_the_last_trajectory_else_stops_from_the_state() {
        let x = [200.0, 0.0, 22.0, 0.0, 0.0, 0.0];
        assert_eq!(fallback_base(true, Some(x)), FallbackBase::Shift);
        assert_eq!(fallback_base(true, None), FallbackBase::Shift);
        assert_eq!(fallback_base(false, Some(x)), FallbackBase::Stop(x));
        assert_eq!(fallback_base(false, None), FallbackBase::Nothing);
    }

    #[test]
    fn only_outside_lockstep_does_an_overrun_replace_the_plan() {
        let v = |missed, state| crate::monitor::Verdict {
            missed,
            elapsed_ns: 0,
            state,
            changed_from: None,
        };
        assert!(budget_replaces_plan(false, &v(true, MonitorState::Failed)));
        assert!(budget_replaces_plan(
            false,
            &v(false, MonitorState::Expired)
        ));
        assert!(!budget_replaces_plan(false, &v(false, MonitorState::Ok)));
        assert!(!budget_replaces_plan(true, &v(true, MonitorState::Expired)));
    }

    #[test]
    fn the_host_state_is_the_host_vehicles_if_finite() {
        let mut s = VehicleStates::ZERO;
        s.host_id = 3;
        let v = |id, x: [f32; 6]| WireVehicle {
            id,
            state: x,
            ..WireVehicle::ZERO
        };
        let _ = s.push(v(1, [1.0; 6]));
        assert_eq!(host_state(&VehicleStatesMsg::new(s)), None, "no host");
        let _ = s.push(v(3, [2.0; 6]));
        assert_eq!(host_state(&VehicleStatesMsg::new(s)), Some([2.0; 6]));
        s.vehicles[1].state[4] = f32::INFINITY;
        assert_eq!(host_state(&VehicleStatesMsg::new(s)), None, "not finite");
    }

    #[test]
    fn copy_plan_keeps_everything_a_fallback_needs_but_the_predictions() {
        let mut src: Box<TrajectoryMsg> = boxed_zeroed();
        src.header = header(4, 9, 77);
        src.answers_epoch = 4;
        src.answers_sequence = 9;
        src.host_id = 2;
        src.valid_until_sim_ns = 123;
        src.status = StatusCode::IterationCap as u32;
        src.fallback_reason = FallbackReason::BudgetExceeded as u32;
        src.planner = 1;
        src.steps = 80;
        src.dt = 0.1;
        src.prediction_count = 3;
        src.states[10] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        src.controls[10] = [0.5, -0.5];
        src.diagnostics.target_lane = 2;
        let mut dst: Box<TrajectoryMsg> = boxed_zeroed();
        dst.prediction_count = 7;
        copy_plan(&src, &mut dst);
        let mut want = *src;
        want.prediction_count = 0;
        want.predictions = dst.predictions;
        assert_eq!(*dst, want);
    }
}
