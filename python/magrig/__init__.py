"""Client for magrigd, the magnetometer calibration rig daemon (docs/api.md).

Standard library only. One JSON object per line over a Unix socket or TCP; every request carries
an id and gets the reply with that id; events that arrive meanwhile are kept for `events()`.
Quantities carry their unit in their name: ``offset_nT``, ``attitude_deg``, ``t_s``.
"""
from __future__ import annotations

import collections
import json
import socket
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Deque, Dict, Iterator, List, Optional, Sequence, Tuple, TypeVar

__all__ = [
    "connect", "Client", "MagrigError", "UnusableDaemonError", "Event", "Calibration", "Result", "Job", "Pose",
    "Reading",
]
__version__ = "0.1.0"

Vector3 = Tuple[float, float, float]
Matrix3 = Tuple[Vector3, Vector3, Vector3]

ENDED = ("done", "failed", "aborted", "interrupted")

PROTO_MAJOR = 2
# What the client accepts from the server, which it does not trust (docs/api.md, Clients):
MAX_LINE_BYTES = 16 << 20  # one message; magrigd's own per-client limit is 8 MiB by default
MAX_PARSE_COST_BYTES = 96 << 20  # what one message may cost once parsed, estimated before
READINGS_PER_PAGE = 5000  # readings(): pages of EXPORT raw well within MAX_PARSE_COST_BYTES
MAX_QUEUED_EVENTS = 4096  # events kept while a reply is awaited
MAX_QUEUED_EVENT_BYTES = 8 << 20

T = TypeVar("T")


