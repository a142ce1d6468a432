"""Bad input from Python gives a clear exception: wrong lengths, NaN, wrong types, unknown
style names, too many vehicles, ids out of range, duplicate ids, a missing host. No
iceoryx2 needed (see test_client.py for "nothing was sent")."""

import math
import unittest

from iupf_client import (
    InputError,
    InvalidTypeError,
    InvalidValueError,
    Vehicle,
    build_states,
    wire,
)


def car(vid=0, **kw):
    v = {"id": vid, "state": [200.0, 0.0, 22.0, 0.0, 0.0, 0.0]}
    v.update(kw)
    return v


class GoodInput(unittest.TestCase):
    def test_dicts_with_defaults(self):
        m = build_states([car(0), car(7, style="aggressive", desired_speed=30)], host_id=7)
        self.assertEqual((m.host_id, m.count), (7, 2))
        v = m.vehicles[1]
        self.assertEqual((v.id, v.style), (7, wire.STYLES.index("aggressive")))
        self.assertEqual(v.desired_speed, 30.0)
        self.assertEqual(m.vehicles[0].style, wire.STYLES.index("cooperative"))
        self.assertAlmostEqual(m.vehicles[0].aggressiveness, 0.5)
        self.assertEqual(list(m.vehicles[0].state), [200.0, 0.0, 22.0, 0.0, 0.0, 0.0])
        self.assertEqual(m.header.layout_version, 0, "the header is the sender's")

    def test_tuples_in_wire_order(self):
        m = build_states(
            [
                (0, "cooperative", 0.5, 0.5, 0.5, 0.0, (1, 0, 20, 0, 0, 0)),
                Vehicle(1, "conservative", 0.1, 0.9, 1.0, 15.0, [60.0, 3.75, 15.0, 0.0, 0.0, 0.0]),
            ],
            host_id=0,
        )
        self.assertEqual(m.count, 2)
        self.assertAlmostEqual(m.vehicles[1].reaction_time, 0.9, places=6)
        self.assertEqual(m.vehicles[1].state[1], 3.75)

    def test_bodies(self):
        # C24: 0 (not known) by default; given in a dict, a 9-tuple or a Vehicle.
        m = build_states(
            [
                car(0),
                car(1, length=16.5, width=2.55),
                (2, "cooperative", 0.5, 0.5, 0.5, 0.0, (300, 0, 20, 0, 0, 0), 12.0, 2.5),
                Vehicle(3, "aggressive", 0.5, 0.5, 0.5, 0.0, [90, 0, 20, 0, 0, 0], width=2.0, length=5.0),
            ],
            host_id=0,
        )
        got = [(m.vehicles[i].length, m.vehicles[i].width) for i in range(4)]
        self.assertEqual(got, [(0.0, 0.0), (16.5, 2.549999952316284), (12.0, 2.5), (5.0, 2.0)])

    def test_array_like_state(self):
        import array

        m = build_states([car(0, state=array.array("f", [1, 2, 3, 4, 5, 6]))], host_id=0)
        self.assertEqual(list(m.vehicles[0].state), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])

    def test_capacity_is_allowed(self):
        m = build_states([car(i) for i in range(wire.MAX_VEHICLES)], host_id=63)
        self.assertEqual(m.count, wire.MAX_VEHICLES)

    def test_largest_id(self):
        m = build_states([car(2**32 - 1)], host_id=2**32 - 1)
        self.assertEqual(m.vehicles[0].id, 2**32 - 1)

    def test_the_packed_path_writes_what_the_checked_one_does(self):
        # build_states packs the common case (dicts of floats) with struct; fill_vehicle
        # (ctypes, field by field) is the reference: the same bytes, values that round,
        # subnormals, -0.0, the largest f32 and the range ends included.
        import ctypes
        import random

        from iupf_client.states import fill_vehicle

        rng = random.Random(7)
        edge = [0.0, -0.0, 1e-45, -1e-40, 0.1, 1.0 / 3.0, 3.4028234663852886e38, -3.4e38, 123456.789]
        vehicles = []
        for i in range(wire.MAX_VEHICLES):
            state = [rng.choice(edge) if rng.random() < 0.3 else rng.uniform(-1e4, 1e4) for _ in range(6)]
            v = {"id": i * 977, "state": state if i % 2 else tuple(state),
                 "style": wire.STYLES[i % len(wire.STYLES)],
                 "aggressiveness": rng.choice([0.0, 1.0, rng.random()]),
                 "desired_speed": rng.choice([0.0, rng.uniform(0, 60)])}
            if i % 3:
                v["length"] = rng.choice([0.0, wire.BODY_LENGTH_M[0], wire.BODY_LENGTH_M[1], rng.uniform(1, 30)])
                v["width"] = rng.choice([0.0, wire.BODY_WIDTH_M[0], wire.BODY_WIDTH_M[1], rng.uniform(0.5, 3.5)])
            vehicles.append(v)
        m = build_states(vehicles, host_id=0)
        ref = wire.VehicleStates()
        for i, v in enumerate(vehicles):
            fill_vehicle(ref.vehicles[i], v, f"vehicles[{i}]")
        ref.host_id, ref.count = 0, len(vehicles)
        self.assertEqual(bytes(m), bytes(ref))
        self.assertEqual(ctypes.sizeof(m), ctypes.sizeof(ref))


