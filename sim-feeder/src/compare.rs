//! `compare`: every planner on every scenario over the same seeds, one table.
//!
//! `compare --scenarios lane_change,overtaking,.. --planners iupf,idm-mobil,lattice,ibr
//! --seeds A..B [--jobs N] --out DIR` runs, in-process, every (scenario, planner, seed)
//! of the product on `N` worker threads (each with one planner workspace, reconfigured
//! when the planner changes) and writes:
//!
//! | file | content |
//! | --- | --- |
//! | `DIR/compare.json` | `{"rows": [Row, ..]}`, one [`Row`] per scenario and planner, scenarios and planners in the order given |
//! | `DIR/compare.md` | the same rows as a Markdown table, the command that made it and the definitions |
//! | `DIR/runs/<scenario>/<planner>/seed-<n>/{run.json,summary.json}` | every run's summary, the layout of a `batch` directory |
//! | `DIR/runs/<scenario>/<planner>/aggregate.json` | the batch aggregate of that combination ([`crate::batch::aggregate`]), so `merge` works on it |
//!
//! The world, the metrics and the aggregation are the batch's ([`crate::sim::run`],
//! [`crate::metrics`], [`crate::batch`]); the one thing a batch does not keep is every
//! planning call's compute time (a summary has only per-run percentiles), so the host's
//! link is wrapped to collect them and the compute columns are percentiles over all
//! calls of all runs of a row.
//!
//! A scenario is a path to a TOML file, or a name resolved to
//! `configs/scenarios/NAME.toml` in the current directory or the nearest ancestor that
//! has it. Row statistics (nulls where undefined, see [`Row`]) are computed from the
//! runs' summaries only; nothing is tuned per seed or per scenario: one planner
//! configuration (the defaults, or `--planner-config`) for every row.

use std::collections::BTreeSet;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use planner_core::config::PlannerConfig;
use planner_core::wire::{PlannerKind, Trajectory, VehicleStates};
use serde::Serialize;
use serde_json::json;

use crate::batch;
use crate::link::{Collected, InProcessLink, LinkError, PlannerInstance, PlannerLink, Transport};
use crate::metrics::{Summary, percentile};
use crate::planner_config;
use crate::recorder::{RecordLevel, Recorder};
use crate::scenario::Scenario;
use crate::sim::{RunSpec, TrafficMode};

/// What to compare.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// Scenario files, in table order.
    pub scenarios: Vec<PathBuf>,
    /// Planners, in table order.
    pub planners: Vec<PlannerKind>,
    /// Seeds of every (scenario, planner).
    pub seeds: Vec<u64>,
    /// Worker threads.
    pub jobs: usize,
    /// Output directory.
    pub out: PathBuf,
    /// Planner configuration file (`None`: the defaults), the same for every row.
    pub planner_config: Option<PathBuf>,
    /// Who drives the surrounding traffic.
    pub traffic: TrafficMode,
    /// Show progress on stderr (a bar on a terminal, a line every 10 s otherwise).
    pub progress: bool,
    /// The command line, for `compare.md`.
    pub command: String,
}

