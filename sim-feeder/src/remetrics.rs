//! `sim-feeder metrics DIR`: the metrics of a recording made elsewhere (the SUMO bridge of
//! the Python client, or any simulator that writes the recording's `run.json`,
//! `scenario.toml`, `states.csv` and `plans.jsonl`), computed by the same
//! [`Metrics`] as a `run`, so that the rows of a comparison mean the same.
//!
//! From `states.csv`: every state metric of [`crate::metrics`]; the executed jerk of the
//! host is taken from its `jerk_s`, `jerk_d` columns where given, else from the change of
//! its acceleration per step. From `plans.jsonl`: the answers per `status`. What a
//! recording of another simulator does not have (compute times, predictions, rejected
//! inputs) stays empty.

use std::path::Path;

use anyhow::{Context, Result, bail};
use planner_core::wire::StatusCode;
use serde::Deserialize;

use crate::metrics::{Metrics, Summary};
use crate::plot::data::Recording;

#[derive(Deserialize)]
struct StatusLine {
    step: usize,
    status: String,
}

/// The host's executed jerk per step from `states.csv` (`None` where a column is empty).
fn host_jerks(dir: &Path) -> Result<Vec<Option<[f32; 2]>>> {
    let path = dir.join("states.csv");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |n: &str| header.iter().position(|c| *c == n);
    let (Some(step), Some(role), Some(js), Some(jd)) =
        (col("step"), col("role"), col("jerk_s"), col("jerk_d"))
    else {
        return Ok(Vec::new());
    };
    let mut out: Vec<Option<[f32; 2]>> = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f.get(role) != Some(&"host") {
            continue;
        }
        let Some(k) = f.get(step).and_then(|x| x.parse::<usize>().ok()) else {
            continue;
        };
        let j = match (
            f.get(js).and_then(|x| x.parse::<f32>().ok()),
            f.get(jd).and_then(|x| x.parse::<f32>().ok()),
        ) {
            (Some(a), Some(b)) => Some([a, b]),
            _ => None,
        };
        if out.len() <= k {
            out.resize(k + 1, None);
        }
        out[k] = j;
    }
    Ok(out)
}

/// The summary of the recording in `dir` (identity from `run.json`).
pub fn summarize(dir: &Path) -> Result<Summary> {
    let rec = Recording::load(dir, false)?;
    let run_path = dir.join("run.json");
    let run: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&run_path)
            .with_context(|| format!("cannot read {}", run_path.display()))?,
    )
    .with_context(|| format!("{}: not JSON", run_path.display()))?;
    let dt = run
        .get("dt")
        .and_then(serde_json::Value::as_f64)
        .filter(|x| x.is_finite() && *x > 0.0 && *x <= 1.0)
        .with_context(|| format!("{}: dt must be a number in (0, 1] s", run_path.display()))?;
    let Some(host) = rec.steps[0].vehicles.iter().find(|v| v.host).map(|v| v.id) else {
        bail!(
            "{}: no host row at the first step",
            dir.join("states.csv").display()
        );
    };
    let mut m = Metrics::new(dt as f32, rec.road, host, rec.fp).with_bodies(rec.bodies());
    let jerks = host_jerks(dir)?;
    let mut prev_acc: Option<[f32; 2]> = None;
    for st in &rec.steps {
        let pairs: Vec<(u32, planner_core::dynamics::State)> =
            st.vehicles.iter().map(|v| (v.id, v.state)).collect();
        m.observe_states(st.step, &pairs);
        let Some(h) = st.vehicles.iter().find(|v| v.host) else {
            continue;
        };
        let acc = [h.state[4], h.state[5]];
        let u = match jerks.get(st.step).copied().flatten() {
            Some(j) => Some(j),
            None => prev_acc.map(|p| [(acc[0] - p[0]) / dt as f32, (acc[1] - p[1]) / dt as f32]),
        };
        if let Some(u) = u {
            m.observe_input(u, false, false);
        }
        prev_acc = Some(acc);
    }
    let plans_path = dir.join("plans.jsonl");
    if let Ok(text) = std::fs::read_to_string(&plans_path) {
        for (n, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let p: StatusLine = serde_json::from_str(line).with_context(|| {
                format!(
                    "{}: line {}: no step or status",
                    plans_path.display(),
                    n + 1
                )
            })?;
            let code = [
                StatusCode::Converged,
                StatusCode::IterationCap,
                StatusCode::Fallback,
                StatusCode::SafetyOverride,
                StatusCode::BudgetStop,
            ]
            .into_iter()
            .find(|c| c.name() == p.status);
            m.observe_status(p.step, code);
        }
    }
    let mut s = m.finish();
    let text = |k: &str| {
        run.get(k)
            .and_then(|v| v.as_str())
            .unwrap_or("?")
            .to_string()
    };
    s.scenario = rec.scenario.clone();
    s.seed = rec.seed;
    s.planner = rec.planner.clone();
    s.traffic = text("traffic");
    s.link = text("link");
    s.duration_s = ((s.steps.saturating_sub(1)) as f64 * dt * 1e6).round() / 1e6;
    s.terminated_by = "duration".into();
    Ok(s)
}
