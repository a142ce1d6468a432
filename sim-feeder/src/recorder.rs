//! The recording of a run: what lands in `--out DIR`.
//!
//! | file | content |
//! | --- | --- |
//! | `run.json` | what ran: scenario, seed, planner, traffic, link, planner config file, steps, dt |
//! | `scenario.toml` | the scenario file as read |
//! | `planner.toml` | the planner configuration file, if one was given (`replay` uses it) |
//! | `states.csv` | one row per vehicle and step: `step,t_s,id,role,style,s,d,vs,vd,as,ad,jerk_s,jerk_d,lane,control,length,width` (true states of the body's centre; the input applied from this step to the next, empty at the last step; the body, m; readers take a file without the last two columns as 4.8 m x 1.8 m cars) |
//! | `plans.jsonl` | one line per answer to the host's samples: status, reason, B, R, B_bar, R_bar, Phi and grad Phi at the host, equilibrium residuals, rho, fusion residual and energy, candidate costs, maneuver probabilities, what the safety layer did (`safety`: verdict, committed steps, emergency lane, road-clamped steps, the plan's and the published conflict), the output digest; or the rejection |
//! | `predictions.jsonl` | one line per host plan: per predicted vehicle its candidates (`[s, d]` per step) with probability > 0 |
//! | `inputs.jsonl` | every sample that reached a planner, exactly (floats as IEEE-754 bit patterns), with the digest of its answer: what `replay` feeds back |
//! | `events.jsonl` | faults, rejections, host stops in lane, collisions, lane changes, scripts, missing field exports, termination |
//! | `timing.csv` | wall-clock compute time per planning call (`n,step,planner_for,compute_ms`): the only file that differs between two runs of one seed |
//! | `fields/t<time>.json` | field grids (benefit, risk, potential, row-major `[d][s]`) of the host's view at knot 0 of the plan at each snapshot time |
//! | `summary.json` | the metrics ([`crate::metrics`]) |
//!
//! Every float in the text files is written in its shortest round-trip form, so two runs
//! with the same seed write byte-identical files (but `timing.csv`).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use planner_core::wire::{
    COST_TERM_NAMES, FallbackReason, FieldGrids, StatusCode, Trajectory, VehicleStates, WireVehicle,
};
use serde_json::{Value, json};

use crate::digest::Digest;
use crate::link::{Answer, Outcome};

/// How much to record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordLevel {
    /// Everything.
    Full,
    /// `summary.json` and `run.json` only (batches).
    Summary,
    /// Nothing (tests).
    None,
}

/// Writes a run's files.
#[derive(Debug)]
pub struct Recorder {
    dir: Option<PathBuf>,
    level: RecordLevel,
    states: Option<BufWriter<File>>,
    plans: Option<BufWriter<File>>,
    predictions: Option<BufWriter<File>>,
    inputs: Option<BufWriter<File>>,
    events: Option<BufWriter<File>>,
    timing: Option<BufWriter<File>>,
    inputs_written: u64,
    /// Every answer digest in order (kept for tests and the determinism check).
    pub digests: Vec<(String, Option<Digest>)>,
}

fn create(dir: &Path, name: &str) -> Result<BufWriter<File>> {
    let p = dir.join(name);
    Ok(BufWriter::new(File::create(&p).with_context(|| {
        format!("cannot create {}", p.display())
    })?))
}

