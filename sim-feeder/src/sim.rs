//! The closed loop of one run: measure, publish, collect, execute, record, advance.
//!
//! Per step `k` (time `k * dt`):
//!
//! 1. the sensors measure every vehicle (true state + sensor noise) into a states sample;
//! 2. the sample goes through the fault injector to the planner link; the link's answers
//!    are collected (in-process: at once; lockstep over IPC: when the answer arrives);
//! 3. the newest valid trajectory is executed by the host for this step, or, without one,
//!    a comfortable stop in lane (an incident in the event log); surrounding vehicles get
//!    their IDM + MOBIL inputs (or execute their own IUPF plans);
//! 4. states, inputs, plans, events and metrics are recorded; the run may terminate;
//! 5. every vehicle advances one step with process noise.
//!
//! States are recorded at steps `0..=steps`; plans are made at every step, the last
//! included (so the snapshot at the end time exists).

use anyhow::{Context, Result, bail};
use planner_core::config::PlannerConfig;
use planner_core::wire::{FieldGrids, Trajectory, VehicleStates};
use serde_json::json;

use crate::faults::FaultInjector;
use crate::link::{Answer, InProcessLink, Outcome, PlannerInstance, PlannerLink, SampleId, Tap};
use crate::metrics::{Footprint, Metrics, Summary};
use crate::recorder::{Recorder, StateRow};
use crate::scenario::{FaultSpec, OnCollision, Scenario};
use crate::world::{Control, Execution, Executor, World};

/// Who drives the surrounding traffic.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrafficMode {
    /// IDM + MOBIL per style.
    Idm,
    /// Every surrounding vehicle plans with the IUPF core itself (in-process).
    Iupf,
}

impl TrafficMode {
    /// Name in records.
    pub fn name(self) -> &'static str {
        match self {
            Self::Idm => "idm",
            Self::Iupf => "iupf",
        }
    }
}

/// Everything that defines a run besides the transport.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// The scenario.
    pub scenario: Scenario,
    /// Seed of the run.
    pub seed: u64,
    /// The planner configuration (resolved against the scenario, see `planner_config`).
    pub config: PlannerConfig,
    /// Traffic.
    pub traffic: TrafficMode,
    /// Faults (the scenario's, with command-line overrides).
    pub faults: FaultSpec,
}

/// The sensors' first sample of `scenario` (step 0 of `seed`) with the planner
/// configuration `config` (resolved against it), as a run would start: what `sim-feeder
/// plan-once` plans from.
pub fn initial_states(
    scenario: &Scenario,
    config: &PlannerConfig,
    seed: u64,
) -> Result<Box<VehicleStates>> {
    let vehicles = scenario.vehicles_for_seed(seed)?;
    let mut world = World::new(scenario, &vehicles, config, false, seed);
    Ok(world.measure(0))
}

/// A run in-process: the host's planner and the traffic planners (`--traffic iupf`) are
/// workspaces from the caller (reused across runs; `pool` grows as needed).
pub fn run_in_process(
    spec: &RunSpec,
    host: &mut PlannerInstance,
    pool: &mut Vec<PlannerInstance>,
    recorder: &mut Recorder,
) -> Result<Summary> {
    host.prepare(&spec.config)?;
    let link = InProcessLink::new(host);
    run(spec, link, pool, recorder)
}

