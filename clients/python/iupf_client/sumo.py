"""SUMO co-simulation: planner-host drives one vehicle in SUMO's traffic.

The bridge generates a straight multi-lane road with ``netconvert`` (no file from outside
is needed), fills it with SUMO's own traffic (Krauss car following, LC2013 lane changes,
continuous lane changes of ``--lanechange.duration``), lets SUMO drive the ego for a
warm-up and then hands it to ``planner-host``: every step it sends the ego and the
vehicles around it, waits for the answer to that very sample (lockstep), moves the ego to
the planned state of the next step (``moveToXY``) and advances SUMO by one step. With
``baseline=True`` SUMO keeps driving the ego on the same seed: the comparison. The ego is
sent with the desired speed SUMO's driver of it has (the lane's limit times its speed
factor), so that both drivers of the comparison want the same speed.

Frenet coordinates: the road runs along +x; ``s`` is the body centre along the road
(SUMO reports the front bumper: ``s = x_front - length / 2``, with each vehicle's own
length), ``d`` the lateral offset from the centre of the middle lane (positive to the
left), as in ``sim-feeder``.

It writes the recording that ``sim-feeder`` writes (``run.json``, ``scenario.toml``,
``states.csv``, ``plans.jsonl``), so that ``sim-feeder metrics DIR`` computes the same
``summary.json`` and ``sim-feeder plot DIR`` draws it. Every vehicle is sent with its
SUMO type's length and width (C24): cars of 4.8 m x 1.8 m (the ego one of them) and, with
``trucks > 0``, that share of trucks of 16.5 m x 2.55 m (SUMO's ``truck`` class, at most
25 m/s); ``states.csv`` records each body.
"""

from __future__ import annotations

import gc
import math
import os
import random
import subprocess
import tempfile
import time
from dataclasses import dataclass
from typing import Optional

from .decode import ReceivedTrajectory
from .selection import lane_of, select_within_capacity

LENGTH = 4.8
WIDTH = 1.8
#: The trucks' body (an EU articulated truck at its largest), m, and top speed, m/s.
TRUCK_LENGTH = 16.5
TRUCK_WIDTH = 2.55
TRUCK_MAX_SPEED = 25.0
EGO = "ego"
CAPACITY = 64
#: The bridge reads the vehicles within the window and this much beyond it, m.
NEAR_MARGIN_M = 50.0
#: The parts of a step's bridge time in ``run.json`` ``counts.bridge_parts_ms``: reading
#: the vehicles around the ego, the capacity selection, the sample's dicts, validating
#: and sending it (with the notification), decoding the answer, following the plan, the
#: recording's rows, moving the ego in SUMO.
PARTS = ("read", "select", "samples", "publish", "decode", "follow", "record", "move")


@dataclass
class Episode:
    """One co-simulated episode."""

    out: str
    seed: int = 1
    density: float = 20.0  # vehicles per km and lane
    lanes: int = 3
    lane_width: float = 3.75
    length_m: float = 8000.0
    duration_s: float = 60.0
    warmup_s: float = 10.0
    dt: float = 0.1
    ego_start_m: float = 1500.0
    window_behind_m: float = 150.0
    window_ahead_m: float = 250.0
    baseline: bool = False
    answer_timeout_s: float = 5.0
    #: Send 0 (unknown) as the others' desired speed: the planner estimates it (C23).
    hide_desired_speeds: bool = False
    #: Share of the traffic that are trucks (in [0, 1]).
    trucks: float = 0.0


def sumo_binary(name: str) -> str:
    """The SUMO tool ``name`` (``sumo``, ``netconvert``) of the installed ``eclipse-sumo``
    package, else from ``SUMO_HOME``, else from the PATH."""
    try:
        import sumo  # the eclipse-sumo wheel

        path = os.path.join(sumo.SUMO_HOME, "bin", name)
        if os.path.exists(path):
            return path
    except ImportError:
        pass
    home = os.environ.get("SUMO_HOME")
    if home and os.path.exists(os.path.join(home, "bin", name)):
        return os.path.join(home, "bin", name)
    return name


