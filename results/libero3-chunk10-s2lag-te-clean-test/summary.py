import json, math
from collections import defaultdict
from math import comb
def wilson(k, n, z=1.959964):
    p = k / n; d = 1 + z*z/n; c = p + z*z/(2*n); h = z*math.sqrt(p*(1-p)/n + z*z/(4*n*n))
    return (c - h)/d, (c + h)/d
def mcnemar(b, c):
    n = b + c; k = min(b, c)
    return 1.0 if n == 0 else min(1.0, 2*sum(comb(n, i) for i in range(k+1))/2**n)
def clean(path):
    return {(r['task'], r['scene_hash']): r for r in map(json.loads, open(path)) if r['condition'] == 'clean'}
new = clean('../libero3-chunk10-s2lag-te-clean-test/episodes.jsonl')
k = sum(r['success'] for r in new.values()); n = len(new)
print(f"all {k}/{n} = {100*k/n:.1f} % ({100*wilson(k,n)[0]:.1f}-{100*wilson(k,n)[1]:.1f})")
by = defaultdict(list)
for (t, _), r in new.items(): by[t].append(r)
for t in sorted(by):
    rs = by[t]; kk = sum(r['success'] for r in rs); lo, hi = wilson(kk, len(rs))
    print(f"{t}: {kk}/{len(rs)} = {100*kk/len(rs):.0f} % ({100*lo:.0f}-{100*hi:.0f}); goals {sum(r['goals_met'] for r in rs)}/{sum(r['goals'] for r in rs)}; steps p50 {sorted(r['steps'] for r in rs)[len(rs)//2]}")
hosts = {r.get('host') for r in new.values()}; print('hosts', hosts, 'timeouts', sum(r.get('timeouts', 0) for r in new.values()))
for name, path in [('s2 test clean', '../libero3-chunk10-s2-test/episodes.jsonl'), ('first table clean', '../libero3-chunk10-test/episodes.jsonl')]:
    old = clean(path)
    common = new.keys() & old.keys()
    w = sum(new[x]['success'] and not old[x]['success'] for x in common); l = sum(old[x]['success'] and not new[x]['success'] for x in common)
    per = {t: (sum(new[x]['success'] and not old[x]['success'] for x in common if x[0]==t), sum(old[x]['success'] and not new[x]['success'] for x in common if x[0]==t)) for t in sorted(by)}
    print(f"vs {name}: {len(common)} paired, old {sum(old[x]['success'] for x in common)}, won {w} lost {l} p {mcnemar(w,l):.4f}; per task {per}")