/// One row of `compare.json`: a planner on a scenario over `runs` seeds.
///
/// "Over runs" means over the runs' `summary.json` values ([`crate::metrics`]); a
/// percentile is the batch's (linear interpolation between closest ranks,
/// [`percentile`]); runs where a per-run metric is undefined (null) are left out of its
/// statistic, and the statistic is null when no run defines it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    /// Scenario name.
    pub scenario: String,
    /// Planner name.
    pub planner: String,
    /// Runs (one per seed).
    pub runs: usize,
    /// The seeds, ascending.
    pub seeds: Vec<u64>,
    /// Fraction of runs in which the host touched another vehicle (`collided`).
    pub collision_rate: f64,
    /// Fraction of runs with a contact the host caused (`collisions_at_fault` > 0).
    pub collision_rate_at_fault: f64,
    /// Fraction of runs in which the host's body reached beyond a road edge
    /// (`time_off_road_s` > 0).
    pub off_road_rate: f64,
    /// Safety overrides over all received trajectories of all runs (null if none).
    pub override_rate: Option<f64>,
    /// Mean over runs of `time_below_rss_s`, s.
    pub time_below_rss_s: f64,
    /// 5th percentile over runs of `min_steady_headway_s`, s.
    pub steady_headway_p5_s: Option<f64>,
    /// Mean over runs of `lane_changes_per_km`.
    pub lane_changes_per_km: f64,
    /// Mean over runs of the reversals not forced by a safety override
    /// (`lane_change_reversals - lane_change_reversals_forced`).
    pub unforced_reversals: f64,
    /// 5th percentile over runs of `min_safety_distance_m` (C17), m; runs that never had
    /// a vehicle in conflict are left out.
    pub min_safety_distance_p5_m: Option<f64>,
    /// 5th percentile over runs of `min_footprint_clearance_m`, m.
    pub min_footprint_clearance_p5_m: Option<f64>,
    /// Mean over runs of `time_in_warning_s` (safety distance in [8, 15) m), s.
    pub time_in_warning_s: f64,
    /// Fraction of runs whose host ended in another lane than it started in
    /// (`changed_lane`).
    pub lane_change_rate: f64,
    /// Median of `lane_change_time_s` over the runs that define it (the host crossed into
    /// another lane and reached within 0.2 m of its centre), s.
    pub lane_change_time_s: Option<f64>,
    /// Mean over runs of `mean_speed_mps`, m/s.
    pub mean_speed_mps: f64,
    /// Mean over runs of `rms_jerk_lon`, m/s^3.
    pub rms_jerk_lon: f64,
    /// Mean over runs of `rms_jerk_lat`, m/s^3.
    pub rms_jerk_lat: f64,
    /// Median wall-clock time of all the host's planning calls of all runs, ms.
    pub compute_ms_p50: Option<f64>,
    /// 99th percentile of the same, ms.
    pub compute_ms_p99: Option<f64>,
}

/// `compare.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// One per scenario and planner.
    pub rows: Vec<Row>,
}

/// Splits a comma-separated list (`--scenarios`, `--planners`): trimmed, non-empty, no
/// duplicates.
pub fn parse_list(text: &str, option: &str) -> Result<Vec<String>> {
    let items: Vec<String> = text.split(',').map(|s| s.trim().to_string()).collect();
    if items.iter().any(String::is_empty) {
        bail!("{option} {text:?}: expected a comma-separated list without empty entries");
    }
    let mut seen = BTreeSet::new();
    for i in &items {
        if !seen.insert(i.as_str()) {
            bail!("{option} {text:?}: {i:?} is given twice");
        }
    }
    Ok(items)
}

/// Parses `--planners`.
pub fn parse_planners(text: &str) -> Result<Vec<PlannerKind>> {
    parse_list(text, "--planners")?
        .iter()
        .map(|name| {
            PlannerKind::from_name(name).ok_or_else(|| {
                let names: Vec<&str> = PlannerKind::ALL.iter().map(|p| p.name()).collect();
                anyhow!(
                    "--planners: unknown planner {name:?} (one of {})",
                    names.join(", ")
                )
            })
        })
        .collect()
}

/// Resolves a scenario argument: a path (with a `/` or ending in `.toml`), or a name
/// looked up as `configs/scenarios/NAME.toml` in `cwd` and its ancestors.
pub fn resolve_scenario(arg: &str, cwd: &Path) -> Result<PathBuf> {
    if arg.contains('/') || arg.ends_with(".toml") {
        let p = PathBuf::from(arg);
        if !p.is_file() {
            bail!("scenario file {arg} does not exist");
        }
        return Ok(p);
    }
    let mut known = BTreeSet::new();
    for dir in cwd.ancestors() {
        let scenarios = dir.join("configs").join("scenarios");
        let p = scenarios.join(format!("{arg}.toml"));
        if p.is_file() {
            return Ok(p);
        }
        if let Ok(entries) = std::fs::read_dir(&scenarios) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if let Some(stem) = name.strip_suffix(".toml") {
                    known.insert(stem.to_string());
                }
            }
        }
    }
    if known.is_empty() {
        bail!(
            "unknown scenario {arg:?}: no configs/scenarios/ in {} or its parents (give a path to a TOML file)",
            cwd.display()
        );
    }
    bail!(
        "unknown scenario {arg:?} (known: {}; or give a path to a TOML file)",
        known.into_iter().collect::<Vec<_>>().join(", ")
    )
}

