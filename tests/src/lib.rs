//! Support for the cross-process tests: where the workspace and the release binaries
//! are, unique iceoryx2 isolation prefixes, and the record of skipped tests that
//! `.ci/run` prints; then what every cross-process test and the `jitter` command share:
//!
//! 1. [`release_binaries`]: `planner-host` and `sim-feeder` from `<target>/release`, built
//!    once per process (`cargo build --release -p planner-host -p sim-feeder`) when missing
//!    or older than their sources;
//! 2. [`Session`]: one isolation prefix, a work directory and every child process a test
//!    starts on it (planner-rt `ChildProcess`es); dropping it (also in a panic) stops the
//!    children (SIGTERM, SIGKILL after a grace period) and removes the prefix's iceoryx2
//!    files in `/dev/shm` and `/tmp/iceoryx2` (planner-ipc's `Prefix::sweep`);
//! 3. readers of what the processes leave behind: the host's `--stats-json`
//!    ([`check_accounting`], [`check_latency`]), the feeder's `summary.json` and
//!    `events.jsonl`;
//! 4. [`TrajectoryWatch`]: a subscriber of `iupf/trajectory` on a session's prefix, to
//!    see what the host publishes while it runs;
//! 5. [`timing_lock`]: serialises the tests of one test binary that measure time.
//!
//! Drop order matters: a test declares its [`Session`] first, so that its own iceoryx2
//! nodes (watchers, raw publishers), declared later, are gone before the session sweeps
//! the prefix.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant, SystemTime};

use planner_core::wire::{FallbackReason, StatusCode};
use planner_ipc::{IpcNode, Prefix, Role, Subscriber, TrajectoryMsg};
use planner_rt::ChildProcess;
use planner_rt::config::load_toml;
use planner_rt::sweep::SweepRoots;
use serde_json::Value;

/// The workspace root (the parent of this crate).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The cargo target directory (`CARGO_TARGET_DIR` or `<root>/target`).
pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"))
}

/// The file every skipped test appends a line to; `.ci/run` prints it.
pub fn skips_file() -> PathBuf {
    target_dir().join("ci-skips.txt")
}

/// Records that `test` was skipped and why (appended to [`skips_file`], and on stderr).
pub fn record_skip(test: &str, reason: &str) {
    let line = format!("SKIPPED: {test} ({reason})");
    eprintln!("{line}");
    let path = skips_file();
    if let Some(dir) = path.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
    {
        let _ = writeln!(f, "{line}");
    }
}

static PREFIX_COUNTER: AtomicU32 = AtomicU32::new(0);

/// A fresh iceoryx2 isolation prefix for one test: the tag, the process id and a
/// counter, so that tests running in parallel and repeated runs never share resources.
pub fn unique_prefix(tag: &str) -> String {
    let n = PREFIX_COUNTER.fetch_add(1, Ordering::Relaxed);
    let tag: String = tag
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(12)
        .collect();
    format!("t{tag}{}x{n}", std::process::id())
}

// ---------------------------------------------------------------------------------------
// Release binaries

/// The release binaries the cross-process tests run.
#[derive(Clone, Debug)]
pub struct Binaries {
    /// `planner-host`.
    pub host: PathBuf,
    /// `sim-feeder`.
    pub feeder: PathBuf,
}

/// Newest modification time of the files under `path` (recursively).
fn newest_mtime(path: &Path) -> Option<SystemTime> {
    let meta = std::fs::metadata(path).ok()?;
    if !meta.is_dir() {
        return meta.modified().ok();
    }
    let mut newest = None;
    for e in std::fs::read_dir(path).ok()?.flatten() {
        if let Some(t) = newest_mtime(&e.path()) {
            newest = Some(newest.map_or(t, |n: SystemTime| n.max(t)));
        }
    }
    newest
}