/// A run over any link.
pub fn run<L: PlannerLink>(
    spec: &RunSpec,
    link: L,
    pool: &mut Vec<PlannerInstance>,
    recorder: &mut Recorder,
) -> Result<Summary> {
    let sc = &spec.scenario;
    let vehicles = sc.vehicles_for_seed(spec.seed)?;
    let mut world = World::new(
        sc,
        &vehicles,
        &spec.config,
        spec.traffic == TrafficMode::Iupf,
        spec.seed,
    );
    let host_index = world.host;
    let host_id = world.vehicles[host_index].init.id;
    let n = world.vehicles.len();
    let dt = sc.dt;

    // Traffic planners: one workspace per IUPF vehicle.
    let iupf: Vec<usize> = (0..n)
        .filter(|&i| world.vehicles[i].control == Control::Iupf)
        .collect();
    // The first is built (or reconfigured) for the run's configuration; the others copy
    // its tables (`Planner::new_like`, milliseconds instead of the table build).
    if !iupf.is_empty() {
        if pool.is_empty() {
            pool.push(
                PlannerInstance::new(&spec.config)
                    .context("building a traffic planner workspace")?,
            );
        }
        pool[0].prepare(&spec.config)?;
        while pool.len() < iupf.len() {
            let p = PlannerInstance::new_like(&pool[0])
                .context("building a traffic planner workspace")?;
            pool.push(p);
        }
    }
    let mut traffic_links = Vec::new();
    for p in pool.iter_mut().take(iupf.len()) {
        p.prepare(&spec.config)?;
        traffic_links.push(InProcessLink::new(p));
    }
    let mut traffic_exec: Vec<Executor> = iupf.iter().map(|_| Executor::new()).collect();
    let mut traffic_traj = Box::new(Trajectory::ZERO);

    let mut link = FaultInjector::new(Tap::new(link), &spec.faults, spec.seed, sc.dt_ns);
    let link_name = link.name();
    let mut traj = Box::new(Trajectory::ZERO);
    let mut grids = Box::new(FieldGrids::ZERO);
    let mut exec = Executor::new();
    let fp = Footprint::from(world.vehicles[host_index].body);
    let bodies = world
        .vehicles
        .iter()
        .map(|v| (v.init.id, Footprint::from(v.body)))
        .collect();
    let mut metrics = Metrics::new(dt, sc.road, host_id, fp).with_bodies(bodies);
    let mut inputs = vec![[0.0f32; 2]; n];
    let mut terminated = "duration";
    let mut host_lane = world.lanes.lane_of(world.host_state()[1]);
    let mut host_off_road = false;

    // Host samples published and not yet answered (a realtime answer may come steps
    // later): written to inputs.jsonl in publication order once their fate is known.
    let mut pending: Vec<(usize, VehicleStates)> = Vec::new();

    for k in 0..=sc.steps {
        let t_ns = world.time_ns(k);
        let t_s = t_ns as f64 / 1e9;
        link.pace(t_ns)
            .map_err(|e| anyhow::anyhow!("{link_name} link: {e}"))?;
        if link.interrupted() {
            terminated = "interrupted";
            recorder.event(k, t_s, "terminated", json!({ "reason": terminated }))?;
            break;
        }
        let mut sample = world.measure(k);
        sample.header.flags = link.sample_flags();

        // Host planner.
        link.publish(&sample)
            .map_err(|e| anyhow::anyhow!("{link_name} link: {e}"))?;
        let got = link
            .collect(&mut traj)
            .map_err(|e| anyhow::anyhow!("{link_name} link: {e}"))?;
        pending.extend(
            link.inner_mut()
                .take_published()
                .into_iter()
                .map(|s| (k, s)),
        );
        write_resolved_inputs(recorder, host_id, &mut pending, &got.answers, false)?;
        for ev in link.take_link_events() {
            recorder.event(k, t_s, ev.kind, ev.detail)?;
        }
        for ev in link.take_events() {
            let detail = json!({ "fault": ev.kind, "detail": ev.detail, "epoch": ev.epoch, "sequence": ev.sequence, "sample_t_s": ev.sim_time_ns as f64 / 1e9 });
            recorder.event(k, t_s, "fault", detail)?;
        }
        for a in &got.answers {
            if let Some(ns) = a.compute_ns {
                metrics.observe_compute(ns);
            }
            if let Outcome::Rejected { reason, message } = &a.outcome {
                metrics.observe_rejection();
                recorder.rejection(k, t_s, a)?;
                let detail = json!({ "reason": reason, "message": message, "epoch": a.id.epoch, "sequence": a.id.sequence });
                recorder.event(k, t_s, "rejected_input", detail)?;
            }
        }
        if got.late {
            metrics.observe_late();
            recorder.event(k, t_s, "late_trajectory", json!({}))?;
        }
        if got.fresh {
            exec.accept(&traj);
            metrics.observe_plan(k, &traj);
            recorder.plan(k, t_s, &traj)?;
        }
        if sc.snapshot_steps.contains(&k) {
            match link.export_fields(0, &mut grids) {
                Ok(()) => recorder.fields(k, t_s, 0, &grids)?,
                Err(e) => recorder.event(
                    k,
                    t_s,
                    "fields_unavailable",
                    json!({ "knot": 0, "error": e.0 }),
                )?,
            }
        }

        // Traffic planners (no faults: they are part of the world).
        for (j, &i) in iupf.iter().enumerate() {
            let id = world.vehicles[i].init.id;
            let mut s = sample.clone();
            s.host_id = id;
            let l = &mut traffic_links[j];
            l.publish(&s)
                .map_err(|e| anyhow::anyhow!("traffic planner: {e}"))?;
            let got = l
                .collect(&mut traffic_traj)
                .map_err(|e| anyhow::anyhow!("traffic planner: {e}"))?;
            recorder.inputs(k, id, std::slice::from_ref(&*s), &got.answers)?;
            if got.fresh {
                traffic_exec[j].accept(&traffic_traj);
            }
        }

        // Inputs.
        let host_x = world.host_state();
        let (u, execution, change) = exec.control(&host_x, t_ns, dt, &world);
        match change {
            Some(true) => recorder.event(
                k,
                t_s,
                "host_stop_in_lane",
                json!({ "reason": "no valid trajectory", "speed": host_x[2] }),
            )?,
            Some(false) if k > 0 => recorder.event(k, t_s, "host_resumed", json!({}))?,
            _ => {}
        }
        world.traffic_inputs(k, &mut inputs);
        for (j, &i) in iupf.iter().enumerate() {
            let x = world.vehicles[i].state;
            let (ui, _, _) = traffic_exec[j].control(&x, t_ns, dt, &world);
            inputs[i] = ui;
        }
        inputs[host_index] = u;
        for ev in world.take_events() {
            recorder.event(
                ev.step,
                t_s,
                ev.kind,
                json!({ "id": ev.id, "detail": ev.detail }),
            )?;
        }

        // Record.
        let last = k == sc.steps;
        for (i, v) in world.vehicles.iter().enumerate() {
            let control = match v.control {
                Control::Host if execution == Execution::Stopping => "stop_in_lane",
                Control::Host => "planner",
                Control::Idm if v.driver.lane_change.is_some() => "lane_change",
                Control::Idm => "idm",
                Control::Iupf => "iupf",
                Control::Replay => "replay",
            };
            recorder.state_row(&StateRow {
                step: k,
                t_s,
                id: v.init.id,
                role: if i == host_index { "host" } else { "traffic" },
                style: v.init.style.name(),
                state: &v.state,
                input: (!last).then_some(inputs[i]),
                lane: world.lanes.lane_of(v.state[1]),
                control,
                body: (v.body.length, v.body.width),
            })?;
        }
        let pairs: Vec<(u32, [f32; 6])> = world
            .vehicles
            .iter()
            .map(|v| (v.init.id, v.state))
            .collect();
        let contacts = metrics.observe_states(k, &pairs);
        let mut host_contact = false;
        for &(a, b) in &contacts {
            if a == host_id {
                host_contact = true;
                recorder.event(k, t_s, "collision", json!({ "host": host_id, "other": b }))?;
            } else {
                recorder.event(k, t_s, "traffic_collision", json!({ "ids": [a, b] }))?;
            }
        }
        // The body at its heading, as time_off_road_s (metrics::body_beyond_edge).
        let off_road = crate::metrics::body_beyond_edge(&host_x, &fp, sc.road.half_width());
        if off_road != host_off_road {
            host_off_road = off_road;
            let kind = if off_road {
                "host_off_road"
            } else {
                "host_back_on_road"
            };
            recorder.event(k, t_s, kind, json!({ "d": host_x[1] }))?;
        }
        let lane_now = world.lanes.lane_of(host_x[1]);
        if lane_now != host_lane {
            recorder.event(
                k,
                t_s,
                "host_lane_change",
                json!({ "from": host_lane, "to": lane_now }),
            )?;
            host_lane = lane_now;
        }

        // Termination.
        if host_contact && sc.termination.on_collision == OnCollision::Stop {
            terminated = "collision";
        } else if sc.termination.end_of_road && world.host_s() > sc.road_length_m {
            terminated = "end_of_road";
        } else if sc
            .termination
            .host_s_max
            .is_some_and(|m| world.host_s() > m)
        {
            terminated = "host_s_max";
        }
        if terminated != "duration" {
            recorder.event(k, t_s, "terminated", json!({ "reason": terminated }))?;
            break;
        }
        if last {
            break;
        }
        metrics.observe_input(u, execution == Execution::Stopping, change == Some(true));
        world.advance(&inputs);
    }
    write_resolved_inputs(recorder, host_id, &mut pending, &[], true)?;
    recorder.flush()?;
    let mut summary = metrics.finish();
    summary.scenario = sc.name.clone();
    summary.seed = spec.seed;
    summary.planner = spec.config.planner.name().to_string();
    summary.traffic = spec.traffic.name().to_string();
    summary.link = link_name.to_string();
    summary.duration_s = (summary.steps.saturating_sub(1) as i64 * sc.dt_ns) as f64 / 1e9;
    summary.terminated_by = terminated.to_string();
    if summary.steps == 0 {
        bail!("the run recorded no step");
    }
    Ok(summary)
}

/// Writes the pending host samples whose fate is known to `inputs.jsonl`, in publication
/// order, each at the step it was published: a sample is settled when its answer is among
/// `answers`, or when a later one was answered (the host never answers out of order, so it
/// never will), or at the end of the run (`all`).
fn write_resolved_inputs(
    recorder: &mut Recorder,
    host_id: u32,
    pending: &mut Vec<(usize, VehicleStates)>,
    answers: &[Answer],
    all: bool,
) -> Result<()> {
    let answered = |s: &VehicleStates| answers.iter().any(|a| a.id == SampleId::of(s));
    let settled = if all {
        pending.len()
    } else {
        pending
            .iter()
            .rposition(|(_, s)| answered(s))
            .map_or(0, |i| i + 1)
    };
    // One call per step, so that the copies of a duplicated sample (one step) are matched
    // to its answers in order.
    let mut done: Vec<(usize, VehicleStates)> = pending.drain(..settled).collect();
    while !done.is_empty() {
        let step = done[0].0;
        let n = done.iter().take_while(|(k, _)| *k == step).count();
        let group: Vec<VehicleStates> = done.drain(..n).map(|(_, s)| s).collect();
        recorder.inputs(step, host_id, &group, answers)?;
    }
    Ok(())
}
