"""The ctypes mirrors cannot drift from Rust: every size, alignment, field name, field
offset and field size, the pinned type names, the constants, the code names and the QoS
of every service are compared with what ``iupf-layout --json`` prints.

Where the layout comes from, first found:
* ``IUPF_LAYOUT_JSON``: a file holding the output of ``iupf-layout --json``;
* ``IUPF_LAYOUT_BIN``: the ``iupf-layout`` binary;
* ``cargo run --release -p planner-ipc --bin iupf-layout -- --json`` in the workspace.

Run: ``python -m unittest discover -s clients/python/tests -v``.
"""

import ctypes
import json
import os
import shutil
import subprocess
import unittest
from pathlib import Path

from iupf_client import client, wire

WORKSPACE = Path(__file__).resolve().parents[3]


def load_rust_layout() -> dict:
    path = os.environ.get("IUPF_LAYOUT_JSON")
    if path:
        return json.loads(Path(path).read_text())
    binary = os.environ.get("IUPF_LAYOUT_BIN")
    if binary:
        cmd = [binary, "--json"]
    elif shutil.which("cargo") and (WORKSPACE / "planner-ipc").is_dir():
        cmd = ["cargo", "run", "-q", "--release", "-p", "planner-ipc", "--bin", "iupf-layout", "--", "--json"]
    else:
        raise unittest.SkipTest("no iupf-layout: set IUPF_LAYOUT_JSON or IUPF_LAYOUT_BIN")
    out = subprocess.run(cmd, cwd=WORKSPACE, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


RUST = None


def setUpModule():
    global RUST
    RUST = load_rust_layout()


class LayoutTest(unittest.TestCase):
    def test_every_rust_type_is_mirrored(self):
        self.assertEqual(sorted(RUST["types"]), sorted(wire.MIRRORS))

    def test_sizes_alignments_and_fields(self):
        for name, rust in RUST["types"].items():
            py = wire.MIRRORS[name]
            with self.subTest(type=name):
                self.assertEqual(ctypes.sizeof(py), rust["size"], f"size of {name}")
                self.assertEqual(ctypes.alignment(py), rust["align"], f"alignment of {name}")
                py_fields = [f[0] for f in py._fields_]
                self.assertEqual(py_fields, [f["name"] for f in rust["fields"]], f"fields of {name}")
                for f in rust["fields"]:
                    d = getattr(py, f["name"])
                    self.assertEqual(d.offset, f["offset"], f"offset of {name}.{f['name']}")
                    self.assertEqual(d.size, f["size"], f"size of {name}.{f['name']}")

    def test_pinned_type_names(self):
        named = {n: t for n, t in RUST["types"].items() if t["type_name"] is not None}
        self.assertEqual(
            sorted(named),
            ["FieldGridsMsg", "HostDiagnostics", "SampleVerdictMsg", "TrajectoryMsg", "VehicleStatesMsg"],
        )
        for name, rust in named.items():
            self.assertEqual(wire.MIRRORS[name].type_name(), rust["type_name"], name)

    def test_constants(self):
        for k, v in RUST["constants"].items():
            self.assertEqual(getattr(wire, k), v, k)
        self.assertEqual(wire.LAYOUT_VERSION, RUST["layout_version"])
        for k, v in RUST["ranges"].items():
            self.assertEqual(list(getattr(wire, k)), v, k)

    def test_code_names(self):
        c = RUST["codes"]
        self.assertEqual(list(wire.STYLES), c["style"])
        self.assertEqual(list(wire.STATUSES), c["status"])
        self.assertEqual(list(wire.FALLBACK_REASONS), c["fallback_reason"])
        self.assertEqual(list(wire.PLANNERS), c["planner"])
        self.assertEqual(list(wire.MONITOR_STATES), c["monitor_state"])
        self.assertEqual(list(wire.FEEDER_STATES), c["feeder_state"])
        self.assertEqual(list(wire.SAFETY_VERDICTS), c["safety_verdict"])
        self.assertEqual(list(wire.COST_TERMS), c["cost_terms"])
        self.assertEqual(list(wire.REJECT_REASONS), c["reject_reasons"])

    def test_services_and_qos(self):
        pubsub = [s for s in RUST["services"] if s["pattern"] == "publish_subscribe"]
        self.assertEqual(sorted(s["service"] for s in pubsub), sorted(client.SERVICES))
        for s in pubsub:
            payload, qos = client.SERVICES[s["service"]]
            with self.subTest(service=s["service"]):
                self.assertEqual(payload.type_name(), s["type_name"])
                expected = {k: v for k, v in s.items() if k not in ("service", "pattern", "type_name")}
                self.assertEqual(qos.as_dict(), expected)
        (event,) = [s for s in RUST["services"] if s["pattern"] == "event"]
        self.assertEqual(event["service"], client.VEHICLE_STATES)
        for k, v in client.EVENT_QOS.items():
            self.assertEqual(v, event[k], k)
        self.assertEqual(client.EVENT_NEW_SAMPLE, event["event_new_sample"])
        self.assertEqual(client.EVENT_NOTIFIER_CREATED, event["event_notifier_created"])
        self.assertEqual(client.EVENT_NOTIFIER_DROPPED, event["event_notifier_dropped"])
        self.assertEqual(client.EVENT_NOTIFIER_DEAD, event["event_notifier_dead"])


if __name__ == "__main__":
    unittest.main()
