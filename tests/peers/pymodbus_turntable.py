#!/usr/bin/env python3
"""A turntable served by pymodbus with a NON-default register map, as another lab's PLC might
have: globals at 200.., axis blocks at 300 + 32·n, int32 low word first, angles in 1e-3°.
Axes move linearly at 40°/s towards their set-points after a start command. Prints one JSON
line {"port": N} once it listens; exits when stdin closes. Used by tests/interop_test.cpp."""
import asyncio
import json
import sys
import time

from pymodbus.datastore import ModbusSequentialDataBlock, ModbusServerContext, ModbusSlaveContext
from pymodbus.server.async_io import ModbusTcpServer

G_CONTROL, G_STATUS, G_HEARTBEAT, G_TIMEOUT, G_VERSION = 200, 201, 202, 203, 204
AXIS_BASE, STRIDE = 300, 32
CONTROL, STATUS, ERROR, TARGET, ACTUAL, VEL, AVEL, ACC, SMIN, SMAX = 0, 1, 2, 4, 6, 8, 10, 12, 14, 16
LSB = 1e-3
RATE = 40.0


def to_words(v):
    u = int(round(v)) & 0xFFFFFFFF
    return [u & 0xFFFF, u >> 16]  # low word first


def from_words(w):
    u = w[0] | (w[1] << 16)
    return u - (1 << 32) if u & 0x80000000 else u


class Table(ModbusSequentialDataBlock):
    def __init__(self):
        super().__init__(0, [0] * 400)
        self.pos = [0.0, 0.0, 0.0]
        self.start_pos = [0.0, 0.0, 0.0]
        self.goal = [0.0, 0.0, 0.0]
        self.t0 = time.monotonic()
        super().setValues(G_VERSION, [7])

    def _update(self):
        t = time.monotonic() - self.t0
        all_in = True
        for n in range(3):
            d = self.goal[n] - self.start_pos[n]
            step = min(abs(d), RATE * t)
            self.pos[n] = self.start_pos[n] + (step if d >= 0 else -step)
            arrived = abs(self.pos[n] - self.goal[n]) < 1e-9
            all_in = all_in and arrived
            base = AXIS_BASE + STRIDE * n
            status = 1 | (0 if arrived else 2) | (4 if arrived else 0)
            super().setValues(base + STATUS, [status])
            super().setValues(base + ACTUAL, to_words(self.pos[n] / LSB))
        super().setValues(G_STATUS, [16 | (4 if all_in else 0)])

    def getValues(self, address, count=1):
        self._update()
        return super().getValues(address, count)

    def setValues(self, address, values):
        super().setValues(address, values)
        if address <= G_CONTROL < address + len(values) and values[G_CONTROL - address] & 8:
            self._update()
            self.start_pos = list(self.pos)
            self.goal = [from_words(super(Table, self).getValues(AXIS_BASE + STRIDE * n + TARGET, 2)) * LSB for n in range(3)]
            self.t0 = time.monotonic()
            super().setValues(G_CONTROL, [values[G_CONTROL - address] & ~8])


async def main():
    context = ModbusServerContext(slaves=ModbusSlaveContext(hr=Table(), zero_mode=True), single=True)
    server = ModbusTcpServer(context, address=("127.0.0.1", 0))
    task = asyncio.create_task(server.serve_forever())
    await server.serving
    print(json.dumps({"port": server.server.sockets[0].getsockname()[1]}), flush=True)
    await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
    task.cancel()


asyncio.run(main())
