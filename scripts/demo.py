#!/usr/bin/env python3
"""The offline demo: simulate, fit with every method through magrigctl, compare with the truth."""
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

bin_dir = Path(sys.argv[1])
seed = sys.argv[2] if len(sys.argv) > 2 else "2026"
ctl, sim = str(bin_dir / "magrigctl"), str(bin_dir / "magrig-sim")


def run(*args):
    p = subprocess.run(args, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"demo: {' '.join(args)} failed ({p.returncode}): {p.stderr.strip()}")
    return p.stdout


def fit(csv, method, session, reference=None):
    args = [ctl, "fit", "--json", "--method", method, "--session", session, csv]
    if reference is not None:
        args[2:2] = ["--reference-field-nT", f"{reference:.3f}"]
    return json.loads(run(*args))


def read_csv(path):
    rows = [l.strip().split(",") for l in Path(path).read_text().splitlines() if l and not l.startswith("#")]
    head = rows[0]
    return [dict(zip(head, r)) for r in rows[1:]]


def corrected_total(f, b):
    d = [b[k] - f["offset_nT"][k] for k in range(3)]
    return math.sqrt(sum(sum(f["matrix"][r][c] * d[c] for c in range(3)) ** 2 for r in range(3)))


with tempfile.TemporaryDirectory() as tmp:
    data, truth_file, validation = f"{tmp}/data.csv", f"{tmp}/truth.json", f"{tmp}/validation.csv"
    Path(data).write_text(run(sim, "generate", "--seed", seed, "--readings", "4", "--noise-nT", "1",
                              "--truth", truth_file, "--validation", validation))
    truth = json.loads(Path(truth_file).read_text())
    t0 = truth["without_iron"]
    print(f"Simulated rig (seed {seed}): field {truth['field_nT']:.0f} nT, inclination "
          f"{truth['inclination_deg']} deg, 1 nT noise per axis, 4 readings at each of 18 poses.\n")
    print("Without iron: each method against the simulator's truth (det1 convention: det W = 1)")
    print(f"{'method':<10} {'offset x':>9} {'offset y':>9} {'offset z':>9} {'sd z':>6} {'field_nT':>10} "
          f"{'sd':>6} {'rms_nT':>7}  extra")
    print(f"{'truth':<10} {t0['offset_nT'][0]:9.2f} {t0['offset_nT'][1]:9.2f} {t0['offset_nT'][2]:9.2f} "
          f"{'':>6} {t0['field_det1_nT']:10.2f} {'':>6} {'':>7}  inclination {truth['inclination_deg']:.2f}")
    fits = {}
    for method in ("paper", "ellipsoid", "vector"):
        f = fits[method] = fit(data, method, "without_iron")
        sd = f["sd"]
        extra = f"inclination {f['inclination_deg']:.4f} ± {sd['inclination_deg']:.4f}" if method == "vector" else ""
        print(f"{method:<10} {f['offset_nT'][0]:9.2f} {f['offset_nT'][1]:9.2f} {f['offset_nT'][2]:9.2f} "
              f"{sd.get('offset_nT', [0, 0, 0])[2]:6.2f} {f['field_nT']:10.2f} {sd.get('field_nT', 0):6.2f} "
              f"{f['residual_rms_nT']:7.2f}  {extra}")
    # In the lab the site's total field is known (here the simulator's 46 520 nT): the without-iron
    # session is scaled to it, and the with-iron session to the without-iron one.
    without_ref = fit(data, "ellipsoid", "without_iron", truth["field_nT"])
    reference = without_ref["field_nT"]
    with_iron = fit(data, "ellipsoid", "with_iron", reference)
    print(f"\nWith iron: ellipsoid fit, magnitude fixed to the without-iron session ({reference:.1f} nT, the site's "
          f"known field; convention '{with_iron['field_convention']}')")
    ti = truth["with_iron"]
    print(f"  offset {', '.join(f'{v:.1f}' for v in with_iron['offset_nT'])} nT "
          f"(truth {', '.join(f'{v:.1f}' for v in ti['offset_nT'])}), residual rms {with_iron['residual_rms_nT']:.2f} nT")

    rows = read_csv(validation)
    v0 = [r for r in rows if r["session"] == "without_iron"]
    v1 = [r for r in rows if r["session"] == "with_iron"]
    print("\nTable 5 for this data: the 9 validation attitudes (total field, nT)")
    print(f"{'yaw':>5} {'pitch':>5} {'without':>9} {'with':>9} {'error':>7} {'corr.w/o':>9} {'corr.with':>9} {'error':>7}")
    worst_before = worst_after = 0.0
    for a, b in zip(v0, v1):
        h0 = [float(a[k]) for k in ("bx_nT", "by_nT", "bz_nT")]
        h1 = [float(b[k]) for k in ("bx_nT", "by_nT", "bz_nT")]
        raw0, raw1 = math.dist(h0, [0, 0, 0]), math.dist(h1, [0, 0, 0])
        c0, c1 = corrected_total(without_ref, h0), corrected_total(with_iron, h1)
        worst_before, worst_after = max(worst_before, abs(raw1 - raw0)), max(worst_after, abs(c1 - c0))
        print(f"{float(a['yaw_deg']):5.0f} {float(a['pitch_deg']):5.0f} {raw0:9.1f} {raw1:9.1f} {raw1 - raw0:7.1f} "
              f"{c0:9.1f} {c1:9.1f} {c1 - c0:7.1f}")
    print(f"\nLargest error with iron: {worst_before:.0f} nT before correction, {worst_after:.1f} nT after "
          f"(the paper: 520 nT and 25 nT).")