/// The command line of `compare`, as given (names and ranges not resolved yet).
#[derive(Clone, Debug, clap::Args)]
pub struct CompareArgs {
    /// Scenarios, comma-separated: names (configs/scenarios/NAME.toml) or paths.
    #[arg(long)]
    pub scenarios: String,
    /// Planners, comma-separated: iupf, idm-mobil, lattice, ibr.
    #[arg(long)]
    pub planners: String,
    /// Seeds A..B (half-open), the same for every row.
    #[arg(long)]
    pub seeds: String,
    /// Worker threads.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Planner configuration (TOML) for every row; default: the built-in defaults.
    #[arg(long)]
    pub planner_config: Option<PathBuf>,
    /// Who drives the surrounding traffic.
    #[arg(long, value_enum, default_value = "idm")]
    pub traffic: TrafficMode,
    /// No progress indication.
    #[arg(long)]
    pub quiet: bool,
}

impl CompareArgs {
    /// The options of this command line (`command`, as typed, goes into compare.json):
    /// the scenario names resolved to files, the planners and seeds parsed.
    pub fn resolve(&self, command: String) -> Result<CompareOptions> {
        let cwd = std::env::current_dir().context("cannot read the current directory")?;
        let scenarios = parse_list(&self.scenarios, "--scenarios")?
            .iter()
            .map(|s| resolve_scenario(s, &cwd).context("--scenarios"))
            .collect::<Result<Vec<_>>>()?;
        let planners = parse_planners(&self.planners)?;
        let seeds: Vec<u64> = batch::parse_seeds(&self.seeds)?.collect();
        if self.jobs == 0 {
            bail!("--jobs 0: need at least one worker");
        }
        Ok(CompareOptions {
            scenarios,
            planners,
            seeds,
            jobs: self.jobs,
            out: self.out.clone(),
            planner_config: self.planner_config.clone(),
            traffic: self.traffic,
            progress: !self.quiet,
            command,
        })
    }
}

/// The host's link, keeping every planning call's compute time.
struct Timed<'a, L> {
    inner: L,
    compute_ms: &'a mut Vec<f64>,
}

impl<L: PlannerLink> PlannerLink for Timed<'_, L> {
    fn publish(&mut self, states: &VehicleStates) -> Result<(), LinkError> {
        self.inner.publish(states)
    }
    fn collect(&mut self, out: &mut Trajectory) -> Result<Collected, LinkError> {
        let got = self.inner.collect(out)?;
        self.compute_ms.extend(
            got.answers
                .iter()
                .filter_map(|a| a.compute_ns)
                .map(|ns| ns as f64 * 1e-6),
        );
        Ok(got)
    }
    fn transport(&mut self) -> Option<&mut dyn Transport> {
        self.inner.transport()
    }
}

/// One (scenario, planner) of the product.
#[derive(Debug)]
struct Combo {
    spec: RunSpec,
    dir: PathBuf,
    run_info: serde_json::Value,
}

/// What one run left.
type RunResult = (Summary, Vec<f64>);