/// Why the binaries must be (re)built, if they must.
fn binaries_stale(root: &Path, bins: &[&Path]) -> Option<String> {
    let mut oldest_bin = None;
    for b in bins {
        match std::fs::metadata(b).and_then(|m| m.modified()) {
            Ok(t) => oldest_bin = Some(oldest_bin.map_or(t, |o: SystemTime| o.min(t))),
            Err(_) => return Some(format!("{} is missing", b.display())),
        }
    }
    let oldest_bin = oldest_bin?;
    let sources = [
        "Cargo.toml",
        "Cargo.lock",
        "planner-core/src",
        "planner-core/Cargo.toml",
        "planner-rt/src",
        "planner-rt/Cargo.toml",
        "planner-ipc/src",
        "planner-ipc/Cargo.toml",
        "planner-host/src",
        "planner-host/Cargo.toml",
        "sim-feeder/src",
        "sim-feeder/assets",
        "sim-feeder/Cargo.toml",
    ];
    sources.iter().find_map(|s| {
        let t = newest_mtime(&root.join(s))?;
        (t > oldest_bin).then(|| format!("{s} is newer than the binaries"))
    })
}

/// `planner-host` and `sim-feeder` in `<target>/release`, built once per process with
/// `cargo build --release -p planner-host -p sim-feeder` if either is missing or older
/// than the sources of the crates they are built from. Under `cargo test --workspace
/// --release` they are normally fresh already (the packages' own tests build them there),
/// and no cargo runs.
///
/// # Panics
///
/// If the build fails (with cargo's output).
pub fn release_binaries() -> &'static Binaries {
    static BINARIES: OnceLock<Binaries> = OnceLock::new();
    BINARIES.get_or_init(|| {
        let root = workspace_root();
        let dir = target_dir().join("release");
        let b = Binaries {
            host: dir.join("planner-host"),
            feeder: dir.join("sim-feeder"),
        };
        if let Some(why) = binaries_stale(&root, &[&b.host, &b.feeder]) {
            eprintln!("tests: building the release binaries ({why})");
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let out = Command::new(cargo)
                .current_dir(&root)
                .args([
                    "build",
                    "--release",
                    "-p",
                    "planner-host",
                    "-p",
                    "sim-feeder",
                ])
                .arg("--target-dir")
                .arg(target_dir())
                .stdin(Stdio::null())
                .output()
                .expect("cannot run cargo");
            assert!(
                out.status.success(),
                "cargo build --release -p planner-host -p sim-feeder failed ({}):\n{}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            );
            for p in [&b.host, &b.feeder] {
                assert!(p.is_file(), "no {} after the build", p.display());
            }
        }
        b
    })
}

// ---------------------------------------------------------------------------------------
// Processes and the prefix

/// A handle to a process started by [`Session::spawn`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProcId(usize);

/// One isolation prefix, a work directory and the processes started on it.
///
/// Every process is a planner-rt `ChildProcess` (its own process group, SIGTERM if the
/// thread that started it ends). Dropping the session stops every child still running
/// (SIGTERM, then SIGKILL after [`Session::GRACE`]), removes every iceoryx2 file of its
/// prefix (and of the prefixes given to [`Session::also_sweep`]) in `/dev/shm` and under
/// `/tmp/iceoryx2`, and removes the work directory unless the thread is panicking (then
/// it is kept for inspection and named on stderr).
#[derive(Debug)]
pub struct Session {
    name: String,
    prefix: Prefix,
    work: PathBuf,
    procs: Vec<ChildProcess>,
    sweep: Vec<String>,
}

impl Session {
    /// Time a child gets between SIGTERM and SIGKILL.
    pub const GRACE: Duration = ChildProcess::GRACE;

    /// A session with a fresh prefix ([`unique_prefix`]) and an empty work directory
    /// `<target>/cross-process/<name>`.
    pub fn new(tag: &str) -> Self {
        let name = unique_prefix(tag);
        let prefix = Prefix::new(&name).expect("unique prefixes are valid");
        let work = target_dir().join("cross-process").join(&name);
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", work.display()));
        let full = prefix.as_str().to_string();
        Self {
            name,
            prefix,
            work,
            procs: Vec::new(),
            sweep: vec![full],
        }
    }

    /// The prefix name (`--prefix NAME`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The prefix.
    pub fn prefix(&self) -> &Prefix {
        &self.prefix
    }

    /// The work directory.
    pub fn work(&self) -> &Path {
        &self.work
    }

