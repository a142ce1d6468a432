//! The Python client (`clients/python`) against the real host (issue 7).
//!
//! 1. a venv under the target directory (reused), the client pip-installed into it, which
//!    pulls `iceoryx2==0.10.0` from PyPI; if the package index cannot be reached the test
//!    is recorded as skipped (`record_skip`) and passes, any other failure fails;
//! 2. the release `planner-host` and `iupf-layout` binaries (`cargo build --release`, a
//!    no-op when they are fresh);
//! 3. the client's Python tests: the layout test against `iupf-layout --json`, the
//!    bad-input tests and the port tests;
//! 4. `planner-host --config configs/host.toml --prefix P --trigger periodic` with a
//!    prefix of its own, and `examples/drive.py --cycles 50 --prefix P`, whose last line
//!    `received=N valid=M collisions=K` must show at least 45 valid trajectories and no
//!    collision.
//!
//! The host is stopped and the prefix's files in `/dev/shm` and `/tmp/iceoryx2` removed by
//! guards, on success and on failure alike.

use std::fs::File;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use planner_ipc::{Prefix, PrefixSweep};
use planner_rt::ChildProcess;
use tests::{record_skip, target_dir, unique_prefix, workspace_root};

const TEST: &str = "python_client";
/// Samples the example publishes, and the valid trajectories it must get back.
const CYCLES: u32 = 50;
const MIN_VALID: u32 = 45;

/// Output of a finished (or timed-out) process.
struct Finished {
    status: Option<ExitStatus>,
    stdout: String,
    stderr: String,
}

impl Finished {
    fn ok(&self) -> bool {
        self.status.is_some_and(|s| s.success())
    }

    fn describe(&self, what: &str) -> String {
        let status = self
            .status
            .map_or_else(|| "timed out and was killed".to_string(), |s| s.to_string());
        format!(
            "{what}: {status}\n--- stdout ---\n{}\n--- stderr ---\n{}",
            self.stdout, self.stderr
        )
    }
}

/// Runs `cmd` to completion with its output in files under `dir` (no pipe can fill up),
/// killing it after `timeout`.
fn run(mut cmd: Command, dir: &Path, name: &str, timeout: Duration) -> Finished {
    let out_path = dir.join(format!("{name}.stdout"));
    let err_path = dir.join(format!("{name}.stderr"));
    let out = File::create(&out_path).expect("stdout file");
    let err = File::create(&err_path).expect("stderr file");
    cmd.stdin(Stdio::null()).stdout(out).stderr(err);
    let mut child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {name} ({cmd:?}): {e}"));
    let t0 = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break Some(s),
            Ok(None) if t0.elapsed() > timeout => {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("waiting for {name}: {e}"),
        }
    };
    let read = |p: &Path| {
        let mut s = String::new();
        if let Ok(mut f) = File::open(p) {
            let _ = f.read_to_string(&mut s);
        }
        s
    };
    Finished {
        status,
        stdout: read(&out_path),
        stderr: read(&err_path),
    }
}

/// Whether pip's output says the package index could not be reached (as opposed to a
/// package that does not exist or does not build).
fn index_unreachable(pip_output: &str) -> bool {
    const MARKERS: [&str; 14] = [
        "newconnectionerror",
        "failed to establish a new connection",
        "temporary failure in name resolution",
        "name or service not known",
        "network is unreachable",
        "no route to host",
        "connection refused",
        "connecttimeouterror",
        "readtimeouterror",
        "read timed out",
        "max retries exceeded",
        "proxyerror",
        "connection reset by peer",
        "could not fetch url",
    ];
    let text = pip_output.to_lowercase();
    MARKERS.iter().any(|m| text.contains(m))
}

/// The files pip needs to build the client.
fn client_files(client: &Path) -> Vec<PathBuf> {
    let mut files = vec![
        client.join("pyproject.toml"),
        client.join("README-section.md"),
    ];
    let mut pkg: Vec<PathBuf> = std::fs::read_dir(client.join("iupf_client"))
        .expect("clients/python/iupf_client")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "py"))
        .collect();
    pkg.sort();
    files.extend(pkg);
    files
}

