#!/usr/bin/env python3
"""Outside drivers/ and sim/, no source names a driver (issue 25): not by its registered name
in a string literal, nor by including a driver's own header. The names are read from
drivers/registry.cpp, so a driver added there is checked too. Exit 1 listing each place."""
import pathlib
import re
import sys

root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ".")
registry = (root / "drivers/registry.cpp").read_text()
names = re.findall(r'^\s*\{"([^"]+)",\s*configure_\w+\}', registry, re.M)
if len(names) < 2:
    sys.exit(f"drivers/registry.cpp: found {len(names)} registrations; the pattern is stale")
shared_headers = {"drivers/device.hpp", "drivers/registry.hpp"}
found = []
for d in ["calib", "protocol", "config", "daemon", "cli", "report"]:
    for f in sorted((root / d).rglob("*")):
        if f.suffix not in {".cpp", ".hpp", ".h"}:
            continue
        for n, line in enumerate(f.read_text().splitlines(), 1):
            code = line.split("//")[0]
            for inc in re.findall(r'#include\s+"(drivers/[^"]+)"', code):
                if inc not in shared_headers:
                    found.append(f"{f.relative_to(root)}:{n}: includes {inc}")
            for lit in re.findall(r'"((?:[^"\\]|\\.)*)"', code):
                if lit in names:
                    found.append(f'{f.relative_to(root)}:{n}: names the driver "{lit}"')
for x in found:
    print(x)
print(f"{len(names)} drivers ({', '.join(names)}); {len(found)} places outside drivers/ and sim/ name one")
sys.exit(1 if found else 0)
