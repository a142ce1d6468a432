//! The host's real-time settings (`configs/host.toml`) and the command-line overrides.
//!
//! Every table is `#[serde(default, deny_unknown_fields)]`: the file sets only what it
//! changes, a misspelt key is an error naming the file, the key and the line
//! (`planner_rt::config`); a file that sets no key is an error; every number has a range,
//! stated on its field and in the error of [`HostSettings::validate`]. The planner's own parameters live in a separate file
//! (`planner_config`, relative to host.toml), a `PlannerConfig` in TOML.

use std::path::{Path, PathBuf};

use planner_rt::config::{ConfigFileError, load_config_file};
use planner_rt::rt::RtOptions;
use serde::{Deserialize, Serialize};

/// How a cycle is started.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// On an absolute `CLOCK_MONOTONIC` schedule (`clock_nanosleep` with
    /// `TIMER_ABSTIME`): cycle k starts at t0 + k * period, no drift.
    Periodic,
    /// On each new states sample (the feeder's `iupf/vehicle_states` event) through an
    /// iceoryx2 WaitSet whose deadline is the staleness limit.
    Triggered,
}

impl Trigger {
    /// snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Periodic => "periodic",
            Self::Triggered => "triggered",
        }
    }
}

/// All of host.toml.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct HostSettings {
    /// The planner parameter file, relative to host.toml (a `PlannerConfig` in TOML).
    pub planner_config: PathBuf,
    /// Isolation prefix name (`iupf_<NAME>_`; empty: `iupf_`); `--prefix` overrides.
    pub prefix: String,
    /// The cycle.
    #[serde(rename = "loop")]
    pub cycle: LoopSettings,
    /// The deadline monitor.
    pub monitor: MonitorSettings,
    /// Real-time options of the loop thread (`[rt]`).
    pub rt: RtOptions,
    /// What else is published and how often.
    pub publish: PublishSettings,
    /// Dead-node supervision.
    pub supervision: SupervisionSettings,
    /// Logging.
    pub log: LogSettings,
}

impl Default for HostSettings {
    fn default() -> Self {
        Self {
            planner_config: PathBuf::from("planner.toml"),
            prefix: String::new(),
            cycle: LoopSettings::default(),
            monitor: MonitorSettings::default(),
            rt: RtOptions::default(),
            publish: PublishSettings::default(),
            supervision: SupervisionSettings::default(),
            log: LogSettings::default(),
        }
    }
}

/// `[loop]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopSettings {
    /// `periodic` or `triggered`.
    pub trigger: Trigger,
    /// Cycle period, ms (the model's dt: 100). Range: 1..=10000.
    pub period_ms: u64,
    /// Compute budget per cycle as a fraction of the period. Range: [0.05, 1].
    pub budget_fraction: f64,
    /// Input older than this is stale, ms (wall clock; simulation time in lockstep).
    /// Range: `period_ms`..=10000.
    pub stale_after_ms: u64,
    /// Stop after this many cycles; 0 runs until SIGINT/SIGTERM. Range: 0..=100000000
    /// (over a day at 1 ms).
    pub cycles: u64,
    /// Triggered mode: from this long before the next sample's expected arrival (the last
    /// arrival plus one period) until it arrives or as long after, poll the subscriber
    /// itself and the WaitSet without blocking, so that the wake-up pays neither the
    /// notification's trip through the kernel nor the cross-core wake-up (about 30 us of
    /// the median IPC latency here, docs/measurements.md); 0 always blocks. Costs about
    /// 2 * spin_us of CPU per period. Range: 0..=10000.
    pub spin_us: u64,
}

impl Default for LoopSettings {
    fn default() -> Self {
        Self {
            trigger: Trigger::Periodic,
            period_ms: 100,
            budget_fraction: 0.5,
            stale_after_ms: 300,
            cycles: 0,
            spin_us: 1000,
        }
    }
}