fn copy_client_sources(client: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    for f in client_files(client) {
        let rel = f.strip_prefix(client).expect("a client file");
        let dest = to.join(rel);
        std::fs::create_dir_all(dest.parent().expect("a parent")).expect("client copy");
        std::fs::copy(&f, &dest).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
    }
}

/// A stamp of the client's sources: the venv's install is redone when it changes.
fn sources_stamp(client: &Path) -> String {
    let mut h = DefaultHasher::new();
    for f in &client_files(client) {
        f.file_name().hash(&mut h);
        std::fs::read(f)
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()))
            .hash(&mut h);
    }
    format!("{:016x}", h.finish())
}

enum Venv {
    Ready(PathBuf),
    Skipped(String),
}

/// The venv is shared by the tests of this file, which cargo runs in parallel: one sets
/// it up at a time.
static VENV: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The venv's python with the client installed; reuses the venv and its install.
fn venv_with_client(root: &Path, work: &Path) -> Venv {
    let _one = VENV
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let client = root.join("clients/python");
    let venv = target_dir().join("python-client-venv");
    let python = venv.join("bin/python");
    if !python.exists() {
        let mut c = Command::new(std::env::var("IUPF_PYTHON").unwrap_or_else(|_| "python3".into()));
        c.args(["-m", "venv"]).arg(&venv);
        let r = run(c, work, "venv", Duration::from_secs(300));
        assert!(
            r.ok(),
            "{}",
            r.describe("creating the venv (python3 -m venv) failed")
        );
    }
    let stamp_file = venv.join("iupf-client.stamp");
    let stamp = sources_stamp(&client);
    let installed = std::fs::read_to_string(&stamp_file).is_ok_and(|s| s.trim() == stamp)
        && Command::new(&python)
            .args([
                "-c",
                "import importlib.metadata as m, iupf_client; assert m.version('iceoryx2') == '0.10.0'",
            ])
            .current_dir(work)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
    if !installed {
        let _ = std::fs::remove_file(&stamp_file);
        // pip builds a local project in place: build a copy, the source tree stays clean.
        let src = work.join("client-src");
        copy_client_sources(&client, &src);
        let mut c = Command::new(&python);
        c.args(["-m", "pip", "install", "--no-input"])
            .arg(&src)
            // Environment, not flags: pip's build-dependency subprocess reads it too.
            .env("PIP_RETRIES", "2")
            .env("PIP_DEFAULT_TIMEOUT", "30")
            .env("PIP_DISABLE_PIP_VERSION_CHECK", "1");
        let r = run(c, work, "pip-install", Duration::from_secs(900));
        if !r.ok() {
            return pip_failed(&r);
        }
        std::fs::write(&stamp_file, &stamp).expect("stamp file");
    }
    Venv::Ready(python)
}

fn pip_failed(r: &Finished) -> Venv {
    let all = format!("{}\n{}", r.stdout, r.stderr);
    if index_unreachable(&all) {
        let why = all
            .lines()
            .find(|l| index_unreachable(l))
            .unwrap_or("")
            .trim();
        let why: String = why.chars().take(240).collect();
        Venv::Skipped(format!(
            "pip could not reach the package index to install the client and iceoryx2==0.10.0: {why}"
        ))
    } else {
        panic!(
            "{}",
            r.describe("pip install clients/python failed (not a network failure)")
        );
    }
}

/// Builds the release binaries the test runs (a no-op when they are fresh).
fn release_binaries(root: &Path, work: &Path) -> (PathBuf, PathBuf) {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut c = Command::new(cargo);
    c.current_dir(root).args([
        "build",
        "--release",
        "-p",
        "planner-host",
        "--bin",
        "planner-host",
        "-p",
        "planner-ipc",
        "--bin",
        "iupf-layout",
        "-p",
        "sim-feeder",
        "--bin",
        "sim-feeder",
    ]);
    c.arg("--target-dir").arg(target_dir());
    let r = run(c, work, "cargo-build", Duration::from_secs(1800));
    assert!(
        r.ok(),
        "{}",
        r.describe("cargo build --release -p planner-host -p planner-ipc -p sim-feeder failed")
    );
    let bin = target_dir().join("release");
    (bin.join("planner-host"), bin.join("iupf-layout"))
}