/// Runs the comparison and writes `compare.json`, `compare.md` and the runs' summaries.
pub fn run_compare(opts: &CompareOptions) -> Result<Comparison> {
    if opts.scenarios.is_empty() || opts.planners.is_empty() || opts.seeds.is_empty() {
        bail!("compare: need at least one scenario, one planner and one seed");
    }
    if opts.jobs == 0 {
        bail!("--jobs 0: need at least one worker");
    }
    let (base, source) = match &opts.planner_config {
        Some(p) => (planner_config::load(p)?.0, p.display().to_string()),
        None => (PlannerConfig::default(), "defaults".to_string()),
    };
    let mut combos = Vec::new();
    let mut names = BTreeSet::new();
    for path in &opts.scenarios {
        let scenario = Scenario::load(path)?;
        if !names.insert(scenario.name.clone()) {
            bail!(
                "--scenarios: two scenarios are named {:?} ({}): rename one (its `name` key)",
                scenario.name,
                path.display()
            );
        }
        for &kind in &opts.planners {
            let config = planner_config::resolve(&base, &scenario, kind, &source)?;
            let dir = opts.out.join("runs").join(&scenario.name).join(kind.name());
            let run_info = json!({
                "scenario": scenario.name,
                "scenario_file": scenario.source.display().to_string(),
                "planner": kind.name(),
                "planner_config": opts.planner_config.as_ref().map(|p| p.display().to_string()),
                "traffic": opts.traffic.name(),
                "link": "in-process",
                "faults_active": scenario.faults.any(),
                "dt": scenario.dt,
                "steps": scenario.steps,
                "sim_feeder_version": env!("CARGO_PKG_VERSION"),
                "made_by": "compare",
            });
            combos.push(Combo {
                spec: RunSpec {
                    faults: scenario.faults.clone(),
                    scenario: scenario.clone(),
                    seed: 0,
                    config,
                    traffic: opts.traffic,
                },
                dir,
                run_info,
            });
        }
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("cannot create {}", opts.out.display()))?;

    let n_seeds = opts.seeds.len();
    let total = combos.len() * n_seeds;
    let results: Vec<Mutex<Option<RunResult>>> = (0..total).map(|_| Mutex::new(None)).collect();
    let progress = Progress::new(total, opts.progress);
    let result = batch::run_parallel(
        total,
        opts.jobs.min(total),
        || Ok((None::<PlannerInstance>, Vec::new())),
        |(host, pool), i| {
            let combo = &combos[i / n_seeds];
            let seed = opts.seeds[i % n_seeds];
            let mut spec = combo.spec.clone();
            spec.seed = seed;
            let host = match host {
                Some(h) => h,
                None => host.insert(PlannerInstance::new(&spec.config)?),
            };
            host.prepare(&spec.config)?;
            let dir = combo.dir.join(format!("seed-{seed}"));
            let mut rec = Recorder::new(Some(&dir), RecordLevel::Summary)?;
            let mut info = combo.run_info.clone();
            info["seed"] = json!(seed);
            rec.write_json("run.json", &info)?;
            let mut compute_ms = Vec::with_capacity(spec.scenario.steps + 1);
            let link = Timed {
                inner: InProcessLink::new(host),
                compute_ms: &mut compute_ms,
            };
            let summary = crate::sim::run(&spec, link, pool, &mut rec).with_context(|| {
                format!(
                    "{} with {}, seed {seed}",
                    spec.scenario.name,
                    spec.config.planner.name()
                )
            })?;
            rec.write_json("summary.json", &summary)?;
            if let Ok(mut slot) = results[i].lock() {
                *slot = Some((summary, compute_ms));
            }
            progress.inc(&format!(
                "{} / {}",
                spec.scenario.name,
                spec.config.planner.name()
            ));
            Ok(())
        },
    );
    progress.finish();
    result?;

    let mut rows = Vec::new();
    for (c, combo) in combos.iter().enumerate() {
        let mut runs = Vec::with_capacity(n_seeds);
        for slot in &results[c * n_seeds..(c + 1) * n_seeds] {
            let r = slot
                .lock()
                .map_err(|_| anyhow!("a worker panicked"))?
                .take()
                .ok_or_else(|| anyhow!("a run of {} did not finish", combo.dir.display()))?;
            runs.push(r);
        }
        let summaries = batch::read_summaries(std::slice::from_ref(&combo.dir))?;
        let mut agg = batch::aggregate(&summaries)?;
        agg["shard"] = json!("0/1");
        batch::write_aggregate(&combo.dir, &agg)?;
        rows.push(row(
            &combo.spec.scenario.name,
            combo.spec.config.planner.name(),
            &runs,
        ));
    }
    let cmp = Comparison { rows };
    let p = opts.out.join("compare.json");
    std::fs::write(&p, serde_json::to_string_pretty(&cmp)? + "\n")
        .with_context(|| format!("cannot write {}", p.display()))?;
    let p = opts.out.join("compare.md");
    std::fs::write(&p, markdown(&cmp.rows, &opts.command))
        .with_context(|| format!("cannot write {}", p.display()))?;
    Ok(cmp)
}