def write_network(ep: Episode, work: str) -> str:
    """A straight road of ``ep.lanes`` lanes of ``ep.lane_width`` m along +x, 130 km/h."""
    nod = os.path.join(work, "road.nod.xml")
    edg = os.path.join(work, "road.edg.xml")
    net = os.path.join(work, "road.net.xml")
    with open(nod, "w") as f:
        f.write(f'<nodes><node id="a" x="0" y="0"/><node id="b" x="{ep.length_m}" y="0"/></nodes>\n')
    with open(edg, "w") as f:
        f.write(
            f'<edges><edge id="road" from="a" to="b" numLanes="{ep.lanes}" speed="36.11" '
            f'width="{ep.lane_width}"/></edges>\n'
        )
    subprocess.run(
        [sumo_binary("netconvert"), "--node-files", nod, "--edge-files", edg, "-o", net,
         "--no-turnarounds", "true", "--no-warnings", "true"],
        check=True, capture_output=True, text=True,
    )
    return net


def place_traffic(ep: Episode, sim, depart_speed: str = "20") -> None:
    """``density`` cars per km and lane over the whole road at t = 0, evenly spaced with a
    seeded jitter, SUMO's default car (Krauss, LC2013) at the planner's dimensions with a
    speed factor drawn around 1 (sd 0.1). They enter at ``depart_speed`` m/s (SUMO's
    ``max`` and ``desired`` leave some 200 of 470 cars waiting at 20 veh/km/lane) and
    reach their own speeds during the warm-up."""
    rng = random.Random(ep.seed)
    sim.vehicletype.copy("DEFAULT_VEHTYPE", "car")
    sim.vehicletype.setLength("car", LENGTH)
    sim.vehicletype.setWidth("car", WIDTH)
    sim.vehicletype.setMinGap("car", 2.5)
    sim.vehicletype.copy("car", "egocar")
    if ep.trucks > 0.0:
        sim.vehicletype.copy("DEFAULT_VEHTYPE", "truck")
        sim.vehicletype.setVehicleClass("truck", "truck")
        sim.vehicletype.setLength("truck", TRUCK_LENGTH)
        sim.vehicletype.setWidth("truck", TRUCK_WIDTH)
        sim.vehicletype.setMaxSpeed("truck", TRUCK_MAX_SPEED)
        sim.vehicletype.setAccel("truck", 1.0)
        sim.vehicletype.setMinGap("truck", 2.5)
    sim.route.add("r", ["road"])
    # The ego first: in dense traffic SUMO leaves some cars waiting for a gap, and the ego
    # must be on the road when the warm-up ends.
    sim.vehicle.add(EGO, "r", typeID="egocar", depart="0", departPos=f"{ep.ego_start_m:.2f}",
                    departLane=str(ep.lanes // 2), departSpeed=depart_speed)
    spacing = 1000.0 / ep.density
    n = 0
    for lane in range(ep.lanes):
        x = rng.uniform(LENGTH, spacing)
        while x < ep.length_m - 200.0:
            if abs(x - ep.ego_start_m) > spacing / 2 or lane != ep.lanes // 2:
                vid = f"c{n}"
                # Drawn only with trucks, so that the draws of a run without are as before.
                kind = "truck" if ep.trucks > 0.0 and rng.random() < ep.trucks else "car"
                sim.vehicle.add(vid, "r", typeID=kind, depart="0", departPos=f"{x:.2f}",
                                departLane=str(lane), departSpeed=depart_speed)
                sim.vehicle.setSpeedFactor(vid, max(0.6, rng.gauss(1.0, 0.1)))
                n += 1
            x += spacing * rng.uniform(0.7, 1.3)


class Frenet:
    """SUMO coordinates to the planner's Frenet frame and back."""

    def __init__(self, sim, lanes: int):
        shape = sim.lane.getShape(f"road_{lanes // 2}") if lanes % 2 else None
        if shape is None:  # an even lane count: between the two middle lanes
            a = sim.lane.getShape(f"road_{lanes // 2 - 1}")[0][1]
            b = sim.lane.getShape(f"road_{lanes // 2}")[0][1]
            self.y0 = 0.5 * (a + b)
        else:
            self.y0 = shape[0][1]

    def of(self, x_front: float, y: float, length: float = LENGTH) -> tuple:
        return x_front - length / 2, y - self.y0

    def to_xy(self, s: float, d: float, length: float = LENGTH) -> tuple:
        return s + length / 2, d + self.y0


def run_episode(ep: Episode, planner=None, log=print) -> dict:
    """Runs one episode and writes its recording into ``ep.out``; returns the run's
    counts. ``planner``: a connected :class:`iupf_client.PlannerClient` (not needed for a
    baseline)."""
    import libsumo as sim

    os.makedirs(ep.out, exist_ok=True)
    work = tempfile.mkdtemp(prefix="iupf-sumo-")
    net = write_network(ep, work)
    sim.start([sumo_binary("sumo"), "-n", net, "--step-length", str(ep.dt), "--seed", str(ep.seed),
               "--lanechange.duration", "3", "--eager-insert", "true", "--no-step-log", "true", "--no-warnings", "true",
               "--collision.action", "warn", "--collision.check-junctions", "false"])
    try:
        place_traffic(ep, sim)
        frenet = Frenet(sim, ep.lanes)
        return _loop(ep, sim, frenet, planner, log)
    finally:
        sim.close()


def _body(sim, vid: str) -> tuple:
    """The vehicle's ``(length, width)`` from its SUMO type, m."""
    return sim.vehicle.getLength(vid), sim.vehicle.getWidth(vid)


def _present(sim, vid: str) -> bool:
    """Whether SUMO still has vehicle ``vid``."""
    try:
        sim.vehicle.getLaneIndex(vid)
        return True
    except sim.TraCIException:
        return False


def _vehicle_state(sim, vid: str, frenet: Frenet, prev: dict, dt: float, seen=None, length=None) -> list:
    """``[s, d, s', d', s'', d'']`` of ``vid``; ``seen``: its ``(position, speed,
    acceleration)`` already read (a context subscription), ``length`` its body's."""
    if seen is None:
        seen = (sim.vehicle.getPosition(vid), sim.vehicle.getSpeed(vid), sim.vehicle.getAcceleration(vid))
    (x, y), vs, a = seen
    s, d = frenet.of(x, y, sim.vehicle.getLength(vid) if length is None else length)
    p = prev.get(vid)
    vd = (d - p[1]) / dt if p is not None else 0.0
    ad = (vd - p[3]) / dt if p is not None else 0.0
    return [s, d, vs, vd, a, max(-5.0, min(5.0, ad))]


def _loop(ep: Episode, sim, frenet: Frenet, planner, log) -> dict:
    # The cyclic collector's pauses grow with the recorded rows (tens of ms late in an
    # episode): off while the episode runs, the rows hold no cycles.
    gc_was = gc.isenabled()
    gc.disable()
    try:
        return _loop_steps(ep, sim, frenet, planner, log)
    finally:
        if gc_was:
            gc.enable()


def _loop_steps(ep: Episode, sim, frenet: Frenet, planner, log) -> dict:
    steps = int(round(ep.duration_s / ep.dt))
    warm = int(round(ep.warmup_s / ep.dt))
    ids = {EGO: 0}
    prev: dict = {}
    rows = []
    plans = []
    counts = {"plans": 0, "fallbacks": 0, "no_answer": 0, "dropped_over_capacity": 0, "max_seen": 0}
    bodies: dict = {}
    # Per step, ms: the bridge's own work (everything but waiting for the answer and
    # SUMO's simulation step), and SUMO's step.
    bridge_ms: list = []
    sumo_ms: list = []
    # The bridge's time by part, ms per step (`counts.bridge_parts_ms`): where it goes.
    parts: dict = {p: [] for p in PARTS}
    ego: Optional[list] = None
    plan = None
    for _ in range(warm):
        sim.simulationStep()
    for vid in sim.vehicle.getIDList():
        prev[vid] = _vehicle_state(sim, vid, frenet, {}, ep.dt)
    # Every vehicle near the ego in one call per step: a context subscription of their
    # position, speed and acceleration within the window's reach and 50 m beyond (so that
    # a vehicle entering the window has a previous state for its lateral speed).
    c = sim.constants
    reach = max(ep.window_behind_m, ep.window_ahead_m) + NEAR_MARGIN_M
    subscribed = EGO in prev
    if subscribed:
        sim.vehicle.subscribeContext(
            EGO, c.CMD_GET_VEHICLE_VARIABLE, reach, [c.VAR_POSITION, c.VAR_SPEED, c.VAR_ACCELERATION]
        )
    pos_key, speed_key, acc_key = c.VAR_POSITION, c.VAR_SPEED, c.VAR_ACCELERATION
    desired: dict = {}

    def desired_of(v: str) -> float:
        # The lane's limit times the driver's speed factor: constant on this road.
        if v not in desired:
            desired[v] = min(40.0, sim.vehicle.getAllowedSpeed(v) * sim.vehicle.getSpeedFactor(v))
        return desired[v]

    ego_desired = 0.0
    if EGO in prev:
        ego_desired = min(40.0, sim.vehicle.getAllowedSpeed(EGO) * sim.vehicle.getSpeedFactor(EGO))
    t0_ns = 0
    for k in range(steps + 1):
        t_step = time.perf_counter()
        waited = 0.0
        spent = dict.fromkeys(PARTS, 0.0)
        t_ns = t0_ns + k * int(round(ep.dt * 1e9))
        states = {}
        # Only the vehicles near the ego: SUMO holds hundreds on the 8 km road. The
        # subscription's results (after the first step; a full scan before).
        around = sim.vehicle.getContextSubscriptionResults(EGO) if subscribed else None
        if around:
            # _vehicle_state written out (the same arithmetic): a call per vehicle is a
            # good part of this loop's cost at 60-90 vehicles.
            y0, dt = frenet.y0, ep.dt
            for vid, r in around.items():
                body = bodies.get(vid)
                if body is None:
                    body = bodies[vid] = _body(sim, vid)
                (x, y), vs, a = r[pos_key], r[speed_key], r[acc_key]
                s, d = x - body[0] / 2, y - y0
                p = prev.get(vid)
                if p is None:
                    states[vid] = [s, d, vs, 0.0, a, 0.0]
                else:
                    vd = (d - p[1]) / dt
                    ad = (vd - p[3]) / dt
                    states[vid] = [s, d, vs, vd, a, max(-5.0, min(5.0, ad))]
        else:
            for vid in sim.vehicle.getIDList():
                if vid not in bodies:
                    bodies[vid] = _body(sim, vid)
                states[vid] = _vehicle_state(sim, vid, frenet, prev, ep.dt, None, bodies[vid][0])
        t_mark = time.perf_counter()
        spent["read"] = t_mark - t_step
        if ego is None or ep.baseline:
            if EGO not in states:
                raise RuntimeError(
                    f"SUMO has not inserted the ego by step {k} after the warm-up "
                    f"({ep.warmup_s} s, {ep.density:g} vehicles/km/lane): no gap at {ep.ego_start_m} m"
                )
            ego = states[EGO]
        states[EGO] = ego
        seen = [(v, states[v]) for v in states if v != EGO
                and -ep.window_behind_m <= states[v][0] - ego[0] <= ep.window_ahead_m]
        chosen = select_within_capacity(ego, seen, ep.lane_width, ep.lanes, CAPACITY)
        counts["dropped_over_capacity"] += chosen.dropped
        counts["max_seen"] = max(counts["max_seen"], len(seen))
        near = chosen.kept
        for v in near:
            ids.setdefault(v, len(ids))
        t_now = time.perf_counter()
        spent["select"], t_mark = t_now - t_mark, t_now
        control = "sumo" if ep.baseline else "planner"
        jerk = ("", "")
        if not ep.baseline and k < steps:
            # The ego wants what SUMO's driver of it wants (its lane's limit times its
            # speed factor), so that the two drivers of the comparison share a goal.
            vehicles = [{"id": 0, "state": ego, "desired_speed": ego_desired,
                         "length": bodies[EGO][0], "width": bodies[EGO][1]}] + [
                {"id": ids[v], "state": states[v],
                 "desired_speed": 0.0 if ep.hide_desired_speeds else desired_of(v),
                 "length": bodies[v][0], "width": bodies[v][1]}
                for v in near]
            t_now = time.perf_counter()
            spent["samples"], t_mark = t_now - t_mark, t_now
            seq = planner.publish_states(vehicles, host_id=0, sim_time_ns=t_ns, lockstep=True)
            t_wait = time.perf_counter()
            spent["publish"] = t_wait - t_mark
            raw = None
            deadline = time.monotonic() + ep.answer_timeout_s
            while raw is None and time.monotonic() < deadline:
                t = planner.receive_trajectory_raw()
                if t is not None and t.answers_epoch == planner.epoch and t.answers_sequence == seq:
                    raw = t
                else:
                    time.sleep(0.0005)
            waited = time.perf_counter() - t_wait
            # Decoded outside the wait: the bridge's own work (it follows the plan and
            # needs no predictions).
            t_mark = time.perf_counter()
            answer = None if raw is None else ReceivedTrajectory.of(raw, predictions=False)
            if answer is None:
                counts["no_answer"] += 1
            else:
                plans.append({"step": k, "t_s": round(k * ep.dt, 6), "status": answer.status,
                              "fallback_reason": answer.fallback_reason})
                if answer.is_plan:
                    counts["plans"] += 1
                    plan = answer
                else:
                    counts["fallbacks"] += 1
            t_now = time.perf_counter()
            spent["decode"], t_mark = t_now - t_mark, t_now
        lane = lane_of(ego[1], ep.lane_width, ep.lanes)
        next_ns = t_ns + int(round(ep.dt * 1e9))
        if not ep.baseline and k < steps:
            if plan is not None and plan.covers(next_ns):
                j = plan.control_at(t_ns) or (0.0, 0.0)
                jerk = (f"{j[0]:.6g}", f"{j[1]:.6g}")
                new = list(plan.state_at(next_ns))
            else:  # no plan to follow: brake in lane at 3 m/s^2
                control = "stop_in_lane"
                v = max(0.0, ego[2] - 3.0 * ep.dt)
                new = [ego[0] + 0.5 * (ego[2] + v) * ep.dt, ego[1], v, 0.0, -3.0 if v > 0 else 0.0, 0.0]
        t_now = time.perf_counter()
        spent["follow"], t_mark = t_now - t_mark, t_now
        rows.append((k, ego, 0, "host", control, jerk, lane, bodies[EGO]))
        for v in near:
            st = states[v]
            vl = lane_of(st[1], ep.lane_width, ep.lanes)
            rows.append((k, st, ids[v], "traffic", "sumo", ("", ""), vl, bodies[v]))
        if k == steps:
            break
        t_now = time.perf_counter()
        spent["record"], t_mark = t_now - t_mark, t_now
        if not ep.baseline:
            x, y = frenet.to_xy(new[0], new[1], bodies[EGO][0])
            angle = 90.0 - math.degrees(math.atan2(new[3], max(new[2], 0.1)))
            sim.vehicle.moveToXY(EGO, "road", -1, x, y, angle=angle, keepRoute=2)
            sim.vehicle.setSpeed(EGO, max(0.0, new[2]))
            ego = new
        prev = states
        t_sim = time.perf_counter()
        spent["move"] = t_sim - t_mark
        sim.simulationStep()
        stepped = time.perf_counter() - t_sim
        bridge_ms.append(1e3 * (time.perf_counter() - t_step - waited - stepped))
        sumo_ms.append(1e3 * stepped)
        for p in PARTS:
            parts[p].append(1e3 * spent[p])
        # One query for the ego, not the list of every vehicle (SUMO's ids of a vehicle
        # that has left are gone).
        if not _present(sim, EGO):
            log(f"the ego left the simulation at step {k}")
            break
    counts["bridge_ms"] = _stats(bridge_ms)
    counts["sumo_step_ms"] = _stats(sumo_ms)
    counts["bridge_parts_ms"] = {p: _stats(xs) for p, xs in parts.items()}
    _write(ep, rows, plans, counts)
    return counts


def _stats(xs: list) -> dict:
    """p50, p99 and max of ``xs`` (closest rank), rounded to microseconds."""
    if not xs:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    ys = sorted(xs)
    at = lambda q: ys[min(len(ys) - 1, int(round(q * (len(ys) - 1))))]  # noqa: E731
    return {"p50": round(at(0.5), 3), "p99": round(at(0.99), 3), "max": round(ys[-1], 3), "n": len(ys)}


def _write(ep: Episode, rows, plans, counts) -> None:
    import json

    with open(os.path.join(ep.out, "states.csv"), "w") as f:
        f.write("step,t_s,id,role,style,s,d,vs,vd,as,ad,jerk_s,jerk_d,lane,control,length,width\n")
        for k, st, vid, role, control, jerk, lane, (length, width) in rows:
            x = ",".join(f"{v:.6g}" for v in st)
            f.write(
                f"{k},{k * ep.dt:.6g},{vid},{role},cooperative,{x},{jerk[0]},{jerk[1]},{lane},{control},"
                f"{length:.6g},{width:.6g}\n"
            )
    with open(os.path.join(ep.out, "plans.jsonl"), "w") as f:
        for p in plans:
            f.write(json.dumps(p) + "\n")
    name = f"sumo_{ep.density:g}"
    run = {
        "scenario": name, "seed": ep.seed, "planner": "sumo" if ep.baseline else "iupf",
        "traffic": "sumo", "link": "sumo-baseline" if ep.baseline else "ipc-lockstep",
        "dt": ep.dt, "steps": int(round(ep.duration_s / ep.dt)),
        "sumo": {"density_veh_per_km_lane": ep.density, "lanes": ep.lanes,
                 "lane_width": ep.lane_width, "length_m": ep.length_m, "warmup_s": ep.warmup_s,
                 "trucks": ep.trucks},
        "counts": counts,
    }
    with open(os.path.join(ep.out, "run.json"), "w") as f:
        json.dump(run, f, indent=2)
    with open(os.path.join(ep.out, "scenario.toml"), "w") as f:
        f.write(
            f'# SUMO co-simulation: SUMO traffic at {ep.density:g} vehicles/km/lane; only the road and\n'
            f'# the host are described here (for sim-feeder metrics and plot).\n'
            f'name = "{name}"\nduration_s = {ep.duration_s}\ndt = {ep.dt}\nseed = {ep.seed}\n\n'
            f'[road]\nlanes = {ep.lanes}\nlane_width = {ep.lane_width}\nlength_m = {ep.length_m}\n\n'
            f'[termination]\nend_of_road = false\n\n'
            f'[[vehicles]]\nid = 0\nhost = true\nstyle = "cooperative"\ns = {ep.ego_start_m}\n'
            f'lane = "center"\nspeed = 22.0\n'
        )
