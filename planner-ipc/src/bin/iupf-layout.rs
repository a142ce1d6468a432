//! `iupf-layout`: the layout of every wire type as this build of Rust lays it out, for
//! clients in other languages to check their mirrors against (the Python client's layout
//! test, `clients/python/tests/test_layout.py`).
//!
//! ```text
//! iupf-layout          # a table
//! iupf-layout --json   # everything as one JSON object
//! ```
//!
//! The JSON object has
//! * `layout_version`: [`LAYOUT_VERSION`];
//! * `types`: per type (named as in Rust, e.g. `SampleHeader`, `VehicleStatesMsg`), its
//!   `size`, `align`, the pinned iceoryx2 `type_name` (`null` for the types that are only
//!   parts of a message), the Rust path `rust_type`, and its `fields` in declaration order,
//!   each with `name`, `offset`, `size` and the Rust `type`. A message wrapper
//!   (`VehicleStatesMsg(Wire<VehicleStates>)`) lists the fields of the type it wraps, with their
//!   offsets in the wrapper;
//! * `constants`: capacities (`MAX_VEHICLES`, `HORIZON`, ...) and flag values;
//! * `ranges`: `[lo, hi]` of the sample values bounded whatever the configuration
//!   (`BODY_LENGTH_M`, `BODY_WIDTH_M`);
//! * `codes`: the names of every wire code in code order (styles, statuses, fallback
//!   reasons, planners, monitor and feeder states), the cost term names and the host's
//!   rejection reasons (`reject_reasons[i]` has code `i + 1`; code 0 of a verdict means
//!   admitted);
//! * `services`: every service name with its payload type name and QoS, and the states
//!   event service with its QoS and event ids.
//!
//! Offsets come from `core::mem::offset_of!`, sizes from `size_of`, alignments from
//! `align_of`, type names from the derived `ZeroCopySend` of planner-ipc: nothing here is
//! written by hand twice.

use core::mem::{align_of, offset_of, size_of};
use std::fmt::Write as _;
use std::process::ExitCode;

use iceoryx2::prelude::ZeroCopySend;
use planner_core::safety::SafetyVerdict;
use planner_core::wire::{
    BODY_LENGTH_M, BODY_WIDTH_M, COST_TERM_NAMES, CandidateCost, FLAG_LOCKSTEP, FallbackReason,
    FieldGrids, LAYOUT_VERSION, NO_VEHICLE, PlanDiagnostics, PlannerKind, SafetyDiagnostics,
    SampleHeader, SampleVerdict, StatusCode, StyleCode, Trajectory, VehiclePrediction,
    VehicleStates, WireVehicle,
};
use planner_core::{
    GRID_POINTS, HORIZON, MAX_CANDIDATES, MAX_EQUILIBRIUM_ITERATIONS, MAX_VEHICLES,
};
use planner_ipc::messages::{MAX_FALLBACK_REASONS, MAX_REJECT_REASONS};
use planner_ipc::qos::{self, EventQos, PubSubQos};
use planner_ipc::{
    FeederState, FieldGridsMsg, HostDiagnostics, Latency, Message, MonitorState, REJECT_REASONS,
    SampleVerdictMsg, TrajectoryMsg, VehicleStatesMsg,
};

/// One field of a type.
#[derive(Clone, Debug)]
struct Field {
    name: &'static str,
    offset: usize,
    size: usize,
    rust_type: &'static str,
}

/// The layout of one type.
#[derive(Debug)]
struct Layout {
    name: &'static str,
    rust_type: &'static str,
    type_name: Option<&'static str>,
    size: usize,
    align: usize,
    fields: Vec<Field>,
}

/// Size and Rust name of the field that `get` projects to (never called: only its type
/// is looked at).
fn field_of<T, F>(_get: fn(&T) -> &F) -> (usize, &'static str) {
    (size_of::<F>(), core::any::type_name::<F>())
}

/// The layout of a struct: `layout!(Type, type_name, [field, ...])`.
macro_rules! layout {
    ($t:ident, $type_name:expr, [$($f:ident),* $(,)?]) => {
        Layout {
            name: stringify!($t),
            rust_type: core::any::type_name::<$t>(),
            type_name: $type_name,
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$({
                let (size, rust_type) = field_of(|x: &$t| &x.$f);
                Field { name: stringify!($f), offset: offset_of!($t, $f), size, rust_type }
            }),*],
        }
    };
}

