"""The Python client against a real magrigd and magrig-sim, started here (free ports, temp dirs).

Run by ctest with MAGRIG_BIN_DIR set and PYTHONPATH holding python/. Its answers are checked
against an independent reader: `magrigctl` (C++) on the same daemon.
"""
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import unittest

import magrig

BIN = os.environ["MAGRIG_BIN_DIR"]
SRC = os.environ["MAGRIG_SOURCE_DIR"]


class Rig:
    """magrig-sim serve (ascii-line fluxgate) and a magrigd configured for it, TCP with a token."""

    TOKEN = "5e1f0c2a9b7d4e3f8a6c1b0d2e4f6a8c"

    def __init__(self, seed: int):
        self.dir = tempfile.TemporaryDirectory(prefix="magrig-py-")
        d = self.dir.name
        self.sim = subprocess.Popen(
            [f"{BIN}/magrig-sim", "serve", "--seed", str(seed), "--magnetometer-protocol",
             "ascii-line"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.ports = json.loads(self.sim.stdout.readline())
        with open(f"{d}/token", "w") as f:
            f.write(self.TOKEN + "\n")
        os.chmod(f"{d}/token", 0o600)
        config = {
            "api": {"unix_socket": f"{d}/magrigd.sock",
                    "tcp": {"enabled": True, "address": "127.0.0.1", "port": 0,
                            "token_file": f"{d}/token"}},
            "turntable": {"port": self.ports["modbus_tcp_port"], "axes": [
                {"min_deg": -360, "max_deg": 360, "rate_deg_per_s": 360,
                 "acceleration_deg_per_s2": 1500},
                {"min_deg": -60, "max_deg": 60, "rate_deg_per_s": 240,
                 "acceleration_deg_per_s2": 1200},
                {"min_deg": -60, "max_deg": 60, "rate_deg_per_s": 240,
                 "acceleration_deg_per_s2": 1200}]},
            "magnetometer": {"driver": "ascii-line", "transport": "tcp",
                             "port": self.ports["magnetometer_tcp_port"],
                             "poll_command": "D\r\n", "samples_per_pose": 8,
                             "discard_per_pose": 1},
            "store": {"path": f"{d}/magrigd.db"},
            "schedules_dir": f"{SRC}/config/schedules",
        }
        with open(f"{d}/magrigd.json", "w") as f:
            json.dump(config, f)
        self.daemon = subprocess.Popen([f"{BIN}/magrigd", "--config", f"{d}/magrigd.json"],
                                       stderr=subprocess.PIPE, text=True)
        self.log = []
        ready = threading.Event()
        self.tcp_port = None

        def drain():  # keeps the log flowing; notes the ports once magrigd listens on both
            for line in self.daemon.stderr:
                self.log.append(line)
                if "listening on tcp 127.0.0.1:" in line:
                    self.tcp_port = int(line.split("127.0.0.1:")[1].split()[0])
                if self.tcp_port and "listening on " + f"{d}/magrigd.sock" in "".join(self.log):
                    ready.set()
            ready.set()

        threading.Thread(target=drain, daemon=True).start()
        if not ready.wait(20) or self.daemon.poll() is not None:
            raise RuntimeError("magrigd did not start: " + "".join(self.log))
        self.socket = f"{d}/magrigd.sock"

    def sim_ctl(self, *words: str) -> str:
        return subprocess.run([f"{BIN}/magrig-sim", "ctl", "--port", str(self.ports["ctl_port"]),
                               *words], capture_output=True, text=True).stdout.strip()

    def magrigctl(self, *args: str) -> str:
        return subprocess.run([f"{BIN}/magrigctl", "--socket", self.socket, *args],
                              capture_output=True, text=True, check=True).stdout

    def close(self):
        self.daemon.terminate()
        self.daemon.wait(20)
        self.sim.stdin.close()
        self.sim.wait(20)
        self.sim.stdout.close()
        self.daemon.stderr.close()
        self.dir.cleanup()


SPEC = {"schedule": {"count": 12, "seed": 3},
        "validation": [{"yaw_deg": 20, "pitch_deg": 10}, {"yaw_deg": 250, "pitch_deg": 40}],
        "settle_s": 0.05}


class ClientAgainstDaemon(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.rig = Rig(seed=31)

    @classmethod
    def tearDownClass(cls):
        cls.rig.close()

    def test_a_job_from_submit_to_readings(self):
        rig = self.rig
        with magrig.connect(rig.socket) as c:
            self.assertEqual(c.hello["class"], "HELLO")
            job = c.submit(SPEC)
            prompts = []
            # An operator who is slow: wait() gives up long before the job ends, and says so.
            with self.assertRaises(TimeoutError):
                c.wait(job, timeout_s=0.5)
            for e in c.events(job, timeout_s=120):
                if e.prompt and e.prompt not in prompts:
                    prompts.append(e.prompt)
                    if "mount the iron block" in e.prompt:
                        self.assertEqual(rig.sim_ctl("iron", "on"), "OK iron on")
                    c.confirm(job)
                if e.ended:
                    self.assertEqual(e.state, "done", e.raw)
                    break
            self.assertEqual(len(prompts), 2, prompts)
            self.assertIn("remove the iron block", prompts[0])
            # The first event of a WATCH on a job is its present state: here, its end.
            first = next(c.events(job, timeout_s=10))
            self.assertEqual((first.kind, first.state, first.raw.get("snapshot")),
                             ("state", "done", True))
            self.assertEqual(c.wait(job, timeout_s=10), "done")

            result = c.result(job)
            self.assertEqual(set(result.sessions), {"without_iron", "with_iron"})
            # The same numbers as magrigctl (C++, its own JSON reading) gives.
            theirs = json.loads(rig.magrigctl("result", "--json", str(job)))
            for session, cal in result.sessions.items():
                for k in range(3):
                    self.assertEqual(cal.offset_nT[k], theirs["sessions"][session]["offset_nT"][k])
                self.assertIsNotNone(cal.offset_sd_nT)
                self.assertTrue(cal.usable)
            self.assertIsNotNone(result.comparison)
            # Table 5's rows and STATUS name an attitude as every reply does (proto_major 2):
            # [yaw, pitch, roll], though the spec gave the validation poses as objects.
            rows = result.comparison["rows"]
            self.assertEqual(len(rows), 2)
            for row, (yaw, pitch) in zip(rows, [(20, 10), (250, 40)]):
                self.assertEqual(len(row["attitude_deg"]), 3, row)
                self.assertAlmostEqual((row["attitude_deg"][0] - yaw + 180) % 360 - 180, 0, delta=0.1)
                self.assertAlmostEqual(row["attitude_deg"][1], pitch, delta=0.1)
            self.assertEqual(len(c.status()["turntable"]["attitude_deg"]), 3)
            # apply(): every calibration pose corrected onto the fitted sphere.
            j = c.job(job)
            self.assertEqual(len(j.poses), 2 * (12 + 2))
            for p in j.poses:
                if p.phase != "calibration":
                    continue
                cal = result.sessions[p.session]
                self.assertLess(abs(math.dist(cal.apply(p.field_nT), (0, 0, 0)) - cal.field_nT),
                                5.0)
            # readings(): every stored reading; each pose's mean is its kept readings' mean.
            readings = list(c.readings(job))
            self.assertEqual(len(readings), j.samples_stored)
            self.assertEqual({r.sensor for r in readings}, {"m0"})  # `magnetometer`: one, m0
            for p in j.poses:
                kept = [r.field_nT for r in readings
                        if (r.session, r.phase, r.pose) == (p.session, p.phase, p.pose)
                        and not r.rejected]
                self.assertEqual(len(kept), p.samples)
                for k in range(3):
                    self.assertAlmostEqual(sum(x[k] for x in kept) / len(kept), p.field_nT[k],
                                           delta=2e-3)
            self.assertIn("session,phase,pose", c.export(job))
            self.assertIn("<title>magrig calibration report", c.report(job))
            # FIT: the exported poses fit offline to the daemon's own calibration.
            samples = [{"bx_nT": p.field_nT[0], "by_nT": p.field_nT[1], "bz_nT": p.field_nT[2]}
                       for p in j.poses if p.session == "without_iron" and p.phase == "calibration"]
            offline = c.fit(samples)
            for k in range(3):
                self.assertAlmostEqual(offline.offset_nT[k],
                                       result.sessions["without_iron"].offset_nT[k], delta=0.05)

    def test_plan_is_magrigctls(self):
        # PLAN through the client is the reply `magrigctl plan --daemon --json` prints.
        with magrig.connect(self.rig.socket) as c:
            p = c.plan(count=10, restarts=2)
        ctl = json.loads(subprocess.run(
            [os.path.join(BIN, "magrigctl"), "--socket", self.rig.socket, "plan", "--daemon",
             "--json", "--count", "10", "--restarts", "2"],
            check=True, capture_output=True, text=True).stdout)
        self.assertEqual(p["plan"]["attitudes"], ctl["plan"]["attitudes"])
        self.assertEqual(len(p["plan"]["attitudes"]), 10)
        self.assertEqual([x["name"] for x in p["compare"]], [x["name"] for x in ctl["compare"]])
        with magrig.connect(self.rig.socket) as c:
            with self.assertRaises(magrig.MagrigError) as e:
                c.plan(count=5)
            self.assertEqual(e.exception.code, "bad_request")

    def test_errors_are_coded(self):
        with magrig.connect(self.rig.socket) as c:
            with self.assertRaises(magrig.MagrigError) as e:
                c.job(9999)
            self.assertEqual(e.exception.code, "not_found")
            with self.assertRaises(magrig.MagrigError) as e:
                c.submit({"schedule": [{"pitch_deg": 80}] * 20})
            self.assertIn("beyond the turntable's limits", e.exception.message)
        with self.assertRaises(OSError):
            magrig.connect(self.rig.socket + ".absent")

    def test_tcp_reads_freely_and_controls_only_with_the_token(self):
        tcp = f"127.0.0.1:{self.rig.tcp_port}"
        with magrig.connect(tcp=tcp) as c:
            self.assertIn("turntable", c.status())
            with self.assertRaises(magrig.MagrigError) as e:
                c.estop()
            self.assertEqual(e.exception.code, "permission_denied")
        with magrig.connect(tcp=tcp, token_file=f"{self.rig.dir.name}/token") as c:
            c.request({"class": "WATCH", "enable": True})  # before the alarm it waits for
            c.estop()  # accepted: the alarm is the daemon's answer
            alarm = next(e for e in c.events(timeout_s=10) if e.kind == "alarm")
            self.assertIn("ok", alarm.raw)
        with magrig.connect(self.rig.socket) as c:  # the rig back as it was
            c.request({"class": "RESET"})


class LiveCloudExample(unittest.TestCase):
    def test_pose_events_become_points(self):
        sys.path.insert(0, os.path.join(SRC, "python", "examples"))
        import live_cloud
        events = [magrig.Event("pose", 1, {"event": "pose", "session": "with_iron",
                                           "field_nT": [1.0, 2.0, 3.0]}),
                  magrig.Event("state", 1, {"event": "state", "state": "running"}),
                  magrig.Event("pose", 1, {"event": "pose", "session": "without_iron",
                                           "field_nT": [4.0, 5.0, 6.0]})]
        points = live_cloud.points_by_session(events)
        self.assertEqual(points, {"with_iron": [(1.0, 2.0, 3.0)],
                                  "without_iron": [(4.0, 5.0, 6.0)]})


if __name__ == "__main__":
    unittest.main()
