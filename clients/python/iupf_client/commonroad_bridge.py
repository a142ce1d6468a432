"""CommonRoad round trip: a recording as a CommonRoad scenario, checked by CommonRoad.

:func:`export` writes any full recording of ``sim-feeder run`` or of the SUMO bridge
(``run.json``, ``scenario.toml``, ``states.csv`` with each vehicle's body; a recording
without the ``length`` and ``width`` columns takes the car of ``planner_resolved.toml``,
else 4.8 m x 1.8 m) as two CommonRoad files:

* ``<id>.xml``: the scenario and its planning problem. The road is straight along +x, so
  Frenet coordinates are Cartesian (``x = s``, ``y = d``, the body centre, ``d`` positive
  to the left, 0 on the road's centre line): one lanelet per lane, numbered from the
  right as in ``sim-feeder`` (lanelet ``i + 1`` is lane ``i``), each adjacent to its
  neighbours in the same direction, from 100 m behind the rearmost recorded position to
  100 m beyond the foremost one (the ends of the road are not the planner's boundary).
  Every vehicle but the host is a dynamic obstacle (a car; a truck from
  ``TRUCK_MIN_LENGTH_M`` long) with its own body, whose trajectory prediction is its
  recorded one. The host is the planning problem (its initial state; the goal is the
  recording's last time step).
* ``<id>_solution.xml``: the host's recorded trajectory as the problem's solution, point
  mass model (``PM``: position, ``velocity`` along x, ``velocity_y``).

Orientation is that of the metrics (``sim-feeder``'s ``metrics.rs``): ``atan2(d', s')``,
0 below 0.5 m/s, where the heading of a noisy standstill means nothing; every body is the
vehicle's recorded box (length and width along and across that heading).

:func:`check` runs CommonRoad's own checkers (``commonroad-drivability-checker``) on what
:func:`export` wrote: at every time step the host's oriented box against each obstacle's
occupancy (the time-variant collision objects of ``create_collision_object``) and against
the road boundary (``create_road_boundary_obstacle``, oriented rectangles along the
outer edges of the union of the lanelets), and returns the contact episodes (per
obstacle, maximal runs of steps in contact) and the steps off the road, in the units of
``summary.json`` (``collisions``, ``time_off_road_s``) so that the two can be compared.

:func:`import_scenario` goes the other way: a CommonRoad scenario on a straight
multi-lane road (every lanelet straight and parallel to the x axis, all in the +x
direction, 1 to 3 lanes of one width side by side; no intersection) becomes a
``sim-feeder`` scenario whose host starts at the planning problem's initial state and
whose other vehicles replay their recorded trajectories (non-reactive traffic, the
CommonRoad benchmark convention; ``trajectory`` rows of ``configs/scenarios``). What it
cannot represent is an error naming the lanelet, obstacle or problem: curved or
slanted lanelets, intersections, lanes of different widths, more than 3 lanes or 63
other vehicles, obstacles that appear after the first time step or drive toward -x,
non-vehicle obstacles, obstacles whose shape is not a rectangle of a body the planner takes
(``BODY_LENGTH_M`` x ``BODY_WIDTH_M``). Each obstacle keeps its rectangle's length and
width (``length``, ``width`` of its vehicle); the host is the planner's car. The mapping: ``s = x - x0`` (x0 the road's start), ``d = y -
y_mid`` (the middle of the outer edges), velocity ``(v cos(theta), v sin(theta))`` (or
a point mass's ``velocity``, ``velocity_y``). A vehicle's rows end before it leaves the
road (after its last row a replay goes on at that row's velocity); static obstacles of a
vehicle type stand. Every vehicle is told to the planner as a cooperative driver whose
desired speed is its mean recorded speed (the host: the goal's speed interval's middle,
else its style's default); the process noise is 0; the host starts with no lateral
speed or acceleration (the scenario format has none; the output says when that drops
something).

Needs ``pip install commonroad-io==2024.3 commonroad-drivability-checker==2025.4.0``
(the checker does not import with commonroad-io 2026.1). From the command line::

    python -m iupf_client.commonroad_bridge export REC OUT
    python -m iupf_client.commonroad_bridge check OUT/<id>.xml OUT/<id>_solution.xml \\
        [--summary REC/summary.json]
    python -m iupf_client.commonroad_bridge import SCENARIO.xml OUT.toml [--duration-s T]

``check --summary`` exits 1 when CommonRoad disagrees with ``summary.json``; every
command exits 2 on input it cannot use, with the file and what is wrong.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from . import wire
from .errors import RecordingError
from .selection import lane_of

#: Below this forward speed the heading is 0 (as in the metrics), m/s.
STANDSTILL_MPS = 0.5
#: Road kept before and after the recorded positions, m.
ROAD_MARGIN_M = 100.0
#: Decimals written (the file writer's default, 4, rounds a 0.05 mm overlap away).
DECIMALS = 6
#: An exported obstacle this long or longer is a CommonRoad ``TRUCK``, m.
TRUCK_MIN_LENGTH_M = 7.0


def _toml(path: str) -> dict:
    try:
        import tomllib as toml  # Python 3.11+
    except ImportError:  # pragma: no cover - older Pythons
        try:
            import tomli as toml  # type: ignore[no-redef]
        except ImportError as e:
            raise RecordingError(f"{path}: reading TOML needs Python 3.11 or `pip install tomli`") from e
    try:
        with open(path, "rb") as f:
            return toml.load(f)
    except OSError as e:
        raise RecordingError(f"{path}: cannot read: {e}") from e
    except Exception as e:  # the parser's own error type differs between tomllib and tomli
        raise RecordingError(f"{path}: not valid TOML: {e}") from e


@dataclass
class Row:
    """One vehicle at one step of ``states.csv``."""

    step: int
    s: float
    d: float
    vs: float
    vd: float
    acc: float


@dataclass
class Recording:
    """What :func:`export` needs of a recording directory."""

    name: str
    seed: int
    dt: float
    lanes: int
    lane_width: float
    #: The host's body, m.
    length: float
    width: float
    host_id: int
    #: Per vehicle id, its rows in step order.
    tracks: Dict[int, List[Row]] = field(default_factory=dict)
    #: Per vehicle id, its body ``(length, width)`` (``states.csv``'s columns; the
    #: recording's car where it has none).
    bodies: Dict[int, Tuple[float, float]] = field(default_factory=dict)

    @property
    def half_width(self) -> float:
        return 0.5 * self.lanes * self.lane_width


def read_recording(rec: str) -> Recording:
    """Reads ``run.json``, ``scenario.toml``, ``states.csv`` (and ``planner_resolved.toml``
    if present) of the recording directory ``rec``; :class:`RecordingError` says what is
    missing or malformed, and where."""
    if not os.path.isdir(rec):
        raise RecordingError(f"{rec}: not a directory")
    run_path = os.path.join(rec, "run.json")
    try:
        with open(run_path) as f:
            run = json.load(f)
    except OSError as e:
        raise RecordingError(f"{run_path}: cannot read: {e}") from e
    except json.JSONDecodeError as e:
        raise RecordingError(f"{run_path}: not JSON: {e}") from e
    try:
        # run.json carries the f32 step (0.10000000149011612): CommonRoad's is the intended one.
        dt = round(float(run["dt"]), 9)
        name = str(run["scenario"])
    except (KeyError, TypeError, ValueError) as e:
        raise RecordingError(f"{run_path}: needs `dt` and `scenario`: {e}") from e
    if not (math.isfinite(dt) and dt > 0.0):
        raise RecordingError(f"{run_path}: dt {dt} is not a positive number")
    seed = int(run.get("seed") or 0)
    scenario = _toml(os.path.join(rec, "scenario.toml"))
    road = scenario.get("road", {})
    lanes = int(road.get("lanes", 3))
    lane_width = float(road.get("lane_width", 3.75))
    if not (1 <= lanes <= 8 and 0.5 < lane_width < 10.0):
        raise RecordingError(f"{rec}/scenario.toml: [road] lanes = {lanes}, lane_width = {lane_width}: out of range")
    length, width = 4.8, 1.8
    resolved = os.path.join(rec, "planner_resolved.toml")
    if os.path.exists(resolved):
        dyn = _toml(resolved).get("dynamics", {})
        length = round(float(dyn.get("car_length", length)), 6)
        width = round(float(dyn.get("car_width", width)), 6)
    states = os.path.join(rec, "states.csv")
    if not os.path.exists(states):
        raise RecordingError(
            f"{states}: missing: a full recording is needed (`sim-feeder run`, `hil` or the "
            "SUMO bridge; `compare` and `batch` keep only summaries)"
        )
    tracks: Dict[int, List[Row]] = {}
    bodies: Dict[int, Tuple[float, float]] = {}
    host: Optional[int] = None
    need = ("step", "id", "role", "s", "d", "vs", "vd", "as")
    with open(states, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in need if c not in (reader.fieldnames or [])]
        if missing:
            raise RecordingError(f"{states}: no column {', '.join(missing)}")
        for line, r in enumerate(reader, start=2):
            try:
                row = Row(
                    step=int(r["step"]),
                    s=float(r["s"]),
                    d=float(r["d"]),
                    vs=float(r["vs"]),
                    vd=float(r["vd"]),
                    acc=float(r["as"]),
                )
                vid = int(r["id"])
            except (TypeError, ValueError) as e:
                raise RecordingError(f"{states}:{line}: {e}") from e
            if not all(math.isfinite(v) for v in (row.s, row.d, row.vs, row.vd, row.acc)):
                raise RecordingError(f"{states}:{line}: a state is not finite")
            if vid not in bodies:
                if r.get("length") and r.get("width"):
                    try:
                        body = (float(r["length"]), float(r["width"]))
                    except ValueError as e:
                        raise RecordingError(f"{states}:{line}: length/width: {e}") from e
                    if not all(math.isfinite(v) and v > 0.0 for v in body):
                        raise RecordingError(f"{states}:{line}: a body's length and width must be > 0 m, got {body}")
                else:
                    body = (length, width)
                bodies[vid] = body
            if r["role"] == "host":
                if host is not None and host != vid:
                    raise RecordingError(f"{states}:{line}: a second host (ids {host} and {vid})")
                host = vid
            track = tracks.setdefault(vid, [])
            if track and row.step <= track[-1].step:
                raise RecordingError(f"{states}:{line}: vehicle {vid}: step {row.step} after {track[-1].step}")
            track.append(row)
    if host is None:
        raise RecordingError(f"{states}: no row with role `host`")
    return Recording(
        name=name,
        seed=seed,
        dt=dt,
        lanes=lanes,
        lane_width=lane_width,
        length=bodies[host][0],
        width=bodies[host][1],
        host_id=host,
        tracks=tracks,
        bodies=bodies,
    )


def heading(vs: float, vd: float) -> float:
    """The metrics' heading: that of the velocity, 0 below :data:`STANDSTILL_MPS`."""
    return math.atan2(vd, vs) if vs > STANDSTILL_MPS else 0.0


