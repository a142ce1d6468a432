#!/usr/bin/env python3
"""A tiny kinematic highway world in pure Python, driven by the IUPF planner host.

The paper's set-up: the host vehicle (id 0, cooperative) at 22 m/s in the centre lane,
a slow leader (id 1, conservative) 70 m ahead at a constant 15 m/s. Every 100 ms (10 Hz,
an absolute CLOCK_MONOTONIC schedule) the world publishes both vehicles' states on
``iupf/vehicle_states``, takes the newest trajectory of the host and moves the host along
it: the planned state and jerk are interpolated at the current simulation time, and the
last valid plan is kept while no newer one comes (fallbacks are counted, not followed).
With no plan covering the time, the host coasts.

    planner-host --config configs/host.toml --prefix demo &
    python clients/python/examples/drive.py --cycles 50 --prefix demo

The last line printed is always ``received=N valid=M collisions=K``: trajectories of this
run received, how many were plans to follow (``converged``, ``iteration_cap``,
``budget_stop`` or ``safety_override``: ``is_plan``),
and how many times the two vehicles' boxes came to overlap.

A host in ``--trigger periodic`` mode plans the newest sample at each of its own
periods. The world therefore lines its schedule up half a period before the host's
wake-ups (estimated from the first answers and the host's compute time), so that its
samples never race the host's clock and none is overwritten unplanned; ``--no-align``
turns that off.
"""

import argparse
import math
import sys
import time

from iupf_client import IpcError, PlannerClient, monotonic_ns

HOST_ID = 0
LEADER_ID = 1
LANE_WIDTH = 3.75
# Vehicle box for the collision check, m (a mid-size car).
LENGTH = 4.8
WIDTH = 1.9