class MagrigError(Exception):
    """magrigd answered with ERROR: ``code`` is stable for scripts, ``message`` is for people."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class UnusableDaemonError(ConnectionError):
    """magrigd cannot be used: it closed the connection, or what it sent is not docs/api.md's
    protocol (not JSON, not an object with a class, fields of the wrong type, another proto_major,
    a line or a backlog of events over the limits). The connection is closed."""


def _parse_cost_bytes(line: bytes) -> int:
    # From C-speed counts (brackets, commas and colons inside strings count too): a value 64
    # bytes, an object member 224 more (measured: about 215 for a distinct key, its str, the
    # dict's entry and json's memo of keys, with the dicts' growth; repeated keys cost less),
    # the line's bytes once.
    values = line.count(b",") + line.count(b"[") + line.count(b"{") + 1
    return 64 * values + 224 * line.count(b":") + len(line)


def _shape(what: str, build: Callable[[], T]) -> T:
    """build() from a reply; a field missing or of the wrong type is an unusable daemon."""
    try:
        return build()
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as e:
        raise UnusableDaemonError(
            f"magrigd's {what} is not docs/api.md's shape ({type(e).__name__}: {e})") from None


def _vec(v: Any) -> Vector3:
    if not isinstance(v, list) or len(v) != 3:
        raise TypeError(f"{_brief(v)} is not a list of 3 numbers")
    return (_num(v[0]), _num(v[1]), _num(v[2]))


def _matrix(v: Any) -> Matrix3:
    if not isinstance(v, list) or len(v) != 3:
        raise TypeError(f"{_brief(v)} is not a 3×3 matrix")
    return (_vec(v[0]), _vec(v[1]), _vec(v[2]))


# Conversions that refuse what JSON's other types would silently turn into (float("12"),
# int(True), bool("no")): a wrong type is a malformed reply.
def _num(v: Any) -> float:
    if type(v) not in (int, float):
        raise TypeError(f"{_brief(v)} is not a number")
    return float(v)


def _int(v: Any) -> int:
    if type(v) is not int:
        raise TypeError(f"{_brief(v)} is not an integer")
    return v


def _str(v: Any) -> str:
    if not isinstance(v, str):
        raise TypeError(f"{_brief(v)} is not a string")
    return v


def _bool(v: Any) -> bool:
    if not isinstance(v, bool):
        raise TypeError(f"{_brief(v)} is not true or false")
    return v


def _list(v: Any) -> List[Any]:
    if not isinstance(v, list):
        raise TypeError(f"{_brief(v)} is not an array")
    return v


def _brief(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _dict(v: Any) -> Dict[str, Any]:
    if not isinstance(v, dict):
        raise TypeError(f"{_brief(v)} is not an object")
    return v


@dataclass(frozen=True)
class Calibration:
    """One session's fit: corrected = matrix · (raw − offset_nT), in nT."""

    method: str
    offset_nT: Vector3
    matrix: Matrix3
    field_nT: float
    field_convention: str  # "det1" or "reference"
    residual_rms_nT: float
    noise_nT: float
    offset_sd_nT: Optional[Vector3]
    warnings: List[Tuple[str, str]]  # (code, message)
    usable: bool
    rejected_poses: List[int]  # 0-based indices of the observations rejected as outliers
    raw: Dict[str, Any] = field(repr=False)

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "Calibration":
        sd = _dict(j.get("sd", {}))
        warnings = [(_str(w.get("code", "")), _str(w.get("message", ""))) if isinstance(w, dict)
                    else ("note", _str(w)) for w in j.get("warnings", [])]
        return Calibration(
            method=_str(j["method"]), offset_nT=_vec(j["offset_nT"]),
            matrix=_matrix(j["matrix"]),
            field_nT=_num(j["field_nT"]), field_convention=_str(j.get("field_convention", "")),
            residual_rms_nT=_num(j.get("residual_rms_nT", 0.0)),
            noise_nT=_num(j.get("noise_nT", 0.0)),
            offset_sd_nT=_vec(sd["offset_nT"]) if sd.get("available") else None,
            warnings=warnings, usable=_bool(_dict(j.get("summary", {})).get("usable", True)),
            rejected_poses=[_int(i) for i in j.get("rejected", [])], raw=j)

    def apply(self, raw_nT: Any) -> Any:
        """corrected = W·(raw − b). A 3-vector gives a tuple; with numpy, an (n, 3) array gives
        an (n, 3) array."""
        try:
            import numpy as np  # optional
        except ImportError:
            np = None
        if np is not None and isinstance(raw_nT, np.ndarray):
            return (raw_nT - np.asarray(self.offset_nT)) @ np.asarray(self.matrix).T
        d = [float(raw_nT[k]) - self.offset_nT[k] for k in range(3)]
        return tuple(sum(self.matrix[i][k] * d[k] for k in range(3)) for i in range(3))


@dataclass(frozen=True)
class Result:
    sessions: Dict[str, Calibration]  # "without_iron", "with_iron"
    fit_errors: Dict[str, Tuple[str, str]]  # session -> (code, message)
    comparison: Optional[Dict[str, Any]]  # the paper's Table 5 (docs/api.md)
    # A job of several sensors: each one's own fits and Table 5 by id (the fields above are then
    # the first sensor still answering); empty for a job of one sensor.
    sensors: Dict[str, "Result"] = field(default_factory=dict)
    failed: str = ""  # of one sensor of several: where and why it stopped answering
    serial: str = ""  # the unit's serial, "" when unknown
    serial_source: str = ""  # "instrument" (it said so) or "spec" (spec.sensors.ID.serial)


@dataclass(frozen=True)
class Pose:
    session: str
    phase: str
    pose: int  # from 1, as in events
    attitude_deg: Vector3  # yaw, pitch, roll (the encoders')
    field_nT: Vector3  # mean of the kept readings
    spread_nT: float
    samples: int
    rejected: int
    sensor: str = "m0"  # the configured sensor's id


@dataclass(frozen=True)
class Job:
    job: int
    state: str
    reason: str
    spec: Dict[str, Any]
    poses: List[Pose]
    samples_stored: int
    result: Optional[Result]
    created_s: float
    updated_s: float


