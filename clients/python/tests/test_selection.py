"""The selection of vehicles within the wire's capacity (iupf_client.selection): the
conflict zone first, then the nearest by time gap lane by lane, whatever the input order.
No iceoryx2 needed."""

import random
import unittest

from iupf_client.selection import select_within_capacity, time_gap

HOST = [1000.0, 0.0, 25.0, 0.0, 0.0, 0.0]


def car(s, d, v=25.0):
    return [s, d, v, 0.0, 0.0, 0.0]


class Selection(unittest.TestCase):
    def test_time_gap_ahead_by_the_hosts_speed_behind_by_the_others(self):
        self.assertAlmostEqual(time_gap(HOST, car(1050.0, 0.0, 10.0)), 2.0)
        self.assertAlmostEqual(time_gap(HOST, car(960.0, 0.0, 20.0)), 2.0)
        # Speeds floored at 1 m/s: a standing host still ranks what is ahead.
        self.assertAlmostEqual(time_gap(car(0.0, 0.0, 0.0), car(30.0, 0.0)), 30.0)

    def test_under_capacity_everything_is_kept(self):
        others = [(i, car(1000.0 + 20.0 * i, 3.75)) for i in range(1, 10)]
        got = select_within_capacity(HOST, others)
        self.assertEqual((sorted(got.kept), got.dropped), (list(range(1, 10)), 0))

    def test_over_capacity_the_conflict_zone_first_then_lane_by_lane(self):
        # A dense right lane (200 cars), a sparse left lane (3 far ones), a few near cars
        # in the host's and the next lanes.
        others = [(f"r{i}", car(1000.0 + 8.0 * (i - 100), -3.75)) for i in range(200)]
        others += [(f"l{i}", car(1000.0 + 150.0 + 50.0 * i, 3.75)) for i in range(3)]
        others += [("c1", car(1030.0, 0.0)), ("c2", car(975.0, 0.0))]
        got = select_within_capacity(HOST, others)
        self.assertEqual(len(got.kept), 63)
        self.assertEqual(got.dropped, len(others) - 63)
        zone = [k for k, st in others if abs(st[0] - 1000.0) <= 50.0]
        self.assertEqual(set(got.kept[: len(zone)]), set(zone), "the zone first")
        self.assertEqual(got.in_conflict_zone, len(zone))
        for k in ("l0", "l1", "l2", "c1", "c2"):
            self.assertIn(k, got.kept, "a sparse lane's far cars beat a dense lane's 30th")
        # The right lane's kept ones are its nearest by time gap (ties: distance, key).
        st = dict(others)
        right = sorted(
            (k for k in st if k.startswith("r")),
            key=lambda k: (time_gap(HOST, st[k]), abs(st[k][0] - 1000.0), k),
        )
        kept_right = [k for k in got.kept if k.startswith("r")]
        self.assertEqual(set(kept_right), set(right[: len(kept_right)]))

    def test_the_same_vehicles_whatever_the_input_order(self):
        rng = random.Random(5)
        others = [(i, car(rng.uniform(700.0, 1300.0), rng.choice([-3.75, 0.0, 3.75]), rng.uniform(15, 35))) for i in range(150)]
        first = select_within_capacity(HOST, others)
        for _ in range(5):
            rng.shuffle(others)
            self.assertEqual(select_within_capacity(HOST, others).kept, first.kept)

    def test_a_full_conflict_zone_keeps_its_nearest(self):
        others = [(i, car(1000.0 + 5.0 * (i - 40), -3.75 if i % 2 else 3.75)) for i in range(80)]
        got = select_within_capacity(HOST, others, capacity=11)
        self.assertEqual(len(got.kept), 10)
        gaps = sorted(time_gap(HOST, st) for _, st in others)
        self.assertEqual(sorted(time_gap(HOST, dict(others)[k]) for k in got.kept), gaps[:10])


if __name__ == "__main__":
    unittest.main()
