//! `sim-feeder hil` against the real planner-host binary over iceoryx2: lockstep over IPC
//! records exactly what in-process records (every plan's digest, `states.csv`, the field
//! snapshots), with and without faults; SIGINT ends a realtime run cleanly; a missing
//! host binary is a clear error.
//!
//! The binaries: `sim-feeder` is this package's (`CARGO_BIN_EXE_sim-feeder`); planner-host
//! is taken from the same target directory and profile, built there first if missing
//! (`cargo build [--release] -p planner-host`). Every spawned host gets a unique
//! isolation prefix from the feeder, which removes its iceoryx2 files at the end; each
//! test checks that nothing of it is left in `/dev/shm`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn feeder() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sim-feeder"))
}

/// planner-host next to sim-feeder (same target directory and profile), built if missing.
fn host_binary() -> PathBuf {
    let bin_dir = feeder().parent().unwrap().to_path_buf();
    let host = bin_dir.join("planner-host");
    if host.is_file() {
        return host;
    }
    let target = bin_dir.parent().unwrap().to_path_buf();
    let profile = bin_dir.file_name().unwrap().to_string_lossy().into_owned();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut c = Command::new(cargo);
    c.current_dir(root())
        .args(["build", "-p", "planner-host", "--bin", "planner-host"])
        .arg("--target-dir")
        .arg(&target);
    if profile == "release" {
        c.arg("--release");
    }
    eprintln!("hil_ipc: building planner-host: {c:?}");
    let st = c.status().expect("cargo build -p planner-host");
    assert!(st.success(), "cargo build -p planner-host failed: {st}");
    assert!(host.is_file(), "no {} after the build", host.display());
    host
}