impl Recorder {
    /// A recorder writing into `dir` (created if missing) at `level`.
    pub fn new(dir: Option<&Path>, level: RecordLevel) -> Result<Self> {
        let mut r = Self {
            dir: dir.map(Path::to_path_buf),
            level,
            states: None,
            plans: None,
            predictions: None,
            inputs: None,
            events: None,
            timing: None,
            inputs_written: 0,
            digests: Vec::new(),
        };
        let Some(dir) = dir else { return Ok(r) };
        if level == RecordLevel::None {
            return Ok(r);
        }
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create output directory {}", dir.display()))?;
        if level == RecordLevel::Full {
            let mut states = create(dir, "states.csv")?;
            writeln!(
                states,
                "step,t_s,id,role,style,s,d,vs,vd,as,ad,jerk_s,jerk_d,lane,control,length,width"
            )?;
            let mut timing = create(dir, "timing.csv")?;
            writeln!(timing, "n,step,planner_for,compute_ms")?;
            r.states = Some(states);
            r.timing = Some(timing);
            r.plans = Some(create(dir, "plans.jsonl")?);
            r.predictions = Some(create(dir, "predictions.jsonl")?);
            r.inputs = Some(create(dir, "inputs.jsonl")?);
            r.events = Some(create(dir, "events.jsonl")?);
        }
        Ok(r)
    }

    /// Whether the per-step files are written.
    pub fn full(&self) -> bool {
        self.level == RecordLevel::Full && self.dir.is_some()
    }

    /// Writes a whole file into the directory (any level but `None`).
    pub fn write_file(&self, name: &str, content: &str) -> Result<()> {
        if let (Some(dir), true) = (&self.dir, self.level != RecordLevel::None) {
            let p = dir.join(name);
            std::fs::write(&p, content).with_context(|| format!("cannot write {}", p.display()))?;
        }
        Ok(())
    }

    /// Writes a JSON file (pretty) into the directory (any level but `None`).
    pub fn write_json(&self, name: &str, v: &impl serde::Serialize) -> Result<()> {
        let text = serde_json::to_string_pretty(v)? + "\n";
        self.write_file(name, &text)
    }

