//! `sim-feeder`: run, replay and batch IUPF scenarios (see the crate doc of `sim_feeder`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use serde_json::json;
use sim_feeder::batch::{self, BatchOptions};
use sim_feeder::link::PlannerInstance;
use sim_feeder::metrics::Summary;
use sim_feeder::recorder::{RecordLevel, Recorder};
use sim_feeder::scenario::{Pause, Restart, Scenario};
use sim_feeder::sim::{RunSpec, TrafficMode, run_in_process};
use sim_feeder::{planner_config, replay};

#[derive(Parser, Debug)]
#[command(
    name = "sim-feeder",
    version,
    about = "Simulated vehicle and sensors for the IUPF planner: scenarios, styled traffic, closed loop, recording, metrics"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Runs a scenario once and records it.
    Run {
        /// Scenario: a TOML file, or a name from configs/scenarios/ (e.g. lane_change).
        scenario: PathBuf,
        /// Call the planner core directly, no IPC: what `run` always does (accepted for
        /// scripts that pass it; runs against planner-host are `hil`).
        #[arg(long)]
        in_process: bool,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        common: Common,
        /// Print nothing but errors.
        #[arg(long)]
        quiet: bool,
    },
    /// Runs a scenario against planner-host over iceoryx2 (spawned, or on --prefix).
    Hil {
        /// Scenario: a TOML file, or a name from configs/scenarios/ (e.g. lane_change).
        scenario: PathBuf,
        #[command(flatten)]
        hil: HilArgs,
        #[command(flatten)]
        common: Common,
    },
    /// One plan from a scenario's first sensor sample (its own seed, or --seed), printed
    /// as the core's JSON report (--json) or one line.
    PlanOnce {
        /// Scenario: a TOML file, or a name from configs/scenarios/ (e.g. lane_change).
        scenario: PathBuf,
        /// Print the plan's report as one JSON object.
        #[arg(long)]
        json: bool,
        /// Planner: iupf, idm-mobil, lattice, ibr.
        #[arg(long, default_value = "iupf")]
        planner: String,
        /// Planner configuration (TOML, keys of planner_core::PlannerConfig); default: the
        /// built-in defaults.
        #[arg(long)]
        planner_config: Option<PathBuf>,
        /// Seed of the first sample's sensor noise and random vehicles (default: the
        /// scenario's).
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Feeds every recorded planner input of DIR back through fresh workspaces and checks
    /// that every output is bit-identical.
    Replay {
        /// A directory written by `run`.
        dir: PathBuf,
    },
    /// Monte Carlo over seeds: DIR/seed-<n>/summary.json and DIR/aggregate.json.
    Batch {
        /// Scenario: a TOML file, or a name from configs/scenarios/ (e.g. lane_change).
        scenario: PathBuf,
        /// Seeds A..B (half-open).
        #[arg(long)]
        seeds: String,
        /// Worker threads.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Run only shard I of N (I/N, shards numbered from 0).
        #[arg(long)]
        shard: Option<String>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Record every run in full, not only its summary.
        #[arg(long)]
        record: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        #[command(flatten)]
        common: Common,
    },
    /// Merges batch directories (shards) into one aggregate.
    Merge {
        /// Batch directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// The metrics of a recording made elsewhere (the SUMO bridge, another simulator):
    /// DIR/summary.json from DIR's run.json, scenario.toml, states.csv and plans.jsonl.
    Metrics {
        /// The recording's directory.
        dir: PathBuf,
    },
    /// The paper's figures (a)-(d) and the trajectories of a recording, PNG and SVG.
    Plot {
        /// A directory written by `run` (or one seed of `batch --record`).
        dir: PathBuf,
        /// A batch of the same scenario and planner recorded with --record: 5-95 % bands.
        #[arg(long)]
        batch: Option<PathBuf>,
        /// Output directory (default DIR/figures).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Every planner on every scenario over the same seeds: DIR/compare.json and
    /// DIR/compare.md.
    Compare(sim_feeder::compare::CompareArgs),
}

#[derive(Args, Debug, Clone)]
struct Common {
    /// Seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Planner: iupf, idm-mobil, lattice, ibr.
    #[arg(long, default_value = "iupf")]
    planner: String,
    /// Planner configuration (TOML, keys of planner_core::PlannerConfig); default: the
    /// built-in defaults.
    #[arg(long)]
    planner_config: Option<PathBuf>,
    /// Who drives the surrounding traffic.
    #[arg(long, value_enum, default_value = "idm")]
    traffic: TrafficMode,
    /// Number of randomised vehicles (scenarios with a [random] section).
    #[arg(long)]
    vehicles: Option<u32>,
    /// Fault: probability of dropping a state sample.
    #[arg(long)]
    drop: Option<f64>,
    /// Fault: probability of delaying a state sample.
    #[arg(long)]
    delay: Option<f64>,
    /// Fault: delay of a delayed sample, steps.
    #[arg(long)]
    delay_steps: Option<u32>,
    /// Fault: probability of sending a state sample twice.
    #[arg(long)]
    duplicate: Option<f64>,
    /// Fault: probability of corrupting a state sample.
    #[arg(long)]
    corrupt: Option<f64>,
    /// Fault: pause the feeder, AT:DURATION in seconds (repeatable).
    #[arg(long, value_name = "AT:DURATION")]
    pause: Vec<String>,
    /// Fault: restart the feeder with a new epoch at this time, s (repeatable).
    #[arg(long, value_name = "AT")]
    restart: Vec<f64>,
}

/// What a run needs, and what it records about itself.
struct Prepared {
    spec: RunSpec,
    run_info: serde_json::Value,
    files: Vec<(String, String)>,
}

fn prepare(scenario_arg: &Path, c: &Common) -> Result<Prepared> {
    // A name (`lane_change`) or a path, as `compare --scenarios` takes them.
    let cwd = std::env::current_dir().context("the current directory")?;
    let scenario_path =
        sim_feeder::compare::resolve_scenario(&scenario_arg.to_string_lossy(), &cwd)
            .context("SCENARIO")?;
    let scenario_path = scenario_path.as_path();
    let mut scenario = Scenario::load(scenario_path)?;
    if let Some(n) = c.vehicles {
        scenario.set_random_vehicles(n)?;
    }
    let kind = planner_config::planner_kind(&c.planner)?;
    let (base, text, source) = match &c.planner_config {
        Some(p) => {
            let (cfg, text) = planner_config::load(p)?;
            (cfg, Some(text), p.display().to_string())
        }
        None => (
            planner_core::PlannerConfig::default(),
            None,
            "defaults".to_string(),
        ),
    };
    let config = planner_config::resolve(&base, &scenario, kind, &source)?;
    let mut faults = scenario.faults.clone();
    if let Some(x) = c.drop {
        faults.drop = x;
    }
    if let Some(x) = c.delay {
        faults.delay = x;
    }
    if let Some(x) = c.delay_steps {
        faults.delay_steps = x;
    }
    if let Some(x) = c.duplicate {
        faults.duplicate = x;
    }
    if let Some(x) = c.corrupt {
        faults.corrupt = x;
    }
    for p in &c.pause {
        let parsed = p
            .split_once(':')
            .and_then(|(a, d)| Some((a.trim().parse().ok()?, d.trim().parse().ok()?)));
        let Some((at_s, duration_s)) = parsed else {
            bail!("--pause {p:?}: expected AT:DURATION in seconds, e.g. 5:1.5")
        };
        faults.pause.push(Pause { at_s, duration_s });
    }
    for at_s in &c.restart {
        faults.restart.push(Restart { at_s: *at_s });
    }
    faults.restart.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    faults.check(scenario.duration_s).map_err(|(k, p)| {
        anyhow::anyhow!(
            "faults (scenario {} and command line): {k}: {p}",
            scenario.source.display()
        )
    })?;
    let seed = c.seed.unwrap_or(scenario.seed);
    let run_info = json!({
        "scenario": scenario.name,
        "scenario_file": scenario.source.display().to_string(),
        "seed": seed,
        "planner": kind.name(),
        "planner_config": c.planner_config.as_ref().map(|p| p.display().to_string()),
        "traffic": c.traffic.name(),
        "link": "in-process",
        "vehicles_override": c.vehicles,
        "faults_active": faults.any(),
        "dt": scenario.dt,
        "steps": scenario.steps,
        "sim_feeder_version": env!("CARGO_PKG_VERSION"),
    });
    let mut files = vec![("scenario.toml".to_string(), scenario.text.clone())];
    if let Some(t) = text {
        files.push(("planner.toml".to_string(), t));
    }
    files.push((
        planner_config::RESOLVED_FILE.to_string(),
        planner_config::to_toml(&config)?,
    ));
    Ok(Prepared {
        spec: RunSpec {
            scenario,
            seed,
            config,
            traffic: c.traffic,
            faults,
        },
        run_info,
        files,
    })
}

fn opt(x: Option<f64>, unit: &str) -> String {
    x.map_or("n/a (never)".to_string(), |v| format!("{v:.2} {unit}"))
}

fn print_summary(s: &Summary, out: &Path) {
    println!(
        "scenario {} seed {} planner {} traffic {} ({})",
        s.scenario, s.seed, s.planner, s.traffic, s.link
    );
    println!(
        "  ran {:.1} s ({} states), ended by {}",
        s.duration_s, s.steps, s.terminated_by
    );
    // The safety-relevant events first, in words a reader cannot miss.
    let mut events = Vec::new();
    if s.collisions > 0 {
        events.push(format!(
            "{} collision(s), {} caused by the host",
            s.collisions, s.collisions_at_fault
        ));
    }
    if s.time_off_road_s > 0.0 {
        events.push(format!(
            "the body beyond a road edge for {:.1} s",
            s.time_off_road_s
        ));
    }
    if s.time_below_rss_s > 0.0 {
        events.push(format!(
            "{:.1} s closer to the leader than RSS's safe distance",
            s.time_below_rss_s
        ));
    }
    if s.safety_overrides > 0 {
        events.push(format!(
            "{} plan(s) replaced by the fail-safe",
            s.safety_overrides
        ));
    }
    if s.fallbacks > 0 || s.host_stop_incidents > 0 {
        events.push(format!(
            "{} fallback(s), {} stop(s) in lane without a plan",
            s.fallbacks, s.host_stop_incidents
        ));
    }
    if events.is_empty() {
        println!("  safety: no collision, always on the road, no override, no fallback");
    } else {
        println!("  SAFETY: {}", events.join("; "));
    }
    println!(
        "  collisions {}   safety distance min {}   centre distance min {}",
        s.collisions,
        opt(s.min_safety_distance_m, "m"),
        opt(s.min_center_distance_m, "m")
    );
    println!(
        "  footprint clearance min {}   bumper gap min {}   headway min {}   TTC min {}",
        opt(s.min_footprint_clearance_m, "m"),
        opt(s.min_bumper_gap_m, "m"),
        opt(s.min_time_headway_s, "s"),
        opt(s.min_ttc_s, "s")
    );
    println!(
        "  warning zone {:.1} s, critical {:.1} s",
        s.time_in_warning_s, s.time_in_critical_s
    );
    println!(
        "  lanes: {} -> {} ({} change(s), lane change time {})",
        s.initial_lane,
        s.final_lane,
        s.lane_changes,
        opt(s.lane_change_time_s, "s")
    );
    println!(
        "  mean speed {:.2} m/s, rms jerk lon {:.3} lat {:.3}, max |jerk| {:.2}, max |lat acc| {:.2}",
        s.mean_speed_mps, s.rms_jerk_lon, s.rms_jerk_lat, s.max_abs_jerk, s.max_abs_lat_acc
    );
    let c = &s.planner_status_counts;
    println!(
        "  plans: {} converged, {} iteration cap, {} budget stop, {} safety override, {} fallback; {} rejected inputs; host stopped in lane {} time(s)",
        c.converged,
        c.iteration_cap,
        c.budget_stop,
        c.safety_override,
        c.fallback,
        s.rejected_inputs,
        s.host_stop_incidents
    );
    println!(
        "  lane changes per km {:.2}, reversals within 10 s {} ({} forced by the check); steady headway min {}",
        s.lane_changes_per_km,
        s.lane_change_reversals,
        s.lane_change_reversals_forced,
        opt(s.min_steady_headway_s, "s")
    );
    println!(
        "  compute ms p50 {} p99 {} max {}",
        opt(s.compute_ms.p50, ""),
        opt(s.compute_ms.p99, ""),
        opt(s.compute_ms.max, "")
    );
    println!("  recorded in {}", out.display());
}

fn real_main() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            scenario,
            in_process,
            out,
            common,
            quiet,
        } => {
            let _ = in_process; // `run` is always in-process; `hil` runs over IPC.
            let p = prepare(&scenario, &common)?;
            let mut rec = Recorder::new(Some(&out), RecordLevel::Full)?;
            rec.write_json("run.json", &p.run_info)?;
            for (name, content) in &p.files {
                rec.write_file(name, content)?;
            }
            let mut host = PlannerInstance::new(&p.spec.config)?;
            let mut pool = Vec::new();
            let summary = run_in_process(&p.spec, &mut host, &mut pool, &mut rec)?;
            rec.write_json("summary.json", &summary)?;
            if !quiet {
                print_summary(&summary, &out);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Hil {
            scenario,
            hil,
            common,
        } => run_hil(&scenario, &common, &hil),
        Command::PlanOnce {
            scenario,
            json,
            planner,
            planner_config,
            seed,
        } => {
            let kind = planner_config::planner_kind(&planner)?;
            let (base, source) = match &planner_config {
                Some(p) => (planner_config::load(p)?.0, p.display().to_string()),
                None => (
                    planner_core::PlannerConfig::default(),
                    "defaults".to_string(),
                ),
            };
            let plan = sim_feeder::plan_once::plan_once(&scenario, &base, kind, &source, seed)?;
            if json {
                println!("{}", plan.report_json());
            } else {
                println!("{}", plan.summary_line());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay { dir } => {
            let r = replay::replay(&dir)?;
            match r.first_difference {
                None => {
                    println!(
                        "replay {}: {} inputs through {} planner instance(s), every output bit-identical ({} without a recorded answer skipped, {} replaced by the host's budget fallback not checked)",
                        dir.display(),
                        r.replayed,
                        r.instances,
                        r.skipped,
                        r.unverified
                    );
                    Ok(ExitCode::SUCCESS)
                }
                Some(d) => {
                    eprintln!("replay {}: DIFFERS at {d}", dir.display());
                    Ok(ExitCode::FAILURE)
                }
            }
        }
        Command::Batch {
            scenario,
            seeds,
            jobs,
            shard,
            out,
            record,
            quiet,
            common,
        } => {
            if common.seed.is_some() {
                bail!("batch: use --seeds A..B, not --seed");
            }
            let range = batch::parse_seeds(&seeds)?;
            let shard_v = match &shard {
                Some(s) => batch::parse_shard(s)?,
                None => (0, 1),
            };
            if jobs == 0 {
                bail!("--jobs 0: need at least one worker");
            }
            let p = prepare(&scenario, &common)?;
            let seeds_v = batch::shard_seeds(range, shard_v);
            if seeds_v.is_empty() {
                bail!(
                    "--seeds {seeds} --shard {}: this shard has no seed",
                    shard.as_deref().unwrap_or("0/1")
                );
            }
            let opts = BatchOptions {
                seeds: seeds_v,
                jobs,
                out: out.clone(),
                record_full: record,
                progress: !quiet,
                shard: format!("{}/{}", shard_v.0, shard_v.1),
                run_info: p.run_info.clone(),
                seed_files: p.files.clone(),
            };
            let agg = batch::run_batch(&p.spec, &opts).context("batch")?;
            if !quiet {
                print_aggregate(&agg, &out);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Merge { dirs, out } => {
            let agg = batch::merge(&dirs, &out)?;
            print_aggregate(&agg, &out);
            Ok(ExitCode::SUCCESS)
        }
        Command::Metrics { dir } => {
            let s = sim_feeder::remetrics::summarize(&dir)?;
            let path = dir.join("summary.json");
            let text = serde_json::to_string_pretty(&s).context("summary.json")?;
            std::fs::write(&path, text + "\n")
                .with_context(|| format!("cannot write {}", path.display()))?;
            print_summary(&s, &dir);
            Ok(ExitCode::SUCCESS)
        }
        Command::Plot { dir, batch, out } => {
            let out = out.unwrap_or_else(|| dir.join("figures"));
            let done = sim_feeder::plot::plot(&dir, batch.as_deref(), &out)?;
            for f in &done.files {
                println!("{}", f.display());
            }
            for s in &done.skipped {
                eprintln!("sim-feeder: skipped {s}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Compare(args) => {
            let command = std::iter::once("sim-feeder".to_string())
                .chain(std::env::args().skip(1))
                .collect::<Vec<_>>()
                .join(" ");
            let opts = args.resolve(command)?;
            let cmp = sim_feeder::compare::run_compare(&opts).context("compare")?;
            if !args.quiet {
                print!("{}", sim_feeder::compare::markdown(&cmp.rows, ""));
                println!(
                    "written: {} (the rows), {} (this table), {} (every run's summary.json)",
                    args.out.join("compare.json").display(),
                    args.out.join("compare.md").display(),
                    args.out.join("runs/SCENARIO/PLANNER/seed-N").display()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Options of `hil` besides the scenario and the common ones.
#[derive(Args, Debug, Clone)]
struct HilArgs {
    /// Start planner-host as a child process with its own isolation prefix.
    #[arg(long)]
    spawn_host: bool,
    /// realtime (paced by the wall clock) or lockstep (each step waits for its answer).
    #[arg(long, value_enum, default_value = "realtime")]
    mode: sim_feeder::ipc::Mode,
    /// iceoryx2 isolation prefix name of a host started separately (default: the
    /// host's default prefix); not with --spawn-host, which picks a unique one.
    #[arg(long)]
    prefix: Option<String>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// planner-host settings for --spawn-host (default configs/host.toml, or the
    /// host's defaults where there is none).
    #[arg(long)]
    host_config: Option<PathBuf>,
    /// The planner-host binary (default: the one next to sim-feeder).
    #[arg(long)]
    host_binary: Option<PathBuf>,
    /// Trigger of a spawned host.
    #[arg(long, default_value = "triggered")]
    host_trigger: String,
    /// Extra argument for a spawned host (repeatable), e.g. --host-arg=--cpu=-1.
    #[arg(long = "host-arg", value_name = "ARG", allow_hyphen_values = true)]
    host_args: Vec<String>,
    /// Realtime: an answer is in time within this of its step's start (default 90 %
    /// of dt).
    #[arg(long)]
    deadline_ms: Option<f64>,
    /// Lockstep: longest wait for a due answer, s.
    #[arg(long, default_value_t = 60.0)]
    answer_timeout_s: f64,
    /// Longest wait for the host at the start, s.
    #[arg(long, default_value_t = 60.0)]
    connect_timeout_s: f64,
    /// Print nothing but errors.
    #[arg(long)]
    quiet: bool,
}

fn seconds(x: f64, what: &str) -> Result<std::time::Duration> {
    if !(x.is_finite() && x > 0.0) {
        bail!("{what} {x}: must be a positive number of seconds");
    }
    Ok(std::time::Duration::from_secs_f64(x))
}

fn run_hil(scenario: &Path, common: &Common, a: &HilArgs) -> Result<ExitCode> {
    use planner_ipc::PrefixSweep;
    use sim_feeder::hil::{self, HostProcess};
    use sim_feeder::ipc::{IpcOptions, Mode};
    let stop = hil::install_stop_handler()?;
    let mut p = prepare(scenario, common)?;
    let mode = a.mode;
    if a.spawn_host && a.prefix.is_some() {
        bail!(
            "hil: --prefix names a host started separately; --spawn-host picks a unique prefix of its own"
        );
    }
    let prefix_name = if a.spawn_host {
        hil::unique_prefix_name()
    } else {
        a.prefix.clone().unwrap_or_default()
    };
    let prefix =
        planner_ipc::Prefix::new(&prefix_name).map_err(|e| anyhow::anyhow!("--prefix: {e}"))?;
    // As planner-host does: iceoryx2's fall-back paths (dead-node cleanup) use this prefix.
    let _ = prefix.make_process_global();
    let deadline = match a.deadline_ms {
        Some(ms) => seconds(ms * 1e-3, "--deadline-ms (in s)")?,
        None => hil::default_deadline(p.spec.scenario.dt_ns, mode),
    };
    let answer_timeout = seconds(a.answer_timeout_s, "--answer-timeout-s")?;
    let connect_timeout = seconds(a.connect_timeout_s, "--connect-timeout-s")?;
    // A directory this run creates is removed again if no host answers (nothing was run);
    // one that existed is left as it was found, but for the files written below.
    let created_out = !a.out.exists();
    let mut rec = Recorder::new(Some(&a.out), RecordLevel::Full)?;
    for (name, content) in &p.files {
        rec.write_file(name, content)?;
    }
    // Guards, dropped in reverse: the link (the feeder's node) first, then the host, then
    // the prefix's files.
    let _sweep = a.spawn_host.then(|| PrefixSweep::new(prefix.clone()));
    let mut host: Option<HostProcess> = None;
    let mut host_source = None;
    if a.spawn_host {
        let binary = hil::host_binary(a.host_binary.as_deref())?;
        let resolved = a.out.join(planner_config::RESOLVED_FILE);
        let (host_toml, source) =
            hil::write_host_config(a.host_config.as_deref(), &a.out, &resolved, &prefix_name)?;
        host_source = Some(source);
        let mut args: Vec<String> = vec![
            "--config".into(),
            host_toml.display().to_string(),
            "--stats-json".into(),
            a.out.join("host_stats.json").display().to_string(),
        ];
        let user_has = |flag: &str| {
            a.host_args
                .iter()
                .any(|x| x == flag || x.starts_with(&format!("{flag}=")))
        };
        if !user_has("--planner") {
            args.extend(["--planner".into(), p.spec.config.planner.name().into()]);
        }
        if !user_has("--trigger") {
            args.extend(["--trigger".into(), a.host_trigger.clone()]);
        }
        if mode == Mode::Lockstep && !user_has("--priority") {
            args.extend(["--priority".into(), "0".into()]);
        }
        args.extend(a.host_args.iter().cloned());
        let _ = std::fs::remove_file(a.out.join("host_stats.json"));
        let h = HostProcess::spawn(&binary, &args, &a.out.join("host.log"))?;
        if !a.quiet {
            eprintln!(
                "sim-feeder: started {} (pid {}) on prefix {:?}: {}",
                binary.display(),
                h.id(),
                prefix.as_str(),
                args.join(" ")
            );
        }
        host = Some(h);
    }
    let opts = IpcOptions {
        prefix: prefix.clone(),
        mode,
        config: p.spec.config,
        dt_ns: p.spec.scenario.dt_ns,
        deadline,
        answer_timeout,
        connect_timeout,
        stop: stop.clone(),
        fields: true,
        fields_wait: if a.spawn_host {
            std::time::Duration::from_secs(10)
        } else {
            std::time::Duration::from_secs(1)
        },
    };
    let watch = host.as_ref().map(HostProcess::watch);
    let mut link = match hil::connect(opts, watch, a.quiet) {
        Ok(l) => l,
        Err(e) => {
            let tail = host.as_ref().map(|h| h.log_tail(15)).unwrap_or_default();
            if tail.is_empty() {
                drop(rec);
                if created_out && std::fs::remove_dir_all(&a.out).is_ok() {
                    return Err(e.context(format!("no run: {} removed again", a.out.display())));
                }
                return Err(e);
            }
            // The host's log stays in the output directory: it says why.
            return Err(e.context(format!(
                "planner-host's last lines (all of it in {}):\n{tail}",
                a.out.join("host.log").display()
            )));
        }
    };
    let info = link.host_info();
    if info.planner != Some(p.spec.config.planner) {
        eprintln!(
            "sim-feeder: note: the host plans with {}, this run asked for {}",
            info.planner.map_or("an unknown planner", |k| k.name()),
            p.spec.config.planner.name()
        );
    }
    p.run_info["link"] = json!(sim_feeder::link::Transport::name(&link));
    p.run_info["ipc"] = json!({
        "mode": mode.name(),
        "prefix": prefix.as_str(),
        "spawn_host": a.spawn_host,
        "host_settings": host_source,
        "host_trigger": if info.trigger == 1 { "triggered" } else { "periodic" },
        "host_period_ms": info.period_ns as f64 * 1e-6,
        "deadline_ms": deadline.as_secs_f64() * 1e3,
    });
    rec.write_json("run.json", &p.run_info)?;
    let mut pool = Vec::new();
    let result = sim_feeder::sim::run(&p.spec, &mut link, &mut pool, &mut rec);
    let ipc_stats = link.stats().clone();
    drop(link);
    let host_status = host.as_mut().and_then(|h| {
        h.stop(std::time::Duration::from_secs(10));
        h.status()
    });
    let mut summary = match result {
        Ok(s) => s,
        Err(e) => {
            let tail = host.as_ref().map(|h| h.log_tail(15)).unwrap_or_default();
            let e = e.context("hil run");
            if tail.is_empty() {
                return Err(e);
            }
            return Err(e.context(format!("planner-host's last lines:\n{tail}")));
        }
    };
    let host_stats: Option<serde_json::Value> =
        std::fs::read_to_string(a.out.join("host_stats.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    if let Some(c) = host_stats.as_ref().map(|h| &h["compute_ms"]) {
        // The planning calls' compute time is the host's.
        summary.compute_ms = sim_feeder::metrics::ComputeMs {
            p50: c["p50"].as_f64(),
            p99: c["p99"].as_f64(),
            p999: c["p999"].as_f64(),
            max: c["max"].as_f64(),
        };
    }
    let mut v = serde_json::to_value(&summary)?;
    v["ipc"] = ipc_stats.to_json();
    v["ipc"]["mode"] = json!(mode.name());
    v["host_exit"] = json!(host_status);
    rec.write_json("summary.json", &v)?;
    if !a.quiet {
        print_summary(&summary, &a.out);
        let (p50, p99, max) = ipc_stats.rtt_ms();
        println!(
            "  ipc {} on {}: {} samples published, {} answered ({} plans, {} host fallbacks for refused samples, {} over budget); {} late ({} arrived later), {} never answered",
            mode.name(),
            prefix.as_str(),
            ipc_stats.published,
            ipc_stats.answered,
            ipc_stats.plans,
            ipc_stats.host_rejections,
            ipc_stats.budget_fallbacks,
            ipc_stats.late,
            ipc_stats.late_arrived,
            ipc_stats.unanswered
        );
        println!(
            "  round trip (publish -> trajectory taken) ms p50 {} p99 {} max {}; feeder steps behind schedule {}; host lost {} time(s)",
            opt(p50, ""),
            opt(p99, ""),
            opt(max, ""),
            ipc_stats.feeder_overruns,
            ipc_stats.host_lost
        );
        if let Some(h) = &host_stats {
            println!(
                "  host: {} cycles, {} deadline misses, {} fallbacks, monitor {}, {} allocations in the loop; samples received {} = planned {} + rejected {} + superseded {} + pending {}",
                h["cycles"],
                h["deadline_misses"],
                h["fallbacks"],
                h["monitor_state"].as_str().unwrap_or("?"),
                h["allocations_in_loop"],
                h["samples"]["received"],
                h["samples"]["planned"],
                h["samples"]["rejected"],
                h["samples"]["superseded"],
                h["samples"]["pending"]
            );
        }
        if let Some(s) = &host_status {
            println!(
                "  planner-host {s}; its statistics in {}",
                a.out.join("host_stats.json").display()
            );
        }
    }
    if summary.terminated_by == "interrupted" {
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}

fn print_aggregate(agg: &serde_json::Value, out: &Path) {
    let m = &agg["metrics"];
    let rate = |k: &str| {
        m[k]["rate"]
            .as_f64()
            .map_or("n/a".into(), |r| format!("{:.1}%", 100.0 * r))
    };
    let p = |k: &str, q: &str| m[k][q].as_f64().map_or("n/a".into(), |v| format!("{v:.2}"));
    println!(
        "{} runs of {} ({}, traffic {})",
        agg["runs"],
        agg["scenario"].as_str().unwrap_or("?"),
        agg["planner"].as_str().unwrap_or("?"),
        agg["traffic"].as_str().unwrap_or("?")
    );
    println!(
        "  collided {}   safety >= 8 m {}   changed lane {}",
        rate("collided"),
        rate("safety_above_critical"),
        rate("changed_lane")
    );
    println!(
        "  min safety distance p5 {} p50 {} m   min footprint clearance p5 {} m",
        p("min_safety_distance_m", "p5"),
        p("min_safety_distance_m", "p50"),
        p("min_footprint_clearance_m", "p5")
    );
    println!("  aggregate in {}", out.join("aggregate.json").display());
}

fn main() -> ExitCode {
    // `sim-feeder ... | head`: stdout closed by the reader ends the program quietly with
    // the shell's SIGPIPE status, as a Unix tool does, not with a panic and a backtrace.
    // Everything is recorded before the summary is printed.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let msg = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info);
    }));
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("sim-feeder: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
