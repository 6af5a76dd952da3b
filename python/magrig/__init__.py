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
from typing import Any, Deque, Dict, Iterator, List, Optional, Sequence, Tuple

__all__ = [
    "connect", "Client", "MagrigError", "Event", "Calibration", "Result", "Job", "Pose",
    "Reading",
]
__version__ = "0.1.0"

Vector3 = Tuple[float, float, float]
Matrix3 = Tuple[Vector3, Vector3, Vector3]

ENDED = ("done", "failed", "aborted", "interrupted")


class MagrigError(Exception):
    """magrigd answered with ERROR: ``code`` is stable for scripts, ``message`` is for people."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


def _vec(v: Any) -> Vector3:
    return (float(v[0]), float(v[1]), float(v[2]))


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
        sd = j.get("sd", {})
        warnings = [(w.get("code", ""), w.get("message", "")) if isinstance(w, dict) else ("note", w)
                    for w in j.get("warnings", [])]
        return Calibration(
            method=j["method"], offset_nT=_vec(j["offset_nT"]),
            matrix=tuple(_vec(r) for r in j["matrix"]),  # type: ignore[arg-type]
            field_nT=float(j["field_nT"]), field_convention=j.get("field_convention", ""),
            residual_rms_nT=float(j.get("residual_rms_nT", 0.0)),
            noise_nT=float(j.get("noise_nT", 0.0)),
            offset_sd_nT=_vec(sd["offset_nT"]) if sd.get("available") else None,
            warnings=warnings, usable=bool(j.get("summary", {}).get("usable", True)),
            rejected_poses=list(j.get("rejected", [])), raw=j)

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


def _result(j: Optional[Dict[str, Any]]) -> Optional[Result]:
    if not j:
        return None
    return Result(
        sessions={k: Calibration.from_json(v) for k, v in j.get("sessions", {}).items()},
        fit_errors={k: (v.get("code", ""), v.get("message", ""))
                    for k, v in j.get("fit_errors", {}).items()},
        comparison=j.get("comparison"))


class Client:
    """A connection to magrigd. Use :func:`connect`."""

    def __init__(self, sock: socket.socket, token: Optional[str], timeout_s: float):
        self._sock = sock
        self._token = token
        self._timeout_s = timeout_s
        self._buffer = b""
        self._events: Deque[Dict[str, Any]] = collections.deque()
        self._next_id = 1
        hello = self._read(time.monotonic() + timeout_s)
        if hello is None or hello.get("class") != "HELLO":
            raise ConnectionError(f"no HELLO from magrigd (got {hello!r})")
        self.hello = hello

    # -- plumbing -----------------------------------------------------------------------------
    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _read(self, deadline: float) -> Optional[Dict[str, Any]]:
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(1 << 16)
            except socket.timeout:
                return None
            if not chunk:
                raise ConnectionError("magrigd closed the connection")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def request(self, message: Dict[str, Any], timeout_s: Optional[float] = None) -> Dict[str, Any]:
        """Sends a request and returns its reply; raises MagrigError for an ERROR reply."""
        message = dict(message, id=self._next_id)
        self._next_id += 1
        if self._token:
            message["token"] = self._token
        self._sock.sendall(json.dumps(message).encode() + b"\n")
        deadline = time.monotonic() + (timeout_s or self._timeout_s)
        while True:
            m = self._read(deadline)
            if m is None:
                raise TimeoutError(f"no reply to {message['class']} within "
                                   f"{timeout_s or self._timeout_s} s")
            if m.get("class") == "EVENT":
                self._events.append(m)
                continue
            if m.get("id") != message["id"]:
                continue
            if m.get("class") == "ERROR":
                raise MagrigError(m.get("code", "error"), m.get("message", ""))
            return m

    # -- requests -----------------------------------------------------------------------------
    def status(self) -> Dict[str, Any]:
        return self.request({"class": "STATUS"})

    def submit(self, spec: Dict[str, Any]) -> int:
        """Queues a job (docs/api.md, Job spec); returns its number."""
        return int(self.request({"class": "SUBMIT", "spec": spec})["job"])

    def job(self, job: int) -> Job:
        j = self.request({"class": "JOB", "job": job})
        poses = [Pose(p["session"], p["phase"], int(p["pose"]), _vec(p["attitude_deg"]),
                      _vec(p["field_nT"]), float(p["spread_nT"]), int(p["samples"]),
                      int(p["rejected"])) for p in j.get("poses", [])]
        return Job(job=int(j["job"]), state=j["state"], reason=j.get("reason", ""),
                   spec=j["spec"], poses=poses, samples_stored=int(j.get("samples_stored", 0)),
                   result=_result(j.get("result")), created_s=float(j.get("created", 0)),
                   updated_s=float(j.get("updated", 0)))

    def result(self, job: int) -> Result:
        """The job's fits and Table 5; MagrigError("no_result") when it has none yet."""
        j = self.job(job)
        if j.result is None:
            raise MagrigError("no_result", f"job {job} has no result (it is {j.state})")
        return j.result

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
                m = self._events.popleft()
            else:
                deadline = time.monotonic() + (timeout_s if timeout_s is not None else 1e9)
                m = self._read(deadline)
                if m is None:
                    raise TimeoutError(f"no event within {timeout_s} s")
                if m.get("class") != "EVENT":
                    continue
            if job is not None and m.get("job") not in (None, job):
                continue
            yield Event(kind=m.get("event", ""), job=m.get("job"), raw=m)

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
        return self.request({"class": "EXPORT", "job": job})["csv"]

    def readings(self, job: int) -> Iterator[Reading]:
        """Every stored reading of the job, in the order read (EXPORT raw, page by page)."""
        after = 0
        while True:
            r = self.request({"class": "EXPORT", "job": job, "raw": True, "after": after,
                              "format": "json"})
            for x in r["readings"]:
                yield Reading(x["session"], x["phase"], int(x["pose"]), float(x["t_s"]),
                              _vec(x["attitude_deg"]), _vec(x["field_nT"]), bool(x["rejected"]))
            if not r.get("more"):
                return
            after = int(r["next"])

    def report(self, job: int) -> str:
        """The job's calibration report: one self-contained HTML file (docs/report.md)."""
        return self.request({"class": "REPORT", "job": job}, timeout_s=60)["html"]

    def fit(self, samples: Sequence[Dict[str, float]], method: str = "ellipsoid") -> Calibration:
        """Fits readings without storing anything (FIT): [{bx_nT, by_nT, bz_nT, yaw_deg?, …}]."""
        return Calibration.from_json(
            self.request({"class": "FIT", "samples": list(samples), "method": method},
                         timeout_s=60))

    def plan(self, count: int = 18, criterion: str = "d", model: str = "ellipsoid",
             **timing: Any) -> Dict[str, Any]:
        """Optimal attitudes for the daemon's rig (PLAN): {request, plan, compare}, each schedule
        with its attitudes in visiting order, sd per nT of noise and session time. `timing`:
        settle_s, samples_per_pose, discard_per_pose, restarts, seed."""
        msg: Dict[str, Any] = {"class": "PLAN", "count": count, "criterion": criterion,
                               "model": model}
        msg.update(timing)
        r = self.request(msg, timeout_s=60)
        return {k: r[k] for k in ("request", "plan", "compare")}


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