/// `planner-host --config configs/host.toml --prefix NAME --trigger periodic` from the
/// workspace root, a planner-rt `ChildProcess` (stopped with SIGTERM, SIGKILL after 10 s,
/// when dropped), its output in `WORK/host.log`.
fn start_host(binary: &Path, root: &Path, prefix: &str, work: &Path) -> ChildProcess {
    let mut c = Command::new(binary);
    c.current_dir(root)
        .args(["--config", "configs/host.toml", "--prefix", prefix])
        .args(["--trigger", "periodic"]);
    ChildProcess::spawn("python_client: planner-host", c, &work.join("host.log"))
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", binary.display()))
}

/// `received=N valid=M collisions=K` of the example's last line.
fn summary(stdout: &str) -> Option<(u32, u32, u32)> {
    let last = stdout.lines().rev().find(|l| !l.trim().is_empty())?;
    let mut fields = last.split_whitespace();
    let mut value = |key: &str| -> Option<u32> {
        fields
            .next()?
            .strip_prefix(key)?
            .strip_prefix('=')?
            .parse()
            .ok()
    };
    let r = (value("received")?, value("valid")?, value("collisions")?);
    fields.next().is_none().then_some(r)
}

#[test]
fn python_client_drives_the_host() {
    let root = workspace_root();
    let name = unique_prefix("pyclient");
    let work = target_dir().join("python-client").join(&name);
    std::fs::create_dir_all(&work).expect("work directory");

    let python = match venv_with_client(&root, &work) {
        Venv::Ready(p) => p,
        Venv::Skipped(reason) => {
            record_skip(TEST, &reason);
            let _ = std::fs::remove_dir_all(&work);
            return;
        }
    };
    let (host_bin, layout_bin) = release_binaries(&root, &work);

    // The Python tests: layouts against Rust, bad input, ports (prefixes of their own).
    let layout = run(
        {
            let mut c = Command::new(&layout_bin);
            c.arg("--json");
            c
        },
        &work,
        "iupf-layout",
        Duration::from_secs(60),
    );
    assert!(layout.ok(), "{}", layout.describe("iupf-layout --json"));
    let layout_json = work.join("layout.json");
    std::fs::write(&layout_json, &layout.stdout).expect("layout.json");
    let mut c = Command::new(&python);
    // Run from the work directory, so the installed package is tested, not the sources.
    c.current_dir(&work)
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(root.join("clients/python/tests"))
        .env("IUPF_LAYOUT_JSON", &layout_json);
    let unit = run(c, &work, "python-tests", Duration::from_secs(600));
    eprintln!("{}", unit.stderr);
    assert!(
        unit.ok(),
        "{}",
        unit.describe("the client's Python tests failed")
    );
    let closing = unit
        .stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("");
    assert_eq!(
        closing, "OK",
        "every Python test ran and passed (none skipped)"
    );

    // The example against the host; the prefix's files go when the guard is dropped, after
    // the host.
    let files = PrefixSweep::new(Prefix::new(&name).expect("a unique prefix is valid"));
    let mut host = start_host(&host_bin, &root, &name, &work);
    let mut c = Command::new(&python);
    c.current_dir(&work)
        .arg(root.join("clients/python/examples/drive.py"))
        .args(["--cycles", &CYCLES.to_string(), "--prefix", &name]);
    let drive = run(c, &work, "drive", Duration::from_secs(180));
    eprintln!("{}", drive.stdout);
    let host_alive = host.alive();
    // SIGTERM stops the host cleanly (its resources removed, statistics printed).
    let host_status = host.stop(ChildProcess::GRACE);
    let host_log = host.log();
    assert!(
        drive.ok(),
        "{}\n--- host ---\n{host_log}",
        drive.describe("drive.py failed")
    );
    assert!(host_alive, "the host died during the run:\n{host_log}");
    assert!(
        host_status.is_some_and(|s| s.success()),
        "the host did not stop cleanly on SIGTERM ({host_status:?}):\n{host_log}"
    );
    let (received, valid, collisions) = summary(&drive.stdout).unwrap_or_else(|| {
        panic!(
            "drive.py's last line is not `received=N valid=M collisions=K`:\n{}",
            drive.stdout
        )
    });
    assert!(
        valid >= MIN_VALID && valid <= received && received <= CYCLES,
        "{valid} valid of {received} received trajectories for {CYCLES} samples, at least {MIN_VALID} needed:\n{}\n--- host ---\n{host_log}",
        drive.stdout
    );
    assert_eq!(collisions, 0, "collisions:\n{}", drive.stdout);
    drop(host);
    drop(files);
    let _ = std::fs::remove_dir_all(&work);
}