fn mean(xs: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

fn pct(mut xs: Vec<f64>, q: f64) -> Option<f64> {
    xs.sort_by(f64::total_cmp);
    percentile(&xs, q)
}

fn rate(runs: &[RunResult], f: impl Fn(&Summary) -> bool) -> f64 {
    runs.iter().filter(|(s, _)| f(s)).count() as f64 / runs.len().max(1) as f64
}

/// The row of one scenario and planner from its runs (see [`Row`] for each statistic).
pub fn row(scenario: &str, planner: &str, runs: &[(Summary, Vec<f64>)]) -> Row {
    let mut seeds: Vec<u64> = runs.iter().map(|(s, _)| s.seed).collect();
    seeds.sort_unstable();
    let compute: Vec<f64> = runs.iter().flat_map(|(_, c)| c.iter().copied()).collect();
    let mut sorted = compute;
    sorted.sort_by(f64::total_cmp);
    Row {
        scenario: scenario.to_string(),
        planner: planner.to_string(),
        runs: runs.len(),
        seeds,
        collision_rate: rate(runs, |s| s.collided),
        collision_rate_at_fault: rate(runs, |s| s.collisions_at_fault > 0),
        off_road_rate: rate(runs, |s| s.time_off_road_s > 0.0),
        override_rate: {
            let plans: u64 = runs
                .iter()
                .map(|(s, _)| {
                    let c = &s.planner_status_counts;
                    c.converged + c.iteration_cap + c.fallback + c.safety_override + c.budget_stop
                })
                .sum();
            let overrides: u64 = runs.iter().map(|(s, _)| s.safety_overrides).sum();
            (plans > 0).then(|| overrides as f64 / plans as f64)
        },
        time_below_rss_s: mean(runs.iter().map(|(s, _)| s.time_below_rss_s)),
        steady_headway_p5_s: pct(
            runs.iter()
                .filter_map(|(s, _)| s.min_steady_headway_s)
                .collect(),
            5.0,
        ),
        lane_changes_per_km: mean(runs.iter().map(|(s, _)| s.lane_changes_per_km)),
        unforced_reversals: mean(
            runs.iter()
                .map(|(s, _)| (s.lane_change_reversals - s.lane_change_reversals_forced) as f64),
        ),
        min_safety_distance_p5_m: pct(
            runs.iter()
                .filter_map(|(s, _)| s.min_safety_distance_m)
                .collect(),
            5.0,
        ),
        min_footprint_clearance_p5_m: pct(
            runs.iter()
                .filter_map(|(s, _)| s.min_footprint_clearance_m)
                .collect(),
            5.0,
        ),
        time_in_warning_s: mean(runs.iter().map(|(s, _)| s.time_in_warning_s)),
        lane_change_rate: rate(runs, |s| s.changed_lane),
        lane_change_time_s: pct(
            runs.iter()
                .filter_map(|(s, _)| s.lane_change_time_s)
                .collect(),
            50.0,
        ),
        mean_speed_mps: mean(runs.iter().map(|(s, _)| s.mean_speed_mps)),
        rms_jerk_lon: mean(runs.iter().map(|(s, _)| s.rms_jerk_lon)),
        rms_jerk_lat: mean(runs.iter().map(|(s, _)| s.rms_jerk_lat)),
        compute_ms_p50: percentile(&sorted, 50.0),
        compute_ms_p99: percentile(&sorted, 99.0),
    }
}

/// Seeds as `A..B` when contiguous, else listed.
pub fn seeds_text(seeds: &[u64]) -> String {
    match (seeds.first(), seeds.last()) {
        (Some(&a), Some(&b)) if (b - a) as usize + 1 == seeds.len() => format!("{a}..{}", b + 1),
        _ => seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(","),
    }
}

/// A column of the table: header, value, decimals, which way is better.
struct Column {
    key: &'static str,
    value: fn(&Row) -> Option<f64>,
    decimals: usize,
    better: Option<Better>,
}

#[derive(Clone, Copy, PartialEq)]
enum Better {
    Lower,
    Higher,
}

const COLUMNS: [Column; 18] = [
    Column {
        key: "collision_rate",
        value: |r| Some(r.collision_rate),
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "collision_rate_at_fault",
        value: |r| Some(r.collision_rate_at_fault),
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "off_road_rate",
        value: |r| Some(r.off_road_rate),
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "override_rate",
        value: |r| r.override_rate,
        decimals: 3,
        better: None,
    },
    Column {
        key: "time_below_rss_s",
        value: |r| Some(r.time_below_rss_s),
        decimals: 2,
        better: Some(Better::Lower),
    },
    Column {
        key: "steady_headway_p5_s",
        value: |r| r.steady_headway_p5_s,
        decimals: 2,
        better: Some(Better::Higher),
    },
    Column {
        key: "lane_changes_per_km",
        value: |r| Some(r.lane_changes_per_km),
        decimals: 2,
        better: None,
    },
    Column {
        key: "unforced_reversals",
        value: |r| Some(r.unforced_reversals),
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "min_safety_distance_p5_m",
        value: |r| r.min_safety_distance_p5_m,
        decimals: 2,
        better: Some(Better::Higher),
    },
    Column {
        key: "min_footprint_clearance_p5_m",
        value: |r| r.min_footprint_clearance_p5_m,
        decimals: 2,
        better: Some(Better::Higher),
    },
    Column {
        key: "time_in_warning_s",
        value: |r| Some(r.time_in_warning_s),
        decimals: 2,
        better: Some(Better::Lower),
    },
    Column {
        key: "lane_change_rate",
        value: |r| Some(r.lane_change_rate),
        decimals: 3,
        better: None,
    },
    Column {
        key: "lane_change_time_s",
        value: |r| r.lane_change_time_s,
        decimals: 2,
        better: None,
    },
    Column {
        key: "mean_speed_mps",
        value: |r| Some(r.mean_speed_mps),
        decimals: 2,
        better: Some(Better::Higher),
    },
    Column {
        key: "rms_jerk_lon",
        value: |r| Some(r.rms_jerk_lon),
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "rms_jerk_lat",
        value: |r| Some(r.rms_jerk_lat),
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "compute_ms_p50",
        value: |r| r.compute_ms_p50,
        decimals: 3,
        better: Some(Better::Lower),
    },
    Column {
        key: "compute_ms_p99",
        value: |r| r.compute_ms_p99,
        decimals: 3,
        better: Some(Better::Lower),
    },
];

fn cell(x: Option<f64>, decimals: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.decimals$}"),
        _ => "n/a".into(),
    }
}