def scenario_id(rec: Recording):
    """``ZAM_<Name>-1_<seed + 1>_T-1``: CommonRoad's id of a made-up map, the scenario's
    name in camel case as the map's, the seed in the configuration id."""
    from commonroad.scenario.scenario import ScenarioID

    camel = "".join(p[:1].upper() + p[1:] for p in rec.name.replace("-", "_").split("_") if p)
    camel = "".join(ch for ch in camel if ch.isalnum()) or "Iupf"
    return ScenarioID(country_id="ZAM", map_name=camel, map_id=1, configuration_id=rec.seed + 1, obstacle_behavior="T", prediction_id=1)


def _lanelets(rec: Recording):
    import numpy as np
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType

    xs = [r.s for t in rec.tracks.values() for r in t]
    x0 = math.floor(min(xs) - ROAD_MARGIN_M)
    x1 = math.ceil(max(xs) + ROAD_MARGIN_M)
    n = max(2, int(math.ceil((x1 - x0) / 50.0)) + 1)
    x = np.linspace(x0, x1, n)
    net = LaneletNetwork()
    for i in range(rec.lanes):
        right = -rec.half_width + i * rec.lane_width
        left = right + rec.lane_width
        centre = 0.5 * (left + right)
        lid = i + 1
        net.add_lanelet(
            Lanelet(
                left_vertices=np.column_stack([x, np.full(n, left)]),
                center_vertices=np.column_stack([x, np.full(n, centre)]),
                right_vertices=np.column_stack([x, np.full(n, right)]),
                lanelet_id=lid,
                adjacent_left=lid + 1 if i + 1 < rec.lanes else None,
                adjacent_left_same_direction=True if i + 1 < rec.lanes else None,
                adjacent_right=lid - 1 if i > 0 else None,
                adjacent_right_same_direction=True if i > 0 else None,
                lanelet_type={LaneletType.HIGHWAY},
            )
        )
    return net


