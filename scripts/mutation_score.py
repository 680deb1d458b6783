"""Killed-mutant score of one mutmut run, without the mutants listed as equivalent.

usage: python scripts/mutation_score.py CICD_STATS_JSON RESULTS_TXT EQUIVALENT_TXT
       python scripts/mutation_score.py --sample N SEED ALL_RESULTS_TXT        (prints N mutant names)
       python scripts/mutation_score.py --sampled SAMPLE_TXT ALL_RESULTS_TXT EQUIVALENT_TXT

The sample mode is for a quick estimate on modules whose mutants run real SUMO (sim/world.py:
~900 mutants): a seeded uniform sample of the generated mutants is run, and the score is reported
with its 95 % Wilson interval, so "85 %" is read with the uncertainty a sample of that size has.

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
    not_killed = read_statuses(Path(results_path))  # `mutmut results` lists the mutants not killed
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


def read_statuses(path: Path) -> dict[str, str]:
    """`mutmut results --all true` lines (`name: status`) -> name -> status."""
    statuses = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep:
            statuses[name] = status
    return statuses


def sample_names(count: int, seed: int, all_results: str) -> list[str]:
    import random

    names = sorted(read_statuses(Path(all_results)))
    return sorted(random.Random(seed).sample(names, min(count, len(names))))


def wilson_interval(killed: int, tested: int, z: float = 1.96) -> tuple[float, float]:
    if tested == 0:
        return 0.0, 0.0
    p = killed / tested
    centre = (p + z * z / (2 * tested)) / (1 + z * z / tested)
    half = z / (1 + z * z / tested) * (p * (1 - p) / tested + z * z / (4 * tested * tested)) ** 0.5
    return 100.0 * (centre - half), 100.0 * (centre + half)


def sampled_score(sample_path: str, all_results: str, equivalent_path: str) -> int:
    sample = [n.strip() for n in Path(sample_path).read_text(encoding="utf-8").splitlines() if n.strip()]
    statuses = read_statuses(Path(all_results))
    equivalent = read_equivalent(Path(equivalent_path))
    counted = [n for n in sample if n not in equivalent and statuses.get(n) != "skipped"]
    unchecked = [n for n in counted if statuses.get(n, "not checked") == "not checked"]
    if unchecked:
        print(f"mutation_score.py: {len(unchecked)} sampled mutants were not run (first: {unchecked[0]})", file=sys.stderr)
        return 1
    killed = sum(statuses[n] in ("killed", "timeout") for n in counted)
    for name in counted:
        if statuses[name] not in ("killed", "timeout"):
            print(f"  {statuses[name]:<10} {name}")
    for name in sample:
        if name in equivalent:
            print(f"  equivalent {name}  # {equivalent[name]}")
    low, high = wilson_interval(killed, len(counted))
    score = 100.0 * killed / len(counted) if counted else 0.0
    print(f"sampled {len(sample)} of {len(statuses)} mutants: killed {killed} of {len(counted)} "
          f"({len(sample) - len(counted)} equivalent or skipped excluded): score {score:.1f} % "
          f"(95 % interval {low:.1f}-{high:.1f} %)")
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["--sample"]:
        print("\n".join(sample_names(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])))
        sys.exit(0)
    if sys.argv[1:2] == ["--sampled"]:
        sys.exit(sampled_score(*sys.argv[2:5]))
    sys.exit(main(*sys.argv[1:4]))