    /// Also removes the files of this full iceoryx2 prefix (e.g. `iupf_sf123-456_`, one a
    /// `sim-feeder --spawn-host` picked) on drop.
    pub fn also_sweep(&mut self, full_prefix: &str) {
        if !self.sweep.iter().any(|p| p == full_prefix) {
            self.sweep.push(full_prefix.to_string());
        }
    }

    /// `planner-host --config configs/host.toml --prefix NAME --stats-json WORK/<stats>`
    /// from the workspace root; add flags with `.args(..)`.
    pub fn host_command(&self, stats: &str) -> Command {
        let mut c = Command::new(&release_binaries().host);
        c.current_dir(workspace_root())
            .args(["--config", "configs/host.toml", "--prefix", &self.name])
            .arg("--stats-json")
            .arg(self.work.join(stats));
        c
    }

    /// `sim-feeder hil SCENARIO --prefix NAME --mode MODE --out WORK/<out>` against a host
    /// started separately on this prefix, from the workspace root.
    pub fn feeder_command(&self, scenario: &Path, mode: &str, out: &str) -> Command {
        let mut c = Command::new(&release_binaries().feeder);
        c.current_dir(workspace_root())
            .arg("hil")
            .arg(scenario)
            .args(["--prefix", &self.name, "--mode", mode, "--out"])
            .arg(self.work.join(out));
        c
    }

    /// Starts `cmd` with its stdout and stderr in `WORK/<label>.log`, in its own process
    /// group; the child gets SIGTERM if this thread ends before it (a parent-death
    /// signal), so that nothing outlives an aborted test process.
    pub fn spawn(&mut self, label: &str, cmd: Command) -> ProcId {
        let log = self.work.join(format!("{label}.log"));
        let what = format!("{cmd:?}");
        let child = ChildProcess::spawn(&format!("tests: {label}"), cmd, &log)
            .unwrap_or_else(|e| panic!("cannot start {label} ({what}): {e}"));
        self.procs.push(child);
        ProcId(self.procs.len() - 1)
    }

    /// Its process id.
    pub fn pid(&self, id: ProcId) -> u32 {
        self.procs[id.0].id()
    }

    /// Whether it still runs.
    pub fn alive(&mut self, id: ProcId) -> bool {
        self.procs[id.0].alive()
    }

    /// Sends `signal` (if it still runs).
    pub fn signal(&mut self, id: ProcId, signal: libc::c_int) {
        self.procs[id.0].signal(signal);
    }

    /// Waits up to `timeout` for it to end; `None` if it still runs.
    pub fn wait(&mut self, id: ProcId, timeout: Duration) -> Option<ExitStatus> {
        self.procs[id.0].wait_timeout(timeout)
    }

    /// SIGKILL, and reaps it.
    pub fn kill(&mut self, id: ProcId) -> Option<ExitStatus> {
        self.procs[id.0].kill()
    }

    /// SIGTERM, up to `grace` for it to end, then SIGKILL; how it ended.
    pub fn stop(&mut self, id: ProcId, grace: Duration) -> Option<ExitStatus> {
        self.procs[id.0].stop(grace)
    }

    /// Its log (stdout and stderr) so far.
    pub fn log(&self, id: ProcId) -> String {
        self.procs[id.0].log()
    }

    /// The logs of every process, each under a header: for assertion messages.
    pub fn logs(&self) -> String {
        let mut s = String::new();
        for (i, p) in self.procs.iter().enumerate() {
            let text = self.log(ProcId(i));
            let lines: Vec<&str> = text.lines().collect();
            let tail = &lines[lines.len().saturating_sub(40)..];
            s.push_str(&format!(
                "--- {} ({}, last {} lines) ---\n{}\n",
                p.label().trim_start_matches("tests: "),
                p.log_path().display(),
                tail.len(),
                tail.join("\n")
            ));
        }
        s
    }

    /// Stops every child still running: SIGTERM to all, up to [`Session::GRACE`], then
    /// SIGKILL.
    pub fn stop_all(&mut self) {
        for p in &mut self.procs {
            p.signal(libc::SIGTERM);
        }
        let t0 = Instant::now();
        for p in &mut self.procs {
            p.stop(Self::GRACE.saturating_sub(t0.elapsed()));
        }
    }

