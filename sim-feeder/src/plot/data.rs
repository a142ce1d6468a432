//! Reading a recording (`run` or `batch --record` seed directory) for the figures.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use planner_core::config::RoadConfig;
use serde::Deserialize;

use crate::metrics::{Footprint, percentile, step_safety};
use crate::scenario::Scenario;

/// One vehicle at one step of `states.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleAt {
    /// Vehicle id.
    pub id: u32,
    /// The host.
    pub host: bool,
    /// Style name.
    pub style: String,
    /// True state `[s, d, vs, vd, as, ad]`.
    pub state: [f32; 6],
    /// Its body (`length`, `width` columns; the recording's car without them).
    pub body: Footprint,
}

/// Every vehicle at one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepStates {
    /// Step.
    pub step: usize,
    /// Time, s.
    pub t_s: f64,
    /// The vehicles.
    pub vehicles: Vec<VehicleAt>,
}

/// B, R and Phi at the host of one received plan (`plans.jsonl`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostFields {
    /// Step of the plan.
    pub step: usize,
    /// Time, s.
    pub t_s: f64,
    /// Benefit B.
    pub b: f64,
    /// Risk R.
    pub r: f64,
    /// Unified potential Phi.
    pub phi: f64,
}

/// One `fields/t<time>.json`: grids row-major `[d][s]` on nodes `s0 + i ds`, `d0 + j dd`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct FieldSnapshot {
    /// Step.
    pub step: usize,
    /// Time, s.
    pub t_s: f64,
    /// Nodes along s.
    pub ns: usize,
    /// Nodes along d.
    pub nd: usize,
    /// First s node, m.
    pub s0: f64,
    /// s spacing, m.
    pub ds: f64,
    /// First d node, m.
    pub d0: f64,
    /// d spacing, m.
    pub dd: f64,
    /// Benefit field.
    pub benefit: Vec<f64>,
    /// Risk field.
    pub risk: Vec<f64>,
    /// Unified potential.
    pub potential: Vec<f64>,
}

impl FieldSnapshot {
    fn check(&self, path: &Path) -> Result<()> {
        let n = self.ns * self.nd;
        let ok = self.ns >= 2
            && self.nd >= 2
            && self.ds > 0.0
            && self.dd > 0.0
            && [&self.benefit, &self.risk, &self.potential]
                .iter()
                .all(|g| g.len() == n);
        if !ok {
            bail!(
                "{}: inconsistent grid (ns {}, nd {}, ds {}, dd {}, lengths {}/{}/{})",
                path.display(),
                self.ns,
                self.nd,
                self.ds,
                self.dd,
                self.benefit.len(),
                self.risk.len(),
                self.potential.len()
            );
        }
        Ok(())
    }
}

/// A recording as the figures need it.
#[derive(Clone, Debug)]
pub struct Recording {
    /// Its directory.
    pub dir: PathBuf,
    /// Scenario name.
    pub scenario: String,
    /// Planner name.
    pub planner: String,
    /// Seed.
    pub seed: u64,
    /// The road.
    pub road: RoadConfig,
    /// The car of a recording whose `states.csv` has no bodies (its planner
    /// configuration's, else 4.8 m x 1.8 m).
    pub fp: Footprint,
    /// Every recorded step.
    pub steps: Vec<StepStates>,
    /// Host fields of every received plan.
    pub plans: Vec<HostFields>,
    /// Field snapshots, by time.
    pub snapshots: Vec<FieldSnapshot>,
}

#[derive(Deserialize)]
struct PlanLine {
    step: usize,
    t_s: f64,
    host: Option<HostLine>,
}

