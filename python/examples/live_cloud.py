#!/usr/bin/env python3
"""Plots the point cloud of a running job live, pose by pose, with matplotlib.

    python3 live_cloud.py JOB [--socket /run/magrigd/magrigd.sock]

Each session's pose means appear as they are measured (without iron blue, with iron orange); the
window stays open when the job has ended.
"""
import argparse
from typing import Dict, Iterable, List, Tuple

import magrig

COLOURS = {"without_iron": "tab:blue", "with_iron": "tab:orange"}


def points_by_session(events: Iterable[magrig.Event]) -> Dict[str, List[Tuple[float, float, float]]]:
    """The pose events' field vectors (nT), by session."""
    points: Dict[str, List[Tuple[float, float, float]]] = {}
    for e in events:
        if e.kind == "pose" and e.field_nT is not None:
            points.setdefault(e.raw.get("session", ""), []).append(e.field_nT)
    return points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("job", type=int)
    ap.add_argument("--socket", default="/run/magrigd/magrigd.sock")
    args = ap.parse_args()
    import matplotlib.pyplot as plt  # only here: the module imports without it

    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    ax.set_xlabel("bx (nT)")
    ax.set_ylabel("by (nT)")
    ax.set_zlabel("bz (nT)")
    plt.ion()
    plt.show()
    seen: List[magrig.Event] = []
    with magrig.connect(args.socket) as rig:
        for e in rig.events(args.job):
            seen.append(e)
            if e.kind == "pose":
                ax.cla()
                for session, pts in points_by_session(seen).items():
                    xs, ys, zs = zip(*pts)
                    ax.scatter(xs, ys, zs, color=COLOURS.get(session, "k"), label=session)
                ax.legend()
                ax.set_title(f"job {args.job}: pose {e.raw.get('pose')} of {e.raw.get('session')}")
                plt.pause(0.01)
            if e.ended:
                ax.set_title(f"job {args.job}: {e.state}")
                break
    plt.ioff()
    plt.show()


if __name__ == "__main__":
    main()