/// `[monitor]`: the deadline supervision state machine.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonitorSettings {
    /// Consecutive misses that take `failed` to `expired` (degraded mode). Range: 1..=1000.
    pub max_consecutive_misses: u32,
    /// Consecutive good cycles that take `failed` or `expired` back to `ok`.
    /// Range: 1..=10000.
    pub recovery_cycles: u32,
}

impl Default for MonitorSettings {
    fn default() -> Self {
        Self {
            max_consecutive_misses: 3,
            recovery_cycles: 10,
        }
    }
}

/// `[publish]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct PublishSettings {
    /// Interval of `iupf/diagnostics`, ms. Range: 1..=60000.
    pub diagnostics_interval_ms: u64,
    /// Publish `iupf/fields` every this many planned cycles; 0: never. Range: 0..=1000000.
    pub fields_every_cycles: u64,
}

impl Default for PublishSettings {
    fn default() -> Self {
        Self {
            diagnostics_interval_ms: 1000,
            fields_every_cycles: 0,
        }
    }
}

/// `[supervision]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisionSettings {
    /// Interval of the dead-node scan (off the loop thread), ms. Range: 1..=60000.
    pub node_scan_interval_ms: u64,
}

impl Default for SupervisionSettings {
    fn default() -> Self {
        Self {
            node_scan_interval_ms: 500,
        }
    }
}

/// `[log]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogSettings {
    /// `error`, `warn`, `info`, `debug` or `trace`.
    pub level: String,
    /// Level of iceoryx2's own messages (`fatal`, `error`, `warn`, `info`, `debug`, `trace`).
    pub iceoryx2_level: String,
    /// Records the log queue holds before it drops (counted). Range: 16..=1048576.
    pub queue_capacity: usize,
}

impl Default for LogSettings {
    fn default() -> Self {
        Self {
            level: "info".into(),
            iceoryx2_level: "warn".into(),
            queue_capacity: 1024,
        }
    }
}

impl HostSettings {
    /// Loads host.toml (a file that sets no key is an error) and checks its ranges.
    pub fn load(path: &Path) -> Result<Self, ConfigFileError> {
        let s: Self = load_config_file(path)?;
        s.validate(path)?;
        Ok(s)
    }

    /// The planner parameter file, resolved against the directory of host.toml.
    pub fn planner_config_path(&self, host_toml: &Path) -> PathBuf {
        if self.planner_config.is_absolute() {
            self.planner_config.clone()
        } else {
            host_toml
                .parent()
                .unwrap_or(Path::new("."))
                .join(&self.planner_config)
        }
    }

    /// Period, ns.
    pub fn period_ns(&self) -> u64 {
        self.cycle.period_ms * 1_000_000
    }

    /// Compute budget, ns.
    pub fn budget_ns(&self) -> u64 {
        (self.period_ns() as f64 * self.cycle.budget_fraction) as u64
    }

    /// Staleness limit, ns.
    pub fn stale_ns(&self) -> u64 {
        self.cycle.stale_after_ms * 1_000_000
    }