/// SUMO (the `eclipse-sumo` and `libsumo` wheels) in the client's venv, reused; a failed
/// install skips (the wheels exist for few platforms), with pip's last line as reason.
fn venv_with_sumo(python: &Path, work: &Path) -> Result<(), String> {
    venv_with_packages(
        python,
        work,
        "import libsumo, sumo",
        &["eclipse-sumo", "libsumo"],
    )
}

/// `packages` installed in the client's venv unless `imports` already runs there; `Err`
/// with pip's last line when pip cannot install them.
fn venv_with_packages(
    python: &Path,
    work: &Path,
    imports: &str,
    packages: &[&str],
) -> Result<(), String> {
    let _one = VENV
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let have = |p: &Path| {
        Command::new(p)
            .args(["-c", imports])
            .current_dir(work)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if have(python) {
        return Ok(());
    }
    let mut c = Command::new(python);
    c.args(["-m", "pip", "install", "--no-input"])
        .args(packages)
        .env("PIP_RETRIES", "2")
        .env("PIP_DEFAULT_TIMEOUT", "60")
        .env("PIP_DISABLE_PIP_VERSION_CHECK", "1");
    let r = run(c, work, "pip-install-extra", Duration::from_secs(1200));
    if r.ok() && have(python) {
        return Ok(());
    }
    let all = format!("{}\n{}", r.stdout, r.stderr);
    let last = all
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("");
    Err(format!(
        "pip could not install {}: {}",
        packages.join(" and "),
        last.chars().take(240).collect::<String>()
    ))
}

/// The work directory `target/python-client/NAME` and the client's venv with what
/// `install` adds; `None` (the test recorded as skipped under `test`, the directory
/// removed) when pip cannot install either.
fn extra_venv(
    root: &Path,
    name: &str,
    test: &str,
    install: impl Fn(&Path, &Path) -> Result<(), String>,
) -> Option<(PathBuf, PathBuf)> {
    let work = target_dir().join("python-client").join(name);
    std::fs::create_dir_all(&work).expect("work directory");
    let ready = match venv_with_client(root, &work) {
        Venv::Ready(python) => install(&python, &work).map(|()| python),
        Venv::Skipped(reason) => Err(reason),
    };
    match ready {
        Ok(python) => Some((work, python)),
        Err(reason) => {
            record_skip(test, &reason);
            let _ = std::fs::remove_dir_all(&work);
            None
        }
    }
}

/// One short SUMO episode (issue 14): the bridge generates the road, SUMO's traffic at 20
/// vehicles per km and lane, the host plans every step in lockstep, and `sim-feeder
/// metrics` measures the recording. Every sample is answered, the host causes no
/// collision and stays on the road, and nothing of the prefix is left.
#[test]
fn sumo_episode_is_driven_by_the_host_and_measured() {
    let root = workspace_root();
    let name = unique_prefix("sumo");
    let Some((work, python)) = extra_venv(&root, &name, "sumo_episode", venv_with_sumo) else {
        return;
    };
    let (host_bin, _) = release_binaries(&root, &work);
    let feeder = host_bin.with_file_name("sim-feeder");
    assert!(
        feeder.exists(),
        "{}: build it with cargo build --release",
        feeder.display()
    );
    let out = work.join("episode");
    let mut c = Command::new(&python);
    c.current_dir(&root)
        .arg(root.join("clients/python/examples/sumo_episode.py"))
        .args(["--density", "20", "--seed", "3", "--duration-s", "10"])
        .args(["--warmup-s", "5", "--prefix", &name, "--out"])
        .arg(&out)
        .arg("--host-binary")
        .arg(&host_bin)
        .arg("--sim-feeder")
        .arg(&feeder);
    let r = run(c, &work, "sumo-episode", Duration::from_secs(600));
    let host_log = std::fs::read_to_string(out.join("host.log")).unwrap_or_default();
    assert!(
        r.ok(),
        "{}\n--- host ---\n{host_log}",
        r.describe("sumo_episode.py failed")
    );
    let s = tests::read_json(&out.join("summary.json"));
    let counts = &s["planner_status_counts"];
    let answered: u64 = planner_core::wire::StatusCode::ALL
        .iter()
        .map(|k| counts[k.name()].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(s["steps"], 101, "{s}");
    assert_eq!(answered, 100, "every sample answered: {s}");
    assert_eq!(counts["fallback"], 0, "{s}\n--- host ---\n{host_log}");
    assert_eq!(s["collisions_at_fault"], 0, "{s}");
    assert_eq!(s["time_off_road_s"], 0.0, "{s}");
    // The script swept its prefix after stopping the host (what is left is removed here
    // either way, so that a failure leaves nothing behind).
    let full = format!("iupf_{name}_");
    let left = tests::prefix_files(&full);
    tests::sweep_prefix(&full);
    let _ = std::fs::remove_dir_all(&work);
    assert!(left.is_empty(), "left of the prefix: {left:?}");
}

/// The CommonRoad packages of the round trip (issue 14), pinned: the drivability checker
/// 2025.4 does not import with commonroad-io 2026.1.
const COMMONROAD: [&str; 2] = [
    "commonroad-io==2024.3",
    "commonroad-drivability-checker==2025.4.0",
];

/// A run of `sim-feeder` (its binary beside planner-host's), `what` in failures.
fn feeder(bin: &Path, root: &Path, args: &[&str], work: &Path, what: &str) {
    let mut c = Command::new(bin);
    c.current_dir(root).args(args);
    let r = run(c, work, what, Duration::from_secs(600));
    assert!(r.ok(), "{}", r.describe(what));
}

/// Rewrites `states.csv` of `dir` row by row: `edit(header, fields)` may change a row's
/// fields (the header names the columns).
fn edit_states(dir: &Path, edit: impl Fn(&[&str], &mut Vec<String>)) {
    let path = dir.join("states.csv");
    let text = std::fs::read_to_string(&path).expect("states.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let mut out = header.join(",") + "\n";
    for line in lines {
        let mut f: Vec<String> = line.split(',').map(str::to_string).collect();
        edit(&header, &mut f);
        out += &(f.join(",") + "\n");
    }
    std::fs::write(&path, out).expect("states.csv written");
}

/// The CommonRoad round trip (issue 14): `commonroad_bridge export` writes a recording as
/// a CommonRoad scenario and solution, and CommonRoad's own collision checker and road
/// boundary (`commonroad_bridge check --summary`) agree with `summary.json` of the
/// metrics, on three recordings: the paper's lane change as recorded (no contact, on the
/// road), the same recording edited so that the host drifts over the left edge (off the
/// road from one step on, with its heading) and so that the slow leader sits on the
/// host's body for 11 steps (one contact), and with the leader made a 16.5 m truck put
/// where only a truck's body touches the host (one contact, C24), measured again by
/// `sim-feeder metrics`; the truck's body survives export and import. The
/// way back: `commonroad_bridge import` makes the exported lane change a sim-feeder
/// scenario again, whose traffic replays the recording (every traffic position within
/// 1 mm of the recorded one, whatever the host does). A bent lanelet and a directory
/// without `states.csv` are refused with errors that name them.
#[test]
fn commonroad_round_trip_agrees_with_the_metrics() {
    let root = workspace_root();
    let name = unique_prefix("cr");
    let with_cr = |python: &Path, work: &Path| {
        let imports = "import commonroad_dc.pycrcc, commonroad.common.solution";
        venv_with_packages(python, work, imports, &COMMONROAD)
    };
    let Some((work, python)) = extra_venv(&root, &name, "commonroad_round_trip", with_cr) else {
        return;
    };
    let (host_bin, _) = release_binaries(&root, &work);
    let bin = host_bin.with_file_name("sim-feeder");
    assert!(
        bin.exists(),
        "{}: build it with cargo build --release",
        bin.display()
    );
    let bridge = |args: &[&str], what: &str| {
        let mut c = Command::new(&python);
        c.current_dir(&root)
            .args(["-m", "iupf_client.commonroad_bridge"])
            .args(args);
        run(c, &work, what, Duration::from_secs(300))
    };
    let path = |p: &Path| p.to_str().expect("a UTF-8 path").to_string();
    // Export and check one recording; returns summary.json's collisions and time off road.
    let round_trip = |rec: &Path, what: &str| -> (u64, f64) {
        let out = work.join(format!("{what}-cr"));
        let r = bridge(
            &["export", &path(rec), &path(&out)],
            &format!("{what}-export"),
        );
        assert!(r.ok(), "{}", r.describe("commonroad_bridge export"));
        let meta = tests::read_json(&out.join("export.json"));
        let scen = out.join(meta["scenario"].as_str().expect("scenario"));
        let sol = out.join(meta["solution"].as_str().expect("solution"));
        let summary = rec.join("summary.json");
        let r = bridge(
            &[
                "check",
                &path(&scen),
                &path(&sol),
                "--summary",
                &path(&summary),
            ],
            &format!("{what}-check"),
        );
        assert!(
            r.ok(),
            "{what}: CommonRoad disagrees with summary.json\n{}",
            r.describe("commonroad_bridge check")
        );
        let s = tests::read_json(&summary);
        (
            s["collisions"].as_u64().expect("collisions"),
            s["time_off_road_s"].as_f64().expect("time_off_road_s"),
        )
    };

    let rec = work.join("lane_change");
    let args = ["run", "lane_change", "--seed", "3", "--out", &path(&rec)];
    feeder(&bin, &root, &args, &work, "sim-feeder-run");
    assert_eq!(round_trip(&rec, "as-recorded"), (0, 0.0));

    // The host drifts left from step 61 at 0.3 m/s more than it did, angled by it (about
    // 3 m at the end, over the edge at 5.625 m), and vehicle 1 is put on the host's body
    // (2 m ahead, 0.5 m to the side) at steps 100-110, whatever the run did.
    let edited = work.join("edited");
    copy_dir(&rec, &edited);
    let _ = std::fs::remove_file(edited.join("summary.json"));
    let host_at = std::cell::RefCell::new(std::collections::HashMap::new());
    edit_states(&edited, |h, f| {
        let col = |n: &str| h.iter().position(|c| *c == n).expect("a column");
        let (step, id, role) = (col("step"), col("id"), col("role"));
        let (s, d, vd) = (col("s"), col("d"), col("vd"));
        let k: i64 = f[step].parse().expect("step");
        let num = |f: &Vec<String>, i: usize| -> f64 { f[i].parse().expect("a number") };
        if f[role] == "host" {
            if k > 60 {
                let shift = 0.03 * (k - 60) as f64;
                f[d] = format!("{}", num(f, d) + shift);
                f[vd] = format!("{}", num(f, vd) + 0.3);
            }
            host_at
                .borrow_mut()
                .insert(k, (num(f, s), num(f, d), f[vd].clone()));
        } else if f[id] == "1" && (100..=110).contains(&k) {
            let (hs, hd, hvd) = host_at
                .borrow()
                .get(&k)
                .cloned()
                .expect("the host's row comes first in each step");
            f[s] = format!("{}", hs + 2.0);
            f[d] = format!("{}", hd + 0.5);
            f[vd] = hvd;
        }
    });
    feeder(
        &bin,
        &root,
        &["metrics", &path(&edited)],
        &work,
        "sim-feeder-metrics",
    );
    let (collisions, off_road) = round_trip(&edited, "edited");
    assert_eq!(collisions, 1, "the edit puts vehicle 1 on the host once");
    assert!(
        off_road > 0.0 && off_road < 9.0,
        "the edit takes the host over the edge after step 60: {off_road} s"
    );

    // Bodies (C24): vehicle 1 made a 16.5 m x 2.55 m truck and put 9 m ahead of the host,
    // centre to centre, at steps 120-125: clear of a 4.8 m car (4.2 m between them),
    // touching the truck (half lengths 10.65 m). Both the metrics and CommonRoad (with
    // the truck's rectangle in the export) count the one contact.
    let truck = work.join("truck");
    copy_dir(&rec, &truck);
    let _ = std::fs::remove_file(truck.join("summary.json"));
    let host_now = std::cell::RefCell::new(std::collections::HashMap::new());
    edit_states(&truck, |h, f| {
        let col = |n: &str| h.iter().position(|c| *c == n).expect("a column");
        let (step, id, role) = (col("step"), col("id"), col("role"));
        let (s, d, vd) = (col("s"), col("d"), col("vd"));
        let (length, width) = (col("length"), col("width"));
        let k: i64 = f[step].parse().expect("step");
        if f[role] == "host" {
            host_now
                .borrow_mut()
                .insert(k, (f[s].clone(), f[d].clone(), f[vd].clone()));
        } else if f[id] == "1" {
            (f[length], f[width]) = ("16.5".into(), "2.55".into());
            if (120..=125).contains(&k) {
                let (hs, hd, hvd) = host_now.borrow().get(&k).cloned().expect("host first");
                let hs: f64 = hs.parse().expect("s");
                f[s] = format!("{}", hs + 9.0);
                (f[d], f[vd]) = (hd, hvd);
            }
        }
    });
    feeder(
        &bin,
        &root,
        &["metrics", &path(&truck)],
        &work,
        "sim-feeder-metrics-truck",
    );
    assert_eq!(
        round_trip(&truck, "truck").0,
        1,
        "the truck's body touches once"
    );
    let meta = tests::read_json(&work.join("truck-cr").join("export.json"));
    let xml = work
        .join("truck-cr")
        .join(meta["scenario"].as_str().expect("scenario"));
    let toml = work.join("truck.toml");
    let r = bridge(&["import", &path(&xml), &path(&toml)], "import-truck");
    assert!(r.ok(), "{}", r.describe("commonroad_bridge import (truck)"));
    let text = std::fs::read_to_string(&toml).expect("imported");
    assert!(
        text.contains("id = 1001\nstyle = \"cooperative\"")
            && text.contains("length = 16.5\nwidth = 2.55"),
        "the truck keeps its body through the round trip:\n{text}"
    );

    // Import: the exported lane change back as a sim-feeder scenario, run: its traffic
    // replays the recorded one (non-reactive), whatever the host does now.
    let exported = work.join("as-recorded-cr");
    let meta = tests::read_json(&exported.join("export.json"));
    let xml = exported.join(meta["scenario"].as_str().expect("scenario"));
    let toml = work.join("imported.toml");
    let r = bridge(&["import", &path(&xml), &path(&toml)], "import");
    assert!(r.ok(), "{}", r.describe("commonroad_bridge import"));
    let replayed = work.join("replayed");
    let args = [
        "run",
        &path(&toml),
        "--seed",
        "3",
        "--out",
        &path(&replayed),
    ];
    feeder(&bin, &root, &args, &work, "sim-feeder-run-imported");
    let rows = |dir: &Path| -> Vec<(u64, u32, String, f64, f64)> {
        let text = std::fs::read_to_string(dir.join("states.csv")).expect("states.csv");
        let mut lines = text.lines();
        let h: Vec<&str> = lines.next().expect("header").split(',').collect();
        let col = |n: &str| h.iter().position(|c| *c == n).expect("a column");
        let (k, id, role, s, d) = (col("step"), col("id"), col("role"), col("s"), col("d"));
        lines
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                let num = |i: usize| -> f64 { f[i].parse().expect("a number") };
                (
                    f[k].parse().expect("step"),
                    f[id].parse().expect("id"),
                    f[role].to_string(),
                    num(s),
                    num(d),
                )
            })
            .collect()
    };
    let (before, after) = (rows(&rec), rows(&replayed));
    assert_eq!(before.len(), after.len(), "every vehicle at every step");
    // The export's road starts 100 m behind the rearmost position: s shifts by that.
    let shift = before[0].3 - after[0].3;
    let mut worst = 0.0f64;
    for (a, b) in before.iter().zip(&after) {
        assert_eq!((a.0, a.1 + 1000, &a.2), (b.0, b.1, &b.2), "the same rows");
        if a.0 == 0 || a.2 == "traffic" {
            worst = worst.max((a.3 - shift - b.3).abs()).max((a.4 - b.4).abs());
        }
    }
    assert!(
        worst < 1e-3,
        "the start and the replayed traffic are where they were recorded: {worst} m off"
    );
    // A lanelet that is not straight (its first left vertex moved) is refused by name.
    let text = std::fs::read_to_string(&xml).expect("the export");
    let at = text.find("<y>").expect("a y") + 3;
    let end = at + text[at..].find("</y>").expect("</y>");
    let bent = work.join("bent.xml");
    std::fs::write(&bent, format!("{}2.5{}", &text[..at], &text[end..])).expect("bent");
    let out_toml = work.join("bent.toml");
    let r = bridge(&["import", &path(&bent), &path(&out_toml)], "import-bent");
    assert_eq!(
        r.status.and_then(|s| s.code()),
        Some(2),
        "{}",
        r.describe("bent")
    );
    assert!(
        r.stderr.contains("lanelet 1 is not straight"),
        "{}",
        r.stderr
    );
    assert!(!out_toml.exists(), "nothing written for a refused scenario");

    // A directory without states.csv: refused, the file named, nothing written.
    let bare = work.join("bare");
    std::fs::create_dir_all(&bare).expect("bare");
    std::fs::copy(rec.join("run.json"), bare.join("run.json")).expect("run.json");
    std::fs::copy(rec.join("scenario.toml"), bare.join("scenario.toml")).expect("toml");
    let out = work.join("bare-cr");
    let r = bridge(&["export", &path(&bare), &path(&out)], "bare-export");
    assert_eq!(
        r.status.and_then(|s| s.code()),
        Some(2),
        "{}",
        r.describe("bare")
    );
    assert!(r.stderr.contains("states.csv: missing"), "{}", r.stderr);
    assert!(!out.exists(), "nothing written for a refused recording");
    let _ = std::fs::remove_dir_all(&work);
}

/// Copies the files of `from` (not its subdirectories) into a new `to`.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("copy target");
    for e in std::fs::read_dir(from).expect("recording").flatten() {
        if e.path().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
        }
    }
}

#[test]
fn summary_line_is_parsed_strictly() {
    assert_eq!(
        summary("x\nreceived=50 valid=49 collisions=0\n"),
        Some((50, 49, 0))
    );
    assert_eq!(summary("received=50 valid=49 collisions=0 extra"), None);
    assert_eq!(summary("received=50 valid=49"), None);
    assert_eq!(summary("valid=49 received=50 collisions=0"), None);
    assert_eq!(summary(""), None);
}

#[test]
fn network_failures_are_told_from_other_pip_failures() {
    assert!(index_unreachable(
        "WARNING: Retrying (Retry(total=1)) after connection broken by 'NewConnectionError(...: Failed to establish a new connection: [Errno -3] Temporary failure in name resolution')'"
    ));
    assert!(!index_unreachable(
        "ERROR: Could not find a version that satisfies the requirement iceoryx2==99 (from versions: 0.9.0, 0.10.0)"
    ));
    assert!(!index_unreachable("error: invalid pyproject.toml"));
}