    /// One vehicle's row of `states.csv`.
    pub fn state_row(&mut self, row: &StateRow<'_>) -> Result<()> {
        let Some(w) = self.states.as_mut() else {
            return Ok(());
        };
        let x = row.state;
        write!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},",
            row.step, row.t_s, row.id, row.role, row.style, x[0], x[1], x[2], x[3], x[4], x[5]
        )?;
        match row.input {
            Some(u) => write!(w, "{},{},", u[0], u[1])?,
            None => write!(w, ",,")?,
        }
        writeln!(
            w,
            "{},{},{},{}",
            row.lane, row.control, row.body.0, row.body.1
        )?;
        Ok(())
    }

    /// An event.
    pub fn event(&mut self, step: usize, t_s: f64, kind: &str, detail: Value) -> Result<()> {
        let Some(w) = self.events.as_mut() else {
            return Ok(());
        };
        let line = json!({ "step": step, "t_s": t_s, "kind": kind, "detail": detail });
        writeln!(w, "{line}")?;
        Ok(())
    }

    /// The samples that reached planner `planner_for` (a vehicle id) in step `step`, with
    /// their answers (matched in order by sample id).
    pub fn inputs(
        &mut self,
        step: usize,
        planner_for: u32,
        published: &[VehicleStates],
        answers: &[Answer],
    ) -> Result<()> {
        let mut used = vec![false; answers.len()];
        for s in published {
            let id = crate::link::SampleId::of(s);
            let found = (0..answers.len()).find(|&i| !used[i] && answers[i].id == id);
            let answer = found.map(|i| {
                used[i] = true;
                &answers[i]
            });
            let n = self.inputs_written;
            self.inputs_written += 1;
            if let Some(a) = answer {
                let d = match &a.outcome {
                    Outcome::Planned { digest, .. } => Some(*digest),
                    Outcome::Rejected { .. } => None,
                };
                self.digests
                    .push((format!("{planner_for}/{}", id.sequence), d));
                if let (Some(t), Some(ns)) = (self.timing.as_mut(), a.compute_ns) {
                    writeln!(t, "{n},{step},{planner_for},{}", ns as f64 * 1e-6)?;
                }
            }
            let Some(w) = self.inputs.as_mut() else {
                continue;
            };
            let line = json!({
                "n": n,
                "step": step,
                "planner_for": planner_for,
                "sample": sample_to_json(s),
                "answer": answer.map(answer_to_json),
            });
            writeln!(w, "{line}")?;
        }
        Ok(())
    }

    /// A received host plan (its diagnostics) and its predictions.
    pub fn plan(&mut self, step: usize, t_s: f64, t: &Trajectory) -> Result<()> {
        if let Some(w) = self.plans.as_mut() {
            writeln!(w, "{}", plan_to_json(step, t_s, t))?;
        }
        if let Some(w) = self.predictions.as_mut() {
            let steps = (t.steps as usize).min(planner_core::HORIZON);
            let n = (t.prediction_count as usize).min(planner_core::MAX_VEHICLES);
            let vehicles: Vec<Value> = t.predictions[..n]
                .iter()
                .map(|p| {
                    let cands: Vec<Value> = (0..planner_core::MAX_CANDIDATES)
                        .filter(|&c| p.probabilities[c] > 0.0)
                        .map(|c| json!({ "lane": c, "probability": p.probabilities[c], "positions": p.positions[c][..=steps].to_vec() }))
                        .collect();
                    json!({ "id": p.id, "likely_lane": p.likely_lane, "candidates": cands })
                })
                .collect();
            writeln!(
                w,
                "{}",
                json!({ "step": step, "t_s": t_s, "answers_sequence": t.answers_sequence, "vehicles": vehicles })
            )?;
        }
        Ok(())
    }

    /// A rejected host sample.
    pub fn rejection(&mut self, step: usize, t_s: f64, a: &Answer) -> Result<()> {
        if let Some(w) = self.plans.as_mut() {
            writeln!(
                w,
                "{}",
                json!({ "step": step, "t_s": t_s, "answers_epoch": a.id.epoch, "answers_sequence": a.id.sequence, "answer": answer_to_json(a) })
            )?;
        }
        Ok(())
    }

    /// Field grids at a snapshot.
    pub fn fields(&mut self, step: usize, t_s: f64, knot: usize, g: &FieldGrids) -> Result<()> {
        let Some(dir) = self
            .dir
            .as_ref()
            .filter(|_| self.level == RecordLevel::Full)
        else {
            return Ok(());
        };
        let sub = dir.join("fields");
        std::fs::create_dir_all(&sub)
            .with_context(|| format!("cannot create {}", sub.display()))?;
        let v = json!({
            "step": step,
            "t_s": t_s,
            "knot": knot,
            "knot_time_s": g.knot_time_s,
            "answers_sequence": g.answers_sequence,
            "ns": g.ns, "nd": g.nd, "s0": g.s0, "ds": g.ds, "d0": g.d0, "dd": g.dd,
            "layout": "row-major [d][s]: value(i_s, i_d) = array[i_d * ns + i_s]",
            "benefit": g.benefit.to_vec(),
            "risk": g.risk.to_vec(),
            "potential": g.potential.to_vec(),
        });
        let p = sub.join(format!("t{t_s:07.3}.json"));
        std::fs::write(&p, v.to_string() + "\n")
            .with_context(|| format!("cannot write {}", p.display()))?;
        Ok(())
    }

    /// Flushes everything.
    pub fn flush(&mut self) -> Result<()> {
        for w in [
            &mut self.states,
            &mut self.plans,
            &mut self.predictions,
            &mut self.inputs,
            &mut self.events,
            &mut self.timing,
        ]
        .into_iter()
        .flatten()
        {
            w.flush()?;
        }
        Ok(())
    }
}

/// One row of `states.csv`.
#[derive(Debug)]
pub struct StateRow<'a> {
    /// Step.
    pub step: usize,
    /// Time, s.
    pub t_s: f64,
    /// Vehicle id.
    pub id: u32,
    /// `host` or `traffic`.
    pub role: &'a str,
    /// Style name.
    pub style: &'a str,
    /// True state.
    pub state: &'a [f32; 6],
    /// Input applied from this step on.
    pub input: Option<[f32; 2]>,
    /// Lane index of the centre.
    pub lane: usize,
    /// `planner`, `stop_in_lane`, `idm`, `lane_change`, `iupf`, `replay`.
    pub control: &'a str,
    /// Body length and width, m.
    pub body: (f32, f32),
}

