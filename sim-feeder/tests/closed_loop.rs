//! Closed-loop tests of the feeder, in-process: determinism, replay, workspace reuse,
//! faults, the host's stop without trajectories, batches and their merge, the shipped
//! scenarios.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use planner_core::wire::{Trajectory, VehicleStates};
use sim_feeder::batch::{self, BatchOptions};
use sim_feeder::link::{Collected, LinkError, PlannerInstance, PlannerLink, Transport};
use sim_feeder::metrics::Summary;
use sim_feeder::recorder::{RecordLevel, Recorder};
use sim_feeder::scenario::{FaultSpec, Scenario};
use sim_feeder::sim::{RunSpec, TrafficMode, run, run_in_process};

fn scenarios() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
}

fn temp_dir(name: &str) -> PathBuf {
    static N: AtomicU32 = AtomicU32::new(0);
    let d = std::env::temp_dir().join(format!(
        "sim-feeder-test-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A spec of `file` shortened to `seconds`.
fn spec(file: &str, seconds: f64, seed: u64) -> RunSpec {
    let mut scenario = Scenario::load(&scenarios().join(file)).unwrap();
    scenario.duration_s = seconds;
    scenario.steps = (seconds / f64::from(scenario.dt)).round() as usize;
    scenario.snapshot_steps = vec![0, scenario.steps];
    let base = planner_core::PlannerConfig::default();
    let config = sim_feeder::planner_config::resolve(
        &base,
        &scenario,
        planner_core::wire::PlannerKind::Iupf,
        "defaults",
    )
    .unwrap();
    let faults = scenario.faults.clone();
    RunSpec {
        scenario,
        seed,
        config,
        traffic: TrafficMode::Idm,
        faults,
    }
}

fn run_to(
    spec: &RunSpec,
    dir: Option<&Path>,
    host: &mut PlannerInstance,
) -> (Summary, Vec<(String, Option<sim_feeder::digest::Digest>)>) {
    let level = if dir.is_some() {
        RecordLevel::Full
    } else {
        RecordLevel::None
    };
    let mut rec = Recorder::new(dir, level).unwrap();
    let mut pool = Vec::new();
    let s = run_in_process(spec, host, &mut pool, &mut rec).unwrap();
    (s, rec.digests)
}

fn record(spec: &RunSpec, dir: &Path, host: &mut PlannerInstance) -> Summary {
    let mut rec = Recorder::new(Some(dir), RecordLevel::Full).unwrap();
    let info = serde_json::json!({ "planner": spec.config.planner.name(), "seed": spec.seed });
    rec.write_json("run.json", &info).unwrap();
    rec.write_file("scenario.toml", &spec.scenario.text)
        .unwrap();
    let mut pool = Vec::new();
    let s = run_in_process(spec, host, &mut pool, &mut rec).unwrap();
    rec.write_json("summary.json", &s).unwrap();
    s
}

#[test]
fn same_seed_same_bits_other_seed_other_noise_and_reuse_equals_fresh() {
    let a = spec("lane_change.toml", 2.0, 7);
    let mut host = PlannerInstance::new(&a.config).unwrap();
    let d1 = temp_dir("det1");
    let d2 = temp_dir("det2");
    let s1 = record(&a, &d1, &mut host);
    // The same workspace, reset, after a run with another seed, gives the same bits as
    // the first run (and as a fresh workspace: replay below).
    let mut b = a.clone();
    b.seed = 8;
    let (s_other, dig_other) = run_to(&b, None, &mut host);
    let s2 = record(&a, &d2, &mut host);
    let untimed = |s: &Summary| Summary {
        compute_ms: Default::default(),
        ..s.clone()
    };
    assert_eq!(untimed(&s1), untimed(&s2));
    for f in [
        "states.csv",
        "plans.jsonl",
        "predictions.jsonl",
        "inputs.jsonl",
        "events.jsonl",
    ] {
        let x = std::fs::read(d1.join(f)).unwrap();
        let y = std::fs::read(d2.join(f)).unwrap();
        assert!(x == y, "{f} differs between two runs of one seed");
    }
    let (_, dig1) = run_to(&a, None, &mut host);
    assert_ne!(dig1, dig_other, "another seed, other noise, other plans");
    assert_ne!(s1.mean_speed_mps, s_other.mean_speed_mps);
    let states = std::fs::read_to_string(d1.join("states.csv")).unwrap();
    assert_eq!(
        states.lines().count(),
        1 + 21 * 4,
        "header + 21 steps x 4 vehicles"
    );
    // Replay through fresh workspaces: every output bit-identical.
    let r = sim_feeder::replay::replay(&d1).unwrap();
    assert_eq!(r.first_difference, None);
    assert_eq!(r.replayed, 21);
    // A tampered digest is found and named.
    let inputs = std::fs::read_to_string(d1.join("inputs.jsonl")).unwrap();
    let mut lines: Vec<String> = inputs.lines().map(String::from).collect();
    let mut v: serde_json::Value = serde_json::from_str(&lines[5]).unwrap();
    v["answer"]["digest"]["controls"] = serde_json::json!("0000000000000000");
    lines[5] = v.to_string();
    std::fs::write(d1.join("inputs.jsonl"), lines.join("\n") + "\n").unwrap();
    let r = sim_feeder::replay::replay(&d1).unwrap();
    let diff = r.first_difference.expect("a difference");
    assert!(
        diff.starts_with("step 5 (input #5") && diff.contains("field `controls`"),
        "{diff}"
    );
    for d in [d1, d2] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn faults_are_recorded_rejected_and_still_replay_bit_identically() {
    let mut a = spec("lane_change.toml", 3.0, 3);
    a.faults = FaultSpec {
        drop: 0.1,
        delay: 0.1,
        delay_steps: 2,
        duplicate: 0.1,
        corrupt: 0.15,
        pause: vec![sim_feeder::scenario::Pause {
            at_s: 1.0,
            duration_s: 0.5,
        }],
        restart: vec![sim_feeder::scenario::Restart { at_s: 2.0 }],
    };
    let mut host = PlannerInstance::new(&a.config).unwrap();
    let d = temp_dir("faults");
    let s = record(&a, &d, &mut host);
    assert!(
        s.rejected_inputs > 0,
        "corrupted and late samples are rejected: {s:?}"
    );
    let events = std::fs::read_to_string(d.join("events.jsonl")).unwrap();
    for kind in [
        "\"drop\"",
        "\"corrupt\"",
        "\"pause\"",
        "\"resume\"",
        "\"restart\"",
        "rejected_input",
    ] {
        assert!(events.contains(kind), "no {kind} event in\n{events}");
    }
    let r = sim_feeder::replay::replay(&d).unwrap();
    assert_eq!(r.first_difference, None);
    let _ = std::fs::remove_dir_all(d);
}

/// A planner that never answers.
struct Silent;
impl PlannerLink for Silent {
    fn publish(&mut self, _: &VehicleStates) -> Result<(), LinkError> {
        Ok(())
    }
    fn collect(&mut self, _: &mut Trajectory) -> Result<Collected, LinkError> {
        Ok(Collected::default())
    }
    fn transport(&mut self) -> Option<&mut dyn Transport> {
        Some(self)
    }
}
impl Transport for Silent {
    fn name(&self) -> &'static str {
        "silent"
    }
}

#[test]
fn without_trajectories_the_host_stops_in_lane_and_records_the_incident() {
    let a = spec("lane_change.toml", 15.0, 1);
    let d = temp_dir("silent");
    let mut rec = Recorder::new(Some(&d), RecordLevel::Full).unwrap();
    let s = run(&a, Silent, &mut Vec::new(), &mut rec).unwrap();
    assert_eq!(s.host_stop_incidents, 1);
    assert_eq!(s.host_stop_steps, 150);
    assert_eq!(s.link, "silent");
    assert_eq!(
        s.planner_status_counts.converged + s.planner_status_counts.fallback,
        0
    );
    let states = std::fs::read_to_string(d.join("states.csv")).unwrap();
    let last_host = states.lines().rfind(|l| l.contains(",host,")).unwrap();
    let cols: Vec<&str> = last_host.split(',').collect();
    let (dd, v): (f32, f32) = (cols[6].parse().unwrap(), cols[7].parse().unwrap());
    assert!(v < 0.5, "stopped: {v}");
    assert!(dd.abs() < 0.3, "in lane: {dd}");
    let events = std::fs::read_to_string(d.join("events.jsonl")).unwrap();
    assert!(events.contains("host_stop_in_lane"));
    assert!(events.contains("fields_unavailable"));
    assert!(s.max_abs_jerk <= 3.0 + 1e-6);
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn batch_shards_merge_into_the_whole_batch() {
    let a = spec("lane_change.toml", 1.0, 0);
    let run_info = serde_json::json!({ "planner": "iupf" });
    let opts = |seeds: Vec<u64>, out: PathBuf, jobs: usize| BatchOptions {
        seeds,
        jobs,
        out,
        record_full: false,
        progress: false,
        shard: String::new(),
        run_info: run_info.clone(),
        seed_files: vec![],
    };
    let whole = temp_dir("whole");
    let s0 = temp_dir("shard0");
    let s1 = temp_dir("shard1");
    let merged = temp_dir("merged");
    let all = batch::run_batch(
        &a,
        &opts(batch::shard_seeds(0..4, (0, 1)), whole.clone(), 2),
    )
    .unwrap();
    batch::run_batch(&a, &opts(batch::shard_seeds(0..4, (0, 2)), s0.clone(), 1)).unwrap();
    batch::run_batch(&a, &opts(batch::shard_seeds(0..4, (1, 2)), s1.clone(), 1)).unwrap();
    let m = batch::merge(&[s0.clone(), s1.clone()], &merged).unwrap();
    assert_eq!(all["seeds"], serde_json::json!([0, 1, 2, 3]));
    assert_eq!(m["seeds"], all["seeds"]);
    // Compute times differ between runs: compare every other metric.
    let strip = |v: &serde_json::Value| {
        let mut m = v["metrics"].as_object().unwrap().clone();
        m.retain(|k, _| !k.starts_with("compute_ms"));
        m
    };
    assert_eq!(strip(&m), strip(&all));
    assert!(all["metrics"]["collided"]["rate"].is_number());
    assert!(all["metrics"]["mean_speed_mps"]["p50"].is_number());
    assert!(merged.join("seed-3/summary.json").exists());
    // The same seed in two shards is an error naming both.
    let e = format!(
        "{:#}",
        batch::merge(&[s0.clone(), s0.clone()], &temp_dir("dup")).unwrap_err()
    );
    assert!(e.contains("seed 0 is in both"), "{e}");
    for d in [whole, s0, s1, merged] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn iupf_traffic_plans_every_vehicle_and_replays() {
    let mut a = spec("overtaking.toml", 1.0, 2);
    a.traffic = TrafficMode::Iupf;
    let mut host = PlannerInstance::new(&a.config).unwrap();
    let d = temp_dir("iupf");
    let s = record(&a, &d, &mut host);
    assert_eq!(s.traffic, "iupf");
    let r = sim_feeder::replay::replay(&d).unwrap();
    assert_eq!(r.first_difference, None);
    assert_eq!(r.instances, 4, "the host and three traffic planners");
    assert_eq!(r.replayed, 4 * 11);
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn shipped_scenarios_load_and_the_paper_ones_are_section_8() {
    // Every file shipped, not a list that a new scenario could be missing from.
    let mut files: Vec<PathBuf> = std::fs::read_dir(scenarios())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 11, "{files:?}");
    for f in &files {
        let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e:#}", f.display()));
        for seed in [0, 1, 199] {
            let v = s.vehicles_for_seed(seed).unwrap();
            assert!(v.len() <= 64, "{}", f.display());
        }
    }
    // The capacity scenario fills the wire; the standing cars stand from t = 0.
    let d64 = Scenario::load(&scenarios().join("dense64.toml")).unwrap();
    assert_eq!(d64.vehicles_for_seed(7).unwrap().len(), 64);
    let stopped = Scenario::load(&scenarios().join("stopped_both_blocked.toml")).unwrap();
    let standing = stopped
        .vehicles
        .iter()
        .filter(|v| {
            v.state[2] == 0.0 && v.desired_speed == sim_feeder::scenario::STANDING_DESIRED_SPEED
        })
        .count();
    assert_eq!(standing, 2);
    for (f, slow) in [
        ("lane_change.toml", [270.0, 0.0]),
        ("overtaking.toml", [270.0, -3.75]),
    ] {
        let s = Scenario::load(&scenarios().join(f)).unwrap();
        assert_eq!(
            (
                s.duration_s,
                s.dt,
                s.sigma_w,
                s.road_length_m,
                s.road.lanes,
                s.road.lane_width
            ),
            (15.0, 0.1, 0.05, 800.0, 3, 3.75)
        );
        let v = &s.vehicles;
        assert_eq!(v.len(), 4);
        let host = &v[s.host_index()];
        assert_eq!(
            (host.style, host.state[0], host.state[1], host.state[2]),
            (planner_core::wire::StyleCode::Cooperative, 200.0, 0.0, 22.0)
        );
        let find = |style, s0: f32| {
            v.iter()
                .find(|x| x.style == style && x.state[0] == s0)
                .unwrap()
        };
        use planner_core::wire::StyleCode::{Aggressive, Conservative};
        let c = find(Conservative, slow[0]);
        assert_eq!((c.state[1], c.state[2]), (slow[1], 15.0));
        let behind = find(Aggressive, 170.0);
        assert_eq!((behind.state[1], behind.state[2]), (-3.75, 25.0));
        let ahead = find(Aggressive, 250.0);
        assert_eq!((ahead.state[1], ahead.state[2]), (3.75, 30.0));
    }
    let dense = Scenario::load(&scenarios().join("dense.toml")).unwrap();
    let a = dense.vehicles_for_seed(1).unwrap();
    let b = dense.vehicles_for_seed(2).unwrap();
    assert_eq!(a.len(), 41);
    assert_ne!(a, b);
}
