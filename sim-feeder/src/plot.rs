//! `plot DIR [--batch BATCHDIR] [--out FIGDIR]`: the paper's figures from a recording.
//!
//! Everything comes from the recorded files of `DIR` (a `run --out DIR`, or one seed of
//! a `batch --record`); nothing is re-simulated. Each figure is written as PNG and SVG
//! into `FIGDIR` (default `DIR/figures`) with the `plotters` crate; text uses the
//! embedded DejaVu Sans (`assets/`), so no system font and no display are needed.
//!
//! | file | content | from |
//! | --- | --- | --- |
//! | `a_field_snapshots` | (a) the unified potential Φ over s and d at every snapshot (t = 0, 7.5, 15 s by default), one colour scale; vehicles to scale (their own oriented boxes, the host red), lane lines dashed, road edges solid | `fields/t*.json`, `states.csv` |
//! | `b_field_layers` | (b) benefit B*, risk R* and unified Φ at the middle snapshot, each with its own colour bar | `fields/t*.json` |
//! | `c_host_fields` | (c) B, R and Φ at the host over time, with 5-95 % bands over the batch's seeds | `plans.jsonl` (`host`) |
//! | `d_safety_distance` | (d) the C17 safety distance over time (gaps where no vehicle is in conflict), the 8 m critical and 15 m warning lines, the plain centre distance to the nearest vehicle, with the batch's 5-95 % band | `states.csv` through [`crate::metrics::step_safety`] |
//! | `trajectories` | every vehicle's path over s and d, coloured per vehicle (by style beyond 8 surrounding vehicles), start, every 5 s, final footprint | `states.csv` |
//!
//! A band is, per step, the 5th and 95th percentile of the values of the seeds that
//! define one at that step (at least two; the safety distance is undefined for a seed
//! with no vehicle in conflict). `--batch` needs per-step data of every seed: a batch
//! run with `--record`, of the same scenario and planner. Baseline planners export no
//! fields: (a) and (b) are then skipped and said so.

pub mod data;
pub mod figures;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use self::data::{Recording, load_batch};
use self::figures::{
    FieldLayers, FieldSnapshots, HostFieldsOverTime, SafetyOverTime, Trajectories, save,
};

/// What `plot` wrote, and what it could not draw.
#[derive(Debug, Default)]
pub struct Plotted {
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Figures skipped, with the reason.
    pub skipped: Vec<String>,
}

/// Renders every figure of the recording `dir` (bands from `batch`) into `out`.
pub fn plot(dir: &Path, batch: Option<&Path>, out: &Path) -> Result<Plotted> {
    figures::register_font()?;
    let rec = Recording::load(dir, true).with_context(|| format!("plot {}", dir.display()))?;
    let bands = batch.map(|b| load_batch(b, &rec)).transpose()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut done = Plotted::default();
    if rec.snapshots.is_empty() {
        done.skipped.push(format!(
            "(a), (b): {} has no field snapshots (fields/): planner {} exports no fields",
            dir.display(),
            rec.planner
        ));
    } else {
        done.files.extend(save(&FieldSnapshots { rec: &rec }, out)?);
        let mid = &rec.snapshots[rec.snapshots.len() / 2];
        done.files.extend(save(
            &FieldLayers {
                rec: &rec,
                snap: mid,
            },
            out,
        )?);
    }
    if rec.plans.is_empty() {
        done.skipped.push(format!(
            "(c): {} has no host plan in plans.jsonl",
            dir.display()
        ));
    } else {
        done.files.extend(save(
            &HostFieldsOverTime {
                rec: &rec,
                bands: bands.as_ref(),
            },
            out,
        )?);
    }
    done.files.extend(save(
        &SafetyOverTime {
            rec: &rec,
            bands: bands.as_ref(),
        },
        out,
    )?);
    done.files.extend(save(&Trajectories { rec: &rec }, out)?);
    Ok(done)
}
