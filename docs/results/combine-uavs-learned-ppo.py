"""Three-seed tables of configs/sweeps/uavs-learned-ppo.toml from two sweep directories.

Seeds 1-2 and the baselines come from runs/uavs-learned-ppo3 (2026-12-18); ppo-trans seed 0
falls back to runs/uavs-learned-ppo (2026-12-17, one seed), which today's binary reproduces
bit for bit (docs/RESULTS.md). Prints markdown tables (mean +- sample std over seeds) and,
given a path, writes a results.csv in the sweep's format for `acp-gpu plot`.

    python3 docs/results/combine-uavs-learned-ppo.py runs/uavs-learned-ppo3/results-combined.csv
"""
import json, os, statistics as st, sys
new='/work/main/runs/uavs-learned-ppo3/runs'; old='/work/main/runs/uavs-learned-ppo/runs'
methods=['acs-first','f-first','random','ppo-trans']; Ns=[3,4,5,6,7,8]
def m(d):
    p=os.path.join(d,'metrics.json')
    if not os.path.exists(os.path.join(d,'COMPLETE')): return None
    return json.load(open(p))['mean']
res={}; src={}
for meth in methods:
    for n in Ns:
        vals=[]
        for s in [0,1,2]:
            name=f'{meth}__env.num_uavs={n}__seed{s}'
            v=m(os.path.join(new,name)); w='new'
            if v is None and meth=='ppo-trans' and s==0:
                v=m(os.path.join(old,name)); w='old'
            if v is not None: vals.append(v); src.setdefault((meth,n),[]).append(f's{s}:{w}')
        res[(meth,n)]=vals
def cell(vals,k):
    x=[v[k] for v in vals]
    if not x: return '—'
    if len(x)==1: return f'{x[0]:.3f} (1/3)'
    return f'{st.mean(x):.3f} ± {st.stdev(x):.3f}'+('' if len(x)==3 else f' ({len(x)}/3)')
for k,label in [('acs','ACS'),('fairness','fairness'),('failed','failed')]:
    print(f'\n{label}\n')
    print('| method | '+' | '.join(f'N = {n}' for n in Ns)+' |')
    print('|---|'+'---|'*len(Ns))
    for meth in methods:
        print(f'| {meth} | '+' | '.join(cell(res[(meth,n)],k) for n in Ns)+' |')
print()
for k,v in src.items():
    if k[0]=='ppo-trans': print(k, v)
# per seed ppo acs
for n in Ns:
    print(n, [round(v['acs'],3) for v in res[('ppo-trans',n)]], [round(v['fairness'],3) for v in res[('ppo-trans',n)]])
# combined CSV in the sweep's format
import csv
out=sys.argv[1] if len(sys.argv)>1 else None
if out:
    with open(out,'w',newline='') as f:
        w=csv.writer(f)
        w.writerow(['method','env.num_uavs','runs_done','runs_total','acs_mean','acs_std','fairness_mean','fairness_std','energy_kj_mean','energy_kj_std','failed_mean','failed_std'])
        for meth in methods:
            for n in Ns:
                v=res[(meth,n)]
                def ms(k,scale=1.0):
                    x=[e[k]*scale for e in v]
                    return (f'{st.mean(x):.6f}', f'{(st.stdev(x) if len(x)>1 else 0.0):.6f}')
                a=ms('acs'); fa=ms('fairness'); en=ms('energy_used_j',1e-3); fl=ms('failed')
                w.writerow([meth,n,len(v),3,*a,*fa,*en,*fl])