/// The layout of the message `M` that carries a core type of layout `inner` (a
/// `Wire<T>` at `offset` in `M`): the core type's fields, at their offsets in `M`.
fn wrapper<M: Message>(name: &'static str, inner: &Layout, offset: usize) -> Layout {
    Layout {
        name,
        rust_type: core::any::type_name::<M>(),
        type_name: pinned::<M>(),
        size: size_of::<M>(),
        align: align_of::<M>(),
        fields: inner
            .fields
            .iter()
            .map(|f| Field {
                offset: offset + f.offset,
                ..f.clone()
            })
            .collect(),
    }
}

/// The pinned iceoryx2 type name of a message.
fn pinned<M: Message>() -> Option<&'static str> {
    // SAFETY: `type_name` has no preconditions; it returns the constant of the impl.
    let name = unsafe { <M as ZeroCopySend>::type_name() };
    debug_assert_eq!(name, M::TYPE_NAME);
    Some(name)
}

fn layouts() -> Vec<Layout> {
    let mut all = vec![
        layout!(
            SampleHeader,
            None,
            [
                layout_version,
                epoch,
                sequence,
                sim_time_ns,
                capture_mono_ns,
                publish_mono_ns,
                flags,
                reserved
            ]
        ),
        layout!(
            WireVehicle,
            None,
            [
                id,
                style,
                aggressiveness,
                reaction_time,
                social_awareness,
                desired_speed,
                state,
                length,
                width
            ]
        ),
        layout!(VehicleStates, None, [header, host_id, count, vehicles]),
        layout!(CandidateCost, None, [total, terms, valid, iterations]),
        layout!(
            PlanDiagnostics,
            None,
            [
                mfg_iterations,
                fusion_iterations,
                vehicles_in_fields,
                vehicles_outside_window,
                target_lane,
                knots,
                fusion_solves,
                fusion_iterations_total,
                fusion_point_iterations,
                control_iterations_total,
                rho,
                rho_fit,
                rho_valid,
                vehicles_off_road,
                fusion_residual,
                fusion_energy,
                host_b,
                host_r,
                host_b_bar,
                host_r_bar,
                host_phi,
                host_grad_phi,
                mfg_residuals,
                maneuver_probabilities,
                candidate_costs,
                safety
            ]
        ),
        layout!(
            SafetyDiagnostics,
            None,
            [
                verdict,
                committed_steps,
                emergency_lane,
                road_clamped_steps,
                checked_vehicles,
                plan_conflict_vehicle,
                plan_conflict_step,
                published_conflict_vehicle,
                published_conflict_step,
                reserved
            ]
        ),
        layout!(
            SampleVerdict,
            None,
            [
                header,
                answers_epoch,
                reason,
                answers_sequence,
                vehicle,
                answered,
                status,
                fallback_reason
            ]
        ),
        layout!(
            VehiclePrediction,
            None,
            [id, likely_lane, probabilities, positions]
        ),
        layout!(
            Trajectory,
            None,
            [
                header,
                answers_epoch,
                host_id,
                answers_sequence,
                valid_until_sim_ns,
                status,
                fallback_reason,
                planner,
                steps,
                dt,
                prediction_count,
                states,
                controls,
                diagnostics,
                predictions
            ]
        ),
        layout!(
            FieldGrids,
            None,
            [
                header,
                answers_sequence,
                knot_time_s,
                ns,
                nd,
                s0,
                ds,
                d0,
                dd,
                reserved,
                benefit,
                risk,
                potential
            ]
        ),
        layout!(Latency, None, [p50, p99, p999, max]),
        layout!(
            HostDiagnostics,
            pinned::<HostDiagnostics>(),
            [
                header,
                planner,
                trigger,
                monitor_state,
                feeder_state,
                feeder_epoch,
                lockstep,
                period_ns,
                budget_ns,
                cycles,
                deadline_misses,
                fallbacks,
                allocations_in_loop,
                log_drops,
                dead_nodes_cleaned,
                received,
                planned,
                rejected,
                superseded,
                pending,
                rejected_by_reason,
                fallbacks_by_reason,
                wake_latency_us,
                compute_ms,
                ipc_us,
                sample_age_ms,
                e2e_ms
            ]
        ),
    ];
    // The messages that carry a core type list its fields, written once above.
    let of = |name: &str| {
        all.iter()
            .find(|l| l.name == name)
            .expect("the core type's layout is listed")
    };
    let wrappers = [
        wrapper::<VehicleStatesMsg>(
            "VehicleStatesMsg",
            of("VehicleStates"),
            offset_of!(VehicleStatesMsg, 0),
        ),
        wrapper::<TrajectoryMsg>(
            "TrajectoryMsg",
            of("Trajectory"),
            offset_of!(TrajectoryMsg, 0),
        ),
        wrapper::<SampleVerdictMsg>(
            "SampleVerdictMsg",
            of("SampleVerdict"),
            offset_of!(SampleVerdictMsg, 0),
        ),
        wrapper::<FieldGridsMsg>(
            "FieldGridsMsg",
            of("FieldGrids"),
            offset_of!(FieldGridsMsg, 0),
        ),
    ];
    all.extend(wrappers);
    all
}

