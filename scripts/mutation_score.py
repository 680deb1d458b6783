"""Killed-mutant score of one mutmut run, without the mutants listed as equivalent.

usage: python scripts/mutation_score.py CICD_STATS_JSON RESULTS_TXT EQUIVALENT_TXT

An equivalent mutant changes the code but not any behaviour (no test can kill it), so it is
left out of the denominator; EQUIVALENT_TXT lists one mutant name per line, then `#` and the
reason. A listed name that did not survive this run is reported: the code moved and the list
needs refreshing.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def read_equivalent(path: Path) -> dict[str, str]:
    names = {}
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            name, _, reason = line.partition("#")
            if name.strip():
                names[name.strip()] = reason.strip()
    return names


def main(stats_path: str, results_path: str, equivalent_path: str) -> int:
    stats = json.loads(Path(stats_path).read_text(encoding="utf-8"))
    not_killed = {}
    for line in Path(results_path).read_text(encoding="utf-8").splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep:
            not_killed[name] = status
    equivalent = read_equivalent(Path(equivalent_path))
    excluded = sorted(n for n in not_killed if n in equivalent)
    stale = sorted(n for n in equivalent if n not in not_killed and n.rsplit(".", 1)[0] in
                   {m.rsplit(".", 1)[0] for m in not_killed})
    killed = int(stats["killed"]) + int(stats.get("timeout", 0))
    tested = int(stats["total"]) - int(stats.get("skipped", 0)) - len(excluded)
    for name in sorted(n for n in not_killed if n not in equivalent):
        print(f"  {not_killed[name]:<10} {name}")
    for name in excluded:
        print(f"  equivalent {name}  # {equivalent[name]}")
    for name in stale:
        print(f"  note: {name} is listed as equivalent but was killed or not generated: refresh the list")
    score = 100.0 * killed / tested if tested else 0.0
    print(f"killed {killed} of {tested} mutants ({len(excluded)} equivalent excluded, "
          f"{stats.get('no_tests', 0)} without tests): score {score:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
