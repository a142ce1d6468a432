#!/usr/bin/env python3
"""The planner against SUMO's own driver on the same seeds, at several densities.

For every density and seed it runs ``sumo_episode.py`` twice, the ego driven by
``planner-host`` and by SUMO (``--baseline``), on the same SUMO seed, has ``sim-feeder
metrics`` measure both recordings, and prints one Markdown table (also written to
``OUT/table.md``, with ``OUT/table.json``): per density and driver, over the seeds,

* runs with a contact, and those the host caused (``summary.json``);
* mean speed, m/s (mean over runs);
* time headway p5, s: the 5th percentile over every step of every run of the bumper gap
  to the leader in line (the nearest vehicle ahead whose centre is less than a car width
  to the side) over the host's speed, steps with the host above 1 m/s;
* lane changes per km (mean over runs) and runs with the body off the road;
* for the planner, plans by status and vehicles dropped over capacity (``run.json``).

Example, from the repository root after ``cargo build --release``::

    .venv/bin/python clients/python/examples/sumo_table.py --densities 10,20,35 \\
        --seeds 1,2,3 --out out/sumo-table --sim-feeder target/release/sim-feeder
"""

import argparse
import csv
import json
import math
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))

from iupf_client.sumo import LENGTH as CAR_LENGTH, WIDTH as CAR_WIDTH  # noqa: E402


def _body(r):
    """A row's body (length, width); the car's in a recording without them."""
    if r.get("length") and r.get("width"):
        return float(r["length"]), float(r["width"])
    return CAR_LENGTH, CAR_WIDTH


def headways(rec):
    """Time headways of the host to its leader in line, every step (host above 1 m/s),
    bumper to bumper with each vehicle's own body (in line: the lateral centre
    separation below the two half widths)."""
    steps = {}
    with open(os.path.join(rec, "states.csv"), newline="") as f:
        for r in csv.DictReader(f):
            steps.setdefault(int(r["step"]), []).append(r)
    out = []
    for rows in steps.values():
        host = next((r for r in rows if r["role"] == "host"), None)
        if host is None:
            continue
        hs, hd, hv = float(host["s"]), float(host["d"]), float(host["vs"])
        if hv <= 1.0:
            continue
        hl, hw = _body(host)
        ahead = [(float(r["s"]) - hs, _body(r)) for r in rows if r["role"] != "host"
                 and float(r["s"]) > hs and abs(float(r["d"]) - hd) < 0.5 * (hw + _body(r)[1])]
        if ahead:
            ds, (ll, _) = min(ahead)
            out.append((ds - 0.5 * (hl + ll)) / hv)
    return out


def pct(xs, q):
    if not xs:
        return None
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(round(q / 100.0 * (len(xs) - 1)))))]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--densities", default="10,20,35", help="vehicles per km and lane, comma-separated")
    p.add_argument("--seeds", default="1,2,3", help="SUMO seeds, comma-separated")
    p.add_argument("--duration-s", type=float, default=60.0)
    p.add_argument("--warmup-s", type=float, default=10.0)
    p.add_argument("--sim-feeder", default="target/release/sim-feeder")
    p.add_argument("--host-binary", default="target/release/planner-host")
    p.add_argument("--hide-desired-speeds", action="store_true",
                   help="the planner is not told SUMO's desired speeds (0: estimated, docs/model.md C23)")
    p.add_argument("--trucks", type=float, default=0.0,
                   help="share of SUMO's traffic that are trucks (16.5 m x 2.55 m), in [0, 1] (default 0)")
    a = p.parse_args(argv)
    try:
        densities = [float(x) for x in a.densities.split(",")]
        seeds = [int(x) for x in a.seeds.split(",")]
    except ValueError as e:
        p.error(f"--densities/--seeds: {e}")
    for tool in (a.sim_feeder, a.host_binary):
        if not os.path.exists(tool):
            p.error(f"{tool}: no such file (cargo build --release)")
    os.makedirs(a.out, exist_ok=True)
    rows = []
    for density in densities:
        for driver in ("planner", "sumo"):
            runs = []
            for seed in seeds:
                rec = os.path.join(a.out, f"{density:g}-{seed}-{driver}")
                cmd = [sys.executable, os.path.join(HERE, "sumo_episode.py"), "--out", rec, "--seed", str(seed),
                       "--density", str(density), "--duration-s", str(a.duration_s), "--warmup-s", str(a.warmup_s),
                       "--sim-feeder", a.sim_feeder, "--host-binary", a.host_binary]
                if driver == "sumo":
                    cmd.append("--baseline")
                if a.hide_desired_speeds:
                    cmd.append("--hide-desired-speeds")
                if a.trucks > 0:
                    cmd += ["--trucks", str(a.trucks)]
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode != 0:
                    sys.exit(f"sumo_table: {' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}")
                with open(os.path.join(rec, "summary.json")) as f:
                    s = json.load(f)
                with open(os.path.join(rec, "run.json")) as f:
                    run = json.load(f)
                runs.append((s, run, headways(rec)))
                print(f"density {density:g} seed {seed} {driver}: speed {s['mean_speed_mps']:.2f} "
                      f"contacts {s['collisions']} lane changes/km {s['lane_changes_per_km']:.2f}", flush=True)
            statuses = {}
            for s, _, _ in runs:
                for k, v in (s.get("planner_status_counts") or {}).items():
                    statuses[k] = statuses.get(k, 0) + v
            hw = [h for _, _, hs in runs for h in hs]
            rows.append({
                "density": density, "driver": driver, "runs": len(runs),
                "contacts": sum(1 for s, _, _ in runs if s["collided"]),
                "at_fault": sum(1 for s, _, _ in runs if s["collisions_at_fault"] > 0),
                "mean_speed_mps": sum(s["mean_speed_mps"] for s, _, _ in runs) / len(runs),
                "headway_p5_s": pct(hw, 5.0),
                "headway_min_s": min(hw) if hw else None,
                "lane_changes_per_km": sum(s["lane_changes_per_km"] for s, _, _ in runs) / len(runs),
                "off_road_runs": sum(1 for s, _, _ in runs if s["time_off_road_s"] > 0),
                "statuses": statuses if driver == "planner" else None,
                "dropped_over_capacity": sum(r.get("counts", {}).get("dropped_over_capacity", 0) for _, r, _ in runs),
                "max_seen": max(r.get("counts", {}).get("max_seen", 0) for _, r, _ in runs),
            })
    fmt = lambda x, n=2: "n/a" if x is None else f"{x:.{n}f}"  # noqa: E731
    lines = [
        "| vehicles/km/lane | driver | runs | runs with a contact (caused) | mean speed m/s | time headway p5 s (min) | lane changes per km | runs off road | plans by status | dropped over capacity (most seen) |",
        "| ---: | --- | ---: | --- | ---: | --- | ---: | ---: | --- | --- |",
    ]
    for r in rows:
        st = ", ".join(f"{k} {v}" for k, v in sorted((r["statuses"] or {}).items()) if v) or "-"
        lines.append(
            f"| {r['density']:g} | {r['driver']} | {r['runs']} | {r['contacts']} ({r['at_fault']}) | "
            f"{fmt(r['mean_speed_mps'])} | {fmt(r['headway_p5_s'])} ({fmt(r['headway_min_s'])}) | "
            f"{fmt(r['lane_changes_per_km'])} | {r['off_road_runs']} | {st} | "
            f"{r['dropped_over_capacity'] if r['driver'] == 'planner' else '-'} ({r['max_seen']}) |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(a.out, "table.md"), "w") as f:
        f.write(text)
    with open(os.path.join(a.out, "table.json"), "w") as f:
        json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
