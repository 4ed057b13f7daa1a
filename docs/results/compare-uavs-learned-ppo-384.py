"""Seed 0 of the default trained per point at 384 RL iterations (configs/sweeps/uavs-learned-ppo-384.toml)
against the same seed at 128 (configs/sweeps/uavs-learned-ppo.toml, runs/uavs-learned-ppo) and the
baselines on the same evaluation seeds (0..15). Prints the markdown table of docs/RESULTS.md.

    python3 docs/results/compare-uavs-learned-ppo-384.py
"""
import json, os
r384 = 'runs/uavs-learned-ppo-384/runs'
r128 = 'runs/uavs-learned-ppo/runs'
Ns = [3, 4, 5, 6, 7, 8]


def m(root, meth, n):
    d = os.path.join(root, f'{meth}__env.num_uavs={n}__seed0')
    if not os.path.exists(os.path.join(d, 'COMPLETE')):
        return None
    return json.load(open(os.path.join(d, 'metrics.json')))['mean']


def row(label, get, fmt='{:.3f}'):
    cells = []
    for n in Ns:
        v = get(n)
        cells.append('—' if v is None else fmt.format(v))
    print(f'| {label} | ' + ' | '.join(cells) + ' |')


def val(root, meth, k):
    return lambda n: (m(root, meth, n) or {}).get(k)


print('| N | ' + ' | '.join(str(n) for n in Ns) + ' |')
print('|---|' + '---|' * len(Ns))
for k, label in [('acs', 'ACS'), ('fairness', 'fairness'), ('failed', 'failed'), ('lost', 'lost links per episode')]:
    fmt = '{:.1f}' if k == 'lost' else ('{:.2f}' if k == 'failed' else '{:.3f}')
    row(f'ppo-trans {label}, 384 iterations', val(r384, 'ppo-trans', k), fmt)
    row(f'ppo-trans {label}, 128 iterations', val(r128, 'ppo-trans', k), fmt)
    for b in ['f-first', 'acs-first', 'random']:
        if k in ('acs', 'failed') or (k == 'fairness' and b != 'random'):
            row(f'{b} {label}', val(r384, b, k), fmt)
for n in Ns:
    for b in ['acs-first', 'f-first', 'random']:
        a, c = m(r384, b, n), m('runs/uavs-learned-ppo3/runs', b, n)
        if a and c and a != c:
            print(f'note: {b} at N = {n} differs from the 3-seed sweep\'s seed 0')
