//! `plot` and `compare` end to end, on shortened copies of the shipped scenarios: every
//! figure file is written (PNG and well-formed SVG with its axis labels), bands come
//! from a recorded batch, and `compare.json` has exactly the documented keys with
//! consistent numbers.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

use serde_json::Value;
use sim_feeder::compare::{self, CompareOptions};
use sim_feeder::sim::TrafficMode;

const BIN: &str = env!("CARGO_BIN_EXE_sim-feeder");

fn scenarios() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
}

fn temp_dir(name: &str) -> PathBuf {
    static N: AtomicU32 = AtomicU32::new(0);
    let d = std::env::temp_dir().join(format!(
        "sim-feeder-plot-test-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A copy of the shipped scenario `name` cut to `seconds`, snapshots at 0, half, end.
fn short_scenario(dir: &Path, name: &str, seconds: f64) -> PathBuf {
    let text = std::fs::read_to_string(scenarios().join(format!("{name}.toml"))).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        if line.starts_with("duration_s") {
            out.push_str(&format!("duration_s = {seconds:.1}\n"));
            out.push_str(&format!(
                "snapshots_s = [0.0, {:.1}, {seconds:.1}]\n",
                seconds / 2.0
            ));
        } else if !line.starts_with("snapshots_s") {
            out.push_str(line);
            out.push('\n');
        }
    }
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, out).unwrap();
    p
}

fn sim_feeder(args: &[&str]) -> std::process::Output {
    let out = Command::new(BIN).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "sim-feeder {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Well-formedness of the SVG the backend writes: balanced tags, one root `svg`.
fn check_svg(text: &str) -> Result<(), String> {
    let mut stack: Vec<String> = Vec::new();
    let mut roots = 0;
    let mut rest = text;
    while let Some(i) = rest.find('<') {
        rest = &rest[i + 1..];
        let end = rest.find('>').ok_or("unclosed tag")?;
        let tag = &rest[..end];
        rest = &rest[end + 1..];
        if tag.starts_with('?') || tag.starts_with('!') {
            continue;
        }
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack
                .pop()
                .ok_or(format!("</{name}> without an opening tag"))?;
            if open != name.trim() {
                return Err(format!("<{open}> closed by </{name}>"));
            }
            continue;
        }
        let name: String = tag
            .chars()
            .take_while(|c| !c.is_whitespace() && *c != '/')
            .collect();
        if name.is_empty() {
            return Err(format!("bad tag <{tag}>"));
        }
        if stack.is_empty() {
            roots += 1;
        }
        if !tag.ends_with('/') {
            stack.push(name);
        }
    }
    if !stack.is_empty() {
        return Err(format!("unclosed elements {stack:?}"));
    }
    if roots != 1 || !text.contains("<svg") {
        return Err(format!("{roots} root elements"));
    }
    Ok(())
}

#[test]
fn plot_writes_every_figure_with_bands() {
    let tmp = temp_dir("plot");
    let sc = short_scenario(&tmp, "lane_change", 4.0);
    let sc = sc.to_str().unwrap();
    let run = tmp.join("run");
    let batch = tmp.join("batch");
    let figs = tmp.join("figs");
    sim_feeder(&[
        "run",
        sc,
        "--in-process",
        "--out",
        run.to_str().unwrap(),
        "--quiet",
    ]);
    sim_feeder(&[
        "batch",
        sc,
        "--seeds",
        "0..3",
        "--record",
        "--quiet",
        "--out",
        batch.to_str().unwrap(),
    ]);
    let out = sim_feeder(&[
        "plot",
        run.to_str().unwrap(),
        "--batch",
        batch.to_str().unwrap(),
        "--out",
        figs.to_str().unwrap(),
    ]);
    let listed = String::from_utf8_lossy(&out.stdout);
    let expect: [(&str, &[&str]); 5] = [
        (
            "a_field_snapshots",
            &["s (m)", "d (m)", "Φ (dimensionless)", "t = 2.0 s"],
        ),
        (
            "b_field_layers",
            &["s (m)", "d (m)", "B (dimensionless)", "R (dimensionless)"],
        ),
        (
            "c_host_fields",
            &[
                "t (s)",
                "benefit B at the host",
                "Φ (dimensionless)",
                "5-95 %",
            ],
        ),
        (
            "d_safety_distance",
            &[
                "t (s)",
                "distance (m)",
                "critical 8 m",
                "warning 15 m",
                "5-95 % over the 3 seeds",
            ],
        ),
        (
            "trajectories",
            &[
                "s (m)",
                "d (m)",
                "host (cooperative)",
                "vehicle 1 (conservative)",
            ],
        ),
    ];
    for (name, labels) in expect {
        let png = figs.join(format!("{name}.png"));
        let bytes = std::fs::read(&png).unwrap();
        assert!(bytes.len() > 10_000, "{name}.png is {} bytes", bytes.len());
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}.png is not a PNG");
        let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert!(
            width >= 1000 && height >= 500,
            "{name}.png is {width}x{height}"
        );
        let svg = std::fs::read_to_string(figs.join(format!("{name}.svg"))).unwrap();
        check_svg(&svg).unwrap_or_else(|e| panic!("{name}.svg: {e}"));
        for l in labels {
            assert!(svg.contains(l), "{name}.svg lacks the label {l:?}");
        }
        assert!(listed.contains(&format!("{name}.png")), "{listed}");
    }
    // Default output directory; a batch without per-step data is refused with the fix.
    sim_feeder(&["plot", run.to_str().unwrap()]);
    assert!(run.join("figures/trajectories.svg").is_file());
    let summaries_only = tmp.join("summaries");
    sim_feeder(&[
        "batch",
        sc,
        "--seeds",
        "0..1",
        "--quiet",
        "--out",
        summaries_only.to_str().unwrap(),
    ]);
    let bad = Command::new(BIN)
        .args([
            "plot",
            run.to_str().unwrap(),
            "--batch",
            summaries_only.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("--record"), "{err}");
    let _ = std::fs::remove_dir_all(&tmp);
}

const KEYS: [&str; 22] = [
    "scenario",
    "planner",
    "runs",
    "seeds",
    "collision_rate",
    "collision_rate_at_fault",
    "off_road_rate",
    "override_rate",
    "time_below_rss_s",
    "steady_headway_p5_s",
    "lane_changes_per_km",
    "unforced_reversals",
    "min_safety_distance_p5_m",
    "min_footprint_clearance_p5_m",
    "time_in_warning_s",
    "lane_change_rate",
    "lane_change_time_s",
    "mean_speed_mps",
    "rms_jerk_lon",
    "rms_jerk_lat",
    "compute_ms_p50",
    "compute_ms_p99",
];

#[test]
fn compare_rows_have_the_keys_and_consistent_numbers() {
    let tmp = temp_dir("compare");
    let scen = vec![
        short_scenario(&tmp, "lane_change", 5.0),
        short_scenario(&tmp, "cut_in", 5.0),
    ];
    let out = tmp.join("out");
    let opts = CompareOptions {
        scenarios: scen,
        planners: compare::parse_planners("iupf,lattice").unwrap(),
        seeds: vec![3, 4],
        jobs: 2,
        out: out.clone(),
        planner_config: None,
        traffic: TrafficMode::Idm,
        progress: false,
        command: "sim-feeder compare (test)".into(),
    };
    let cmp = compare::run_compare(&opts).unwrap();
    assert_eq!(cmp.rows.len(), 4);
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    let top: Vec<&String> = json.as_object().unwrap().keys().collect();
    assert_eq!(top, vec!["rows"]);
    let rows = json["rows"].as_array().unwrap();
    let order: Vec<(&str, &str)> = rows
        .iter()
        .map(|r| {
            (
                r["scenario"].as_str().unwrap(),
                r["planner"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        order,
        [
            ("lane_change", "iupf"),
            ("lane_change", "lattice"),
            ("cut_in", "iupf"),
            ("cut_in", "lattice")
        ]
    );
    for r in rows {
        let mut keys: Vec<&str> = r.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        let mut want = KEYS.to_vec();
        want.sort_unstable();
        assert_eq!(keys, want);
        assert_eq!(r["runs"], 2);
        assert_eq!(r["seeds"], serde_json::json!([3, 4]));
        for k in [
            "collision_rate",
            "collision_rate_at_fault",
            "off_road_rate",
            "lane_change_rate",
        ] {
            let x = r[k].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&x), "{k} = {x}");
            // A rate over two runs is 0, 1/2 or 1.
            assert!([0.0, 0.5, 1.0].contains(&x), "{k} = {x}");
        }
        assert!(
            r["collision_rate_at_fault"].as_f64() <= r["collision_rate"].as_f64(),
            "{r}"
        );
        for k in [
            "time_in_warning_s",
            "mean_speed_mps",
            "rms_jerk_lon",
            "rms_jerk_lat",
        ] {
            assert!(r[k].as_f64().unwrap() >= 0.0, "{k}");
        }
        assert!(r["mean_speed_mps"].as_f64().unwrap() > 5.0);
        let (p50, p99) = (
            r["compute_ms_p50"].as_f64().unwrap(),
            r["compute_ms_p99"].as_f64().unwrap(),
        );
        assert!(p50 > 0.0 && p50 <= p99);
        for k in [
            "min_safety_distance_p5_m",
            "min_footprint_clearance_p5_m",
            "lane_change_time_s",
        ] {
            assert!(r[k].is_null() || r[k].as_f64().unwrap() >= 0.0, "{k}");
        }
        // The row agrees with the runs' own summaries and the batch aggregate.
        let dir = out
            .join("runs")
            .join(r["scenario"].as_str().unwrap())
            .join(r["planner"].as_str().unwrap());
        let agg: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("aggregate.json")).unwrap())
                .unwrap();
        assert_eq!(agg["runs"], 2);
        assert_eq!(agg["metrics"]["collided"]["rate"], r["collision_rate"]);
        assert_eq!(
            agg["metrics"]["changed_lane"]["rate"],
            r["lane_change_rate"]
        );
        let mean_speed = agg["metrics"]["mean_speed_mps"]["mean"].as_f64().unwrap();
        assert!((mean_speed - r["mean_speed_mps"].as_f64().unwrap()).abs() < 1e-9);
        let p5 = &agg["metrics"]["min_footprint_clearance_m"]["p5"];
        assert_eq!(p5, &r["min_footprint_clearance_p5_m"]);
    }
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    let table_rows = md
        .lines()
        .filter(|l| l.starts_with("| lane_change |") || l.starts_with("| cut_in |"))
        .count();
    assert_eq!(table_rows, 4, "{md}");
    for k in &KEYS[4..] {
        assert!(
            md.contains(&format!(" {k} |")),
            "compare.md lacks the column {k}"
        );
    }
    assert!(md.contains("sim-feeder compare (test)"));
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn compare_names_bad_arguments() {
    let tmp = temp_dir("bad");
    let err = |args: &[&str]| {
        let out = Command::new(BIN)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(["compare", "--out", tmp.to_str().unwrap()])
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // (scenarios, planners, seeds, more arguments): what the error must say.
    type Case<'a> = (&'a str, &'a str, &'a str, &'a [&'a str], &'a [&'a str]);
    let cases: [Case<'_>; 5] = [
        (
            "lane_change",
            "iupf,magic",
            "0..2",
            &[],
            &["unknown planner", "\"magic\""],
        ),
        (
            "lane_change,nowhere",
            "iupf",
            "0..2",
            &[],
            &["unknown scenario \"nowhere\"", "overtaking"],
        ),
        ("lane_change", "iupf", "5..2", &[], &["--seeds \"5..2\""]),
        ("lane_change", "iupf,iupf", "0..2", &[], &["given twice"]),
        (
            "lane_change",
            "iupf",
            "0..2",
            &["--jobs", "0"],
            &["--jobs 0"],
        ),
    ];
    for (scenarios, planners, seeds, more, wants) in cases {
        let mut args = vec![
            "--scenarios",
            scenarios,
            "--planners",
            planners,
            "--seeds",
            seeds,
        ];
        args.extend(more);
        let e = err(&args);
        for w in wants {
            assert!(e.contains(w), "{args:?}: {w:?} not in {e}");
        }
    }
    assert!(
        !tmp.join("compare.json").exists(),
        "nothing is written on bad arguments"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
