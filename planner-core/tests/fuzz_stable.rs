//! The stable fuzz harness (no nightly): seeded ChaCha bytes through the inputs and
//! invariants of `tests/fuzzing/` (the same code the cargo-fuzz targets in `fuzz/` run),
//! after the seeds of `fuzz/seeds/`. Part of `cargo test`; see `docs/fuzzing.md`.
//!
//! | variable | default | meaning |
//! | --- | --- | --- |
//! | `FUZZ_GATE_INPUTS` | 1000000 | headers through the gate (the `validate` samples come on top) |
//! | `FUZZ_PLANS` | 1000 | `plan_into` calls |
//! | `FUZZ_SEED` | 1 | ChaCha seed (a campaign's processes use different seeds) |
//! | `FUZZ_PLANNERS` | all | planners of the plan test, e.g. `iupf,lattice` |
//! | `FUZZ_REPORT` | none | a file the figures are written to as JSON (one per test, suffixed) |
//! | `FUZZ_REPLAY` | none | one input file to run instead of the seeds and the random inputs (absolute path) |
//!
//! A failing input is written to `$CARGO_TARGET_TMPDIR/fuzz-failures/` in the target's byte
//! format: `cargo +nightly fuzz run <target> <file>` replays it, and so does this harness
//! with `FUZZ_REPLAY=<file>`.

mod fuzzing;

use fuzzing::gate::{self, GateStats};
use fuzzing::plan::{self, PlanStats};
use fuzzing::{Kind, Violation, seeds};
use planner_core::Planner;
use planner_core::admission::RejectReason;
use planner_core::config::PlannerConfig;
use planner_core::wire::{PlannerKind, Trajectory};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .map(|v| {
            v.replace('_', "")
                .parse()
                .unwrap_or_else(|_| panic!("{name}={v}: not a number"))
        })
        .unwrap_or(default)
}

fn planners() -> Vec<PlannerKind> {
    match std::env::var("FUZZ_PLANNERS") {
        Ok(v) if !v.is_empty() && v != "all" => v
            .split(',')
            .map(|n| {
                PlannerKind::from_name(n.trim()).unwrap_or_else(|| panic!("FUZZ_PLANNERS: {n}?"))
            })
            .collect(),
        _ => PlannerKind::ALL.to_vec(),
    }
}

fn seeds_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/seeds")
}

fn failures_dir() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures")
}

/// Failures by kind, the first few and the first of each kind kept with their input.
#[derive(Default)]
struct Failures {
    count: BTreeMap<Kind, u64>,
    first: Vec<String>,
}

impl Failures {
    fn record(&mut self, target: &str, label: &str, v: Violation, input: &[u8]) {
        let n = self.count.entry(v.kind).or_default();
        *n += 1;
        if self.first.len() < 8 || *n == 1 {
            let dir = failures_dir();
            let _ = std::fs::create_dir_all(&dir);
            let file = dir.join(format!("{target}-{label}.bin"));
            let _ = std::fs::write(&file, input);
            self.first
                .push(format!("{target} {label}: {v} (input: {})", file.display()));
        }
    }

    fn total(&self) -> u64 {
        self.count.values().sum()
    }