    /// Checks ranges; the error names `file` and the key.
    pub fn validate(&self, file: &Path) -> Result<(), ConfigFileError> {
        let err = |key: &str, problem: &str| ConfigFileError {
            file: file.to_path_buf(),
            key: Some(key.to_string()),
            line: None,
            problem: problem.to_string(),
        };
        let count = |x: u64, lo: u64, hi: u64, key: &str| {
            if (lo..=hi).contains(&x) {
                Ok(())
            } else {
                Err(err(key, &format!("must be {lo}..={hi}, got {x}")))
            }
        };
        let c = &self.cycle;
        count(c.period_ms, 1, 10_000, "loop.period_ms")?;
        if !(c.budget_fraction >= 0.05 && c.budget_fraction <= 1.0) {
            return Err(err(
                "loop.budget_fraction",
                &format!("must be in [0.05, 1], got {}", c.budget_fraction),
            ));
        }
        if !(c.period_ms..=10_000).contains(&c.stale_after_ms) {
            return Err(err(
                "loop.stale_after_ms",
                &format!(
                    "must be in [loop.period_ms, 10000] = [{}, 10000], got {}",
                    c.period_ms, c.stale_after_ms
                ),
            ));
        }
        count(c.cycles, 0, 100_000_000, "loop.cycles")?;
        count(c.spin_us, 0, 10_000, "loop.spin_us")?;
        let m = &self.monitor;
        count(
            m.max_consecutive_misses.into(),
            1,
            1000,
            "monitor.max_consecutive_misses",
        )?;
        count(
            m.recovery_cycles.into(),
            1,
            10_000,
            "monitor.recovery_cycles",
        )?;
        if let Err((key, problem)) = self.rt.check() {
            return Err(err(&format!("rt.{key}"), &problem));
        }
        let p = &self.publish;
        count(
            p.diagnostics_interval_ms,
            1,
            60_000,
            "publish.diagnostics_interval_ms",
        )?;
        count(
            p.fields_every_cycles,
            0,
            1_000_000,
            "publish.fields_every_cycles",
        )?;
        count(
            self.supervision.node_scan_interval_ms,
            1,
            60_000,
            "supervision.node_scan_interval_ms",
        )?;
        if crate::rtlog::parse_level(&self.log.level).is_none() {
            return Err(err(
                "log.level",
                "must be one of error, warn, info, debug, trace",
            ));
        }
        if crate::rtlog::parse_iceoryx2_level(&self.log.iceoryx2_level).is_none() {
            return Err(err(
                "log.iceoryx2_level",
                "must be one of fatal, error, warn, info, debug, trace",
            ));
        }
        count(
            self.log.queue_capacity as u64,
            16,
            1 << 20,
            "log.queue_capacity",
        )?;
        planner_ipc::Prefix::new(&self.prefix).map_err(|e| err("prefix", &e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<HostSettings, ConfigFileError> {
        let p = Path::new("configs/host.toml");
        let s: HostSettings = planner_rt::config::parse_config_file(p, text)?;
        s.validate(p)?;
        Ok(s)
    }

    /// The defaults with the loop thread unpinned (the default CPU 1 needs two CPUs).
    const UNPINNED: &str = "[rt]\ncpu = -1\n";

    #[test]
    fn defaults_are_valid() {
        let s = parse(UNPINNED).unwrap();
        let mut d = HostSettings::default();
        d.rt.cpu = -1;
        assert_eq!(s, d);
        assert_eq!(s.budget_ns(), 50_000_000);
        assert_eq!(
            s.planner_config_path(Path::new("configs/host.toml")),
            PathBuf::from("configs/planner.toml")
        );
    }

    #[test]
    fn errors_name_file_and_key() {
        let e = parse("[loop]\nperiod_ms = 100\ntriger = \"periodic\"\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("loop.triger"));
        assert_eq!(e.line, Some(3));
        let e = parse("[loop]\nbudget_fraction = 1.5\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "configs/host.toml: key `loop.budget_fraction`: must be in [0.05, 1], got 1.5"
        );
        let e = parse("[loop]\ntrigger = \"sometimes\"\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("loop.trigger"));
        let e = parse("[rt]\npriority = 120\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("rt.priority"));
    }

    /// Issue 12 item 6: values that were accepted and aborted or misbehaved.
    #[test]
    fn values_that_were_accepted_are_errors() {
        let cases = [
            (
                "[loop]\nbudget_fraction = 1e-300\n",
                "loop.budget_fraction",
                "must be in [0.05, 1]",
            ),
            (
                "[loop]\nstale_after_ms = 100000000000000\n",
                "loop.stale_after_ms",
                "must be in [loop.period_ms, 10000] = [100, 10000]",
            ),
            (
                "[rt]\nprefault_stack_kib = 16384\n",
                "rt.prefault_stack_kib",
                "must be 0..=8192",
            ),
            (
                "[rt]\nprefault_stack_kib = 65536\n",
                "rt.prefault_stack_kib",
                "must be 0..=8192",
            ),
            (
                "[rt]\ncpu = 9999\n",
                "rt.cpu",
                "must be -1 (no pinning) or 0..=",
            ),
            (
                "[rt]\ncpu = -5\n",
                "rt.cpu",
                "must be -1 (no pinning) or 0..=",
            ),
        ];
        for (text, key, problem) in cases {
            let e = parse(text).unwrap_err();
            assert_eq!(e.key.as_deref(), Some(key), "{text}: {e}");
            assert!(e.problem.starts_with(problem), "{text}: {e}");
        }
        for text in ["", "# host settings\n# all defaults\n"] {
            let e = parse(text).unwrap_err();
            assert!(
                e.to_string()
                    .starts_with("configs/host.toml: empty config file"),
                "{e}"
            );
        }
    }

    /// Every numeric key of host.toml has a range: 1e30, -1e30 and NaN (floats) or 1e9
    /// (integers) in any one of them is an error naming that key.
    #[test]
    fn every_numeric_key_has_a_range() {
        let mut d = HostSettings::default();
        d.rt.cpu = -1;
        let table: toml::Table = toml::from_str(&toml::to_string(&d).unwrap()).unwrap();
        let variants = planner_rt::config::out_of_range_variants(&table);
        assert!(variants.len() >= 14, "{} variants", variants.len());
        for (key, t) in variants {
            let text = toml::to_string(&t).unwrap();
            let Err(e) = parse(&text) else {
                panic!("{key}: an extreme value was accepted");
            };
            assert_eq!(e.key.as_deref(), Some(key.as_str()), "{key}: {e}");
        }
    }

    #[test]
    fn the_shipped_host_toml_is_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/host.toml");
        let s = HostSettings::load(&root).unwrap();
        let planner =
            planner_rt::config::load_planner_config(&s.planner_config_path(&root)).unwrap();
        // planner-core's defaults are still being tuned: drift is reported, not fatal.
        let d = planner_core::PlannerConfig::default();
        let sections = [
            (
                "planner",
                format!("{:?}", planner.planner),
                format!("{:?}", d.planner),
            ),
            (
                "road",
                format!("{:?}", planner.road),
                format!("{:?}", d.road),
            ),
            (
                "grid",
                format!("{:?}", planner.grid),
                format!("{:?}", d.grid),
            ),
            (
                "horizon",
                format!("{:?}", planner.horizon),
                format!("{:?}", d.horizon),
            ),
            (
                "dynamics",
                format!("{:?}", planner.dynamics),
                format!("{:?}", d.dynamics),
            ),
            (
                "fields",
                format!("{:?}", planner.fields),
                format!("{:?}", d.fields),
            ),
            (
                "fusion",
                format!("{:?}", planner.fusion),
                format!("{:?}", d.fusion),
            ),
            (
                "control",
                format!("{:?}", planner.control),
                format!("{:?}", d.control),
            ),
            (
                "equilibrium",
                format!("{:?}", planner.equilibrium),
                format!("{:?}", d.equilibrium),
            ),
            (
                "styles",
                format!("{:?}", planner.styles),
                format!("{:?}", d.styles),
            ),
            (
                "validation",
                format!("{:?}", planner.validation),
                format!("{:?}", d.validation),
            ),
            (
                "baselines",
                format!("{:?}", planner.baselines),
                format!("{:?}", d.baselines),
            ),
        ];
        let differ: Vec<&str> = sections
            .iter()
            .filter(|(_, a, b)| a != b)
            .map(|(n, _, _)| *n)
            .collect();
        if !differ.is_empty() {
            println!(
                "NOTE: configs/planner.toml differs from PlannerConfig::default() in [{}]",
                differ.join(", ")
            );
        }
    }
}