@dataclass(frozen=True)
class Reading:
    session: str
    phase: str
    pose: int
    t_s: float  # Unix time of receipt
    attitude_deg: Vector3
    field_nT: Vector3
    rejected: bool  # left out of the pose's mean as a spike
    sensor: str = "m0"  # the sensor's id (a fixture of several: `magnetometers`)


@dataclass(frozen=True)
class Event:
    kind: str  # "state", "pose", "operator", "alarm", "reset", "progress", …
    job: Optional[int]
    raw: Dict[str, Any] = field(repr=False)

    @property
    def state(self) -> Optional[str]:
        return self.raw.get("state")

    @property
    def prompt(self) -> Optional[str]:
        """The operator step this event asks for (a job that waits for CONFIRM), else None."""
        if self.raw.get("operator_steps") == "auto":
            return None
        if self.kind == "operator" or (self.kind == "state" and self.state == "awaiting_operator"):
            return self.raw.get("prompt")
        return None

    @property
    def ended(self) -> bool:
        return self.kind == "state" and self.state in ENDED

    @property
    def field_nT(self) -> Optional[Vector3]:
        return _vec(self.raw["field_nT"]) if "field_nT" in self.raw else None

    @property
    def time_s(self) -> Optional[float]:
        return self.raw.get("time")


def _result(j: Optional[Dict[str, Any]], nested: bool = False) -> Optional[Result]:
    if not j:
        return None if not nested else Result({}, {}, None)
    j = _dict(j)
    comparison = j.get("comparison")
    return Result(
        sessions={k: Calibration.from_json(_dict(v))
                  for k, v in _dict(j.get("sessions", {})).items()},
        fit_errors={k: (_str(_dict(v).get("code", "")), _str(v.get("message", "")))
                    for k, v in _dict(j.get("fit_errors", {})).items()},
        comparison=None if comparison is None else _dict(comparison),
        # one level only: a sensor's result holds no sensors of its own
        sensors={} if nested else {_str(k): _result(_dict(v), nested=True)
                                   for k, v in _dict(j.get("sensors", {})).items()},
        failed=_str(j.get("failed", "")),
        serial=_str(j.get("serial", "")),
        serial_source=_str(j.get("serial_source", "")))


@dataclass(frozen=True)
class UnitCalibration:
    """One calibration of a unit in the store (HISTORY)."""
    job: int
    sensor: str  # its id in that job
    state: str
    updated: float  # Unix time
    sessions: Dict[str, Dict[str, Any]]  # session -> {method, offset_nT, field_nT, residual_rms_nT}
    raw: Dict[str, Any]


