//! Benchmark of one planning cycle, closed loop, with a per-stage breakdown.
//!
//! `taskset -c 1 cargo bench -p planner-core --bench cycle -- [--cycles 150] [--vehicles 4,8,16,32,64] [--json] [--no-worst] [--trace]`
//!
//! For each vehicle count: the paper's lane-change state plus seeded vehicles
//! (`paper::add_random_vehicles`, seed 7), run closed loop for `--cycles` steps of 0.1 s:
//! the host executes its plan, the others follow IDM in their lane (`traffic`). Reports the
//! cycle time (p50, p99, max), the mean time per stage (fields, fusion, control, rest of the
//! equilibrium, the safety layer), the mean equilibrium iterations and the worst case: a
//! cold planner with every tolerance at its smallest so every solver runs to its cap (max
//! of 3 repeats). A Markdown table, or with `--json` one JSON object: per vehicle count
//! `{vehicles, p50_ms, p99_ms, max_ms, worst_case_ms, stages_ms{fields, fusion, control,
//! equilibrium, safety}, equilibrium_iterations_mean, safety_overrides, host{lane, speed,
//! s, lane_changes}, digest}` (`host`: where the closed loop left the host, to compare
//! behaviour between builds; `digest`: a hash of the bits of every published plan). Timings are wall clock on a shared machine: compare within one run;
//! `--no-worst` skips the worst case (for instruction counts of the closed loop alone);
//! `--trace` prints each cycle's time, status and iterations on stderr.
use planner_core::config::PlannerConfig;
use planner_core::status::{Probe, Stage};
use planner_core::styles::Behaviour;
use planner_core::traffic::{self, Driver, Lanes, TrafficAgent, TrafficTable};
use planner_core::wire::{StyleCode, Trajectory, VehicleStates};
use planner_core::{Planner, dynamics, paper};
use rand::SeedableRng;
use std::time::Instant;

struct Timer {
    last: Instant,
    stage: Stage,
    acc: [f64; 5],
}

impl Probe for Timer {
    fn enter(&mut self, stage: Stage) {
        let now = Instant::now();
        self.acc[self.stage as usize] += (now - self.last).as_secs_f64() * 1e3;
        self.last = now;
        self.stage = stage;
    }
}

/// FNV-1a over the bits of every planned state and input of a run: equal digests, the
/// same plans bit for bit.
struct Digest(u64);

