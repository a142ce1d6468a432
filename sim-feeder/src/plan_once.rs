//! `sim-feeder plan-once SCENARIO`: one plan from a scenario's first sensor sample, with a
//! fresh workspace, printed as the core's JSON report (`planner_core::report`, the report
//! of the core example, with the workspace size) or as one line.
//!
//! The sample is step 0 of a run of the scenario (its own seed, or `--seed`: the sensor
//! noise and the random vehicles), planned with the run's configuration (`--planner`,
//! `--planner-config`, resolved against the scenario as by `run`), after the host's own
//! checks ([`crate::link::PlannerInstance`]). planner-host used to offer this as
//! `planner-host plan-once`; scenario files are the simulator's, so it lives here.

use std::path::Path;

use anyhow::{Context, Result, bail};
use planner_core::report::{Extras, lane_name, write_plan_json};
use planner_core::wire::{FallbackReason, PlannerKind, StatusCode, Trajectory};
use planner_core::{Planner, PlannerConfig};

use crate::link::{Outcome, PlannerInstance};
use crate::planner_config;
use crate::scenario::Scenario;
use crate::sim::initial_states;

/// One plan and what it was made with.
#[derive(Debug)]
pub struct OnePlan {
    /// The scenario's name.
    pub scenario: String,
    /// The seed of the sample.
    pub seed: u64,
    /// The configuration, resolved against the scenario.
    pub config: PlannerConfig,
    /// The plan.
    pub trajectory: Box<Trajectory>,
}

/// Plans once from the first sample of the scenario file `path` with `base` (named
/// `source` in errors) resolved for `kind`; `seed` overrides the scenario's.
pub fn plan_once(
    path: &Path,
    base: &PlannerConfig,
    kind: PlannerKind,
    source: &str,
    seed: Option<u64>,
) -> Result<OnePlan> {
    let cwd = std::env::current_dir().context("the current directory")?;
    let path =
        crate::compare::resolve_scenario(&path.to_string_lossy(), &cwd).context("SCENARIO")?;
    let scenario = Scenario::load(&path)?;
    let config = planner_config::resolve(base, &scenario, kind, source)?;
    let seed = seed.unwrap_or(scenario.seed);
    let states = initial_states(&scenario, &config, seed)?;
    let mut planner = PlannerInstance::new(&config)?;
    let mut trajectory = Box::new(Trajectory::ZERO);
    match planner.plan(&states, &mut trajectory).0 {
        Outcome::Planned { .. } => {}
        Outcome::Rejected { reason, message } => bail!(
            "{}: the first sample (seed {seed}) was rejected by the planner ({reason}): {message}",
            path.display()
        ),
    }
    Ok(OnePlan {
        scenario: scenario.name,
        seed,
        config,
        trajectory,
    })
}

impl OnePlan {
    /// The core's JSON report of the plan, with the workspace size (one line, no newline).
    pub fn report_json(&self) -> String {
        let mut out = String::new();
        let extras = Extras {
            workspace_bytes: Some(Planner::BYTES),
            ..Extras::default()
        };
        // Writing into a String cannot fail.
        let _ = write_plan_json(&mut out, &self.trajectory, &self.config.road, &extras);
        out
    }

    /// One line: `plan converged, target lane left, 80 steps, 5 equilibrium iterations
    /// (scenario lane_change, seed 1, planner iupf)`; a fallback names its reason.
    pub fn summary_line(&self) -> String {
        let t = &self.trajectory;
        let status = match StatusCode::from_code(t.status) {
            Some(StatusCode::Fallback) => format!(
                "fallback ({})",
                FallbackReason::from_code(t.fallback_reason).map_or("unknown", |r| r.name())
            ),
            Some(s) => s.name().to_string(),
            None => "unknown".to_string(),
        };
        format!(
            "plan {status}, target lane {}, {} steps, {} equilibrium iterations (scenario {}, seed {}, planner {})",
            lane_name(&self.config.road, t.diagnostics.target_lane as usize),
            t.steps,
            t.diagnostics.mfg_iterations,
            self.scenario,
            self.seed,
            self.config.planner.name()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_lane_change_plans_left_and_reports() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/lane_change.toml");
        let p = plan_once(
            &path,
            &PlannerConfig::default(),
            PlannerKind::Iupf,
            "defaults",
            None,
        )
        .unwrap();
        let v: serde_json::Value = serde_json::from_str(&p.report_json()).unwrap();
        assert_eq!(v["target_lane"], "left");
        assert_eq!(v["workspace_bytes"], Planner::BYTES);
        assert!(v["mfg_residuals"].as_array().unwrap().len() >= 2);
        let line = p.summary_line();
        assert!(
            line.starts_with("plan converged, target lane left, 80 steps")
                || line.starts_with("plan iteration_cap, target lane left, 80 steps"),
            "{line}"
        );
        assert!(
            line.ends_with("(scenario lane_change, seed 1, planner iupf)"),
            "{line}"
        );
    }
}