def export(rec_dir: str, out_dir: str) -> Tuple[str, str]:
    """Writes the recording ``rec_dir`` as ``out_dir/<id>.xml`` (scenario and planning
    problem) and ``out_dir/<id>_solution.xml`` (the host's trajectory); returns both
    paths."""
    import numpy as np
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Rectangle
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Location, Scenario
    from commonroad.scenario.state import CustomState, InitialState, PMState
    from commonroad.scenario.trajectory import Trajectory

    rec = read_recording(rec_dir)
    sid = scenario_id(rec)
    scenario = Scenario(dt=rec.dt, scenario_id=sid, author="iupf sim-feeder", source="iupf recording")
    scenario.add_objects(_lanelets(rec))
    def initial(r: Row) -> InitialState:
        return InitialState(
            time_step=r.step,
            position=np.array([r.s, r.d]),
            orientation=heading(r.vs, r.vd),
            velocity=math.hypot(r.vs, r.vd),
            acceleration=r.acc,
            yaw_rate=0.0,
            slip_angle=0.0,
        )


    for vid, track in sorted(rec.tracks.items()):
        if vid == rec.host_id:
            continue
        states = [
            CustomState(
                time_step=r.step,
                position=np.array([r.s, r.d]),
                orientation=heading(r.vs, r.vd),
                velocity=math.hypot(r.vs, r.vd),
                acceleration=r.acc,
            )
            for r in track[1:]
        ]
        length, width = rec.bodies[vid]
        shape = Rectangle(length=length, width=width)
        prediction = TrajectoryPrediction(Trajectory(track[1].step, states), shape) if states else None
        # CommonRoad's ids are unique over the whole scenario: lanelets take 1..=lanes.
        scenario.add_objects(
            DynamicObstacle(
                obstacle_id=1000 + vid,
                obstacle_type=ObstacleType.TRUCK if length >= TRUCK_MIN_LENGTH_M else ObstacleType.CAR,
                obstacle_shape=shape,
                initial_state=initial(track[0]),
                prediction=prediction,
                initial_center_lanelet_ids={lane_of(track[0].d, rec.lane_width, rec.lanes) + 1},
            )
        )
    host = rec.tracks[rec.host_id]
    last = host[-1].step
    goal = GoalRegion([CustomState(time_step=Interval(last, last))])
    problem = PlanningProblem(planning_problem_id=1000 + rec.host_id, initial_state=initial(host[0]), goal_region=goal)
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"{sid}.xml")
    CommonRoadFileWriter(
        scenario,
        PlanningProblemSet([problem]),
        author="iupf sim-feeder",
        affiliation="iupf",
        source="iupf recording",
        tags=set(),
        location=Location(),
        decimal_precision=DECIMALS,
    ).write_to_file(path, OverwriteExistingFile.ALWAYS)
    trajectory = Trajectory(
        host[0].step,
        [PMState(time_step=r.step, position=np.array([r.s, r.d]), velocity=r.vs, velocity_y=r.vd) for r in host],
    )
    solution = Solution(
        sid,
        [
            PlanningProblemSolution(
                planning_problem_id=problem.planning_problem_id,
                vehicle_model=VehicleModel.PM,
                vehicle_type=VehicleType.BMW_320i,
                cost_function=CostFunction.WX1,
                trajectory=trajectory,
            )
        ],
    )
    name = f"{sid}_solution.xml"
    CommonRoadSolutionWriter(solution).write_to_file(output_path=out_dir, filename=name, overwrite=True)
    with open(os.path.join(out_dir, "export.json"), "w") as f:
        json.dump(
            {
                "recording": os.path.abspath(rec_dir),
                "scenario": f"{sid}.xml",
                "solution": name,
                "host_obstacle_id": problem.planning_problem_id,
                "length_m": rec.length,
                "width_m": rec.width,
                "dt": rec.dt,
            },
            f,
            indent=2,
        )
    return path, os.path.join(out_dir, name)


