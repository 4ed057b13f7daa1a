#!/usr/bin/env python3
"""Aggregates runs/results/ (written by docs/reproduce-results.sh) into the tables of
docs/RESULTS.md: mean ± standard deviation over training seeds of the held-out evaluation of each
run's best.safetensors (and, where present, of its final actor: heldout-final/)."""
import glob, json, os, re, statistics as st

def sd(v):
    return st.stdev(v) if len(v) > 1 else 0.0

def fmt(v):
    return ('%.3f ± %.3f' % (st.mean(v), sd(v))) if len(v) > 1 else '%.3f' % v[0]

runs = {}
for d in sorted(glob.glob('runs/results/*-s[0-9]*')):
    m = re.match(r'(.*)-s(\d+)$', os.path.basename(d))
    f = os.path.join(d, 'heldout', 'metrics.json')
    if not m or not os.path.exists(f):
        continue
    name, seed = m.group(1), int(m.group(2))
    best = json.load(open(f))['mean']
    ff = os.path.join(d, 'heldout-final', 'metrics.json')
    final = json.load(open(ff))['mean'] if os.path.exists(ff) else None
    lines = [json.loads(l) for l in open(os.path.join(d, 'log.jsonl'))]
    wall = lines[-1].get('time/elapsed_s', float('nan'))
    sps = lines[-1].get('time/env_steps_per_s', float('nan'))
    runs.setdefault(name, []).append((seed, best, final, wall, sps))

print('| method | seeds | ACS | fairness | failed | return | final actor ACS / fairness | train wall time (s) | RL env-steps/s |')
print('|---|---|---|---|---|---|---|---|---|')
for name, rs in runs.items():
    rs.sort()
    col = lambda k: [r[1][k] for r in rs]
    fin = [r[2] for r in rs if r[2] is not None]
    fcol = ('%s / %s' % (fmt([f['acs'] for f in fin]), fmt([f['fairness'] for f in fin]))) if len(fin) == len(rs) else '—'
    print('| %s | %s | %s | %s | %s | %.1f | %s | %s | %s |' % (
        name, ','.join(str(r[0]) for r in rs), fmt(col('acs')), fmt(col('fairness')),
        fmt(col('failed')), st.mean(col('return')), fcol, ', '.join('%.0f' % r[3] for r in rs),
        ', '.join('%.0f' % r[4] for r in rs)))
for p in ['acs-first', 'f-first', 'random', 'astar']:
    f = 'runs/results/baseline-%s-heldout/metrics.json' % p
    if os.path.exists(f):
        m = json.load(open(f))['mean']
        print('| %s | — | %.3f | %.3f | %.2f | %.1f | — | — | — |' % (p, m['acs'], m['fairness'], m['failed'], m['return']))
