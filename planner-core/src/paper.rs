//! The paper's experiments (model.md section 8) as vehicle-state samples, built in code:
//! three-lane highway, host cooperative at s0 = 200 m in the centre lane at 22 m/s.
//!
//! * lane change: a conservative vehicle 70 m ahead in the centre lane at 15 m/s, an
//!   aggressive one 30 m behind in the right lane at 25 m/s, an aggressive one 50 m ahead in
//!   the left lane at 30 m/s;
//! * overtaking: the same with the slow conservative vehicle in the right lane
//!   (s = 270 m, d = -3.75 m), which the host passes without changing lane.
//!
//! The slow vehicle's desired speed is its speed, 15 m/s (the paper's "reduced velocity":
//! it stays slow); the others keep their style's desired speed of the default table, sent
//! as such (0 on the wire would be estimated from their speed, C23); the host sends 0, its
//! style's.

use crate::config::{RoadConfig, StyleTable};
use crate::dynamics::FrenetState;
use crate::wire::{LAYOUT_VERSION, StyleCode, VehicleStates, WireVehicle};
use rand_core::RngCore;

/// Id of the host in these samples.
pub const HOST_ID: u32 = 0;

fn vehicle(id: u32, style: StyleCode, s: f32, d: f32, v: f32) -> WireVehicle {
    WireVehicle {
        id,
        style: style.code(),
        aggressiveness: 0.5,
        reaction_time: match style {
            StyleCode::Conservative => 0.6,
            StyleCode::Aggressive => 0.2,
            StyleCode::Cooperative => 0.4,
        },
        social_awareness: match style {
            StyleCode::Conservative => 0.5,
            StyleCode::Aggressive => 0.1,
            StyleCode::Cooperative => 0.8,
        },
        desired_speed: if id == HOST_ID {
            0.0
        } else {
            StyleTable::default().get(style).desired_speed
        },
        state: [s, d, v, 0.0, 0.0, 0.0],
        // The paper's cars (C24).
        length: 4.8,
        width: 1.8,
    }
}

fn slow(mut v: WireVehicle) -> WireVehicle {
    v.desired_speed = FrenetState::of(&v).vs;
    v
}

fn base() -> VehicleStates {
    let mut st = VehicleStates::ZERO;
    st.header.layout_version = LAYOUT_VERSION;
    st.header.epoch = 1;
    st.host_id = HOST_ID;
    let _ = st.push(vehicle(HOST_ID, StyleCode::Cooperative, 200.0, 0.0, 22.0));
    st
}

/// The lane-change state.
pub fn lane_change() -> VehicleStates {
    let mut st = base();
    let _ = st.push(slow(vehicle(1, StyleCode::Conservative, 270.0, 0.0, 15.0)));
    let _ = st.push(vehicle(2, StyleCode::Aggressive, 170.0, -3.75, 25.0));
    let _ = st.push(vehicle(3, StyleCode::Aggressive, 250.0, 3.75, 30.0));
    st
}

/// The overtaking state.
pub fn overtaking() -> VehicleStates {
    let mut st = base();
    let _ = st.push(slow(vehicle(
        1,
        StyleCode::Conservative,
        270.0,
        -3.75,
        15.0,
    )));
    let _ = st.push(vehicle(2, StyleCode::Aggressive, 170.0, -3.75, 25.0));
    let _ = st.push(vehicle(3, StyleCode::Aggressive, 250.0, 3.75, 30.0));
    st
}

/// Mirrors a sample left/right (d -> -d, d' -> -d', d'' -> -d'').
pub fn mirrored(states: &VehicleStates) -> VehicleStates {
    let mut m = *states;
    let n = m.active().len();
    for v in &mut m.vehicles[..n] {
        v.state = FrenetState::of(v).mirrored().to_array();
    }
    m
}

/// Adds vehicles until the sample holds `total` (at most its capacity): seeded, spread over
/// the lanes and over s in [host - 150, host + 350] m, at least 12 m (centre to centre)
/// from any vehicle in the same lane, speeds 18-32 m/s, styles uniform. Returns how many
/// were added (fewer if no free spot is found within a bounded number of draws).
pub fn add_random_vehicles(
    states: &mut VehicleStates,
    total: usize,
    road: &RoadConfig,
    rng: &mut impl RngCore,
) -> usize {
    let host_s = states
        .active()
        .first()
        .map(|v| FrenetState::of(v).s)
        .unwrap_or(200.0);
    let mut added = 0;
    let mut next_id = states.active().iter().map(|v| v.id).max().unwrap_or(0) + 1;
    let mut draws = 0;
    let unit = |r: u32| r as f32 / u32::MAX as f32;
    while states.active().len() < total.min(crate::MAX_VEHICLES) && draws < 100_000 {
        draws += 1;
        let lane = (rng.next_u32() % road.lanes) as usize;
        let d = road.lane_center(lane);
        let s = host_s - 150.0 + 500.0 * unit(rng.next_u32());
        let crowded = states.active().iter().any(|v| {
            (FrenetState::of(v).d - d).abs() < 1.0 && (FrenetState::of(v).s - s).abs() < 12.0
        });
        if crowded {
            continue;
        }
        let style = StyleCode::ALL[(rng.next_u32() % 3) as usize];
        let speed = 18.0 + 14.0 * unit(rng.next_u32());
        let mut v = vehicle(next_id, style, s, d, speed);
        v.aggressiveness = unit(rng.next_u32());
        if states.push(v).is_err() {
            break;
        }
        next_id += 1;
        added += 1;
    }
    added
}
