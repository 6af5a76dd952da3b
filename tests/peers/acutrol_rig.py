#!/usr/bin/env python3
"""A whole rig that is not magrig's: an ACUTROL-style rate table and a streaming fluxgate.

Written from the documents alone (docs/drivers.md's ACUTROL section and the command subset of
ACUTROL3000 TM-8004 it names, docs/method.md's frames, docs/hmr2300.md's ASCII-line
instruments), sharing nothing with magrig-sim: its own SCPI parser (headers abbreviated,
commands chained by ';', queries' replies joined by ';', settings silent, an error queue), its
own motion (each axis accelerating to its rate limit and braking onto the demand, read back as
it moves), and its own sensor physics (a fluxgate with scale, non-orthogonality and offset
errors, and an iron block that adds soft- and hard-iron terms when the operator mounts it).
The fluxgate streams "x,y,z" lines at 100 Hz all the time, from the attitude the axes have at
that instant, moving or not.

Listens on two free TCP ports on 127.0.0.1 and prints one JSON line once it does:
  {"acutrol_port": N, "fluxgate_port": M, "field_nT": F, "truth": {...}}
Reads commands on stdin, one per line: "iron on", "iron off". Exits when stdin closes.
"""
import asyncio
import json
import math
import random
import sys
import time

RATE_HZ = 100
FIELD_NT = 48_000.0
INCLINATION_DEG = 57.4  # the site's default in docs/configuration.md
DECLINATION_DEG = 0.0
NOISE_NT = 1.0
RESOLUTION_NT = 0.1
# The controller's own travel; magrig's configured limits must lie inside them.
LIMITS_DEG = [(-720.0, 720.0), (-90.0, 90.0), (-90.0, 90.0)]