#[derive(Deserialize)]
#[allow(non_snake_case)]
struct HostLine {
    B: f64,
    R: f64,
    Phi: f64,
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

impl Recording {
    /// Reads `dir` (with its field snapshots if `snapshots`).
    pub fn load(dir: &Path, snapshots: bool) -> Result<Self> {
        let run: serde_json::Value = serde_json::from_str(&read(&dir.join("run.json"))?)
            .with_context(|| format!("{}: not JSON", dir.join("run.json").display()))?;
        let text = |k: &str| run.get(k).and_then(|v| v.as_str()).map(str::to_string);
        let scenario_path = dir.join("scenario.toml");
        let sc = Scenario::parse(&read(&scenario_path)?, &scenario_path)?;
        let fp = match std::fs::read_to_string(dir.join("planner.toml")) {
            Ok(t) => {
                let c = crate::planner_config::parse(&t, &dir.join("planner.toml"))?;
                Footprint {
                    length: c.dynamics.car_length,
                    width: c.dynamics.car_width,
                }
            }
            Err(_) => Footprint::CAR,
        };
        let steps = read_states(&dir.join("states.csv"), fp)?;
        if steps.is_empty() {
            bail!("{}: no state rows", dir.join("states.csv").display());
        }
        let plans = read_plans(&dir.join("plans.jsonl"))?;
        let mut snaps = Vec::new();
        if snapshots {
            if let Ok(entries) = std::fs::read_dir(dir.join("fields")) {
                let mut paths: Vec<PathBuf> = entries
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "json"))
                    .collect();
                paths.sort();
                for p in paths {
                    let f: FieldSnapshot = serde_json::from_str(&read(&p)?)
                        .with_context(|| format!("{}: not a field snapshot", p.display()))?;
                    f.check(&p)?;
                    snaps.push(f);
                }
            }
            snaps.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            scenario: text("scenario").unwrap_or_else(|| sc.name.clone()),
            planner: text("planner").unwrap_or_else(|| "?".into()),
            seed: run.get("seed").and_then(|v| v.as_u64()).unwrap_or(sc.seed),
            road: sc.road,
            fp,
            steps,
            plans,
            snapshots: snaps,
        })
    }

    /// The host at each step.
    pub fn host(&self, k: usize) -> Option<&VehicleAt> {
        self.steps.get(k)?.vehicles.iter().find(|v| v.host)
    }

    /// Per step: time, the C17 safety distance and the min centre distance to any vehicle
    /// ([`step_safety`], the metric of `summary.json`).
    pub fn safety(&self) -> Vec<(f64, Option<f64>, Option<f64>)> {
        self.steps
            .iter()
            .map(|st| {
                let Some(h) = st.vehicles.iter().find(|v| v.host) else {
                    return (st.t_s, None, None);
                };
                let others: Vec<([f32; 6], Footprint)> = st
                    .vehicles
                    .iter()
                    .filter(|v| !v.host)
                    .map(|v| (v.state, v.body))
                    .collect();
                let s = step_safety(&h.state, &h.body, &others);
                (st.t_s, s.safety_distance, s.center_distance)
            })
            .collect()
    }
}

impl Recording {
    /// Every vehicle's body (its first row's), by id.
    pub fn bodies(&self) -> std::collections::BTreeMap<u32, Footprint> {
        let mut out = std::collections::BTreeMap::new();
        for st in &self.steps {
            for v in &st.vehicles {
                out.entry(v.id).or_insert(v.body);
            }
        }
        out
    }
}

/// The rows of `states.csv`; vehicles are `car` where it has no `length` and `width`
/// columns (recordings from before bodies).
fn read_states(path: &Path, car: Footprint) -> Result<Vec<StepStates>> {
    let f = std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = std::io::BufReader::new(f).lines();
    let header = lines
        .next()
        .ok_or_else(|| anyhow!("{}: empty", path.display()))?
        .with_context(|| format!("cannot read {}", path.display()))?;
    let cols: Vec<&str> = header.split(',').collect();
    let col = |name: &str| {
        cols.iter()
            .position(|c| *c == name)
            .ok_or_else(|| anyhow!("{}: no column {name:?}", path.display()))
    };
    let idx = [
        col("step")?,
        col("t_s")?,
        col("id")?,
        col("role")?,
        col("style")?,
        col("s")?,
        col("d")?,
        col("vs")?,
        col("vd")?,
        col("as")?,
        col("ad")?,
    ];
    let body_cols = match (col("length"), col("width")) {
        (Ok(l), Ok(w)) => Some((l, w)),
        (Err(_), Err(_)) => None,
        (Err(e), _) | (_, Err(e)) => return Err(e),
    };
    let mut out: Vec<StepStates> = Vec::new();
    for (n, line) in lines.enumerate() {
        let line = line.with_context(|| format!("cannot read {}", path.display()))?;
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let bad = || anyhow!("{}: line {}: malformed row", path.display(), n + 2);
        let get = |i: usize| f.get(idx[i]).copied().ok_or_else(bad);
        let step: usize = get(0)?.parse().map_err(|_| bad())?;
        let t_s: f64 = get(1)?.parse().map_err(|_| bad())?;
        let id: u32 = get(2)?.parse().map_err(|_| bad())?;
        let mut state = [0.0f32; 6];
        for (j, x) in state.iter_mut().enumerate() {
            *x = get(5 + j)?.parse().map_err(|_| bad())?;
        }
        let body = match body_cols {
            Some((l, w)) => {
                let num = |i: usize| -> Result<f32> {
                    let x: f32 = f.get(i).ok_or_else(bad)?.parse().map_err(|_| bad())?;
                    if x.is_finite() && x > 0.0 {
                        Ok(x)
                    } else {
                        Err(anyhow!(
                            "{}: line {}: a body's length and width must be > 0 m, got {x}",
                            path.display(),
                            n + 2
                        ))
                    }
                };
                Footprint {
                    length: num(l)?,
                    width: num(w)?,
                }
            }
            None => car,
        };
        let v = VehicleAt {
            id,
            host: get(3)? == "host",
            style: get(4)?.to_string(),
            state,
            body,
        };
        match out.last_mut() {
            Some(last) if last.step == step => last.vehicles.push(v),
            _ => out.push(StepStates {
                step,
                t_s,
                vehicles: vec![v],
            }),
        }
    }
    Ok(out)
}