class Client:
    """A connection to magrigd. Use :func:`connect`."""

    def __init__(self, sock: socket.socket, token: Optional[str], timeout_s: float):
        self._sock = sock
        self._token = token
        self._timeout_s = timeout_s
        self._buffer = bytearray()
        self._start = 0  # bytes of _buffer already framed (dropped in bulk, not per line)
        self._events: Deque[Tuple[Dict[str, Any], int]] = collections.deque()
        self._event_bytes = 0
        self._broken: Optional[str] = None
        self._last_line_bytes = 0
        self._next_id = 1
        hello = self._read(time.monotonic() + timeout_s)
        if hello is None:
            raise self._fail(f"no HELLO from magrigd within {timeout_s} s")
        if hello["class"] != "HELLO":
            raise self._fail(f"no HELLO from magrigd: the first message is {hello['class']!r}")
        major = hello.get("proto_major")
        if type(major) is not int:
            raise self._fail(f"magrigd's HELLO carries no integer proto_major ({major!r})")
        if major != PROTO_MAJOR:
            raise self._fail(f"magrigd's HELLO says proto_major {major}; this client speaks "
                             f"{PROTO_MAJOR} (use the client of its release)")
        self.hello = hello

    # -- plumbing -----------------------------------------------------------------------------
    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _fail(self, why: str) -> UnusableDaemonError:
        """The connection is unusable from now on: closed, and every call raises the reason."""
        if self._broken is None:
            self._broken = why
            self._sock.close()
        return UnusableDaemonError(self._broken)

    def _read(self, deadline: float) -> Optional[Dict[str, Any]]:
        """The next message: a dict with a str "class"; None when the deadline passes."""
        if self._broken is not None:
            raise UnusableDaemonError(self._broken)
        while True:
            nl = self._buffer.find(b"\n", self._start)
            if nl >= 0:
                line = bytes(self._buffer[self._start:nl])
                self._start = nl + 1
                self._last_line_bytes = len(line)
                if not line.strip():
                    continue
                return self._decode(line)
            del self._buffer[:self._start]  # what remains is the start of one line
            self._start = 0
            if len(self._buffer) > MAX_LINE_BYTES:
                raise self._fail(f"magrigd sent a line longer than {MAX_LINE_BYTES >> 20} MiB")
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(min(1 << 16, MAX_LINE_BYTES + 1 - len(self._buffer)))
            except socket.timeout:
                return None
            except OSError as e:
                raise self._fail(f"reading from magrigd: {e}") from None
            if not chunk:
                raise self._fail("magrigd closed the connection")
            self._buffer += chunk

    def _decode(self, line: bytes) -> Dict[str, Any]:
        cost = _parse_cost_bytes(line)
        if cost > MAX_PARSE_COST_BYTES:
            raise self._fail(f"magrigd sent a message that would take about {cost >> 20} MiB "
                             f"once parsed (the limit is {MAX_PARSE_COST_BYTES >> 20} MiB)")
        start = line[:60].decode("ascii", "replace")
        try:
            m = json.loads(line)
        except (ValueError, RecursionError) as e:  # UnicodeDecodeError is a ValueError
            raise self._fail(f"magrigd sent a line that is not JSON ({type(e).__name__}): "
                             f"{start!r}") from None
        if not isinstance(m, dict):
            raise self._fail(f"magrigd sent JSON that is not an object: {start!r}")
        if not isinstance(m.get("class"), str):
            raise self._fail(f"magrigd sent an object without a str \"class\": {start!r}")
        return m

    def _shape(self, what: str, build: Callable[[], T]) -> T:
        try:
            return _shape(what, build)
        except UnusableDaemonError as e:
            raise self._fail(str(e)) from None

    def request(self, message: Dict[str, Any], timeout_s: Optional[float] = None) -> Dict[str, Any]:
        """Sends a request and returns its reply; raises MagrigError for an ERROR reply,
        UnusableDaemonError when magrigd cannot be used, TimeoutError when no reply comes."""
        if self._broken is not None:
            raise UnusableDaemonError(self._broken)
        message = dict(message, id=self._next_id)
        self._next_id += 1
        if self._token:
            message["token"] = self._token
        try:
            self._sock.sendall(json.dumps(message).encode() + b"\n")
        except OSError as e:
            raise self._fail(f"sending to magrigd: {e}") from None
        deadline = time.monotonic() + (timeout_s or self._timeout_s)
        while True:
            m = self._read(deadline)
            if m is None:
                raise TimeoutError(f"no reply to {message['class']} within "
                                   f"{timeout_s or self._timeout_s} s")
            if m["class"] == "EVENT":
                size = self._last_line_bytes
                if (len(self._events) >= MAX_QUEUED_EVENTS
                        or self._event_bytes + size > MAX_QUEUED_EVENT_BYTES):
                    raise self._fail(f"magrigd sent more than {len(self._events)} events "
                                     f"({self._event_bytes >> 10} KiB) without the reply awaited")
                self._events.append((m, size))
                self._event_bytes += size
                continue
            if m.get("id") != message["id"]:
                continue
            if m["class"] == "ERROR":
                code, text = m.get("code", "error"), m.get("message", "")
                if not isinstance(code, str) or not isinstance(text, str):
                    raise self._fail("magrigd sent an ERROR whose code or message is not a str")
                raise MagrigError(code, text)
            return m

    # -- requests -----------------------------------------------------------------------------
    def status(self) -> Dict[str, Any]:
        return self.request({"class": "STATUS"})

    def submit(self, spec: Dict[str, Any]) -> int:
        """Queues a job (docs/api.md, Job spec); returns its number."""
        r = self.request({"class": "SUBMIT", "spec": spec})
        return self._shape("SUBMIT reply", lambda: _int(r["job"]))

    def job(self, job: int) -> Job:
        j = self.request({"class": "JOB", "job": job})

        def build() -> Job:
            poses = [Pose(_str(p["session"]), _str(p["phase"]), _int(p["pose"]),
                          _vec(p["attitude_deg"]), _vec(p["field_nT"]), _num(p["spread_nT"]),
                          _int(p["samples"]), _int(p["rejected"]), _str(p.get("sensor", "m0")))
                     for p in j.get("poses", [])]
            return Job(job=_int(j["job"]), state=_str(j["state"]), reason=_str(j.get("reason", "")),
                       spec=_dict(j["spec"]), poses=poses,
                       samples_stored=_int(j.get("samples_stored", 0)),
                       result=_result(j.get("result")), created_s=_num(j.get("created", 0)),
                       updated_s=_num(j.get("updated", 0)))
        return self._shape("JOB reply", build)

    def result(self, job: int, sensor: Optional[str] = None) -> Result:
        """The job's fits and Table 5, or one sensor's of a job of several (`sensor`, its id);
        MagrigError("no_result") when it has none yet, ("no_sensor") when the job has no such
        sensor."""
        j = self.job(job)
        if j.result is None:
            raise MagrigError("no_result", f"job {job} has no result (it is {j.state})")
        if sensor is None:
            return j.result
        if j.result.sensors:
            if sensor in j.result.sensors:
                return j.result.sensors[sensor]
            known = ", ".join(j.result.sensors)
        else:  # a job of one sensor: its result is the top level
            ids = list(_dict(j.spec.get("sensors", {})))
            if sensor in ids:
                return j.result
            known = ", ".join(ids) or "not recorded"
        raise MagrigError("no_sensor", f"job {job} has no sensor {sensor} (its sensors: {known})")

    def confirm(self, job: int) -> None:
        self.request({"class": "CONFIRM", "job": job})

    def abort(self, job: int) -> None:
        self.request({"class": "ABORT", "job": job})

    def resume(self, job: int) -> None:
        self.request({"class": "RESUME", "job": job})

    def estop(self) -> None:
        self.request({"class": "ESTOP"})

    def events(self, job: Optional[int] = None,
               timeout_s: Optional[float] = None) -> Iterator[Event]:
        """Watches the rig (or one job) and yields its events, starting, for a job, with its
        present state (a pending prompt included). Stops at a job's end only when the caller
        breaks; raises TimeoutError when nothing comes within ``timeout_s``."""
        watch: Dict[str, Any] = {"class": "WATCH", "enable": True}
        if job is not None:
            watch["job"] = job
        self.request(watch)
        while True:
            if self._events:
                m, size = self._events.popleft()
                self._event_bytes -= size
            else:
                deadline = time.monotonic() + (timeout_s if timeout_s is not None else 1e9)
                m = self._read(deadline)
                if m is None:
                    raise TimeoutError(f"no event within {timeout_s} s")
                if m.get("class") != "EVENT":
                    continue
            if job is not None and m.get("job") not in (None, job):
                continue
            yield self._shape("event", lambda: Event(
                kind=_str(m.get("event", "")),
                job=None if m.get("job") is None else _int(m["job"]), raw=m))

    def wait(self, job: int, timeout_s: Optional[float] = None) -> str:
        """Blocks until the job ends; returns its final state ("done", "failed", …)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        for e in self.events(job, timeout_s=timeout_s):
            if e.job == job and e.ended:
                return e.state or ""
            if deadline is not None and time.monotonic() > deadline:
                break
        raise TimeoutError(f"job {job} still running after {timeout_s} s")

    def export(self, job: int) -> str:
        """The poses as the CSV that `magrigctl fit` reads."""
        r = self.request({"class": "EXPORT", "job": job})
        return self._shape("EXPORT reply", lambda: _str(r["csv"]))

    def readings(self, job: int) -> Iterator[Reading]:
        """Every stored reading of the job, in the order read (EXPORT raw, page by page)."""
        after = 0
        while True:
            r = self.request({"class": "EXPORT", "job": job, "raw": True, "after": after,
                              "format": "json", "limit": READINGS_PER_PAGE})
            page: List[Reading] = self._shape("EXPORT raw reply", lambda: [
                Reading(_str(x["session"]), _str(x["phase"]), _int(x["pose"]), _num(x["t_s"]),
                        _vec(x["attitude_deg"]), _vec(x["field_nT"]), _bool(x["rejected"]),
                        _str(x.get("sensor", "m0")))
                for x in r["readings"]])
            yield from page
            more, next_after = self._shape("EXPORT raw reply", lambda: (
                _bool(r.get("more", False)), _int(r.get("next", after))))
            if not more:
                return
            if next_after <= after:
                raise self._fail(f"magrigd's EXPORT raw page after {after} did not move on")
            after = next_after

    def history(self, serial: str) -> List[UnitCalibration]:
        """Every calibration of the unit with this serial in the store, oldest first (HISTORY)."""
        r = self.request({"class": "HISTORY", "serial": serial})
        return self._shape("HISTORY reply", lambda: [
            UnitCalibration(_int(x["job"]), _str(x["sensor"]), _str(x["state"]),
                            _num(x["updated"]),
                            {_str(k): _dict(v) for k, v in _dict(x.get("sessions", {})).items()},
                            _dict(x))
            for x in _list(r["calibrations"])])

    def report(self, job: int) -> str:
        """The job's calibration report: one self-contained HTML file (docs/report.md)."""
        r = self.request({"class": "REPORT", "job": job}, timeout_s=60)
        return self._shape("REPORT reply", lambda: _str(r["html"]))

    def fit(self, samples: Sequence[Dict[str, float]], method: str = "ellipsoid") -> Calibration:
        """Fits readings without storing anything (FIT): [{bx_nT, by_nT, bz_nT, yaw_deg?, …}]."""
        r = self.request({"class": "FIT", "samples": list(samples), "method": method},
                         timeout_s=60)
        return self._shape("FIT reply", lambda: Calibration.from_json(r))

    def plan(self, count: int = 18, criterion: str = "d", model: str = "ellipsoid",
             **timing: Any) -> Dict[str, Any]:
        """Optimal attitudes for the daemon's rig (PLAN): {request, plan, compare}, each schedule
        with its attitudes in visiting order, sd per nT of noise and session time. `timing`:
        settle_s, samples_per_pose, discard_per_pose, restarts, seed."""
        msg: Dict[str, Any] = {"class": "PLAN", "count": count, "criterion": criterion,
                               "model": model}
        msg.update(timing)
        r = self.request(msg, timeout_s=60)
        return self._shape("PLAN reply", lambda: {
            "request": _dict(r["request"]), "plan": _dict(r["plan"]),
            "compare": _list(r["compare"])})


def connect(socket_path: Optional[str] = "/run/magrigd/magrigd.sock", *, tcp: Optional[str] = None,
            token: Optional[str] = None, token_file: Optional[str] = None,
            timeout_s: float = 10.0) -> Client:
    """Connects to magrigd's Unix socket, or to ``tcp="HOST:PORT"`` (control over TCP needs the
    token of api.tcp.token_file: ``token`` or ``token_file``)."""
    if token_file:
        with open(token_file) as f:
            token = f.readline().strip()
    if tcp:
        host, _, port = tcp.rpartition(":")
        sock = socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s)
    else:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(timeout_s)
        try:
            sock.connect(socket_path)
        except OSError:
            sock.close()
            raise
    try:
        return Client(sock, token, timeout_s)
    except BaseException:
        sock.close()
        raise