fn answer_to_json(a: &Answer) -> Value {
    let mut v = match &a.outcome {
        Outcome::Planned { status, digest } => {
            json!({ "status": status.name(), "digest": digest.to_json() })
        }
        Outcome::Rejected { reason, message } => json!({ "rejected": reason, "message": message }),
    };
    if let Some(f) = a.host_fallback {
        v["host_fallback"] = json!(f);
    }
    v
}

fn bits(xs: &[f32]) -> Vec<u32> {
    xs.iter().map(|x| x.to_bits()).collect()
}

/// A sample as JSON, floats as bit patterns (exact, NaN included).
pub fn sample_to_json(s: &VehicleStates) -> Value {
    let h = &s.header;
    let vs: Vec<Value> = s
        .active()
        .iter()
        .map(|v| {
            let mut f = vec![
                v.aggressiveness,
                v.reaction_time,
                v.social_awareness,
                v.desired_speed,
            ];
            f.extend_from_slice(&v.state);
            f.extend_from_slice(&[v.length, v.width]);
            json!([v.id, v.style, bits(&f)])
        })
        .collect();
    json!({
        "layout_version": h.layout_version,
        "epoch": h.epoch,
        "sequence": h.sequence,
        "sim_time_ns": h.sim_time_ns,
        "flags": h.flags,
        "host_id": s.host_id,
        "count": s.count,
        "vehicles": vs,
    })
}

/// Parses [`sample_to_json`]'s output.
pub fn sample_from_json(v: &Value) -> Option<Box<VehicleStates>> {
    let mut s = Box::new(VehicleStates::ZERO);
    s.header.layout_version = u32::try_from(v.get("layout_version")?.as_u64()?).ok()?;
    s.header.epoch = u32::try_from(v.get("epoch")?.as_u64()?).ok()?;
    s.header.sequence = v.get("sequence")?.as_u64()?;
    s.header.sim_time_ns = v.get("sim_time_ns")?.as_i64()?;
    s.header.flags = u32::try_from(v.get("flags")?.as_u64()?).ok()?;
    s.host_id = u32::try_from(v.get("host_id")?.as_u64()?).ok()?;
    for e in v.get("vehicles")?.as_array()? {
        let a = e.as_array()?;
        let f: Vec<f32> = a
            .get(2)?
            .as_array()?
            .iter()
            .map(|b| b.as_u64().map(|b| f32::from_bits(b as u32)))
            .collect::<Option<_>>()?;
        if f.len() != 12 {
            return None;
        }
        let w = WireVehicle {
            id: u32::try_from(a.first()?.as_u64()?).ok()?,
            style: u32::try_from(a.get(1)?.as_u64()?).ok()?,
            aggressiveness: f[0],
            reaction_time: f[1],
            social_awareness: f[2],
            desired_speed: f[3],
            state: [f[4], f[5], f[6], f[7], f[8], f[9]],
            length: f[10],
            width: f[11],
        };
        s.push(w).ok()?;
    }
    // A count beyond the entries (a corrupted sample) is kept as it was.
    s.count = u32::try_from(v.get("count")?.as_u64()?).ok()?;
    Some(s)
}