/// `compare.md`: the rows as a Markdown table (best value of each scenario in bold where
/// a column has a better direction), with the command and the definitions.
pub fn markdown(rows: &[Row], command: &str) -> String {
    let mut out = String::new();
    out.push_str("# Planner comparison\n\n");
    if !command.is_empty() {
        out.push_str(&format!("Made by:\n\n    {command}\n\n"));
    }
    let mut runs: Vec<String> = rows
        .iter()
        .map(|r| format!("{} (seeds {})", r.runs, seeds_text(&r.seeds)))
        .collect();
    runs.dedup();
    out.push_str(&format!(
        "Runs per row: {}. **Bold**: the best value of its scenario (at the precision shown; \
         ties all bold) in the columns with a better direction.\n\n",
        runs.join("; ")
    ));
    out.push_str("| scenario | planner | runs |");
    for c in &COLUMNS {
        out.push_str(&format!(" {} |", c.key));
    }
    out.push_str("\n| --- | --- | ---: |");
    for _ in &COLUMNS {
        out.push_str(" ---: |");
    }
    out.push('\n');
    for r in rows {
        out.push_str(&format!("| {} | {} | {} |", r.scenario, r.planner, r.runs));
        for c in &COLUMNS {
            let text = cell((c.value)(r), c.decimals);
            let best = c.better.and_then(|b| {
                rows.iter()
                    .filter(|o| o.scenario == r.scenario)
                    .filter_map(|o| (c.value)(o).filter(|v| v.is_finite()))
                    .map(|v| cell(Some(v), c.decimals).parse::<f64>().unwrap_or(v))
                    .reduce(|a, v| match b {
                        Better::Lower => a.min(v),
                        Better::Higher => a.max(v),
                    })
            });
            let several = rows.iter().filter(|o| o.scenario == r.scenario).count() > 1;
            if several && best.is_some_and(|b| cell(Some(b), c.decimals) == text) {
                out.push_str(&format!(" **{text}** |"));
            } else {
                out.push_str(&format!(" {text} |"));
            }
        }
        out.push('\n');
    }
    out.push_str(DEFINITIONS);
    out
}