# The sensor alone: h = A·h_true + b. The block: h_true → S·h_true + h_iron before A.
SENSOR_A = [[1.012, 0.004, -0.006], [0.0, 0.987, 0.003], [0.0, 0.0, 1.021]]
SENSOR_B = [143.0, -87.0, 262.0]
IRON_S = [[1.031, 0.012, -0.008], [0.012, 0.962, 0.015], [-0.008, 0.015, 1.044]]
IRON_H = [912.0, -405.0, 618.0]


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def matvec(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def sensor_from_lab(yaw_deg, pitch_deg, roll_deg):
    """docs/method.md: h_true = R1(roll)·R2(pitch)·R3(yaw)·m, frame-rotation matrices."""
    p, t, f = (math.radians(x) for x in (yaw_deg, pitch_deg, roll_deg))
    r3 = [[math.cos(p), math.sin(p), 0], [-math.sin(p), math.cos(p), 0], [0, 0, 1]]
    r2 = [[math.cos(t), 0, -math.sin(t)], [0, 1, 0], [math.sin(t), 0, math.cos(t)]]
    r1 = [[1, 0, 0], [0, math.cos(f), math.sin(f)], [0, -math.sin(f), math.cos(f)]]
    return matmul(r1, matmul(r2, r3))


def lab_field():
    i, d = math.radians(INCLINATION_DEG), math.radians(DECLINATION_DEG)
    return [FIELD_NT * math.cos(i) * math.cos(d), FIELD_NT * math.cos(i) * math.sin(d),
            FIELD_NT * math.sin(i)]


class Axis:
    def __init__(self):
        self.position = 0.0
        self.rate = 0.0
        self.demand = 0.0
        self.rate_limit = 10.0
        self.accel_limit = 10.0
        self.interlock_closed = False
        self.position_mode = False

    def step(self, dt):
        if not (self.interlock_closed and self.position_mode):
            # Open or off: the axis brakes to a stop where it is.
            self.brake(dt)
            return
        error = self.demand - self.position
        if abs(error) < 1e-9 and abs(self.rate) < 1e-9:
            self.rate = 0.0
            return
        # The fastest rate from which the axis can still stop on the demand.
        wanted = math.copysign(min(self.rate_limit, math.sqrt(2 * self.accel_limit * abs(error))),
                               error)
        dv = self.accel_limit * dt
        self.rate += max(-dv, min(dv, wanted - self.rate))
        moved = self.rate * dt
        if abs(moved) >= abs(error) and abs(self.rate) <= dv * 2:
            self.position, self.rate = self.demand, 0.0
        else:
            self.position += moved

    def brake(self, dt):
        dv = self.accel_limit * dt
        self.rate = 0.0 if abs(self.rate) <= dv else self.rate - math.copysign(dv, self.rate)
        self.position += self.rate * dt


class Controller:
    # Each header node by its long form; a node sent may be any unambiguous start of it,
    # case-insensitively (`:R:P? 1` is `:Read:Position? 1`).
    TREE = {
        "INTERLOCK": {"CLOSE": "interlock_close", "OPEN": "interlock_open",
                      "RESET": "interlock_reset"},
        "MODE": {"POSITION": "mode_position", "OFF": "mode_off"},
        "DEMAND": {"POSITION": "demand_position"},
        "LIMIT": {"RATE": "limit_rate", "ACCELERATION": "limit_acceleration"},
        "READ": {"POSITION": "read_position", "RATE": "read_rate"},
        "QUERY": {"ERROR": "query_error"},
    }

    def __init__(self):
        self.axes = [Axis(), Axis(), Axis()]
        self.errors = []

    def error(self, code, text):
        if len(self.errors) < 32:
            self.errors.append((code, text))

    @staticmethod
    def match(node, words):
        hits = [w for w in words if node and w.startswith(node)]
        return hits[0] if len(hits) == 1 else None

    def resolve(self, header):
        parts = [p for p in header.upper().lstrip(":").split(":")]
        if len(parts) != 2:
            return None
        first = self.match(parts[0], self.TREE)
        if first is None:
            return None
        second = self.match(parts[1], self.TREE[first])
        return None if second is None else self.TREE[first][second]

    def axis(self, arg):
        try:
            n = int(arg)
        except ValueError:
            n = 0
        if not 1 <= n <= 3:
            self.error(-222, "Data out of range; axis must be 1-3")
            return None
        return self.axes[n - 1]

    def line(self, text):
        """One received line: its commands in order, the queries' replies joined by ';'."""
        replies = []
        for command in text.split(";"):
            command = command.strip()
            if not command:
                continue
            header, _, args = command.partition(" ")
            args = [a.strip() for a in args.split(",")] if args.strip() else []
            if header.upper() == "*IDN?":
                replies.append("Peer Rig,ACUTROL-style independent peer,0001,1.0")
                continue
            if header.upper() == "*CLS":
                self.errors.clear()
                continue
            query = header.endswith("?")
            name = self.resolve(header.rstrip("?"))
            if name is None or query != name.startswith(("read", "query")):
                self.error(-113, "Undefined header; " + header)
                continue
            reply = getattr(self, name)(args)
            if query:
                replies.append(reply)
        return ";".join(replies)

    def interlock_close(self, args):
        a = self.axis(args[0] if args else "")
        if a:
            a.interlock_closed = True

    def interlock_open(self, args):
        a = self.axis(args[0] if args else "")
        if a:
            a.interlock_closed = False
            a.position_mode = False

    def interlock_reset(self, args):
        self.errors.clear()

    def mode_position(self, args):
        a = self.axis(args[0] if args else "")
        if not a:
            return
        if not a.interlock_closed:
            self.error(-221, "Settings conflict; interlock open")
            return
        if not a.position_mode:
            a.position_mode = True
            a.demand = a.position

    def mode_off(self, args):
        a = self.axis(args[0] if args else "")
        if a:
            a.position_mode = False

    def demand_position(self, args):
        if len(args) != 2:
            self.error(-109, "Missing parameter")
            return
        n = args[0]
        a = self.axis(n)
        if not a:
            return
        try:
            value = float(args[1])
        except ValueError:
            self.error(-104, "Data type error; " + args[1])
            return
        lo, hi = LIMITS_DEG[self.axes.index(a)]
        if not lo <= value <= hi:
            self.error(-222, "Data out of range; demand %s beyond %g..%g" % (args[1], lo, hi))
            return
        if not (a.interlock_closed and a.position_mode):
            self.error(-221, "Settings conflict; axis %s not in position mode" % n)
            return
        a.demand = value

    def limit(self, args, attribute):
        if len(args) != 3 or args[0].upper() != "P":
            self.error(-109, "Missing parameter")
            return
        a = self.axis(args[1])
        try:
            value = float(args[2])
        except ValueError:
            self.error(-104, "Data type error; " + args[2])
            return
        if a and value > 0:
            setattr(a, attribute, value)
        elif a:
            self.error(-222, "Data out of range; " + args[2])

    def limit_rate(self, args):
        self.limit(args, "rate_limit")

    def limit_acceleration(self, args):
        self.limit(args, "accel_limit")

    def read_position(self, args):
        a = self.axis(args[0] if args else "")
        return "%.6f" % (a.position if a else 0.0)

    def read_rate(self, args):
        a = self.axis(args[0] if args else "")
        return "%.6f" % (a.rate if a else 0.0)

    def query_error(self, args):
        if not self.errors:
            return '0,"No error"'
        code, text = self.errors.pop(0)
        return '%d,"%s"' % (code, text)


class Rig:
    def __init__(self):
        self.controller = Controller()
        self.iron = False
        self.rng = random.Random(20261224)
        self.field = lab_field()

    def tick(self, dt):
        for a in self.controller.axes:
            a.step(dt)

    def reading(self):
        att = [a.position for a in self.controller.axes]
        h = matvec(sensor_from_lab(*att), self.field)
        if self.iron:
            h = [x + y for x, y in zip(matvec(IRON_S, h), IRON_H)]
        h = [x + y for x, y in zip(matvec(SENSOR_A, h), SENSOR_B)]
        return [round((x + self.rng.gauss(0, NOISE_NT)) / RESOLUTION_NT) * RESOLUTION_NT
                for x in h]


async def serve_controller(rig, reader, writer):
    try:
        while True:
            raw = await reader.readline()
            if not raw:
                break
            reply = rig.controller.line(raw.decode("ascii", "replace").strip("\r\n"))
            if reply:
                writer.write((reply + "\n").encode())
                await writer.drain()
    except (ConnectionError, asyncio.IncompleteReadError, asyncio.CancelledError):
        pass
    finally:
        writer.close()


async def serve_fluxgate(rig, reader, writer):
    try:
        next_at = time.monotonic()
        while True:
            x, y, z = rig.reading()
            writer.write(("%.1f,%.1f,%.1f\r\n" % (x, y, z)).encode())
            await writer.drain()
            next_at += 1.0 / RATE_HZ
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
    except (ConnectionError, asyncio.CancelledError):
        pass
    finally:
        writer.close()


async def motion(rig):
    last = time.monotonic()
    while True:
        await asyncio.sleep(0.002)
        now = time.monotonic()
        rig.tick(now - last)
        last = now


async def operator(rig):
    loop = asyncio.get_running_loop()
    while True:
        line = await loop.run_in_executor(None, sys.stdin.readline)
        if not line:
            return
        if line.strip() == "iron on":
            rig.iron = True
        elif line.strip() == "iron off":
            rig.iron = False
        print(json.dumps({"ok": line.strip()}), flush=True)


async def main():
    rig = Rig()
    table = await asyncio.start_server(lambda r, w: serve_controller(rig, r, w), "127.0.0.1", 0)
    flux = await asyncio.start_server(lambda r, w: serve_fluxgate(rig, r, w), "127.0.0.1", 0)
    mover = asyncio.ensure_future(motion(rig))
    print(json.dumps({
        "acutrol_port": table.sockets[0].getsockname()[1],
        "fluxgate_port": flux.sockets[0].getsockname()[1],
        "field_nT": FIELD_NT,
        "truth": {"sensor_matrix": SENSOR_A, "offset_nT": SENSOR_B,
                  "iron_matrix": IRON_S, "iron_nT": IRON_H},
    }), flush=True)
    await operator(rig)
    mover.cancel()
    table.close()
    flux.close()


if __name__ == "__main__":
    asyncio.run(main())
