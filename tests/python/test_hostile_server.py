"""The Python client against a server that is not magrigd, or a broken one (no daemon needed).

A fake server on one end of a socket pair sends arrays, numbers, wrong types, another protocol,
floods of events and endless lines; every call must end in UnusableDaemonError (a
ConnectionError), MagrigError or TimeoutError, never another exception. A seeded mutation loop
fuzzes the reply parsers from valid transcripts; peak memory is measured in a child process.
"""
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import unittest

import magrig

HELLO = b'{"class":"HELLO","release":"0.1.0","proto_major":2,"proto_minor":0}\n'
ALLOWED = (magrig.UnusableDaemonError, magrig.MagrigError, TimeoutError)


def serve(sock, script):
    """Runs script(send) on the server's end in a thread; send returns False once the client
    has gone."""
    def send(data):
        try:
            sock.sendall(data)
            return True
        except OSError:
            return False

    def run():
        try:
            script(send)
            sock.shutdown(socket.SHUT_WR)
            while sock.recv(65536):
                pass
        except OSError:
            pass
        finally:
            sock.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def client_for(lines, timeout_s=2.0):
    """A client whose server sends these byte strings, then closes its side."""
    ours, theirs = socket.socketpair()
    serve(theirs, lambda send: all(send(x) for x in lines))
    return magrig.Client(ours, None, timeout_s)


# Each method with a valid reply (ids from 1, as the client numbers them).
CALIBRATION = {"method": "ellipsoid", "offset_nT": [1.0, 2.0, 3.0],
               "matrix": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], "field_nT": 48000.0,
               "field_convention": "det1", "residual_rms_nT": 1.0, "noise_nT": 1.0,
               "sd": {"available": True, "offset_nT": [0.5, 0.5, 0.5]},
               "warnings": [{"code": "c", "message": "m"}], "summary": {"usable": True},
               "rejected": [3]}
CALLS = {
    "status": (lambda c: c.status(), {"class": "STATUS", "id": 1, "state": "idle"}),
    "submit": (lambda c: c.submit({"schedule": "paper-18"}),
               {"class": "SUBMIT", "id": 1, "job": 4}),
    "job": (lambda c: c.job(4),
            {"class": "JOB", "id": 1, "job": 4, "state": "done", "spec": {"schedule": []},
             "poses": [{"sensor": "a", "session": "with_iron", "phase": "calibration",
                        "pose": 1, "attitude_deg": [0, 0, 0], "field_nT": [1, 2, 3],
                        "spread_nT": 1.0, "samples": 20, "rejected": 0}], "samples_stored": 20,
             "result": {"sessions": {"with_iron": CALIBRATION},
                        "fit_errors": {"without_iron": {"code": "fit_error", "message": "x"}},
                        "comparison": {"rows": []},
                        "sensors": {"a": {"sessions": {"with_iron": CALIBRATION}},
                                    "b": {"sessions": {"with_iron": dict(
                                        CALIBRATION, offset_nT=[22.0, 22.0, 22.0])},
                                          "failed": "with_iron calibration pose 3: gone"}}},
             "created": 1.0, "updated": 2.0}),
    "export": (lambda c: c.export(4), {"class": "EXPORT", "id": 1, "csv": "a,b\n"}),
    "readings": (lambda c: list(c.readings(4)),
                 {"class": "EXPORT", "id": 1, "more": False, "next": 1, "readings": [
                     {"session": "with_iron", "phase": "calibration", "pose": 1, "t_s": 1.5,
                      "attitude_deg": [0, 0, 0], "field_nT": [1, 2, 3], "rejected": False}]}),
    "report": (lambda c: c.report(4), {"class": "REPORT", "id": 1, "html": "<p>"}),
    "history": (lambda c: c.history("HX-1"),
                {"class": "HISTORY", "id": 1, "serial": "HX-1", "calibrations": [
                    {"job": 4, "sensor": "a", "state": "done", "created": 1.0, "updated": 2.0,
                     "schedule_name": "paper-18", "serial_source": "instrument",
                     "sessions": {"with_iron": {"method": "ellipsoid",
                                                "offset_nT": [1, 2, 3], "field_nT": 46000.0,
                                                "residual_rms_nT": 1.0}}}]}),
    "fit": (lambda c: c.fit([{"bx_nT": 1, "by_nT": 2, "bz_nT": 3}]),
            dict(CALIBRATION, **{"class": "FIT", "id": 1})),
    "plan": (lambda c: c.plan(), {"class": "PLAN", "id": 1, "request": {}, "plan": {},
                                  "compare": []}),
    "events": (lambda c: [e.field_nT for _, e in zip(range(2), c.events(4))],
               {"class": "WATCH", "id": 1}),
}
EVENTS = (b'{"class":"EVENT","event":"pose","job":4,"field_nT":[1,2,3]}\n'
          b'{"class":"EVENT","event":"state","job":4,"state":"done"}\n')


def transcript(name):
    reply = json.dumps(CALLS[name][1]).encode() + b"\n"
    return HELLO + reply + (EVENTS if name == "events" else b"")