    /// Removes every iceoryx2 file of the session's prefixes now (call it only when no
    /// process of them runs); returns how many.
    pub fn sweep(&self) -> usize {
        self.sweep.iter().map(|p| sweep_prefix(p)).sum()
    }

    /// The iceoryx2 files of the session's prefixes that exist now.
    pub fn prefix_files(&self) -> Vec<PathBuf> {
        self.sweep.iter().flat_map(|p| prefix_files(p)).collect()
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.stop_all();
        self.sweep();
        if std::thread::panicking() {
            eprintln!(
                "tests: session {} failed; its files are kept in {}",
                self.name,
                self.work.display()
            );
        } else {
            let _ = std::fs::remove_dir_all(&self.work);
        }
    }
}

/// Where a full prefix's files are: its configuration's roots when it is a prefix of
/// ours, the defaults otherwise (a partial prefix such as `iupf_sf123-`).
fn sweep_roots(full_prefix: &str) -> SweepRoots {
    Prefix::from_full(full_prefix).map_or_else(SweepRoots::default, |p| p.sweep_roots())
}

/// Every file whose name starts with `full_prefix` in `/dev/shm` and under
/// `/tmp/iceoryx2` (`planner_rt::sweep`).
pub fn prefix_files(full_prefix: &str) -> Vec<PathBuf> {
    planner_rt::sweep::prefix_files(full_prefix, &sweep_roots(full_prefix))
}

/// Removes what is left of a prefix: iceoryx2's own dead-node cleanup first (for a prefix
/// of ours, `Prefix::sweep`), then every file whose name starts with `full_prefix` (and a
/// node directory emptied by that).
pub fn sweep_prefix(full_prefix: &str) -> usize {
    match Prefix::from_full(full_prefix) {
        Some(p) => p.sweep(),
        None => planner_rt::sweep::sweep_prefix(full_prefix, &SweepRoots::default()),
    }
}

/// Processes (other than this one) whose command line contains `needle`: `(pid, command
/// line)`.
pub fn processes_mentioning(needle: &str) -> Vec<(u32, String)> {
    let me = std::process::id();
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return found;
    };
    for e in entries.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&raw).replace('\0', " ");
        if cmd.contains(needle) {
            found.push((pid, cmd.trim().to_string()));
        }
    }
    found
}

// ---------------------------------------------------------------------------------------
// What the processes leave behind

/// Reads a JSON file.
///
/// # Panics
///
/// If it cannot be read or parsed (naming the file).
pub fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: not JSON: {e}", path.display()))
}

/// The host's `--stats-json` file.
pub fn host_stats(path: &Path) -> Value {
    read_json(path)
}

/// The feeder's `DIR/summary.json`.
pub fn feeder_summary(dir: &Path) -> Value {
    read_json(&dir.join("summary.json"))
}

/// The feeder's `DIR/events.jsonl`, one value per line.
pub fn feeder_events(dir: &Path) -> Vec<Value> {
    let path = dir.join("events.jsonl");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l}", path.display())))
        .collect()
}

/// Checks the host's sample accounting in a `--stats-json` document: `received = planned
/// + rejected + superseded + pending` exactly, and `rejected` = the sum over the reasons.
pub fn check_accounting(stats: &Value) -> Result<(), String> {
    let s = &stats["samples"];
    let n = |k: &str| {
        s[k].as_u64()
            .ok_or_else(|| format!("samples.{k} missing or not a count in {stats}"))
    };
    let (received, planned, rejected, superseded, pending) = (
        n("received")?,
        n("planned")?,
        n("rejected")?,
        n("superseded")?,
        n("pending")?,
    );
    if received != planned + rejected + superseded + pending {
        return Err(format!(
            "received {received} != planned {planned} + rejected {rejected} + superseded {superseded} + pending {pending}"
        ));
    }
    let by_reason = s["rejected_by_reason"]
        .as_object()
        .ok_or_else(|| format!("samples.rejected_by_reason missing in {stats}"))?;
    let sum: u64 = by_reason.values().filter_map(Value::as_u64).sum();
    if sum != rejected {
        return Err(format!(
            "rejected {rejected} != {sum}, the sum of rejected_by_reason {}",
            Value::Object(by_reason.clone())
        ));
    }
    Ok(())
}