fn temp_dir(name: &str) -> PathBuf {
    static N: AtomicU32 = AtomicU32::new(0);
    let d = std::env::temp_dir().join(format!(
        "sim-feeder-hil-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A copy of a shipped scenario, shortened to `seconds`, with extra TOML appended.
fn scenario(dir: &Path, file: &str, seconds: f64, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/scenarios").join(file)).unwrap();
    let mut out = String::new();
    for l in text.lines() {
        if l.trim_start().starts_with("duration_s") {
            out.push_str(&format!("duration_s = {seconds}\n"));
        } else if l.trim_start().starts_with("snapshots_s") {
            continue;
        } else {
            out.push_str(l);
            out.push('\n');
        }
    }
    // Top-level keys must come before the first table: put the snapshots first.
    let out = format!("snapshots_s = [0.0, {seconds}]\n{out}\n{extra}\n");
    let p = dir.join(file);
    std::fs::write(&p, out).unwrap();
    p
}

fn run_feeder(args: &[&str], timeout: Duration) -> (bool, String) {
    let mut child = Command::new(feeder())
        .current_dir(root())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sim-feeder");
    let t0 = Instant::now();
    loop {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

/// Every answer digest (or rejection) of inputs.jsonl, in order, with its sample.
fn answers(dir: &Path) -> Vec<String> {
    read(dir, "inputs.jsonl")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let a = &v["answer"];
            format!(
                "{} {} {} {}",
                v["step"], v["sample"], a["digest"], a["rejected"]
            )
        })
        .collect()
}

fn plan_digests(dir: &Path) -> Vec<String> {
    read(dir, "plans.jsonl")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            // A rejection's message says who refused it; its reason is the same.
            format!("{} {} {}", v["step"], v["digest"], v["answer"]["rejected"])
        })
        .collect()
}

fn prefix_of(dir: &Path) -> String {
    let run: serde_json::Value = serde_json::from_str(&read(dir, "run.json")).unwrap();
    run["ipc"]["prefix"].as_str().unwrap().to_string()
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Runs `scenario` in-process and in lockstep over IPC with `extra` arguments and asserts
/// that both recorded the same bits.
fn lockstep_equals_in_process(name: &str, scenario: &Path, extra: &[&str]) -> serde_json::Value {
    let host = host_binary();
    let work = temp_dir(name);
    let inproc = work.join("in-process");
    let ipc = work.join("lockstep");
    let sc = scenario.to_str().unwrap();
    let mut a = vec!["run", sc, "--in-process", "--out", inproc.to_str().unwrap()];
    a.extend_from_slice(extra);
    let (ok, out) = run_feeder(&a, Duration::from_secs(300));
    assert!(ok, "in-process run failed:\n{out}");
    let mut b = vec![
        "hil",
        sc,
        "--spawn-host",
        "--mode",
        "lockstep",
        "--host-binary",
        host.to_str().unwrap(),
        "--out",
        ipc.to_str().unwrap(),
    ];
    b.extend_from_slice(extra);
    let (ok, out) = run_feeder(&b, Duration::from_secs(600));
    assert!(ok, "hil lockstep run failed:\n{out}");
    assert!(out.contains("(ipc-lockstep)"), "{out}");
    let prefix = prefix_of(&ipc);
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );

    assert_eq!(
        read(&inproc, "states.csv"),
        read(&ipc, "states.csv"),
        "states.csv differs"
    );
    let (x, y) = (plan_digests(&inproc), plan_digests(&ipc));
    assert!(!x.is_empty());
    assert_eq!(x.len(), y.len(), "number of plans");
    for (i, (p, q)) in x.iter().zip(&y).enumerate() {
        assert_eq!(p, q, "plan {i} differs");
    }
    let (x, y) = (answers(&inproc), answers(&ipc));
    for (i, (p, q)) in x.iter().zip(&y).enumerate() {
        assert_eq!(p, q, "input {i} differs");
    }
    assert_eq!(x.len(), y.len(), "number of inputs");
    for f in std::fs::read_dir(inproc.join("fields")).unwrap().flatten() {
        let n = f.file_name();
        let other = ipc.join("fields").join(&n);
        assert!(other.exists(), "no {} over IPC", n.to_string_lossy());
        assert!(
            std::fs::read(f.path()).unwrap() == std::fs::read(&other).unwrap(),
            "fields {} differ",
            n.to_string_lossy()
        );
    }
    // The host's own accounting of the run, and its clean exit.
    let stats: serde_json::Value = serde_json::from_str(&read(&ipc, "host_stats.json")).unwrap();
    let s = &stats["samples"];
    let n = |k: &str| s[k].as_u64().unwrap();
    assert_eq!(
        n("received"),
        n("planned") + n("rejected") + n("superseded") + n("pending"),
        "{stats}"
    );
    let summary: serde_json::Value = serde_json::from_str(&read(&ipc, "summary.json")).unwrap();
    assert_eq!(summary["late_trajectories"], 0);
    assert_eq!(summary["host_exit"], "exited with status 0", "{summary}");
    // replay checks the IPC recording against fresh in-process workspaces.
    let (ok, out) = run_feeder(&["replay", ipc.to_str().unwrap()], Duration::from_secs(300));
    assert!(ok, "replay of the IPC recording:\n{out}");
    let _ = std::fs::remove_dir_all(&work);
    summary
}

#[test]
fn lockstep_over_ipc_records_what_in_process_records() {
    let work = temp_dir("sc");
    let sc = scenario(&work, "lane_change.toml", 15.0, "");
    let s = lockstep_equals_in_process("plain", &sc, &["--seed", "5"]);
    assert_eq!(s["collisions"], 0, "{s}");
    assert_eq!(s["final_lane"], "left", "{s}");
    assert_eq!(s["ipc"]["unanswered"], 0, "{s}");
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn lockstep_over_ipc_carries_the_bodies() {
    // C24: a truck ahead brakes. The host over iceoryx2 plans what the in-process run
    // plans, bit for bit, only if every body crossed the shared memory; and with the
    // truck taken for a car (`hide_bodies`) the plans differ.
    let work = temp_dir("sc");
    let sc = scenario(&work, "truck_brake.toml", 6.0, "");
    let s = lockstep_equals_in_process("bodies", &sc, &["--seed", "2"]);
    assert_eq!(s["collisions"], 0, "{s}");
    assert_eq!(s["ipc"]["unanswered"], 0, "{s}");
    let text = std::fs::read_to_string(&sc).unwrap();
    let hidden = work.join("hidden.toml");
    std::fs::write(
        &hidden,
        text.replace("[noise]", "[sensor]\nhide_bodies = true\n\n[noise]"),
    )
    .unwrap();
    let digests = |scenario: &Path, out: &Path| {
        let (ok, log) = run_feeder(
            &[
                "run",
                scenario.to_str().unwrap(),
                "--in-process",
                "--seed",
                "2",
                "--out",
                out.to_str().unwrap(),
            ],
            Duration::from_secs(300),
        );
        assert!(ok, "{log}");
        plan_digests(out)
    };
    assert_ne!(
        digests(&sc, &work.join("sent")),
        digests(&hidden, &work.join("hidden")),
        "the bodies change the plans"
    );
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn lockstep_with_faults_terminates_and_still_matches_in_process() {
    let work = temp_dir("sc");
    let sc = scenario(&work, "overtaking.toml", 4.0, "");
    let s = lockstep_equals_in_process(
        "faults",
        &sc,
        &[
            "--seed",
            "11",
            "--drop",
            "0.1",
            "--delay",
            "0.1",
            "--delay-steps",
            "2",
            "--duplicate",
            "0.1",
            "--corrupt",
            "0.15",
            "--pause",
            "1.0:0.5",
            "--restart",
            "2.5",
        ],
    );
    assert!(s["rejected_inputs"].as_u64().unwrap() > 0, "{s}");
    assert!(s["ipc"]["host_rejections"].as_u64().unwrap() > 0, "{s}");
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn sigint_ends_a_realtime_run_cleanly_and_stops_the_host() {
    let host = host_binary();
    let work = temp_dir("sigint");
    let out = work.join("rt");
    let sc = root().join("configs/scenarios/lane_change.toml");
    let mut child = Command::new(feeder())
        .current_dir(root())
        .args(["hil", sc.to_str().unwrap(), "--spawn-host", "--out"])
        .arg(&out)
        .arg("--host-binary")
        .arg(&host)
        // Nothing here is timed: keep the host off SCHED_FIFO on a shared machine.
        .args(["--host-arg=--priority=0", "--host-arg=--cpu=-1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the run is under way (run.json is written once the host is up).
    let t0 = Instant::now();
    while !out.join("run.json").exists() && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: kill(2) on our own child's pid, not reaped yet.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let t1 = Instant::now();
    let status = loop {
        if let Ok(Some(s)) = child.try_wait() {
            break s;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(30),
            "sim-feeder did not end after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let o = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(status.code(), Some(130), "{text}");
    let summary: serde_json::Value = serde_json::from_str(&read(&out, "summary.json")).unwrap();
    assert_eq!(summary["terminated_by"], "interrupted", "{summary}");
    assert!(summary["steps"].as_u64().unwrap() < 151, "{summary}");
    assert_eq!(summary["host_exit"], "exited with status 0", "{summary}");
    assert!(out.join("host_stats.json").exists());
    let prefix = prefix_of(&out);
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn a_missing_host_binary_is_a_clear_error() {
    let work = temp_dir("nohost");
    let sc = root().join("configs/scenarios/lane_change.toml");
    let (ok, out) = run_feeder(
        &[
            "hil",
            sc.to_str().unwrap(),
            "--spawn-host",
            "--host-binary",
            "/nonexistent/planner-host",
            "--out",
            work.join("x").to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert!(!ok);
    assert!(
        out.contains("sim-feeder: error: --host-binary /nonexistent/planner-host: no such file"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&work);
}