fn read_plans(path: &Path) -> Result<Vec<HostFields>> {
    let text = read(path)?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let p: PlanLine = serde_json::from_str(line)
            .with_context(|| format!("{}: line {}: not a plan record", path.display(), n + 1))?;
        if let Some(h) = p.host {
            out.push(HostFields {
                step: p.step,
                t_s: p.t_s,
                b: h.B,
                r: h.R,
                phi: h.Phi,
            });
        }
    }
    Ok(out)
}

/// A 5-95 % band over seeds: per step, the percentiles of the values defined at it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Band {
    /// Per step: time, p5, p95 (None where fewer than two seeds define a value).
    pub points: Vec<(f64, Option<(f64, f64)>)>,
    /// Seeds that went into it.
    pub seeds: usize,
}

impl Band {
    /// From per-seed series of `(step, time, value)`.
    pub fn of(series: &[Vec<(usize, f64, Option<f64>)>]) -> Self {
        let steps = series
            .iter()
            .flat_map(|s| s.iter().map(|p| p.0 + 1))
            .max()
            .unwrap_or(0);
        let mut t = vec![f64::NAN; steps];
        let mut vals: Vec<Vec<f64>> = vec![Vec::new(); steps];
        for s in series {
            for &(k, tk, v) in s {
                t[k] = tk;
                if let Some(v) = v.filter(|v| v.is_finite()) {
                    vals[k].push(v);
                }
            }
        }
        let points = (0..steps)
            .filter(|&k| t[k].is_finite())
            .map(|k| {
                let v = &mut vals[k];
                v.sort_by(f64::total_cmp);
                let band = (v.len() >= 2)
                    .then(|| percentile(v, 5.0).zip(percentile(v, 95.0)))
                    .flatten();
                (t[k], band)
            })
            .collect();
        Self {
            points,
            seeds: series.len(),
        }
    }
}

/// The bands of a batch recorded with `batch --record`.
#[derive(Clone, Debug, Default)]
pub struct BatchBands {
    /// B, R, Phi at the host.
    pub b: Band,
    /// Risk.
    pub r: Band,
    /// Unified potential.
    pub phi: Band,
    /// C17 safety distance.
    pub safety: Band,
}

/// Reads every `seed-*/` of a batch directory recorded in full; checks that it is the
/// scenario and planner of `like`.
pub fn load_batch(dir: &Path, like: &Recording) -> Result<BatchBands> {
    let mut seeds: Vec<(u64, PathBuf)> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read batch directory {}", dir.display()))?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let seed = name.strip_prefix("seed-")?.parse::<u64>().ok()?;
            Some((seed, e.path()))
        })
        .collect();
    seeds.sort();
    if seeds.is_empty() {
        bail!(
            "--batch {}: no seed-<n>/ inside: not a batch directory",
            dir.display()
        );
    }
    let mut b = Vec::new();
    let mut r = Vec::new();
    let mut phi = Vec::new();
    let mut safety = Vec::new();
    for (seed, p) in &seeds {
        if !p.join("states.csv").is_file() || !p.join("plans.jsonl").is_file() {
            bail!(
                "--batch {}: seed {seed} has no states.csv / plans.jsonl: bands need every step of every seed; run the batch with --record (`sim-feeder batch SCENARIO --seeds A..B --record --out DIR`)",
                dir.display()
            );
        }
        let rec = Recording::load(p, false).with_context(|| format!("--batch seed {seed}"))?;
        if rec.scenario != like.scenario || rec.planner != like.planner {
            bail!(
                "--batch {}: seed {seed} is {} with {}, the run is {} with {}: bands must come from the same scenario and planner",
                dir.display(),
                rec.scenario,
                rec.planner,
                like.scenario,
                like.planner
            );
        }
        b.push(
            rec.plans
                .iter()
                .map(|h| (h.step, h.t_s, Some(h.b)))
                .collect(),
        );
        r.push(
            rec.plans
                .iter()
                .map(|h| (h.step, h.t_s, Some(h.r)))
                .collect(),
        );
        phi.push(
            rec.plans
                .iter()
                .map(|h| (h.step, h.t_s, Some(h.phi)))
                .collect(),
        );
        safety.push(
            rec.safety()
                .into_iter()
                .enumerate()
                .map(|(k, (t, s, _))| (k, t, s))
                .collect(),
        );
    }
    Ok(BatchBands {
        b: Band::of(&b),
        r: Band::of(&r),
        phi: Band::of(&phi),
        safety: Band::of(&safety),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_is_per_step_and_needs_two_values() {
        let a = vec![(0, 0.0, Some(1.0)), (1, 0.1, Some(2.0)), (2, 0.2, None)];
        let b = vec![(0, 0.0, Some(3.0)), (1, 0.1, None), (2, 0.2, None)];
        let band = Band::of(&[a, b]);
        assert_eq!(band.seeds, 2);
        assert_eq!(band.points.len(), 3);
        let (t, v) = band.points[0];
        assert_eq!(t, 0.0);
        let (lo, hi) = v.unwrap();
        assert!((lo - 1.1).abs() < 1e-12 && (hi - 2.9).abs() < 1e-12);
        assert_eq!(band.points[1].1, None);
        assert_eq!(band.points[2].1, None);
    }
}