/// The latency keys of `--stats-json`.
pub const LATENCY_KEYS: [&str; 5] = [
    "wake_latency_us",
    "compute_ms",
    "ipc_us",
    "sample_age_ms",
    "e2e_ms",
];

/// Checks one `{p50, p99, p999, max}` object: every quantile a finite number >= 0 and
/// `p50 <= p99 <= p999 <= max`.
pub fn check_latency(name: &str, v: &Value) -> Result<(), String> {
    let q = |k: &str| {
        v[k].as_f64()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| format!("{name}.{k} missing or not a finite number >= 0: {v}"))
    };
    let (p50, p99, p999, max) = (q("p50")?, q("p99")?, q("p999")?, q("max")?);
    if !(p50 <= p99 && p99 <= p999 && p999 <= max) {
        return Err(format!(
            "{name}: not p50 <= p99 <= p999 <= max: {p50} {p99} {p999} {max}"
        ));
    }
    Ok(())
}

/// The count under `key` of `samples.rejected_by_reason`.
pub fn rejected_for(stats: &Value, reason: &str) -> u64 {
    stats["samples"]["rejected_by_reason"][reason]
        .as_u64()
        .unwrap_or(0)
}

/// A copy of a scenario of `configs/scenarios` in `dir`, with `duration_s` set, the
/// snapshot times replaced by `snapshots` (e.g. `[]`), `(key, value)` top-level or table
/// keys replaced by exact line edits (`("length_m", "100000.0")`), and `extra` TOML
/// appended.
///
/// # Panics
///
/// If the scenario cannot be read or a key to replace is not in it.
pub fn scenario_copy(
    dir: &Path,
    name: &str,
    duration_s: f64,
    snapshots: &str,
    replace: &[(&str, &str)],
    extra: &str,
) -> PathBuf {
    let src = workspace_root()
        .join("configs/scenarios")
        .join(format!("{name}.toml"));
    let text = std::fs::read_to_string(&src)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", src.display()));
    let key_of = |l: &str| l.split('=').next().unwrap_or("").trim().to_string();
    let mut out = String::new();
    let mut replaced = vec![false; replace.len()];
    for l in text.lines() {
        let k = key_of(l);
        if l.contains('=') && k == "duration_s" {
            out.push_str(&format!("duration_s = {duration_s:?}\n"));
        } else if l.contains('=') && k == "snapshots_s" {
            out.push_str(&format!("snapshots_s = {snapshots}\n"));
        } else if let Some(i) = replace
            .iter()
            .position(|(rk, _)| l.contains('=') && k == *rk)
        {
            replaced[i] = true;
            out.push_str(&format!("{} = {}\n", replace[i].0, replace[i].1));
        } else {
            out.push_str(l);
            out.push('\n');
        }
    }
    for (i, done) in replaced.iter().enumerate() {
        assert!(
            done,
            "{}: no key {} to replace",
            src.display(),
            replace[i].0
        );
    }
    out.push_str(extra);
    out.push('\n');
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, out).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    path
}

/// The `seed` of a shipped scenario (`configs/scenarios/<name>.toml`).
pub fn scenario_seed(name: &str) -> u64 {
    let path = workspace_root()
        .join("configs/scenarios")
        .join(format!("{name}.toml"));
    let t: toml::Table = load_toml(&path).unwrap_or_else(|e| panic!("{e}"));
    t.get("seed")
        .and_then(toml::Value::as_integer)
        .map_or(0, |s| s as u64)
}

// ---------------------------------------------------------------------------------------
// Watching the host