class World:
    """The host and the leader in Frenet coordinates ``[s, d, vs, vd, as, ad]``."""

    def __init__(self):
        self.host = [200.0, 0.0, 22.0, 0.0, 0.0, 0.0]
        self.leader = [270.0, 0.0, 15.0, 0.0, 0.0, 0.0]
        self.jerk = (0.0, 0.0)
        self.collisions = 0
        self._overlapping = False

    def vehicles(self):
        return [
            {"id": HOST_ID, "style": "cooperative", "state": self.host},
            {"id": LEADER_ID, "style": "conservative", "state": self.leader},
        ]

    def step(self, t_next_ns, dt, plan):
        """Advances to ``t_next_ns``: the leader at constant speed, the host along
        ``plan`` if it covers the time, otherwise coasting. Returns how the host moved."""
        self.leader[0] += self.leader[2] * dt
        followed = plan is not None and plan.covers(t_next_ns)
        if followed:
            self.host = list(plan.state_at(t_next_ns))
            self.jerk = plan.control_at(t_next_ns) or (0.0, 0.0)
        else:
            s, d, vs, vd, _as, _ad = self.host
            self.host = [s + vs * dt, d + vd * dt, vs, vd, 0.0, 0.0]
            self.jerk = (0.0, 0.0)
        overlap = (
            abs(self.host[0] - self.leader[0]) < LENGTH
            and abs(self.host[1] - self.leader[1]) < WIDTH
        )
        if overlap and not self._overlapping:
            self.collisions += 1
        self._overlapping = overlap
        return "plan" if followed else "coast"

    def lane(self):
        return int(round(self.host[1] / LANE_WIDTH)) + 1  # 0 right, 1 centre, 2 left


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=50, help="world steps to run (default 50)")
    p.add_argument("--prefix", default="", help="the host's isolation prefix name (--prefix of planner-host)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="states samples per second (default 10)")
    p.add_argument("--wait-host-s", type=float, default=20.0, help="how long to wait for the host (default 20)")
    p.add_argument("--print-every", type=int, default=5, help="progress line every N cycles (default 5)")
    p.add_argument("--no-align", action="store_true", help="do not line the schedule up with a periodic host")
    args = p.parse_args(argv)
    if args.cycles < 1:
        p.error("--cycles must be at least 1")
    if not 0.5 <= args.rate_hz <= 1000:
        p.error("--rate-hz must be in [0.5, 1000]")
    return args


class Aligner:
    """Places the world's publish times half a host period before the host's wake-ups.

    A trajectory is published ``c`` (the compute time) after the host woke; the host's
    newest compute p50 comes with its diagnostics (0 until then, which errs on the side of
    an earlier wake-up). Re-aligns when a sample went unanswered (it raced the host's
    clock and was overwritten by the next one).
    """

    def __init__(self, period_ns):
        self.period_ns = period_ns
        self.host_period_ns = period_ns
        self.compute_ns = 0
        self.aligned = False
        self.realigned = 0

    def shift_ns(self, next_publish_ns, answer_publish_ns):
        """How far to delay the next publish (0..period) so that it falls half a host
        period before a host wake-up."""
        wake = answer_publish_ns - self.compute_ns
        period = self.host_period_ns
        target = wake - period // 2  # a publish time half a period before a wake-up
        return (target - next_publish_ns) % period


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    period_ns = int(round(1e9 / args.rate_hz))
    dt = period_ns * 1e-9
    world = World()
    received = valid = 0
    seen = set()
    publish_ns = {}
    plan = None  # the last valid plan
    last_status = "-"
    try:
        client = PlannerClient(prefix=args.prefix)
    except IpcError as e:
        print(f"drive.py: {e}", file=sys.stderr)
        print("received=0 valid=0 collisions=0")
        return 3
    with client:
        if not client.wait_for_host(args.wait_host_s):
            hint = f"planner-host --prefix {args.prefix}" if args.prefix else "planner-host"
            print(
                f"drive.py: no planner-host publishes on prefix {client.global_prefix!r} "
                f"after {args.wait_host_s} s (start it: {hint})",
                file=sys.stderr,
            )
            print("received=0 valid=0 collisions=0")
            return 2
        aligner = Aligner(period_ns)
        diag = None
        d = client.receive_diagnostics()
        if d is not None:
            diag = d
            aligner.host_period_ns = d.period_ns or period_ns
            if d.period_ns and d.period_ns != period_ns:
                print(
                    f"note: the host's period is {d.period_ns / 1e6:.0f} ms, the world's {period_ns / 1e6:.0f} ms",
                    flush=True,
                )
        print(
            f"driving on prefix {client.global_prefix!r}: {args.cycles} cycles at {args.rate_hz:g} Hz, "
            f"feeder epoch {client.epoch}; host 22 m/s centre lane, leader 70 m ahead at 15 m/s",
            flush=True,
        )

        def take_answers():
            nonlocal received, valid, plan, last_status, diag
            t = client.receive_trajectory()
            d = client.receive_diagnostics()
            if d is not None:
                diag = d
                aligner.compute_ns = int(d.latencies["compute_ms"].p50 * 1e6)
                aligner.host_period_ns = d.period_ns or aligner.host_period_ns
            if t is None or t.answers_epoch != client.epoch or t.header.sequence in seen:
                return None
            seen.add(t.header.sequence)
            received += 1
            last_status = t.status if t.is_plan else f"fallback:{t.fallback_reason}"
            if t.is_plan and all(math.isfinite(x) for x in t.states[0]):
                valid += 1
                if plan is None or t.start_ns >= plan.start_ns:
                    plan = t
            return t

        t0 = monotonic_ns()
        next_ns = t0
        answered = set()
        for k in range(args.cycles):
            sim_ns = k * period_ns
            now = monotonic_ns()
            if next_ns > now:
                time.sleep((next_ns - now) * 1e-9)
            publish_ns[k] = monotonic_ns()
            client.publish_states(world.vehicles(), host_id=HOST_ID, sim_time_ns=sim_ns)
            next_ns += period_ns
            # Collect answers until the next sample is due.
            while True:
                t = take_answers()
                if t is not None:
                    answered.add(t.answers_sequence)
                    lost = any(s not in answered for s in range(max(0, t.answers_sequence - 3), t.answers_sequence))
                    periodic = diag is None or diag.trigger == "periodic"
                    if periodic and not args.no_align and (not aligner.aligned or lost) and aligner.realigned < 5:
                        shift = aligner.shift_ns(next_ns, t.header.publish_mono_ns)
                        next_ns += shift
                        again = "re-" if aligner.aligned else ""
                        if aligner.aligned:
                            aligner.realigned += 1
                        aligner.aligned = True
                        print(
                            f"schedule {again}aligned half a period before the host's wake-ups: "
                            f"next sample {shift / 1e6:.1f} ms later",
                            flush=True,
                        )
                        answered.update(range(t.answers_sequence))
                    continue
                if monotonic_ns() >= next_ns - 1_000_000:
                    break
                time.sleep(0.001)
            how = world.step(sim_ns + period_ns, dt, plan)
            if (k + 1) % args.print_every == 0 or k == 0:
                age = "-"
                if plan is not None:
                    age = f"{(plan.take_mono_ns - plan.header.capture_mono_ns) / 1e6:.0f} ms"
                s, d, vs = world.host[0], world.host[1], world.host[2]
                print(
                    f"cycle {k + 1:3d} t={sim_ns * 1e-9 + dt:5.1f}s host s={s:7.1f} d={d:+5.2f} v={vs:5.2f} "
                    f"lane={world.lane()} gap={world.leader[0] - s:5.1f}m {how} "
                    f"jerk=({world.jerk[0]:+.2f},{world.jerk[1]:+.2f}) last={last_status} "
                    f"plan latency={age} received={received} valid={valid}",
                    flush=True,
                )
        # The answer to the last sample is still on its way.
        deadline = monotonic_ns() + 2 * aligner.host_period_ns
        while monotonic_ns() < deadline and (args.cycles - 1) not in answered:
            t = take_answers()
            if t is not None:
                answered.add(t.answers_sequence)
            else:
                time.sleep(0.002)
        if diag is not None:
            c = diag.counters
            print(
                f"host: planner {diag.planner}, trigger {diag.trigger}, monitor {diag.monitor_state}, "
                f"cycles {c['cycles']}, planned {c['planned']}, rejected {c['rejected']}, "
                f"superseded {c['superseded']}, deadline misses {c['deadline_misses']}, "
                f"compute p50 {diag.latencies['compute_ms'].p50:.1f} ms",
                flush=True,
            )
    print(f"received={received} valid={valid} collisions={world.collisions}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