class BadInput(unittest.TestCase):
    def bad(self, kind, vehicles, host_id=0, *, mentions=()):
        with self.assertRaises(kind) as cm:
            build_states(vehicles, host_id)
        self.assertIsInstance(cm.exception, InputError)
        text = str(cm.exception)
        for m in mentions:
            self.assertIn(m, text)
        return text

    def test_nan_and_inf(self):
        self.bad(InvalidValueError, [car(state=[1, math.nan, 2, 0, 0, 0])], mentions=("state[1]", "nan", "not finite"))
        self.bad(InvalidValueError, [car(state=[1, 0, math.inf, 0, 0, 0])], mentions=("state[2]", "inf"))
        self.bad(InvalidValueError, [car(aggressiveness=math.nan)], mentions=("aggressiveness",))
        self.bad(InvalidValueError, [car(desired_speed=-math.inf)], mentions=("desired_speed",))
        self.bad(InvalidValueError, [car(state=[1e39, 0, 0, 0, 0, 0])], mentions=("32-bit",))

    def test_wrong_lengths(self):
        self.bad(InvalidValueError, [car(state=[1, 2, 3])], mentions=("needs 6 numbers", "got 3"))
        self.bad(InvalidValueError, [car(state=[0] * 7)], mentions=("got 7",))
        self.bad(InvalidValueError, [(0, "cooperative", [0] * 6)], mentions=("needs 7 values", "or 9", "got 3"))

    def test_wrong_types(self):
        self.bad(InvalidTypeError, [car(state=[1, "0", 2, 0, 0, 0])], mentions=("state[1]", "str"))
        self.bad(InvalidTypeError, [car(state="123456")], mentions=("state",))
        self.bad(InvalidTypeError, [car(state=None)], mentions=("state",))
        self.bad(InvalidTypeError, [car(vid=1.0)], host_id=1, mentions=("id must be an int", "float"))
        self.bad(InvalidTypeError, [car(vid=True)], mentions=("id",))
        self.bad(InvalidTypeError, [car(reaction_time="fast")], mentions=("reaction_time",))
        self.bad(InvalidTypeError, [car(style=None)], mentions=("style",))
        self.bad(InvalidTypeError, ["car"], mentions=("vehicles[0]", "dict or a sequence"))
        self.bad(InvalidTypeError, [42], mentions=("vehicles[0]",))
        self.bad(InvalidTypeError, 42, mentions=("vehicles",))
        self.bad(InvalidTypeError, {"id": 0}, mentions=("vehicles",))
        self.bad(InvalidTypeError, [car()], host_id="0", mentions=("host_id",))

    def test_unknown_style_names(self):
        text = self.bad(InvalidValueError, [car(style="sporty")], mentions=("unknown style 'sporty'",))
        for s in wire.STYLES:
            self.assertIn(s, text)
        self.bad(InvalidValueError, [car(style="Cooperative")], mentions=("unknown style",))
        self.bad(InvalidValueError, [car(style=3)], mentions=("unknown style code 3",))

    def test_ranges(self):
        self.bad(InvalidValueError, [car(aggressiveness=1.5)], mentions=("aggressiveness", "[0, 1]"))
        self.bad(InvalidValueError, [car(social_awareness=-0.1)], mentions=("social_awareness",))
        self.bad(InvalidValueError, [car(desired_speed=-1)], mentions=("desired_speed", "negative"))
        self.bad(InvalidValueError, [car(length=31)], mentions=("length", "[1.0, 30.0]"))
        self.bad(InvalidValueError, [car(width=0.4)], mentions=("width", "[0.5, 3.5]"))
        self.bad(InvalidValueError, [car(width=math.nan)], mentions=("width", "not finite"))
        self.bad(InvalidTypeError, [car(length="long")], mentions=("length",))

    def test_ids(self):
        self.bad(InvalidValueError, [car(-1)], host_id=0, mentions=("id -1 is outside",))
        self.bad(InvalidValueError, [car(2**32)], host_id=0, mentions=("outside 0..=4294967295",))
        self.bad(InvalidValueError, [car(0)], host_id=2**32, mentions=("host_id",))
        self.bad(InvalidValueError, [car(0), car(1), car(0)], mentions=("vehicles[2]", "id 0", "vehicles[0]", "unique"))
        self.bad(InvalidValueError, [car(0), car(1)], host_id=5, mentions=("no vehicle has the host id 5",))
        self.bad(InvalidValueError, [], host_id=0, mentions=("host id",))

    def test_too_many_vehicles(self):
        self.bad(
            InvalidValueError,
            [car(i) for i in range(wire.MAX_VEHICLES + 1)],
            mentions=("65 vehicles", "capacity is 64"),
        )

    def test_unknown_and_missing_keys(self):
        self.bad(InvalidValueError, [car(speed=3)], mentions=("unknown key", "'speed'"))
        self.bad(InvalidValueError, [{"id": 0}], mentions=("missing key 'state'",))
        self.bad(InvalidValueError, [{"state": [0] * 6}], mentions=("missing key 'id'",))

    def test_errors_are_value_and_type_errors(self):
        with self.assertRaises(ValueError):
            build_states([car(style="sporty")], 0)
        with self.assertRaises(TypeError):
            build_states([car(vid="a")], 0)


if __name__ == "__main__":
    unittest.main()