@dataclass
class CheckResult:
    """What CommonRoad's checkers found for the host's trajectory."""

    #: Per obstacle id, the steps in which the host's box overlaps its occupancy.
    contact_steps: Dict[int, List[int]]
    #: Steps in which the host's box overlaps the road boundary or its centre is off the
    #: lanelets.
    off_road_steps: List[int]
    dt: float

    @property
    def collisions(self) -> int:
        """Contact episodes: per obstacle, maximal runs of consecutive steps in contact
        (``summary.json`` ``collisions``)."""
        n = 0
        for steps in self.contact_steps.values():
            n += sum(1 for i, k in enumerate(steps) if i == 0 or steps[i - 1] != k - 1)
        return n

    @property
    def time_off_road_s(self) -> float:
        """``summary.json`` ``time_off_road_s``: dt per step off the road."""
        return len(self.off_road_steps) * self.dt

    def as_json(self) -> dict:
        return {
            "collided": self.collisions > 0,
            "collisions": self.collisions,
            "contact_steps": {str(k): v for k, v in sorted(self.contact_steps.items())},
            "time_off_road_s": self.time_off_road_s,
            "off_road_steps": self.off_road_steps,
        }


def check(scenario_path: str, solution_path: str, length: float = 4.8, width: float = 1.8) -> CheckResult:
    """CommonRoad's collision checker and road boundary on the files of :func:`export`:
    the host's box of ``length`` x ``width`` (those of ``export.json`` when it is beside
    the files) at every step of the solution's trajectory."""
    import commonroad_dc.pycrcc as pycrcc
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.solution import CommonRoadSolutionReader
    from commonroad_dc.boundary.boundary import create_road_boundary_obstacle
    from commonroad_dc.collision.collision_detection.pycrcc_collision_dispatch import create_collision_object

    meta = os.path.join(os.path.dirname(os.path.abspath(scenario_path)), "export.json")
    if os.path.exists(meta):
        with open(meta) as f:
            m = json.load(f)
        length, width = float(m.get("length_m", length)), float(m.get("width_m", width))
    try:
        scenario, problems = CommonRoadFileReader(scenario_path).open()
    except Exception as e:
        raise RecordingError(f"{scenario_path}: not a CommonRoad scenario: {e}") from e
    try:
        solution = CommonRoadSolutionReader.open(solution_path)
    except Exception as e:
        raise RecordingError(f"{solution_path}: not a CommonRoad solution: {e}") from e
    if len(solution.planning_problem_solutions) != 1:
        raise RecordingError(f"{solution_path}: {len(solution.planning_problem_solutions)} solutions, expected 1")
    states = solution.planning_problem_solutions[0].trajectory.state_list
    _, boundary = create_road_boundary_obstacle(scenario, method="obb_rectangles")
    road = pycrcc.ShapeGroup()
    for lanelet in scenario.lanelet_network.lanelets:
        poly = lanelet.polygon.vertices
        xs, ys = poly[:, 0], poly[:, 1]
        road.add_shape(
            pycrcc.RectAABB(
                0.5 * (xs.max() - xs.min()),
                0.5 * (ys.max() - ys.min()),
                0.5 * (xs.max() + xs.min()),
                0.5 * (ys.max() + ys.min()),
            )
        )
    obstacles = [(o.obstacle_id, create_collision_object(o)) for o in scenario.dynamic_obstacles]
    contact: Dict[int, List[int]] = {}
    off: List[int] = []
    for st in states:
        k = int(st.time_step)
        x, y = float(st.position[0]), float(st.position[1])
        vx = float(st.velocity)
        vy = float(getattr(st, "velocity_y", 0.0))
        body = pycrcc.RectOBB(0.5 * length, 0.5 * width, heading(vx, vy), x, y)
        if boundary.collide(body) or not road.collide(pycrcc.Point(x, y)):
            off.append(k)
        for oid, co in obstacles:
            at = co.obstacle_at_time(k) if isinstance(co, pycrcc.TimeVariantCollisionObject) else co
            if at is not None and body.collide(at):
                contact.setdefault(oid, []).append(k)
    return CheckResult(contact_steps=contact, off_road_steps=off, dt=float(scenario.dt))