class HostileServer(unittest.TestCase):
    def call(self, name, data):
        """The call on a server sending data; what it raised, or None."""
        try:
            c = client_for([data])
        except ALLOWED as e:
            return e
        try:
            CALLS[name][0](c)
        except ALLOWED as e:
            return e
        finally:
            c.close()
        return None

    def test_valid_transcripts_are_read(self):
        # The checks do not refuse what magrigd sends.
        for name in CALLS:
            self.assertIsNone(self.call(name, transcript(name)), name)

    def test_one_sensors_result_of_a_job_of_several(self):
        # Issue 26: result(job, sensor) is that sensor's own; an id the job lacks is named.
        c = client_for([transcript("job")])
        b = c.result(4, sensor="b")
        self.assertEqual(b.sessions["with_iron"].offset_nT, (22.0, 22.0, 22.0))
        self.assertEqual(b.failed, "with_iron calibration pose 3: gone")
        c.close()
        c = client_for([transcript("job")])
        with self.assertRaises(magrig.MagrigError) as e:
            c.result(4, sensor="c")
        self.assertEqual(e.exception.code, "no_sensor")
        self.assertIn("its sensors: a, b", e.exception.message)
        c.close()
        c = client_for([transcript("job")])
        self.assertEqual(c.job(4).poses[0].sensor, "a")
        c.close()
        c = client_for([transcript("history")])
        h = c.history("HX-1")
        self.assertEqual([(x.job, x.sensor, x.state) for x in h], [(4, "a", "done")])
        self.assertEqual(h[0].sessions["with_iron"]["residual_rms_nT"], 1.0)
        c.close()

    def test_a_hello_that_is_not_magrigds_is_an_unusable_daemon(self):
        # The client before this change raised AttributeError on [1,2,3] and accepted 99.
        for hello in (b"[1,2,3]", b"42", b'"HELLO"', b"null", b'{"class":7}', b"not json",
                      b"\xff\xfe{}", b'{"class":"JOB"}', b'{"class":"HELLO","proto_major":99}',
                      b'{"class":"HELLO","proto_major":"2"}', b'{"class":"HELLO"}',
                      b'{"class":"HELLO","proto_major":1}',  # before the one attitude encoding
                      b'{"class":"HELLO","proto_major":true}', b"[" * 100000):
            with self.assertRaises(magrig.UnusableDaemonError, msg=hello[:40]):
                client_for([hello + b"\n"])

    def test_replies_of_the_wrong_shape_are_an_unusable_daemon(self):
        bad = {
            "job": [{"state": 5}, {"poses": 3}, {"poses": [{"pose": "one"}]}, {"spec": []},
                    {"result": {"sessions": {"with_iron": {"offset_nT": [1]}}}},
                    {"result": {"sessions": []}}, {"result": {"fit_errors": {"a": 1}}}],
            "readings": [{"readings": [1, 2]}, {"readings": "all"}, {"more": "yes"},
                         {"more": True, "next": 0}],
            "export": [{"csv": 17}], "report": [{"html": ["<p>"]}], "submit": [{"job": "4"}],
            "history": [{"calibrations": {}}, {"calibrations": [{"job": "4"}]},
                        {"calibrations": [{"job": 4, "sensor": "a", "state": "done",
                                           "updated": 2.0, "sessions": []}]}],
            "fit": [{"matrix": [[1, 0], [0, 1]]}, {"field_nT": "48000"}],
            "plan": [{"plan": [1]}, {"compare": {}}],
        }
        for name, changes in bad.items():
            for change in changes:
                reply = dict(CALLS[name][1], **change)
                data = HELLO + json.dumps(reply).encode() + b"\n"
                e = self.call(name, data)
                self.assertIsInstance(e, magrig.UnusableDaemonError, f"{name} ← {change}: {e!r}")
        e = self.call("status", HELLO + b'{"class":"ERROR","id":1,"code":[],"message":{}}\n')
        self.assertIsInstance(e, magrig.UnusableDaemonError)
        # An ERROR of the right shape stays a MagrigError with its code.
        e = self.call("status", HELLO + b'{"class":"ERROR","id":1,"code":"busy","message":"m"}\n')
        self.assertIsInstance(e, magrig.MagrigError)
        self.assertEqual(e.code, "busy")

    def test_an_unusable_connection_stays_unusable(self):
        c = client_for([HELLO, b"[1]\n", b'{"class":"STATUS","id":2}\n'])
        with self.assertRaises(magrig.UnusableDaemonError) as first:
            c.status()
        with self.assertRaises(magrig.UnusableDaemonError) as second:
            c.status()
        self.assertEqual(str(first.exception), str(second.exception))

    def test_mutated_transcripts_raise_only_the_documented_errors(self):
        # A seeded fuzzer of the reply parsers: byte flips, deletions, insertions of JSON's
        # punctuation, truncations and type swaps of valid transcripts.
        rng = random.Random(20261220)
        pieces = [b"[", b"]", b"{", b"}", b'"', b",", b":", b"\\", b"\n", b"null", b"1e999",
                  b"-", b"\xc3", b"[]", b"{}", b'"x"', b"true", b"0.5"]
        names = list(CALLS)
        runs = 0
        for _ in range(3000):
            name = rng.choice(names)
            data = bytearray(transcript(name))
            for _ in range(rng.randint(1, 4)):
                at = rng.randrange(len(data))
                op = rng.randrange(4)
                if op == 0:
                    data[at] = rng.randrange(256)
                elif op == 1:
                    del data[at:at + rng.randint(1, 8)]
                elif op == 2:
                    data[at:at] = rng.choice(pieces)
                else:
                    del data[at:]
                if not data:
                    data = bytearray(b"\n")
            try:
                self.call(name, bytes(data))
            except Exception as e:  # anything not documented fails, with the input
                self.fail(f"{name} ← {bytes(data)!r}: {type(e).__name__}: {e}")
            runs += 1
        self.assertEqual(runs, 3000)