const DEFINITIONS: &str = "
Definitions (per-run metrics are those of `summary.json`; \"over runs\" = over the seeds of
the row; percentiles interpolate linearly between closest ranks; runs where a per-run metric
is undefined are left out of its statistic; n/a = undefined in every run):

| column | statistic |
| --- | --- |
| `collision_rate` | fraction of runs in which the host's box touched another vehicle's |
| `collision_rate_at_fault` | fraction of runs with a contact the host caused: its front into a vehicle that had kept the host's lane for 3 s, a side contact in which it moved toward the other at least as fast as the other toward it, struck from behind within 3 s of its own lane change, or its front into a vehicle that cut in while the host braked at less than 4 m/s^2 (`summary.json` `collision_kinds`) |
| `off_road_rate` | fraction of runs in which the host's body, at its heading, reached beyond a road edge |
| `override_rate` | safety overrides (the plan replaced by the C19 fail-safe) over all trajectories received in the row's runs |
| `time_below_rss_s` | mean over runs of the time closer to the leader in line than RSS's safe distance (response 0.5 s at up to 1.5 m/s^2, then braking at 6 m/s^2; the leader braking at up to 8 m/s^2), cut-ins (the leader in another lane within 3 s) left out, s |
| `steady_headway_p5_s` | 5th percentile over runs of the run's minimum time headway in steady following (speeds within 1 m/s, abs(s'') < 0.5 m/s^2, no lane change of either within 3 s), s |
| `lane_changes_per_km` | mean over runs of the host's lane changes per km driven |
| `unforced_reversals` | mean over runs of the lane changes back to the lane left less than 10 s before, without a safety override in between |
| `min_safety_distance_p5_m` | 5th percentile over runs of the run's minimum C17 safety distance (centre distance to the nearest vehicle with lateral centre separation < the two half widths + 1 m, 2.8 m for two cars), m; runs never in conflict left out |
| `min_footprint_clearance_p5_m` | 5th percentile over runs of the run's minimum distance between the host's box and any other, m |
| `time_in_warning_s` | mean over runs of the time with a safety distance in [8, 15) m, s |
| `lane_change_rate` | fraction of runs whose host ended in another lane than it started in |
| `lane_change_time_s` | median over the runs with a completed lane change of its duration (onset of the lateral motion to within 0.2 m of the new lane's centre), s |
| `mean_speed_mps` | mean over runs of the host's mean speed, m/s |
| `rms_jerk_lon`, `rms_jerk_lat` | mean over runs of the RMS executed jerk, m/s^3 |
| `compute_ms_p50`, `compute_ms_p99` | median and 99th percentile of the wall-clock time of every host planning call of every run of the row, ms (in-process, machine-dependent) |
";

/// Progress on stderr: a bar on a terminal, otherwise a line at most every 10 s.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    lines: bool,
    total: usize,
    done: AtomicUsize,
    start: Instant,
    last_line: Mutex<Instant>,
}