/// A JSON string literal.
fn js(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn js_list<'a>(items: impl IntoIterator<Item = &'a str>) -> String {
    let items: Vec<String> = items.into_iter().map(js).collect();
    format!("[{}]", items.join(", "))
}

fn pubsub_json(name: &str, type_name: &str, q: &PubSubQos) -> String {
    format!(
        "{{\"service\": {}, \"pattern\": \"publish_subscribe\", \"type_name\": {}, \
         \"history_size\": {}, \"subscriber_max_buffer_size\": {}, \
         \"subscriber_max_borrowed_samples\": {}, \"publisher_max_loaned_samples\": {}, \
         \"enable_safe_overflow\": {}, \"max_publishers\": {}, \"max_subscribers\": {}, \
         \"max_nodes\": {}}}",
        js(name),
        js(type_name),
        q.history_size,
        q.subscriber_max_buffer_size,
        q.subscriber_max_borrowed_samples,
        q.publisher_max_loaned_samples,
        q.enable_safe_overflow,
        q.max_publishers,
        q.max_subscribers,
        q.max_nodes
    )
}

fn event_json(name: &str, q: &EventQos) -> String {
    format!(
        "{{\"service\": {}, \"pattern\": \"event\", \"max_notifiers\": {}, \
         \"max_listeners\": {}, \"max_nodes\": {}, \"event_id_max_value\": {}, \
         \"event_new_sample\": {}, \"event_notifier_created\": {}, \
         \"event_notifier_dropped\": {}, \"event_notifier_dead\": {}}}",
        js(name),
        q.max_notifiers,
        q.max_listeners,
        q.max_nodes,
        q.event_id_max_value,
        qos::EVENT_NEW_SAMPLE,
        qos::EVENT_NOTIFIER_CREATED,
        qos::EVENT_NOTIFIER_DROPPED,
        qos::EVENT_NOTIFIER_DEAD
    )
}

fn service_of<M: Message>() -> String {
    pubsub_json(M::SERVICE, M::TYPE_NAME, &M::QOS)
}

/// Names of the codes `0..` that `from_code` accepts, in code order.
fn code_names<T>(
    from_code: fn(u32) -> Option<T>,
    name: fn(T) -> &'static str,
) -> Vec<&'static str> {
    (0..).map_while(|c| from_code(c).map(name)).collect()
}

