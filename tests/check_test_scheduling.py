#!/usr/bin/env python3
"""Every test that tests/test_scheduling.cmake.in names exists in this build and has the property
it sets there (ctest ignores a property set on a name it does not have, so a renamed test would
silently lose its slots or its place in the order). Run by ctest: check_test_scheduling.py SOURCE BUILD."""
import json
import os
import re
import subprocess
import sys

source, build = sys.argv[1], sys.argv[2]
text = open(source + "/tests/test_scheduling.cmake.in", encoding="utf-8").read()
busy_block = re.search(r"set_tests_properties\((.*?)PROPERTIES PROCESSORS", text, re.S).group(1)
busy = [line.strip() for line in busy_block.splitlines() if line.strip()]
slots = int(re.search(r"set\(MAGRIG_BUSY_SLOTS (\d+)\)",
                      open(os.path.join(source, "cmake/MagrigHelpers.cmake")).read()).group(1))
costs = {name: float(cost) for cost, name in re.findall(r'"(\d+);([^"]+)"', text)}
listing = subprocess.run(["ctest", "--show-only=json-v1"], cwd=build, capture_output=True,
                         text=True, check=True).stdout
tests = {t["name"]: {p["name"]: p["value"] for p in t.get("properties", [])}
         for t in json.loads(listing)["tests"]}
problems = []
for name in busy:
    if name not in tests:
        problems.append(f"a core's slots for {name!r}: no such test")
    elif tests[name].get("PROCESSORS") != slots:
        problems.append(f"{name}: PROCESSORS is {tests[name].get('PROCESSORS')}, not {slots}")
for name, cost in costs.items():
    if name not in tests:
        problems.append(f"a cost for {name!r}: no such test")
    elif float(tests[name].get("COST", 0)) != cost:
        problems.append(f"{name}: COST is {tests[name].get('COST')}, not {cost}")
mc_block = re.search(r"set_tests_properties\(((?:(?!set_tests_properties).)*?)PROPERTIES LABELS monte_carlo\)",
                     text, re.S)
monte_carlo = [line.strip().strip('"') for line in (mc_block.group(1) if mc_block else "").splitlines()
               if line.strip()]
for name in monte_carlo:
    if name not in tests:
        problems.append(f"the monte_carlo label for {name!r}: no such test")
    elif "monte_carlo" not in (tests[name].get("LABELS") or []):
        problems.append(f"{name}: LABELS is {tests[name].get('LABELS')}, not monte_carlo")
if not busy or not costs or not monte_carlo:
    problems.append("test_scheduling.cmake.in: no names read (has its form changed?)")
for p in problems:
    print(p, file=sys.stderr)
print(f"{len(busy)} busy process tests, {len(costs)} costs and {len(monte_carlo)} Monte Carlo "
      f"labels checked against {len(tests)} tests")
sys.exit(1 if problems else 0)