impl Progress {
    fn new(total: usize, enabled: bool) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = (enabled && tty).then(|| {
            let b = indicatif::ProgressBar::new(total as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} runs ({eta} left) {msg}",
            ) {
                b.set_style(style.progress_chars("=> "));
            }
            b
        });
        Self {
            bar,
            lines: enabled && !tty,
            total,
            done: AtomicUsize::new(0),
            start: Instant::now(),
            last_line: Mutex::new(Instant::now()),
        }
    }

    fn inc(&self, what: &str) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(b) = &self.bar {
            b.set_message(what.to_string());
            b.inc(1);
        }
        if self.lines {
            let Ok(mut last) = self.last_line.lock() else {
                return;
            };
            if last.elapsed().as_secs_f64() >= 10.0 || done == self.total {
                *last = Instant::now();
                let el = self.start.elapsed().as_secs_f64();
                let left = el / done as f64 * (self.total - done) as f64;
                eprintln!(
                    "compare: {done}/{} runs ({:.0} %), {:.0} s elapsed, ~{:.0} s left; last: {what}",
                    self.total,
                    100.0 * done as f64 / self.total as f64,
                    el,
                    left
                );
            }
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(seed: u64, collided: bool, safety: Option<f64>, lc: Option<f64>) -> Summary {
        Summary {
            seed,
            collided,
            min_safety_distance_m: safety,
            min_footprint_clearance_m: Some(1.0 + seed as f64),
            time_in_warning_s: seed as f64,
            changed_lane: lc.is_some(),
            lane_change_time_s: lc,
            mean_speed_mps: 20.0 + seed as f64,
            rms_jerk_lon: 0.5,
            rms_jerk_lat: 0.25,
            ..Summary::default()
        }
    }

    #[test]
    fn row_statistics_follow_their_definitions() {
        let runs = vec![
            (summary(3, true, Some(10.0), Some(4.0)), vec![1.0, 2.0]),
            (summary(1, false, None, None), vec![3.0]),
            (summary(2, false, Some(20.0), Some(6.0)), vec![]),
            (summary(0, false, Some(30.0), Some(5.0)), vec![4.0, 5.0]),
        ];
        let r = row("x", "iupf", &runs);
        assert_eq!(r.runs, 4);
        assert_eq!(r.seeds, vec![0, 1, 2, 3]);
        assert_eq!(r.collision_rate, 0.25);
        // p5 of [10, 20, 30]: 10 + 0.1 * 10.
        assert!((r.min_safety_distance_p5_m.unwrap() - 11.0).abs() < 1e-12);
        assert_eq!(r.time_in_warning_s, 1.5);
        assert_eq!(r.lane_change_rate, 0.75);
        assert_eq!(r.lane_change_time_s, Some(5.0));
        assert_eq!(r.mean_speed_mps, 21.5);
        assert_eq!(r.compute_ms_p50, Some(3.0));
        let none = row("x", "iupf", &[(summary(0, false, None, None), vec![])]);
        assert_eq!(none.min_safety_distance_p5_m, None);
        assert_eq!(none.lane_change_time_s, None);
        assert_eq!(none.compute_ms_p50, None);
        let json = serde_json::to_value(&none).unwrap();
        assert!(json["min_safety_distance_p5_m"].is_null());
    }

    #[test]
    fn lists_scenarios_and_table() {
        assert!(parse_list("a,,b", "--x").is_err());
        assert!(
            format!("{:#}", parse_list("a,b,a", "--x").unwrap_err())
                .contains("\"a\" is given twice")
        );
        assert_eq!(parse_planners("iupf, lattice").unwrap().len(), 2);
        let e = format!("{:#}", parse_planners("iupf,magic").unwrap_err());
        assert!(e.contains("magic") && e.contains("one of"), "{e}");
        let here = Path::new(env!("CARGO_MANIFEST_DIR"));
        assert!(
            resolve_scenario("lane_change", here)
                .unwrap()
                .ends_with("configs/scenarios/lane_change.toml")
        );
        let e = format!("{:#}", resolve_scenario("nowhere", here).unwrap_err());
        assert!(
            e.contains("unknown scenario") && e.contains("lane_change"),
            "{e}"
        );
        assert!(resolve_scenario("no/such.toml", here).is_err());
        assert_eq!(seeds_text(&[0, 1, 2]), "0..3");
        assert_eq!(seeds_text(&[0, 2]), "0,2");
        let a = row(
            "s",
            "iupf",
            &[(summary(0, false, Some(9.0), None), vec![1.0])],
        );
        let b = row(
            "s",
            "lattice",
            &[(summary(0, true, Some(12.0), None), vec![2.0])],
        );
        let md = markdown(&[a, b], "sim-feeder compare");
        // collision_rate, collision_rate_at_fault, off_road_rate, override_rate (no plans: n/a),
        // time_below_rss_s, steady_headway_p5_s, lane_changes_per_km, unforced_reversals,
        // then the safety distance.
        let lead = "**0.000** | **0.000** | n/a | **0.00** | n/a | 0.00 | **0.000** |";
        assert!(
            md.contains(&format!("| s | iupf | 1 | **0.000** | {lead} 9.00 |")),
            "{md}"
        );
        assert!(
            md.contains(&format!("| s | lattice | 1 | 1.000 | {lead} **12.00** |")),
            "{md}"
        );
    }
}