def agrees(result: CheckResult, summary: dict) -> List[str]:
    """What CommonRoad's verdict and ``summary.json`` disagree on (empty: they agree):
    whether the host collided, the number of contact episodes, and the time off the road
    (to half a step)."""
    out = []
    for key, cr in (("collided", result.collisions > 0), ("collisions", result.collisions)):
        if summary.get(key) != cr:
            out.append(f"{key}: CommonRoad {cr}, summary.json {summary.get(key)}")
    ours = float(summary.get("time_off_road_s", 0.0))
    if abs(ours - result.time_off_road_s) > 0.5 * result.dt:
        out.append(f"time_off_road_s: CommonRoad {result.time_off_road_s:.3f}, summary.json {ours:.3f}")
    return out


#: Lateral tolerance of "straight and parallel to x", m.
STRAIGHT_TOL_M = 0.01
#: Obstacle types imported as vehicles.
VEHICLE_TYPES = ("car", "truck", "bus", "motorcycle", "taxi", "priorityVehicle", "unknown")
#: The planner's capacity, the host included (``planner_core::MAX_VEHICLES``).
CAPACITY = 64
#: The planner's step: the scenario's ``dt`` (replayed rows may be at any times).
PLANNER_DT = 0.1


@dataclass
class Imported:
    """What :func:`import_scenario` wrote and what it had to change."""

    path: str
    vehicles: int
    duration_s: float
    notes: List[str]