fn to_json(layouts: &[Layout]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "{{");
    let _ = writeln!(out, "  \"layout_version\": {LAYOUT_VERSION},");
    let _ = writeln!(out, "  \"types\": {{");
    for (i, l) in layouts.iter().enumerate() {
        let fields: Vec<String> = l
            .fields
            .iter()
            .map(|f| {
                format!(
                    "        {{\"name\": {}, \"offset\": {}, \"size\": {}, \"type\": {}}}",
                    js(f.name),
                    f.offset,
                    f.size,
                    js(f.rust_type)
                )
            })
            .collect();
        let _ = writeln!(out, "    {}: {{", js(l.name));
        let _ = writeln!(out, "      \"rust_type\": {},", js(l.rust_type));
        let _ = writeln!(
            out,
            "      \"type_name\": {},",
            l.type_name.map_or_else(|| "null".to_string(), js)
        );
        let _ = writeln!(out, "      \"size\": {},", l.size);
        let _ = writeln!(out, "      \"align\": {},", l.align);
        let _ = writeln!(out, "      \"fields\": [\n{}\n      ]", fields.join(",\n"));
        let comma = if i + 1 < layouts.len() { "," } else { "" };
        let _ = writeln!(out, "    }}{comma}");
    }
    let _ = writeln!(out, "  }},");
    let constants = [
        ("LAYOUT_VERSION", LAYOUT_VERSION as usize),
        ("MAX_VEHICLES", MAX_VEHICLES),
        ("HORIZON", HORIZON),
        ("MAX_CANDIDATES", MAX_CANDIDATES),
        ("MAX_EQUILIBRIUM_ITERATIONS", MAX_EQUILIBRIUM_ITERATIONS),
        ("GRID_POINTS", GRID_POINTS),
        ("N_COST_TERMS", COST_TERM_NAMES.len()),
        ("MAX_REJECT_REASONS", MAX_REJECT_REASONS),
        ("MAX_FALLBACK_REASONS", MAX_FALLBACK_REASONS),
        ("FLAG_LOCKSTEP", FLAG_LOCKSTEP as usize),
        ("NO_VEHICLE", NO_VEHICLE as usize),
    ];
    let constants: Vec<String> = constants
        .iter()
        .map(|(k, v)| format!("    {}: {v}", js(k)))
        .collect();
    let _ = writeln!(out, "  \"constants\": {{\n{}\n  }},", constants.join(",\n"));
    // The ranges a sample's values must lie in whatever the configuration (floats).
    let ranges = [
        ("BODY_LENGTH_M", BODY_LENGTH_M),
        ("BODY_WIDTH_M", BODY_WIDTH_M),
    ];
    let ranges: Vec<String> = ranges
        .iter()
        .map(|(k, (lo, hi))| format!("    {}: [{lo:?}, {hi:?}]", js(k)))
        .collect();
    let _ = writeln!(out, "  \"ranges\": {{\n{}\n  }},", ranges.join(",\n"));
    let codes = [
        ("style", code_names(StyleCode::from_code, StyleCode::name)),
        (
            "status",
            code_names(StatusCode::from_code, StatusCode::name),
        ),
        (
            "fallback_reason",
            code_names(FallbackReason::from_code, FallbackReason::name),
        ),
        (
            "planner",
            code_names(PlannerKind::from_code, PlannerKind::name),
        ),
        (
            "monitor_state",
            code_names(MonitorState::from_code, MonitorState::name),
        ),
        (
            "feeder_state",
            code_names(FeederState::from_code, FeederState::name),
        ),
        (
            "safety_verdict",
            code_names(SafetyVerdict::from_code, SafetyVerdict::name),
        ),
        ("cost_terms", COST_TERM_NAMES.to_vec()),
        ("reject_reasons", REJECT_REASONS.to_vec()),
    ];
    let codes: Vec<String> = codes
        .iter()
        .map(|(k, v)| format!("    {}: {}", js(k), js_list(v.iter().copied())))
        .collect();
    let _ = writeln!(out, "  \"codes\": {{\n{}\n  }},", codes.join(",\n"));
    let services = [
        service_of::<VehicleStatesMsg>(),
        service_of::<TrajectoryMsg>(),
        service_of::<HostDiagnostics>(),
        service_of::<FieldGridsMsg>(),
        service_of::<SampleVerdictMsg>(),
        event_json(qos::VEHICLE_STATES, &qos::VEHICLE_STATES_EVENT_QOS),
    ];
    let services: Vec<String> = services.iter().map(|s| format!("    {s}")).collect();
    let _ = writeln!(out, "  \"services\": [\n{}\n  ]", services.join(",\n"));
    let _ = writeln!(out, "}}");
    out
}

fn to_table(layouts: &[Layout]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "wire layouts, LAYOUT_VERSION {LAYOUT_VERSION}");
    for l in layouts {
        let _ = writeln!(
            out,
            "\n{} ({}): size {}, align {}{}",
            l.name,
            l.rust_type,
            l.size,
            l.align,
            l.type_name
                .map_or_else(String::new, |n| format!(", type name {n:?}"))
        );
        for f in &l.fields {
            let _ = writeln!(
                out,
                "  {:>7}  {:>7}  {:<26} {}",
                f.offset, f.size, f.name, f.rust_type
            );
        }
    }
    out
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let json = match args.as_slice() {
        [] => false,
        [a] if a == "--json" => true,
        [a] if a == "-h" || a == "--help" => {
            println!(
                "iupf-layout [--json]: size, alignment, field offsets and pinned type names of every IUPF wire type"
            );
            return ExitCode::SUCCESS;
        }
        _ => {
            eprintln!("iupf-layout: unexpected arguments {args:?}; usage: iupf-layout [--json]");
            return ExitCode::from(2);
        }
    };
    let layouts = layouts();
    print!(
        "{}",
        if json {
            to_json(&layouts)
        } else {
            to_table(&layouts)
        }
    );
    ExitCode::SUCCESS
}