CHILD = r"""
import socket, sys, magrig
def peak_kB():  # this process' own high-water mark since exec (/proc: VmHWM)
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmHWM:"))
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect(sys.argv[1])
try:
    magrig.Client(s, None, 30.0).job(1)
    print(peak_kB(), "read")
except magrig.UnusableDaemonError as e:
    print(peak_kB(), "unusable:", e)
    sys.exit(4)
"""


class HostileServerMemory(unittest.TestCase):
    """Peak memory of a client process (its own VmHWM) against floods and endless lines; the
    client before this change grew to 890 MB."""

    LIMIT_KB = 100 * 1024

    def run_child(self, script):
        with tempfile.TemporaryDirectory(prefix="magrig-pyhs-") as d:
            path = os.path.join(d, "s.sock")
            listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            listener.bind(path)
            listener.listen(1)
            child = subprocess.Popen([sys.executable, "-c", CHILD, path],
                                     stdout=subprocess.PIPE, text=True)
            conn, _ = listener.accept()
            server = serve(conn, script)
            out = child.stdout.read()
            child.stdout.close()
            rc = child.wait()
            server.join(30)
            listener.close()
            peak_kB, _, message = out.strip().partition(" ")
            print(f"python client: exit {rc}, peak {int(peak_kB) / 1024:.1f} MiB: {message[:90]}")
            return rc, int(peak_kB), message

    def test_an_event_flood_ends_within_the_limit(self):
        block = (b'{"class":"EVENT","event":"pose","job":1,"session":"with_iron","pose":3,'
                 b'"total_nT":48012.5,"field_nT":[1,2,3]}\n') * 1000
        rc, rss, out = self.run_child(
            lambda send: send(HELLO) and all(send(block) for _ in range(100000)))
        self.assertEqual(rc, 4, out)
        self.assertIn("events", out)
        self.assertLess(rss, self.LIMIT_KB)

    def test_an_endless_line_ends_within_the_limit(self):
        chunk = b"a" * (1 << 20)
        rc, rss, out = self.run_child(
            lambda send: send(HELLO) and send(b'{"class":"JOB","id":1,"x":"')
            and all(send(chunk) for _ in range(100000)))
        self.assertEqual(rc, 4, out)
        self.assertIn("longer than 16 MiB", out)
        self.assertLess(rss, self.LIMIT_KB)

    def test_lines_at_the_parse_cost_limit_stay_within_the_limit(self):
        def members(n):
            return (b'{"class":"JOB","id":1,"pad":{' +
                    b",".join(b'"%d":0' % i for i in range(n)) + b"}}\n")

        def values(n):
            return b'{"class":"JOB","id":1,"pad":[' + b",".join([b"0"] * n) + b"]}\n"

        # Accepted lines reach job(), whose reply lacks the JOB's fields: not docs/api.md's
        # shape; refused ones are refused before parsing.
        for line, accepted in ((members(300000), True), (members(400000), False),
                               (values(1400000), True), (values(1700000), False)):
            rc, rss, out = self.run_child(lambda send, line=line: send(HELLO) and send(line))
            self.assertEqual(rc, 4, out)
            self.assertIn("shape" if accepted else "once parsed", out)
            self.assertLess(rss, self.LIMIT_KB, len(line))

    def test_a_full_page_of_readings_is_within_every_limit(self):
        # The largest page readings() asks for (READINGS_PER_PAGE) in docs/api.md's shape, with
        # the widest numbers a reading has.
        reading = (b'{"session":"without_iron","phase":"calibration","pose":%d,'
                   b'"t_s":1797000000.123456,"attitude_deg":[-359.99990000000003,'
                   b'-59.123400000000004,59.987600000000002],"field_nT":[-48123.456000000006,'
                   b'21345.678999999998,-39876.543000000005],"rejected":false}')
        page = (b'{"class":"EXPORT","id":1,"job":1,"raw":true,"more":false,"next":5000,'
                b'"readings":[' + b",".join(reading % (i // 20 + 1)
                                            for i in range(magrig.READINGS_PER_PAGE)) + b"]}\n")
        ours, theirs = socket.socketpair()
        serve(theirs, lambda send: send(HELLO) and send(page))
        with magrig.Client(ours, None, 10.0) as c:
            self.assertEqual(len(list(c.readings(1))), magrig.READINGS_PER_PAGE)


if __name__ == "__main__":
    unittest.main()