impl Default for Digest {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Digest {
    fn add(&mut self, t: &Trajectory) {
        let words = t.states.iter().flatten().chain(t.controls.iter().flatten());
        for v in words.map(|v| v.to_bits()).chain([t.status]) {
            self.0 = (self.0 ^ v as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

fn pct(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// Advances every vehicle by one step: the host by its plan's first input, the others by
/// IDM in their lane.
fn advance(
    states: &mut VehicleStates,
    drivers: &[Driver],
    plan: &Trajectory,
    config: &PlannerConfig,
    lanes: &Lanes,
) {
    let n = states.count as usize;
    let agents: Vec<TrafficAgent> = (0..n)
        .map(|i| TrafficAgent {
            id: states.vehicles[i].id,
            state: states.vehicles[i].state,
            driver: drivers[i],
            signal: None,
            body: planner_core::dynamics::Body {
                length: states.vehicles[i].length,
                width: states.vehicles[i].width,
            },
        })
        .collect();
    for i in 0..n {
        let x = states.vehicles[i].state;
        let u = if i == 0 {
            plan.controls[0]
        } else {
            let a = traffic::following_acceleration(&agents, i, None, lanes);
            let lane = lanes.lane_of(x[1]);
            [
                traffic::longitudinal_jerk(&x, a, 0.3, config.dynamics.jerk_s_max),
                traffic::lateral_jerk(
                    &x,
                    config.road.lane_center(lane),
                    &Default::default(),
                    config.dynamics.jerk_d_max,
                ),
            ]
        };
        let mut y = dynamics::step(&x, &u, config.horizon.dt);
        if y[2] < 0.0 {
            // A stopped car stays stopped (the jerk limit cannot end braking at once).
            y[2] = 0.0;
            y[4] = 0.0;
        }
        states.vehicles[i].state = y;
    }
    states.header.sim_time_ns += (config.horizon.dt as f64 * 1e9) as i64;
    states.header.sequence += 1;
}

/// One closed-loop planning call (not inlined: `valgrind --tool=callgrind
/// --collect-atstart=no --toggle-collect=cycle::closed_loop_plan` counts the instructions
/// of the planning calls alone).
#[inline(never)]
fn closed_loop_plan(
    ws: &mut Planner<'_>,
    states: &VehicleStates,
    out: &mut Trajectory,
    timer: &mut Timer,
) {
    ws.plan_into_probed(states.header.sim_time(), states, out, timer)
        .expect("plan");
}

/// One worst-case planning call (cold, every cap hit; `--toggle-collect=cycle::worst_case_plan`).
#[inline(never)]
fn worst_case_plan(ws: &mut Planner<'_>, states: &VehicleStates, out: &mut Trajectory) {
    ws.plan_into(states.header.sim_time(), states, out)
        .expect("plan");
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut cycles = 150usize;
    let mut counts = vec![4usize, 8, 16, 32, 64];
    let mut json = false;
    let mut worst_case = true;
    let mut trace = false;
    const USAGE: &str = "usage: cycle [--cycles N (1..=100000)] [--vehicles 4,8,16,32,64 (each 1..=64)] [--json] [--no-worst] [--trace]";
    let fail = |what: String| -> ! {
        eprintln!("cycle: {what}\n{USAGE}");
        std::process::exit(2)
    };
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--cycles" => {
                let v = args.get(i + 1).map(String::as_str).unwrap_or("");
                cycles = match v.parse::<usize>() {
                    Ok(n) if (1..=100_000).contains(&n) => n,
                    _ => fail(format!("--cycles {v:?}: need a whole number in 1..=100000")),
                };
                i += 1;
            }
            "--vehicles" => {
                let v = args.get(i + 1).map(String::as_str).unwrap_or("");
                counts = v
                    .split(',')
                    .map(|c| match c.trim().parse::<usize>() {
                        Ok(n) if (1..=planner_core::MAX_VEHICLES).contains(&n) => n,
                        _ => fail(format!(
                            "--vehicles {v:?}: {c:?} is not a vehicle count in 1..={}",
                            planner_core::MAX_VEHICLES
                        )),
                    })
                    .collect();
                i += 1;
            }
            "--json" => json = true,
            "--no-worst" => worst_case = false,
            "--trace" => trace = true,
            "--bench" => {}
            "-h" | "--help" => {
                println!("{USAGE}");
                return;
            }
            other => fail(format!("unknown argument {other:?}")),
        }
        i += 1;
    }
    let config = PlannerConfig::default();
    let mut slab = vec![0.0f32; Planner::F32_LEN];
    let mut ws = Planner::new(&mut slab, &config).expect("workspace");
    let mut out = Box::new(Trajectory::ZERO);
    let lanes = Lanes::new(config.road);
    let table = TrafficTable::default();
    if !json {
        println!(
            "workspace {} bytes; {cycles} closed-loop cycles per vehicle count\n",
            Planner::BYTES
        );
        println!(
            "| vehicles | p50 ms | p99 ms | max ms | fields | fusion | control | equilibrium | safety | equilibrium iterations | overrides | worst case ms | host lane, m/s, lane changes |"
        );
        println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    }
    let mut rows = Vec::new();
    for &n in &counts {
        let mut states = paper::lane_change();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        paper::add_random_vehicles(&mut states, n, &config.road, &mut rng);
        let drivers: Vec<Driver> = states
            .active()
            .iter()
            .map(|v| {
                let style = StyleCode::from_code(v.style).unwrap_or(StyleCode::Cooperative);
                let b = Behaviour::of(
                    &config.styles,
                    style,
                    v.aggressiveness,
                    v.reaction_time,
                    v.social_awareness,
                    v.desired_speed,
                    config.horizon.dt,
                );
                Driver::of(&table, &b, v.aggressiveness, v.social_awareness)
            })
            .collect();
        let start = states;
        ws.reconfigure(&config).expect("valid configuration");
        let mut times = Vec::with_capacity(cycles);
        let mut timer = Timer {
            last: Instant::now(),
            stage: Stage::Equilibrium,
            acc: [0.0; 5],
        };
        let mut mfg = 0u64;
        let mut overrides = 0u64;
        let mut lane_changes = 0u32;
        let mut digest = Digest::default();
        let mut lane = config.road.lane_of(states.vehicles[0].state[1]);
        for _ in 0..cycles {
            let t = Instant::now();
            timer.last = t;
            timer.stage = Stage::Equilibrium;
            closed_loop_plan(&mut ws, &states, &mut out, &mut timer);
            digest.add(&out);
            timer.enter(Stage::Equilibrium);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            if trace {
                eprintln!(
                    "trace vehicles {n} cycle {} ms {:.3} status {} mfg {} control_iterations {} fusion_iterations {}",
                    times.len() - 1,
                    times[times.len() - 1],
                    out.status,
                    out.diagnostics.mfg_iterations,
                    out.diagnostics.control_iterations_total,
                    out.diagnostics.fusion_iterations_total
                );
            }
            mfg += out.diagnostics.mfg_iterations as u64;
            overrides +=
                (out.status == planner_core::wire::StatusCode::SafetyOverride as u32) as u64;
            advance(&mut states, &drivers, &out, &config, &lanes);
            let now_lane = config.road.lane_of(states.vehicles[0].state[1]);
            lane_changes += (now_lane != lane) as u32;
            lane = now_lane;
        }
        let host = states.vehicles[0].state;
        let forced = config.with_caps_forced();
        let mut worst = 0.0f64;
        for _ in 0..if worst_case { 3 } else { 0 } {
            ws.reconfigure(&forced).expect("valid configuration");
            let t = Instant::now();
            worst_case_plan(&mut ws, &start, &mut out);
            worst = worst.max(t.elapsed().as_secs_f64() * 1e3);
        }
        let c = cycles as f64;
        let stages: Vec<f64> = timer.acc.iter().map(|t| t / c).collect();
        let row = format!(
            "{{\"vehicles\":{},\"p50_ms\":{:.3},\"p99_ms\":{:.3},\"max_ms\":{:.3},\"worst_case_ms\":{:.3},\"stages_ms\":{{\"fields\":{:.3},\"fusion\":{:.3},\"control\":{:.3},\"equilibrium\":{:.3},\"safety\":{:.3}}},\"equilibrium_iterations_mean\":{:.3},\"safety_overrides\":{},\"host\":{{\"lane\":{},\"speed\":{:.3},\"s\":{:.2},\"lane_changes\":{}}},\"digest\":\"{:016x}\"}}",
            start.count,
            pct(&times, 0.5),
            pct(&times, 0.99),
            pct(&times, 1.0),
            worst,
            stages[0],
            stages[1],
            stages[2],
            stages[3],
            stages[4],
            mfg as f64 / c,
            overrides,
            lane,
            host[2],
            host[0],
            lane_changes,
            digest.0
        );
        rows.push(row);
        if !json {
            println!(
                "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {:.1} | {}, {:.2}, {} |",
                start.count,
                pct(&times, 0.5),
                pct(&times, 0.99),
                pct(&times, 1.0),
                stages[0],
                stages[1],
                stages[2],
                stages[3],
                stages[4],
                mfg as f64 / c,
                overrides,
                worst,
                lane,
                host[2],
                lane_changes
            );
        }
    }
    if json {
        println!(
            "{{\"cycles\":{cycles},\"workspace_bytes\":{},\"counts\":[{}]}}",
            Planner::BYTES,
            rows.join(",")
        );
    }
}
