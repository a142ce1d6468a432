"""CommonRoad round trip: a recording as a CommonRoad scenario, checked by CommonRoad.

:func:`export` writes any full recording of ``sim-feeder run`` or of the SUMO bridge
(``run.json``, ``scenario.toml``, ``states.csv``; the dimensions from
``planner_resolved.toml`` when it is there) as two CommonRoad files:

* ``<id>.xml``: the scenario and its planning problem. The road is straight along +x, so
  Frenet coordinates are Cartesian (``x = s``, ``y = d``, the body centre, ``d`` positive
  to the left, 0 on the road's centre line): one lanelet per lane, numbered from the
  right as in ``sim-feeder`` (lanelet ``i + 1`` is lane ``i``), each adjacent to its
  neighbours in the same direction, from 100 m behind the rearmost recorded position to
  100 m beyond the foremost one (the ends of the road are not the planner's boundary).
  Every vehicle but the host is a dynamic obstacle (a car) whose trajectory prediction is
  its recorded one. The host is the planning problem (its initial state; the goal is the
  recording's last time step).
* ``<id>_solution.xml``: the host's recorded trajectory as the problem's solution, point
  mass model (``PM``: position, ``velocity`` along x, ``velocity_y``).

Orientation is that of the metrics (``sim-feeder``'s ``metrics.rs``): ``atan2(d', s')``,
0 below 0.5 m/s, where the heading of a noisy standstill means nothing; every body is the
recorded car's box (length and width along and across that heading).

:func:`check` runs CommonRoad's own checkers (``commonroad-drivability-checker``) on what
:func:`export` wrote: at every time step the host's oriented box against each obstacle's
occupancy (the time-variant collision objects of ``create_collision_object``) and against
the road boundary (``create_road_boundary_obstacle``, oriented rectangles along the
outer edges of the union of the lanelets), and returns the contact episodes (per
obstacle, maximal runs of steps in contact) and the steps off the road, in the units of
``summary.json`` (``collisions``, ``time_off_road_s``) so that the two can be compared.

Needs ``pip install commonroad-io==2024.3 commonroad-drivability-checker==2025.4.0``
(the checker does not import with commonroad-io 2026.1). From the command line::

    python -m iupf_client.commonroad_bridge export REC OUT
    python -m iupf_client.commonroad_bridge check OUT/<id>.xml OUT/<id>_solution.xml \\
        [--summary REC/summary.json]

``check --summary`` exits 1 when CommonRoad disagrees with ``summary.json``.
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

from .errors import RecordingError

#: Below this forward speed the heading is 0 (as in the metrics), m/s.
STANDSTILL_MPS = 0.5
#: Road kept before and after the recorded positions, m.
ROAD_MARGIN_M = 100.0
#: Decimals written (the file writer's default, 4, rounds a 0.05 mm overlap away).
DECIMALS = 6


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
    length: float
    width: float
    host_id: int
    #: Per vehicle id, its rows in step order.
    tracks: Dict[int, List[Row]] = field(default_factory=dict)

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
        dt = float(run["dt"])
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
        length = float(dyn.get("car_length", length))
        width = float(dyn.get("car_width", width))
    states = os.path.join(rec, "states.csv")
    if not os.path.exists(states):
        raise RecordingError(
            f"{states}: missing: a full recording is needed (`sim-feeder run`, `hil` or the "
            "SUMO bridge; `compare` and `batch` keep only summaries)"
        )
    tracks: Dict[int, List[Row]] = {}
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
        length=length,
        width=width,
        host_id=host,
        tracks=tracks,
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
    shape = Rectangle(length=rec.length, width=rec.width)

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

    def lane_id(d: float) -> int:
        i = int(math.floor((d + rec.half_width) / rec.lane_width))
        return min(max(i, 0), rec.lanes - 1) + 1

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
        prediction = TrajectoryPrediction(Trajectory(track[1].step, states), shape) if states else None
        # CommonRoad's ids are unique over the whole scenario: lanelets take 1..=lanes.
        scenario.add_objects(
            DynamicObstacle(
                obstacle_id=1000 + vid,
                obstacle_type=ObstacleType.CAR,
                obstacle_shape=shape,
                initial_state=initial(track[0]),
                prediction=prediction,
                initial_center_lanelet_ids={lane_id(track[0].d)},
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
    a = p.parse_args(argv)
    try:
        if a.cmd == "export":
            scen, sol = export(a.recording, a.out)
            print(f"written: {scen} {sol}")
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