def _road(scenario, where: str):
    """``(x0, x1, y_right, lane_width, lanes)`` of a straight multi-lane road, or
    :class:`RecordingError`."""
    net = scenario.lanelet_network
    if net.intersections:
        raise RecordingError(f"{where}: {len(net.intersections)} intersection(s): only straight multi-lane roads are supported")
    if not net.lanelets:
        raise RecordingError(f"{where}: no lanelet")
    bands: Dict[Tuple[float, float], List[Tuple[float, float]]] = {}
    for lt in net.lanelets:
        lid = lt.lanelet_id
        for side, v in (("left", lt.left_vertices), ("right", lt.right_vertices), ("center", lt.center_vertices)):
            if len(v) < 2:
                raise RecordingError(f"{where}: lanelet {lid}: fewer than 2 {side} vertices")
            if float(v[:, 1].max() - v[:, 1].min()) > STRAIGHT_TOL_M:
                raise RecordingError(
                    f"{where}: lanelet {lid} is not straight and parallel to the x axis (its {side} bound spans "
                    f"{float(v[:, 1].max() - v[:, 1].min()):.3f} m in y): only straight roads along x are supported"
                )
            if not all(float(b - a) > 0.0 for a, b in zip(v[:-1, 0], v[1:, 0])):
                raise RecordingError(f"{where}: lanelet {lid} does not run toward +x: only one direction of travel along +x is supported")
        yl, yr = float(lt.left_vertices[0, 1]), float(lt.right_vertices[0, 1])
        if yl <= yr:
            raise RecordingError(f"{where}: lanelet {lid}: its left bound is not left of its right bound")
        key = (round(yr, 2), round(yl, 2))
        bands.setdefault(key, []).append((float(lt.center_vertices[0, 0]), float(lt.center_vertices[-1, 0]), yr, yl))
    order = sorted(bands)
    # The bounds of each lane: the mean over its lanelets (the keys are rounded to 1 cm).
    bounds = [
        (sum(b[2] for b in bands[k]) / len(bands[k]), sum(b[3] for b in bands[k]) / len(bands[k])) for k in order
    ]
    widths = [b[1] - b[0] for b in bounds]
    if len(order) > 3:
        raise RecordingError(f"{where}: {len(order)} lanes: the planner's grid has 1 to 3")
    if max(widths) - min(widths) > 2 * STRAIGHT_TOL_M:
        raise RecordingError(f"{where}: lanes of different widths {[round(w, 2) for w in widths]}: one width is supported")
    for a, b in zip(bounds, bounds[1:]):
        if abs(a[1] - b[0]) > 2 * STRAIGHT_TOL_M:
            raise RecordingError(f"{where}: the lanes at y {a} and {b} are not side by side")
    spans = []
    for key in order:
        segs = sorted(bands[key])
        x0, x1 = segs[0][:2]
        for a, b, _, _ in segs[1:]:
            if a > x1 + 0.5:
                raise RecordingError(f"{where}: the lane at y {key} has a gap from x = {x1:.1f} to {a:.1f} m")
            x1 = max(x1, b)
        spans.append((x0, x1))
    x0 = max(a for a, _ in spans)
    x1 = min(b for _, b in spans)
    if x1 - x0 < 10.0:
        raise RecordingError(f"{where}: the lanes overlap along x over {x1 - x0:.1f} m only")
    width = sum(widths) / len(widths)
    return x0, x1, bounds[0][0], width, len(order)


def _velocity(state) -> Tuple[float, float]:
    vx = getattr(state, "velocity", None)
    vy = getattr(state, "velocity_y", None)
    if vx is not None and vy is not None:
        return float(vx), float(vy)
    v = float(vx or 0.0)
    th = float(getattr(state, "orientation", 0.0) or 0.0)
    return v * math.cos(th), v * math.sin(th)


