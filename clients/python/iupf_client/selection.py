"""Which vehicles to send when more are seen than the planner takes (issue 14).

The wire holds ``MAX_VEHICLES`` (64) vehicles, the host among them. A feeder that sees
more (a sensor's range, a simulator's window in dense traffic) chooses with
:func:`select_within_capacity`, deterministically:

1. **The conflict zone first**: every vehicle in the host's lane or a lane next to it
   (lateral centre offset below 1.5 lane widths) whose centre is within
   ``max(CONFLICT_MIN_M, CONFLICT_TIME_S * speed)`` of the host's along the road, ``speed``
   the faster of the two (what the safety check's emergency continuation can meet: about
   2 s of travel, at least 50 m), ordered by time gap.
2. **Then the nearest by time gap in each lane, lane by lane in turn**: each lane's
   vehicles ordered by time gap; first every lane's nearest, then every lane's second,
   and so on (lanes from the right, as the planner numbers them), until the wire is full.

The time gap of a vehicle ahead is its distance along the road over the host's speed, of
a vehicle behind over its own speed (the time it needs to reach the host); speeds are
floored at 1 m/s. Ties go to the smaller distance, then the smaller key. Whatever order
the vehicles came in, the same ones are kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Hashable, List, Sequence, Tuple

from . import wire

#: Shortest reach of the conflict zone along the road, m.
CONFLICT_MIN_M = 50.0
#: Reach of the conflict zone in seconds of the faster vehicle's speed, s.
CONFLICT_TIME_S = 2.0
#: Lateral reach of the conflict zone in lane widths (the host's lane and the next).
CONFLICT_LANES = 1.5
#: Speed floor of the time gaps, m/s.
MIN_SPEED = 1.0


@dataclass
class Selection:
    """The kept keys (conflict zone first, then in the order of rule 2) and how many were
    left out."""

    kept: List[Hashable]
    dropped: int
    in_conflict_zone: int


def lane_of(d: float, lane_width: float = 3.75, lanes: int = 3) -> int:
    """The lane (0 the rightmost) whose band holds the lateral offset ``d`` of a road of
    ``lanes`` lanes symmetric about d = 0, clamped to the road (``RoadConfig::lane_of``)."""
    i = int(math.floor((float(d) + 0.5 * lanes * lane_width) / lane_width))
    return min(max(i, 0), lanes - 1)


def time_gap(host: Sequence[float], other: Sequence[float]) -> float:
    """Seconds until the two meet at their present speeds' scale (module doc)."""
    ds = float(other[0]) - float(host[0])
    if ds >= 0.0:
        return ds / max(float(host[2]), MIN_SPEED)
    return -ds / max(float(other[2]), MIN_SPEED)


def select_within_capacity(
    host: Sequence[float],
    others: Sequence[Tuple[Hashable, Sequence[float]]],
    lane_width: float = 3.75,
    lanes: int = 3,
    capacity: int = wire.MAX_VEHICLES,
) -> Selection:
    """Which of ``others`` (``(key, [s, d, s', d', ...])`` pairs) to send with ``host``
    (its state) so that, with the host, at most ``capacity`` vehicles go out (module doc);
    ``lanes`` lanes of ``lane_width`` symmetric about d = 0."""
    room = max(0, capacity - 1)
    hs, hd, hv = float(host[0]), float(host[1]), float(host[2])

    v_host = max(hv, MIN_SPEED)
    wide = CONFLICT_LANES * lane_width
    # Each vehicle's sort key (time gap, distance, key) and where it goes, computed once.
    zone: List[Tuple[Tuple[float, float, str], Hashable]] = []
    per_lane: List[List[Tuple[Tuple[float, float, str], Hashable]]] = [[] for _ in range(lanes)]
    for key, st in others:
        s, d, v = float(st[0]), float(st[1]), float(st[2])
        ds = s - hs
        gap = ds / v_host if ds >= 0.0 else -ds / max(v, MIN_SPEED)
        item = ((gap, abs(ds), str(key)), key)
        reach = max(CONFLICT_MIN_M, CONFLICT_TIME_S * max(hv, v))
        if abs(ds) <= reach and abs(d - hd) < wide:
            zone.append(item)
        else:
            per_lane[lane_of(d, lane_width, lanes)].append(item)
    zone.sort(key=_first)
    for q in per_lane:
        q.sort(key=_first)
    kept = [k for _, k in zone[:room]]
    rank = 0
    while len(kept) < room and any(rank < len(q) for q in per_lane):
        for q in per_lane:
            if rank < len(q) and len(kept) < room:
                kept.append(q[rank][1])
        rank += 1
    return Selection(kept=kept, dropped=len(others) - len(kept), in_conflict_zone=min(len(zone), room))


def _first(item):
    return item[0]
