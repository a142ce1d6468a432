#!/usr/bin/env python3
"""One SUMO co-simulated episode: planner-host drives the ego in SUMO's traffic.

Generates a straight road (netconvert), fills it with SUMO traffic at ``--density``
vehicles per km and lane, lets SUMO drive the ego for ``--warmup-s`` and then hands it to
a ``planner-host`` that this script starts on a prefix of its own (triggered, lockstep:
every sample is answered before SUMO advances). ``--baseline`` lets SUMO's own driver
keep the ego instead (the comparison, same seed). Writes ``run.json``, ``scenario.toml``,
``states.csv`` and ``plans.jsonl`` into ``--out`` and, with ``--sim-feeder``, has
``sim-feeder metrics`` write ``summary.json`` from them.

Needs ``pip install eclipse-sumo libsumo`` (or SUMO_HOME). Example, from the repository
root after ``cargo build --release``::

    .venv/bin/python clients/python/examples/sumo_episode.py --density 20 --seed 1 \\
        --out out/sumo-20-1 --host-binary target/release/planner-host \\
        --sim-feeder target/release/sim-feeder
"""

import argparse
import glob
import os
import shutil
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from iupf_client import PlannerClient  # noqa: E402
from iupf_client.sumo import Episode, run_episode  # noqa: E402


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--density", type=float, default=20.0, help="vehicles per km and lane (default 20)")
    p.add_argument("--duration-s", type=float, default=60.0, help="after the warm-up (default 60)")
    p.add_argument("--warmup-s", type=float, default=10.0, help="SUMO drives the ego first (default 10)")
    p.add_argument("--baseline", action="store_true", help="SUMO's driver keeps the ego")
    p.add_argument("--hide-desired-speeds", action="store_true",
                   help="send 0 (unknown) as the others' desired speeds: the planner estimates them (C23)")
    p.add_argument("--trucks", type=float, default=0.0,
                   help="share of SUMO's traffic that are 16.5 m x 2.55 m trucks, in [0, 1] (default 0)")
    p.add_argument("--window-behind-m", type=float, default=150.0,
                   help="vehicles up to this far behind the ego are seen (default 150)")
    p.add_argument("--window-ahead-m", type=float, default=250.0,
                   help="vehicles up to this far ahead of the ego are seen (default 250)")
    p.add_argument("--host-binary", default="target/release/planner-host")
    p.add_argument("--host-config", default="configs/host.toml")
    p.add_argument("--sim-feeder", default=None, help="sim-feeder binary: writes summary.json")
    p.add_argument("--prefix", default=None, help="the host's isolation prefix name (default: sumo<pid>)")
    a = p.parse_args(argv)
    if not a.density > 0 or a.density > 80:
        p.error(f"--density: must be in (0, 80] vehicles/km/lane, got {a.density}")
    if not 1 <= a.duration_s <= 3600:
        p.error(f"--duration-s: must be in [1, 3600], got {a.duration_s}")
    if not 0 <= a.warmup_s <= 600:
        p.error(f"--warmup-s: must be in [0, 600], got {a.warmup_s}")
    for k in ("window_behind_m", "window_ahead_m"):
        if not 10 <= getattr(a, k) <= 2000:
            p.error(f"--{k.replace('_', '-')}: must be in [10, 2000] m, got {getattr(a, k)}")
    if not 0 <= a.trucks <= 1:
        p.error(f"--trucks: must be in [0, 1], got {a.trucks}")
    return a


def sweep(prefix_name):
    """Removes what iceoryx2 left of the prefix (shared memory and its folder)."""
    for pattern in (f"/dev/shm/iupf_{prefix_name}_*", f"/tmp/iceoryx2/*iupf_{prefix_name}_*"):
        for path in glob.glob(pattern):
            if os.path.isdir(path):
                shutil.rmtree(path, ignore_errors=True)
            else:
                try:
                    os.remove(path)
                except OSError:
                    pass


def main(argv=None):
    a = parse_args(argv)
    ep = Episode(out=a.out, seed=a.seed, density=a.density, duration_s=a.duration_s,
                 warmup_s=a.warmup_s, baseline=a.baseline, hide_desired_speeds=a.hide_desired_speeds,
                 trucks=a.trucks, window_behind_m=a.window_behind_m, window_ahead_m=a.window_ahead_m)
    if a.baseline:
        counts = run_episode(ep)
    else:
        if not os.path.exists(a.host_binary):
            sys.exit(f"sumo_episode: --host-binary {a.host_binary}: no such file (cargo build --release)")
        prefix = a.prefix or f"sumo{os.getpid()}"
        os.makedirs(a.out, exist_ok=True)
        log = open(os.path.join(a.out, "host.log"), "w")
        host = subprocess.Popen(
            [a.host_binary, "--config", a.host_config, "--prefix", prefix, "--trigger", "triggered",
             "--priority", "0", "--cpu=-1"],
            stdout=log, stderr=subprocess.STDOUT)
        try:
            with PlannerClient(prefix=prefix) as planner:
                if not planner.wait_for_host(30.0):
                    sys.exit(f"sumo_episode: no planner-host on prefix {prefix} within 30 s (see {a.out}/host.log)")
                counts = run_episode(ep, planner)
        finally:
            host.send_signal(signal.SIGTERM)
            try:
                host.wait(10)
            except subprocess.TimeoutExpired:
                host.kill()
                host.wait()
            log.close()
            sweep(prefix)
    print(f"sumo_episode: {a.out}: {counts}")
    if a.sim_feeder:
        r = subprocess.run([a.sim_feeder, "metrics", a.out], capture_output=True, text=True)
        sys.stdout.write(r.stdout)
        if r.returncode != 0:
            sys.exit(f"sumo_episode: sim-feeder metrics failed: {r.stderr.strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