def import_scenario(xml: str, out_toml: str, duration_s: Optional[float] = None, name: Optional[str] = None) -> Imported:
    """Writes the CommonRoad scenario ``xml`` (one planning problem) as the ``sim-feeder``
    scenario ``out_toml``; :class:`RecordingError` for what it cannot represent."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.geometry.shape import Rectangle
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import StaticObstacle

    try:
        scenario, problems = CommonRoadFileReader(xml).open()
    except Exception as e:
        raise RecordingError(f"{xml}: not a CommonRoad scenario: {e}") from e
    x0, x1, y_right, lane_width, lanes = _road(scenario, xml)
    half = 0.5 * lanes * lane_width
    y_mid = y_right + half
    length = x1 - x0
    dt = float(scenario.dt)
    plist = list(problems.planning_problem_dict.values())
    if len(plist) != 1:
        raise RecordingError(f"{xml}: {len(plist)} planning problems: exactly one is supported (it becomes the host)")
    problem = plist[0]
    notes: List[str] = []
    t0 = int(problem.initial_state.time_step)

    def frenet(state, what: str) -> Tuple[float, float, float, float]:
        x, y = (float(c) for c in state.position[:2]) if hasattr(state.position, "__len__") else (None, None)
        if x is None:
            raise RecordingError(f"{xml}: {what}: the position is a shape, not a point")
        vs, vd = _velocity(state)
        return x - x0, y - y_mid, vs, vd

    hs, hd, hvs, hvd = frenet(problem.initial_state, f"planning problem {problem.planning_problem_id}")
    if not (0.0 <= hs <= length and abs(hd) <= half - 0.9):
        raise RecordingError(
            f"{xml}: planning problem {problem.planning_problem_id}: the initial position is not on the road "
            f"(s = {hs:.2f} of [0, {length:.1f}], d = {hd:.2f} of +-{half - 0.9:.2f} m)"
        )
    if hvs < 0.0 or hvs > 40.0:
        raise RecordingError(f"{xml}: planning problem {problem.planning_problem_id}: speed along x {hvs:.2f} m/s is not in [0, 40]")
    if abs(hvd) > 0.1:
        notes.append(f"the host's lateral speed {hvd:.2f} m/s is dropped (sim-feeder starts the host with none)")
    goal_end = None
    desired_host = None
    for gs in problem.goal.state_list:
        ts = getattr(gs, "time_step", None)
        if ts is not None:
            end = getattr(ts, "end", ts)
            goal_end = max(goal_end or 0, int(end))
        vel = getattr(gs, "velocity", None)
        if vel is not None and hasattr(vel, "start"):
            desired_host = 0.5 * (float(vel.start) + float(vel.end))
    vehicles = []
    last_t = 0.0
    for o in list(scenario.dynamic_obstacles) + list(scenario.static_obstacles):
        oid = int(o.obstacle_id)
        kind = o.obstacle_type.value
        if kind not in VEHICLE_TYPES:
            raise RecordingError(f"{xml}: obstacle {oid} is a {kind}: only vehicles ({', '.join(VEHICLE_TYPES)}) are supported")
        init = o.initial_state
        if int(init.time_step) != t0:
            raise RecordingError(
                f"{xml}: obstacle {oid} appears at time step {init.time_step}, the problem starts at {t0}: "
                "sim-feeder's vehicles exist from the start"
            )
        states = [init]
        pred = getattr(o, "prediction", None)
        if isinstance(pred, TrajectoryPrediction):
            states += list(pred.trajectory.state_list)
        elif pred is not None:
            raise RecordingError(f"{xml}: obstacle {oid}: a {type(pred).__name__} is not a trajectory to replay")
        stands = isinstance(o, StaticObstacle)
        shape = o.obstacle_shape
        if not isinstance(shape, Rectangle):
            raise RecordingError(
                f"{xml}: obstacle {oid}: a {type(shape).__name__} shape: only rectangles (a vehicle's body) are supported"
            )
        body = (float(shape.length), float(shape.width))
        for k, x, (lo, hi) in (("length", body[0], wire.BODY_LENGTH_M), ("width", body[1], wire.BODY_WIDTH_M)):
            if not lo <= x <= hi:
                raise RecordingError(f"{xml}: obstacle {oid}: its {k} {x:g} m is not in [{lo:g}, {hi:g}] m")
        rows = []
        for st in states:
            s_, d_, vs, vd = frenet(st, f"obstacle {oid} at time step {st.time_step}")
            if stands:
                vs, vd = 0.0, 0.0
            if vs < -0.05:
                raise RecordingError(f"{xml}: obstacle {oid} at time step {st.time_step} drives toward -x ({vs:.2f} m/s)")
            if not (0.0 <= s_ <= length and abs(d_) <= half):
                if not rows:
                    raise RecordingError(f"{xml}: obstacle {oid} does not start on the road (s = {s_:.2f}, d = {d_:.2f})")
                notes.append(f"obstacle {oid}: rows from time step {st.time_step} on are off the road and dropped")
                break
            t = (int(st.time_step) - t0) * dt
            rows.append([round(t, 9), s_, d_, max(vs, 0.0), vd])
        last_t = max(last_t, rows[-1][0])
        speeds = [r[3] for r in rows]
        vehicles.append((oid, rows, max(sum(speeds) / len(speeds), 0.1), body))
    if len(vehicles) + 1 > CAPACITY:
        raise RecordingError(f"{xml}: {len(vehicles)} obstacles and the host exceed the planner's capacity of {CAPACITY} vehicles")
    host_id = int(problem.planning_problem_id)
    if any(oid == host_id for oid, _, _, _ in vehicles):
        host_id = max(oid for oid, _, _, _ in vehicles) + 1
        notes.append(f"the host takes id {host_id} (the problem's id is an obstacle's)")
    if duration_s is None:
        duration_s = (goal_end - t0) * dt if goal_end is not None and goal_end > t0 else last_t
    duration_s = round(float(duration_s), 6)
    if not duration_s > 0.0:
        raise RecordingError(f"{xml}: no duration (no goal time and no obstacle moves): give --duration-s")
    title = name or os.path.splitext(os.path.basename(xml))[0]
    f = lambda x: repr(float(x))  # noqa: E731
    out = [
        f"# Imported from the CommonRoad scenario {os.path.basename(xml)} ({scenario.scenario_id}) by",
        "# iupf_client.commonroad_bridge: its other vehicles replay their recorded trajectories.",
    ]
    out += [f"#   note: {n}" for n in notes]
    out += [
        f"name = {json.dumps(title)}",
        f"description = {json.dumps('CommonRoad ' + str(scenario.scenario_id) + ', replayed traffic')}",
        f"duration_s = {f(duration_s)}",
        f"dt = {f(PLANNER_DT)}",
        "seed = 1",
        "",
        "[road]",
        f"lanes = {lanes}",
        f"lane_width = {f(round(lane_width, 4))}",
        f"length_m = {f(round(length, 3))}",
        "",
        "[noise]",
        "sigma_w = 0.0  # a replay is the recorded motion; the host without noise either",
        "",
        "[[vehicles]]",
        f"id = {host_id}",
        "host = true",
        'style = "cooperative"',
        f"s = {f(hs)}",
        f"d = {f(hd)}",
        f"speed = {f(hvs)}",
    ]
    acc = getattr(problem.initial_state, "acceleration", None)
    if acc is not None and -6.0 <= float(acc) <= 3.0:
        out.append(f"accel = {f(acc)}")
    if desired_host is not None and 0.0 < desired_host <= 40.0:
        out.append(f"desired_speed = {f(desired_host)}")
    for oid, rows, desired, (blen, bwid) in vehicles:
        out += [
            "",
            "[[vehicles]]",
            f"id = {oid}",
            'style = "cooperative"',
            f"desired_speed = {f(min(desired, 40.0))}  # its mean recorded speed",
            f"length = {f(blen)}",
            f"width = {f(bwid)}",
            "trajectory = [",
        ]
        out += ["  [" + ", ".join(f(v) for v in r) + "]," for r in rows]
        out.append("]")
    os.makedirs(os.path.dirname(os.path.abspath(out_toml)), exist_ok=True)
    with open(out_toml, "w") as fh:
        fh.write("\n".join(out) + "\n")
    return Imported(path=out_toml, vehicles=len(vehicles) + 1, duration_s=duration_s, notes=notes)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m iupf_client.commonroad_bridge", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="a recording as a CommonRoad scenario and solution")
    e.add_argument("recording")
    e.add_argument("out")
    c = sub.add_parser("check", help="CommonRoad's collision checker and road boundary on an export")
    c.add_argument("scenario")
    c.add_argument("solution")
    c.add_argument("--summary", help="summary.json to compare with (exit 1 when they disagree)")
    i = sub.add_parser("import", help="a CommonRoad scenario as a sim-feeder scenario with replayed traffic")
    i.add_argument("scenario")
    i.add_argument("out", help="the sim-feeder scenario (TOML) to write")
    i.add_argument("--duration-s", type=float, help="default: the goal's last time step, else the last recorded state")
    i.add_argument("--name", help="the scenario's name (default: the file's stem)")
    a = p.parse_args(argv)
    try:
        if a.cmd == "export":
            scen, sol = export(a.recording, a.out)
            print(f"written: {scen} {sol}")
            return 0
        if a.cmd == "import":
            got = import_scenario(a.scenario, a.out, a.duration_s, a.name)
            for n in got.notes:
                print(f"note: {n}")
            print(f"written: {got.path} ({got.vehicles} vehicles, {got.duration_s} s)")
            return 0
        result = check(a.scenario, a.solution)
        report = result.as_json()
        if a.summary:
            try:
                with open(a.summary) as f:
                    summary = json.load(f)
            except (OSError, json.JSONDecodeError) as err:
                raise RecordingError(f"{a.summary}: cannot read: {err}") from err
            report["disagreements"] = agrees(result, summary)
        print(json.dumps(report, indent=2))
        return 1 if report.get("disagreements") else 0
    except RecordingError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
