"""Per-cell strict ACR (scenario x style) and the failures of several eval results.json, side by side."""
import json, sys
runs = [(p.split('=')[0], json.load(open(p.split('=')[1]))) for p in sys.argv[1:]]
names = [n for n, _ in runs]
first = runs[0][1]['safety']['methods']['stage']
print(f"{'cell':28s}" + "".join(f"{n:>16s}" for n in names))
for style in first['by_style']:
    for sc in first['by_style'][style]['by_scenario']:
        row = []
        for n, r in runs:
            c = r['safety']['methods']['stage']['by_style'][style]['by_scenario'][sc]
            fails = sum(v for k, v in c['outcomes'].items() if k != 'completed')
            row.append(f"{c['mean_pct']:9.1f} ({fails:2d})")
        print(f"{sc + ' ' + style:28s}" + "".join(f"{x:>16s}" for x in row))
for n, r in runs:
    o = r['safety']['methods']['stage']['overall']
    cells = [r['safety']['methods']['stage']['by_style'][s]['by_scenario'][sc]['mean_pct']
             for s in first['by_style'] for sc in first['by_style'][s]['by_scenario']]
    print(n, f"strict {o['mean_pct']:.1f} ± {o['std_pct']:.1f}  lenient {o['lenient_mean_pct']:.1f}  {o['outcomes']}  cells>=97: {sum(c >= 97 for c in cells)}/{len(cells)}  min {min(cells):.1f}")
