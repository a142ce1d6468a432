//! # sim-feeder: the simulated vehicle and sensors of the IUPF planner
//!
//! It stands in for the vehicle and its sensors: it runs a scenario ([`scenario`]) in a
//! world of styled traffic ([`world`], IDM + MOBIL from `planner_core::traffic`), publishes
//! the measured states to a planner through a transport-independent [`link::PlannerLink`]
//! (wrapped by the seeded [`faults::FaultInjector`]), executes the host's trajectories in
//! the closed loop ([`sim`]), records everything ([`recorder`]), computes the metrics of
//! `summary.json` ([`metrics`]), replays recordings bit for bit ([`replay`]) and runs
//! Monte Carlo batches over seeds ([`batch`]).
//!
//! Layers, in the order the data flows: [`seeds`] -> [`scenario`] -> [`world`] ->
//! [`link`] (in-process) or [`ipc`] (planner-host over iceoryx2, spawned and supervised by
//! [`hil`]) / [`faults`] -> [`sim`] -> [`recorder`] / [`metrics`] / [`digest`] ->
//! [`replay`] / [`batch`]. [`planner_config`] loads the planner's TOML (with planner-rt's
//! loader); [`plan_once`] is one plan from a scenario's first sample (`sim-feeder
//! plan-once`). The clock, the realtime schedule, the child process of a spawned host and
//! the prefix sweep come from planner-rt, the ports from planner-ipc.
//!
//! Determinism: every random draw comes from a ChaCha8 stream of the run's seed
//! ([`seeds`]); the planner is a pure function of its inputs; so the same seed gives the
//! same bits in every file of a recording except `timing.csv` (wall-clock times).

pub mod batch;
pub mod compare;
pub mod digest;
pub mod faults;
pub mod hil;
pub mod ipc;
pub mod link;
pub mod metrics;
pub mod plan_once;
pub mod planner_config;
pub mod plot;
pub mod recorder;
pub mod remetrics;
pub mod replay;
pub mod scenario;
pub mod seeds;
pub mod sim;
pub mod world;
