import json, sys
import numpy as np
rows = json.load(open(sys.argv[1]))
groups = {}
for r in rows:
    key = r["name"].rsplit("-", 1)[0] if r["name"] != "val" else "val"
    groups.setdefault(key, []).append(r)
def current(r, passes=3, conv=0.25):
    k = 0
    for i, a in enumerate(r["res"][:passes]):
        k = i + 1
        if a < conv: break
    return r["errs"][k]
def min_next_residual(r, passes=3):
    # among poses T_0..T_{passes-1}... pick the pose whose following residual is smallest (needs res after it)
    n = min(passes, len(r["res"]))
    if n == 0: return r["errs"][0]
    cand = [(r["res"][k], k) for k in range(n)]  # res[k] follows pose k
    # the final pose T_n has its score res[n] if an extra pass ran
    if len(r["res"]) > n: cand.append((r["res"][n], n))
    return r["errs"][min(cand)[1]]
def fixed(r, k):
    return r["errs"][min(k, len(r["errs"]) - 1)]
rules = {"first": lambda r: r["errs"][0], "current(3)": current, "current(4)": lambda r: current(r, 4),
         "current(5)": lambda r: current(r, 5),
         "pick min next res (3 + scoring pass)": min_next_residual,
         "pick min next res (4+1)": lambda r: min_next_residual(r, 4)}
for k in range(1, 6): rules[f"fixed {k}"] = (lambda k: lambda r: fixed(r, k))(k)
for g, rs in groups.items():
    print(f"== {g} n={len(rs)}")
    for name, f in rules.items():
        e = np.array([f(r) for r in rs])
        print(f"  {name:40s} <5 {100*np.mean(e<5):5.1f}  <2 {100*np.mean(e<2):5.1f}  med {np.median(e):.2f}")