fn plan_to_json(step: usize, t_s: f64, t: &Trajectory) -> Value {
    let d = &t.diagnostics;
    let n_res = (d.mfg_iterations as usize).min(d.mfg_residuals.len());
    let costs: Vec<Value> = d
        .candidate_costs
        .iter()
        .enumerate()
        .map(|(lane, c)| {
            let terms: serde_json::Map<String, Value> =
                COST_TERM_NAMES.iter().zip(c.terms).map(|(k, v)| ((*k).to_string(), json!(v))).collect();
            json!({ "lane": lane, "valid": c.valid != 0, "total": c.total, "iterations": c.iterations, "terms": terms })
        })
        .collect();
    json!({
        "step": step,
        "t_s": t_s,
        "answers_epoch": t.answers_epoch,
        "answers_sequence": t.answers_sequence,
        "status": StatusCode::from_code(t.status).map_or("unknown", StatusCode::name),
        "fallback_reason": FallbackReason::from_code(t.fallback_reason).map_or("unknown", FallbackReason::name),
        "planner": planner_core::wire::PlannerKind::from_code(t.planner).map_or("unknown", |p| p.name()),
        "steps": t.steps,
        "valid_until_s": t.valid_until_sim_ns as f64 * 1e-9,
        "target_lane": d.target_lane,
        "host": {
            "B": d.host_b, "R": d.host_r, "B_bar": d.host_b_bar, "R_bar": d.host_r_bar,
            "Phi": d.host_phi, "grad_Phi": d.host_grad_phi,
        },
        "mfg_iterations": d.mfg_iterations,
        "mfg_residuals": d.mfg_residuals[..n_res].to_vec(),
        "rho": d.rho,
        "rho_fit": d.rho_fit,
        "fusion_iterations": d.fusion_iterations,
        "fusion_residual": d.fusion_residual,
        "fusion_energy": d.fusion_energy,
        "knots": d.knots,
        "vehicles_in_fields": d.vehicles_in_fields,
        "vehicles_outside_window": d.vehicles_outside_window,
        "maneuver_probabilities": d.maneuver_probabilities,
        "candidate_costs": costs,
        "first_control": t.controls[0],
        "safety": {
            "verdict": planner_core::safety::SafetyVerdict::from_code(d.safety.verdict)
                .map_or("unknown", planner_core::safety::SafetyVerdict::name),
            "committed_steps": d.safety.committed_steps,
            "emergency_lane": d.safety.emergency_lane,
            "road_clamped_steps": d.safety.road_clamped_steps,
            "checked_vehicles": d.safety.checked_vehicles,
            "plan_conflict": conflict(d.safety.plan_conflict_vehicle, d.safety.plan_conflict_step),
            "published_conflict": conflict(d.safety.published_conflict_vehicle, d.safety.published_conflict_step),
        },
        "digest": Digest::of(t).to_json(),
    })
}

/// A conflict of the safety check as JSON: `{"vehicle", "step"}`, or null for none.
fn conflict(vehicle: u32, step: u32) -> Value {
    if vehicle == planner_core::wire::NO_VEHICLE {
        Value::Null
    } else {
        json!({ "vehicle": vehicle, "step": step })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_round_trip_bit_exactly() {
        let mut s = Box::new(VehicleStates::ZERO);
        s.header.layout_version = 1;
        s.header.epoch = 2;
        s.header.sequence = 77;
        s.header.sim_time_ns = 1_234_567_890;
        s.header.flags = 1;
        s.host_id = 3;
        let v = WireVehicle {
            id: 3,
            style: 2,
            aggressiveness: 0.1,
            reaction_time: 0.4,
            social_awareness: 0.5,
            desired_speed: 30.0,
            state: [200.0, -0.0, f32::NAN, f32::INFINITY, 1e-30, 0.3],
            length: 16.5,
            width: f32::NAN,
        };
        s.push(v).unwrap();
        let text = sample_to_json(&s).to_string();
        let back = sample_from_json(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(back.header, s.header);
        assert_eq!(back.count, 1);
        for i in 0..6 {
            assert_eq!(back.vehicles[0].state[i].to_bits(), v.state[i].to_bits());
        }
        assert_eq!(back.vehicles[0].aggressiveness.to_bits(), 0.1f32.to_bits());
        assert_eq!(back.vehicles[0].length, 16.5);
        assert!(back.vehicles[0].width.is_nan());
    }
}
