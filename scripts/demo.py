#!/usr/bin/env python3
"""The demo: first the calibration methods offline on simulated data, then the real flow —
magrig-sim (turntable over Modbus TCP, an FVM-400-style fluxgate on the ASCII-line protocol) and
magrigd in a temporary directory, the seed's paper-18 schedule with both sessions and the
paper-validation attitudes, the operator steps answered (the simulator's iron block mounted for
the with-iron session), and the paper's Table 5 printed. Both processes are stopped at the end."""
import json
import math
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

repo = Path(__file__).resolve().parent.parent
bin_dir = Path(sys.argv[1])
seed = sys.argv[2] if len(sys.argv) > 2 else "2026"
ctl, sim, magrigd = str(bin_dir / "magrigctl"), str(bin_dir / "magrig-sim"), str(bin_dir / "magrigd")


def run(*args, env=None):
    p = subprocess.run(args, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        sys.exit(f"demo: {' '.join(args)} failed ({p.returncode}): {p.stderr.strip()}")
    return p.stdout


def fit(csv, method, session, reference=None):
    args = [ctl, "fit", "--json", "--method", method, "--session", session, csv]
    if reference is not None:
        args[2:2] = ["--reference-field-nT", f"{reference:.3f}"]
    return json.loads(run(*args))


def offline(tmp):
    data, truth_file = f"{tmp}/data.csv", f"{tmp}/truth.json"
    Path(data).write_text(run(sim, "generate", "--seed", seed, "--readings", "4", "--truth", truth_file))
    truth = json.loads(Path(truth_file).read_text())
    t0 = truth["without_iron"]
    print("1. The methods, offline (magrig-sim generate → magrigctl fit): 18 spread attitudes, 1 nT noise,")
    print("   4 readings per pose, without iron; det1 convention (det W = 1)\n")
    print(f"   {'method':<10} {'offset x':>9} {'offset y':>9} {'offset z':>9} {'sd z':>6} {'field_nT':>10} {'rms_nT':>7}")
    print(f"   {'truth':<10} {t0['offset_nT'][0]:9.2f} {t0['offset_nT'][1]:9.2f} {t0['offset_nT'][2]:9.2f} {'':>6} "
          f"{t0['field_det1_nT']:10.2f}")
    for method in ("paper", "ellipsoid", "vector"):
        f = fit(data, method, "without_iron")
        sd = f["sd"].get("offset_nT", [0, 0, 0])
        print(f"   {method:<10} {f['offset_nT'][0]:9.2f} {f['offset_nT'][1]:9.2f} {f['offset_nT'][2]:9.2f} {sd[2]:6.2f} "
              f"{f['field_nT']:10.2f} {f['residual_rms_nT']:7.2f}"
              + (f"   inclination {f['inclination_deg']:.3f}°" if method == "vector" else ""))
    print()


def rig(tmp):
    print("2. The rig: magrig-sim serve + magrigd, paper-18 with both sessions, paper-validation\n")
    s = subprocess.Popen([sim, "serve", "--seed", seed, "--magnetometer-protocol", "ascii-line", "--truth", f"{tmp}/rig-truth.json"],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    ports = json.loads(s.stdout.readline())
    config = json.loads((repo / "config" / "magrigd-sim.json").read_text())
    config["turntable"]["port"] = ports["modbus_tcp_port"]
    config["magnetometer"]["port"] = ports["magnetometer_tcp_port"]
    config["api"]["unix_socket"] = f"{tmp}/magrigd.sock"
    config["store"]["path"] = f"{tmp}/magrigd.db"
    config["schedules_dir"] = str(repo / "config" / "schedules")
    Path(f"{tmp}/magrigd.json").write_text(json.dumps(config, indent=2))
    d = subprocess.Popen([magrigd, "--config", f"{tmp}/magrigd.json"], stderr=subprocess.PIPE, text=True)
    ready = threading.Event()

    def drain():  # keep magrigd's log flowing; note when it listens
        with open(f"{tmp}/magrigd.log", "w") as log:
            for line in d.stderr:
                log.write(line)
                if "listening on" in line:
                    ready.set()
        ready.set()

    threading.Thread(target=drain, daemon=True).start()
    try:
        if not ready.wait(20) or d.poll() is not None:
            sys.exit("demo: magrigd did not start; see " + f"{tmp}/magrigd.log")
        sock = ["--socket", f"{tmp}/magrigd.sock"]
        job = run(ctl, *sock, "submit", "--schedule", "paper-18", "--validation", "paper-validation", "--settle-s", "0.2").strip()
        print(f"   submitted job {job}")
        watch = subprocess.Popen([ctl, *sock, "watch", "--json", job], stdout=subprocess.PIPE, text=True)
        t0 = time.time()
        asked = set()  # sessions whose operator step was answered
        for line in watch.stdout:
            e = json.loads(line)
            # The prompt comes as an `operator` event, or in the first (snapshot) event when the
            # job already waits.
            if e.get("prompt") and e.get("state") == "awaiting_operator" and e.get("session") not in asked:
                asked.add(e.get("session"))
                print(f"   [{time.time() - t0:5.1f} s] operator: {e['prompt']}")
                if "mount the iron block" in e["prompt"]:
                    run(sim, "ctl", "--port", str(ports["ctl_port"]), "iron", "on")
                    print("            (the simulator's iron block is now on the probe)")
                run(ctl, *sock, "confirm", job)
            elif e.get("event") == "pose" and e["pose"] in (1, 9, 18) and e["phase"] == "calibration":
                print(f"   [{time.time() - t0:5.1f} s] {e['session']} pose {e['pose']}: total {e['total_nT']:.1f} nT")
            elif e.get("event") == "state" and e.get("state") in ("done", "failed", "aborted", "interrupted"):
                print(f"   [{time.time() - t0:5.1f} s] job {job} {e['state']} {e.get('reason', '')}\n")
                break
        watch.terminate()
        print("\n".join("   " + l for l in run(ctl, *sock, "job", job).splitlines()))
        print("\n   The paper: errors up to 520 nT with iron, 25 nT after correction.")
        print("\n3. The with-iron calibration as ArduPilot loads it"
              f" (magrigctl calibration {job} --session with_iron --format ardupilot):\n")
        params = run(ctl, *sock, "calibration", job, "--session", "with_iron", "--format", "ardupilot")
        print("\n".join("   " + l for l in params.splitlines() if not l.startswith("#")))
        report = repo / "build" / "demo-report.html"
        run(ctl, *sock, "report", job, "-o", str(report))
        print(f"\n4. The calibration report (magrigctl report {job} -o FILE.html): {report.relative_to(repo)}"
              f" ({report.stat().st_size // 1024} kB, opens offline in a browser)")
    finally:
        d.terminate()
        d.wait()
        s.stdin.close()
        s.wait()


with tempfile.TemporaryDirectory() as tmp:
    offline(tmp)
    rig(tmp)