    fn counts(&self) -> serde_json::Value {
        Kind::ALL
            .iter()
            .map(|k| {
                (
                    k.name().to_string(),
                    self.count.get(k).copied().unwrap_or(0).into(),
                )
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    }
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

fn report(name: &str, value: serde_json::Value) {
    println!("{name}: {}", serde_json::to_string_pretty(&value).unwrap());
    if let Ok(path) = std::env::var("FUZZ_REPORT") {
        let path = format!("{path}.{name}.json");
        std::fs::write(&path, serde_json::to_string_pretty(&value).unwrap() + "\n")
            .unwrap_or_else(|e| panic!("{path}: {e}"));
    }
}

fn reasons(counts: &[u64; RejectReason::COUNT]) -> serde_json::Value {
    RejectReason::ALL
        .iter()
        .filter(|r| counts[r.index()] > 0)
        .map(|r| (r.name().to_string(), counts[r.index()].into()))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// The seeds of `target`: the generated ones (`tests/fuzzing/seeds.rs`), then every other
/// file of `fuzz/seeds/<target>/` (inputs the fuzzers found, kept as they were).
fn seed_inputs(target: &str, generated: Vec<(&'static str, Vec<u8>)>) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = generated
        .into_iter()
        .map(|(n, b)| (n.to_string(), b))
        .collect();
    let mut found: Vec<_> = std::fs::read_dir(seeds_dir().join(target))
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    found.sort();
    for f in found {
        let name = f.file_name().unwrap().to_string_lossy().to_string();
        if !v.iter().any(|(n, _)| *n == name) {
            v.push((name, std::fs::read(&f).unwrap()));
        }
    }
    v
}

/// The inputs to run: the replay file if one is given, else the seeds then ChaCha bytes.
fn replay() -> Option<Vec<u8>> {
    std::env::var("FUZZ_REPLAY")
        .ok()
        .map(|f| std::fs::read(&f).unwrap_or_else(|e| panic!("{f}: {e}")))
}

fn random_input(rng: &mut ChaCha8Rng, max_len: usize) -> Vec<u8> {
    let len = rng.random_range(1..=max_len);
    let mut v = vec![0u8; len];
    rng.fill_bytes(&mut v);
    v
}

#[test]
fn seeds_are_the_committed_files() {
    let write = std::env::var("FUZZ_WRITE_SEEDS").is_ok_and(|v| v == "1");
    for (target, list) in [("gate", seeds::gate_seeds()), ("plan", seeds::plan_seeds())] {
        let dir = seeds_dir().join(target);
        if write {
            std::fs::create_dir_all(&dir).unwrap();
        }
        for (name, bytes) in list {
            let file = dir.join(name);
            if write {
                std::fs::write(&file, &bytes).unwrap();
            }
            let on_disk = std::fs::read(&file).unwrap_or_else(|e| {
                panic!(
                    "{}: {e} (FUZZ_WRITE_SEEDS=1 writes the seeds)",
                    file.display()
                )
            });
            assert_eq!(
                on_disk,
                bytes,
                "{} differs from its definition in tests/fuzzing/seeds.rs",
                file.display()
            );
        }
    }
}

#[test]
fn gate_and_content_validation_fuzz() {
    let target = env_u64("FUZZ_GATE_INPUTS", 1_000_000);
    let seed = env_u64("FUZZ_SEED", 1);
    let config = PlannerConfig::default();
    let mut stats = GateStats::default();
    let mut failures = Failures::default();
    let t0 = Instant::now();
    let run_one = |label: &str, input: &[u8], stats: &mut GateStats, failures: &mut Failures| {
        let mut s = GateStats::default();
        match catch_unwind(AssertUnwindSafe(|| gate::run(input, &config, &mut s))) {
            Ok(Ok(())) => {}
            Ok(Err(v)) => failures.record("gate", label, v, input),
            Err(p) => failures.record(
                "gate",
                label,
                Violation {
                    kind: Kind::Panic,
                    what: panic_message(p),
                },
                input,
            ),
        }
        stats.add(&s);
    };
    let mut inputs = 0u64;
    if let Some(input) = replay() {
        run_one("replay", &input, &mut stats, &mut failures);
        inputs += 1;
    } else {
        for (name, bytes) in seed_inputs("gate", seeds::gate_seeds()) {
            run_one(&name, &bytes, &mut stats, &mut failures);
            inputs += 1;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        while stats.gate_inputs < target {
            let input = random_input(&mut rng, 4096);
            run_one(
                &format!("seed{seed}-case{inputs}"),
                &input,
                &mut stats,
                &mut failures,
            );
            inputs += 1;
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    report(
        "gate",
        serde_json::json!({
            "commit": commit(),
            "seed": seed,
            "byte_inputs": inputs,
            "gate_inputs": stats.gate_inputs,
            "admitted_continues": stats.continues,
            "admitted_new_runs": stats.new_runs,
            "rejected": reasons(&stats.rejected),
            "validate_inputs": stats.validate_inputs,
            "validate_admitted": stats.validate_ok,
            "validate_rejected": reasons(&stats.validate_rejected),
            "failures": failures.counts(),
            "wall_s": secs,
        }),
    );
    assert_eq!(
        failures.total(),
        0,
        "gate fuzz failures:\n{}",
        failures.first.join("\n")
    );
}

fn build_planner() -> Planner<'static> {
    let slab: &'static mut [f32] = Box::leak(vec![0.0f32; Planner::F32_LEN].into_boxed_slice());
    Planner::new(slab, &PlannerConfig::default()).expect("planner")
}

#[test]
fn plan_fuzz_on_extreme_admitted_inputs() {
    let target = env_u64("FUZZ_PLANS", 1_000);
    let seed = env_u64("FUZZ_SEED", 1);
    let kinds = planners();
    let mut planner = build_planner();
    let mut out = Box::new(Trajectory::ZERO);
    let mut stats = PlanStats::default();
    let mut failures = Failures::default();
    let t0 = Instant::now();
    let mut run_one = |label: &str,
                       input: &[u8],
                       planner: &mut Planner<'static>,
                       stats: &mut PlanStats,
                       failures: &mut Failures| {
        let mut s = PlanStats::default();
        let r = catch_unwind(AssertUnwindSafe(|| {
            plan::run(input, &kinds, planner, &mut out, &mut s)
        }));
        match r {
            Ok(Ok(())) => {}
            Ok(Err(v)) => failures.record("plan", label, v, input),
            Err(p) => {
                failures.record(
                    "plan",
                    label,
                    Violation {
                        kind: Kind::Panic,
                        what: panic_message(p),
                    },
                    input,
                );
                *planner = build_planner();
            }
        }
        stats.add(&s);
    };
    let mut inputs = 0u64;
    if let Some(input) = replay() {
        run_one("replay", &input, &mut planner, &mut stats, &mut failures);
        inputs += 1;
    } else {
        for (name, bytes) in seed_inputs("plan", seeds::plan_seeds()) {
            run_one(&name, &bytes, &mut planner, &mut stats, &mut failures);
            inputs += 1;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x706c_616e);
        while stats.plans < target {
            let input = random_input(&mut rng, 8192);
            run_one(
                &format!("seed{seed}-case{inputs}"),
                &input,
                &mut planner,
                &mut stats,
                &mut failures,
            );
            inputs += 1;
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    let per_planner: serde_json::Map<_, _> = PlannerKind::ALL
        .iter()
        .map(|k| (k.name().to_string(), stats.per_planner[*k as usize].into()))
        .collect();
    let status: serde_json::Map<_, _> = planner_core::wire::StatusCode::ALL
        .iter()
        .zip(stats.status)
        .map(|(s, c)| (s.name().to_string(), c.into()))
        .collect();
    let verdict: serde_json::Map<_, _> = planner_core::safety::SafetyVerdict::ALL
        .iter()
        .zip(stats.verdict)
        .map(|(v, c)| (v.name().to_string(), c.into()))
        .collect();
    let fallback: serde_json::Map<_, _> = (1..8u32)
        .filter_map(|c| planner_core::wire::FallbackReason::from_code(c).map(|r| (r, c)))
        .map(|(r, c)| (r.name().to_string(), stats.fallback[c as usize].into()))
        .collect();
    report(
        "plan",
        serde_json::json!({
            "byte_inputs": inputs,
            "fallback_reason": fallback,
            "commit": commit(),
            "seed": seed,
            "planners": kinds.iter().map(|k| k.name()).collect::<Vec<_>>(),
            "cases": stats.cases,
            "plans": stats.plans,
            "per_planner": per_planner,
            "status": status,
            "safety_verdict": verdict,
            "mean_vehicles": stats.vehicles as f64 / stats.plans.max(1) as f64,
            "mean_plan_ms": 1e3 * stats.plan_secs / stats.plans.max(1) as f64,
            "slowest_plan_ms": 1e3 * stats.slowest_secs,
            "failures": failures.counts(),
            "wall_s": secs,
        }),
    );
    assert_eq!(
        failures.total(),
        0,
        "plan fuzz failures:\n{}",
        failures.first.join("\n")
    );
}