/// One trajectory as the test saw it (header and status, not the payload).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Seen {
    /// The host's epoch.
    pub host_epoch: u32,
    /// The host's publish counter.
    pub sequence: u64,
    /// The feeder epoch and sequence of the sample it answers.
    pub answers: (u32, u64),
    /// `StatusCode`.
    pub status: Option<StatusCode>,
    /// `FallbackReason`.
    pub reason: Option<FallbackReason>,
    /// Start of the trajectory, simulation time, ns.
    pub sim_time_ns: i64,
    /// The answered sample's capture time (`CLOCK_MONOTONIC`, ns).
    pub capture_mono_ns: u64,
    /// The host's publish time (`CLOCK_MONOTONIC`, ns).
    pub publish_mono_ns: u64,
    /// When this process took it (`CLOCK_MONOTONIC`, ns).
    pub take_mono_ns: u64,
}

impl Seen {
    /// A fallback (for any reason).
    pub fn is_fallback(&self) -> bool {
        self.status == Some(StatusCode::Fallback)
    }

    /// A plan: anything a vehicle follows as one ([`StatusCode::is_plan`]: converged, at
    /// the iteration cap, stopped by the budget or replaced by the safety check), not a
    /// fallback and not an unknown status.
    pub fn is_plan(&self) -> bool {
        self.status.is_some_and(StatusCode::is_plan)
    }
}

/// A subscriber of `iupf/trajectory` on a prefix, keeping every trajectory it takes.
#[derive(Debug)]
pub struct TrajectoryWatch {
    sub: Subscriber<TrajectoryMsg>,
    _node: IpcNode,
    /// Everything taken so far, in order.
    pub seen: Vec<Seen>,
}

impl TrajectoryWatch {
    /// Opens the subscriber (a `Role::Client` node on `prefix`).
    ///
    /// # Panics
    ///
    /// If iceoryx2 refuses.
    pub fn new(prefix: &Prefix) -> Self {
        let node = IpcNode::create(prefix, Role::Client).expect("test node");
        let sub = Subscriber::<TrajectoryMsg>::create(&node).expect("trajectory subscriber");
        Self {
            sub,
            _node: node,
            seen: Vec::new(),
        }
    }

    /// Whether a host publishes on the prefix now.
    pub fn host_publishing(&self) -> bool {
        self.sub.peers().publishers > 0
    }

    /// Takes what arrived; returns how many.
    pub fn poll(&mut self) -> usize {
        let mut n = 0;
        while let Ok(Some(r)) = self.sub.receive() {
            let take = r.take_mono_ns();
            let Ok(t) = r.payload() else { continue };
            self.seen.push(Seen {
                host_epoch: t.header.epoch,
                sequence: t.header.sequence,
                answers: (t.answers_epoch, t.answers_sequence),
                status: StatusCode::from_code(t.status),
                reason: FallbackReason::from_code(t.fallback_reason),
                sim_time_ns: t.header.sim_time_ns,
                capture_mono_ns: t.header.capture_mono_ns,
                publish_mono_ns: t.header.publish_mono_ns,
                take_mono_ns: take,
            });
            n += 1;
        }
        n
    }

    /// Polls every millisecond until a trajectory taken from now on satisfies `pred`, or
    /// `timeout`; the first that does.
    pub fn wait_for(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&Seen) -> bool,
    ) -> Option<Seen> {
        let t0 = Instant::now();
        let mut from = self.seen.len();
        loop {
            self.poll();
            if let Some(s) = self.seen[from..].iter().find(|s| pred(s)) {
                return Some(*s);
            }
            from = self.seen.len();
            if t0.elapsed() >= timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// Waits until a host publishes trajectories on the watch's prefix (its trajectory
/// publisher exists), up to `timeout`; whether it does.
pub fn wait_for_host(watch: &TrajectoryWatch, timeout: Duration) -> bool {
    let t0 = Instant::now();
    while !watch.host_publishing() {
        if t0.elapsed() >= timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    true
}

// ---------------------------------------------------------------------------------------
// Serialising the timed tests

/// Serialises the tests of one test binary that measure time (cargo runs the test
/// binaries one after another, the tests of one binary on parallel threads). A test that
/// failed while holding it does not poison it for the others.
pub fn timing_lock() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// `/proc/loadavg` now (its first three fields), or `None`.
pub fn loadavg() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|x| x.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}
