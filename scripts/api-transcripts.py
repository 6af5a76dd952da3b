#!/usr/bin/env python3
"""Records docs/api.md's two socket transcripts against a real magrigd and magrig-sim.

    scripts/api-transcripts.py BUILD_DIR > /tmp/transcripts.txt

Starts `magrig-sim serve --magnetometer-protocol ascii-line` on free ports and magrigd with
config/magrigd-sim.json (its ports and paths replaced, in a temporary directory), plays each
transcript's requests and prints what was sent (`>`) and received (`<`) line by line, as the
daemon wrote it. A recording tool, not a test: it waits where an operator would.
"""
import json
import os
import socket
import subprocess
import sys
import tempfile
import time

SRC = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
JOB_SPEC = {"schedule": {"count": 9, "seed": 4}, "sessions": ["without_iron"],
            "samples_per_pose": 4, "settle_s": 0.1, "sensors": {"m0": {"serial": "FG-0042"}}}


class Conn:
    def __init__(self, path, prefix, keep=lambda m: True):
        self.sock = socket.socket(socket.AF_UNIX)
        self.sock.connect(path)
        self.file = self.sock.makefile("rb")
        self.prefix, self.keep = prefix, keep
        self.until(lambda m: m.get("class") == "HELLO")

    def send(self, message):
        line = json.dumps(message, separators=(",", ":"))
        print(f"{self.prefix}> {line}", flush=True)
        self.sock.sendall(line.encode() + b"\n")

    def until(self, done):
        while True:
            line = self.file.readline()
            if not line:
                raise SystemExit("magrigd closed the connection")
            m = json.loads(line)
            if self.keep(m):
                print(f"{self.prefix}< {line.decode().rstrip()}", flush=True)
            if done(m):
                return m

    def call(self, message, then=None):
        self.send(message)
        reply = self.until(lambda m: m.get("id") == message["id"] and m.get("class") != "EVENT")
        if then:
            self.until(then)
        return reply


def event(kind, **fields):
    return lambda m: m.get("class") == "EVENT" and m.get("event") == kind and all(
        m.get(k) == v for k, v in fields.items())


def first(c):
    c.call({"class": "VERSION", "id": 1})
    c.call({"class": "STATUS", "id": 2})
    c.call({"class": "WATCH", "id": 3})
    c.call({"class": "SUBMIT", "id": 4, "spec": JOB_SPEC}, event("operator", job=1))
    c.call({"class": "CONFIRM", "id": 5, "job": 1}, event("state", job=1, state="done"))
    c.call({"class": "WATCH", "id": 6, "enable": False})
    c.call({"class": "JOBS", "id": 7})
    c.call({"class": "JOB", "id": 8, "job": 1})
    c.call({"class": "EXPORT", "id": 9, "job": 1})
    c.call({"class": "FIT", "id": 10, "samples": [{"bx_nT": 1, "by_nT": 2, "bz_nT": 3}]})
    c.call({"class": "CONFIRM", "id": 11, "job": 1})
    c.call({"class": "RESUME", "id": 12, "job": 1})
    c.call({"class": "SUBMIT", "id": 13, "spec": {"schedule": [[0, 75, 0]]}})
    c.call({"class": "NOPE", "id": 14})
    c.call({"class": "ESTOP", "id": 15})
    c.call({"class": "HISTORY", "id": 16, "serial": "FG-0042"})


def second(socket_path):
    poses_seen = {}

    def keep(m):  # progress events, and pose events after the second of each job, left out
        if m.get("event") == "progress":
            return False
        if m.get("event") == "pose":
            poses_seen[m["job"]] = poses_seen.get(m["job"], 0) + 1
            return poses_seen[m["job"]] <= 2
        return True

    a = Conn(socket_path, "A", keep)
    a.call({"class": "STATUS", "id": 1})
    a.call({"class": "SUBMIT", "id": 2, "spec": JOB_SPEC})
    time.sleep(0.5)  # B attaches once the job waits for the operator
    b = Conn(socket_path, "B", keep)
    b.call({"class": "WATCH", "id": 1, "job": 1}, lambda m: m.get("snapshot"))
    b.call({"class": "CONFIRM", "id": 2, "job": 1}, lambda m: poses_seen.get(1) == 2)
    b.call({"class": "ESTOP", "id": 3}, event("state", job=1, state="aborted"))
    b.call({"class": "STATUS", "id": 4})
    b.call({"class": "SUBMIT", "id": 5, "spec": {"schedule": {"count": 9, "seed": 4},
                                                 "sessions": ["without_iron"]}})
    b.call({"class": "RESET", "id": 6}, event("reset"))
    b.call({"class": "SUBMIT", "id": 7, "spec": {"operator_steps": "auto", **JOB_SPEC}},
           event("state", job=2, state="done"))
    b.call({"class": "WATCH", "id": 8, "job": 1}, lambda m: m.get("snapshot"))


class Rig:
    def __init__(self, bin_dir):
        self.dir = tempfile.TemporaryDirectory()
        self.sim = subprocess.Popen(
            [f"{bin_dir}/magrig-sim", "serve", "--magnetometer-protocol", "ascii-line",
             "--modbus-port", "0", "--magnetometer-port", "0", "--ctl-port", "0"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        ports = json.loads(self.sim.stdout.readline())
        with open(f"{SRC}/config/magrigd-sim.json") as f:
            config = json.load(f)
        d = self.dir.name
        config["api"]["unix_socket"] = self.socket = f"{d}/magrigd.sock"
        config["turntable"]["port"] = ports["modbus_tcp_port"]
        config["magnetometer"]["port"] = ports["magnetometer_tcp_port"]
        config["store"]["path"] = f"{d}/magrigd.db"
        config["schedules_dir"] = f"{SRC}/config/schedules"
        with open(f"{d}/magrigd.json", "w") as f:
            json.dump(config, f)
        self.daemon = subprocess.Popen([f"{bin_dir}/magrigd", "--config", f"{d}/magrigd.json"],
                                       stderr=subprocess.DEVNULL)
        for _ in range(200):
            if os.path.exists(self.socket):
                return
            time.sleep(0.05)
        raise SystemExit("magrigd did not listen")

    def close(self):
        self.daemon.terminate()
        self.daemon.wait(20)
        self.sim.stdin.close()
        self.sim.wait(20)
        self.dir.cleanup()


def main():
    bin_dir = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else "build")
    rig = Rig(bin_dir)
    try:
        print("## the first transcript")
        first(Conn(rig.socket, ""))
    finally:
        rig.close()
    rig = Rig(bin_dir)
    try:
        print("## the second transcript")
        second(rig.socket)
    finally:
        rig.close()


if __name__ == "__main__":
    main()
