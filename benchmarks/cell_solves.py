"""Value-iteration solve time of every cell the small test sweeps use (test_api, test_drills,
test_pages, test_parametric, test_sweep, test_client), to compare two checkouts in one run.

    cd CHECKOUT && OMP_NUM_THREADS=1 python /path/to/benchmarks/cell_solves.py OUT.json [FILTER] [REPEAT]

Run it from each checkout (its own venv); it imports the code of the current directory.
Prints, per cell, the best of REPEAT solve times, J* and the grid size; OUT.json holds them.
"""
import sys, time, json, os
sys.path.insert(0, os.getcwd()); sys.path.insert(0, os.path.join(os.getcwd(), "tests"))
import numpy as np
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve

def scalar(a, w=1.0, v=1.0):
    return Plant(A=a, B=1, C=1, W=w, V=v, Q=1, R=1)
def paper(a11=1.3):
    return Plant(A=[[a11, 0], [0, -1.1]], B=[[0.1], [0.1]], C=np.eye(2), W=0.001*np.eye(2), V=0.001*np.eye(2), Q=np.eye(2), R=1)
cells = {}
for i in range(12):
    a = round(1.1 + 0.1 * i, 10)
    for t in (0.5, 1.0, 2.0, 4.0, 5.0):
        cells[f"scalar a={a:g} W=V=1 theta={t:g}"] = (scalar(a), t)
for a in (1.1, 1.2, 1.3):
    for w in (0.005, 0.02):
        for t in (0.5, 1.0):
            cells[f"scalar a={a:g} W={w:g} V=0.01 theta={t:g}"] = (scalar(a, w, 0.01), t)
for t in (0.5, 1.0):
    cells[f"scalar a=1.25 W=V=0.01 theta={t:g}"] = (scalar(1.25, 0.01, 0.01), t)
for a11 in (1.1, 1.2, 1.3, 1.4):
    for t in (0.2, 0.5, 0.6, 1.5, 2.0, 3.0, 4.0):
        cells[f"paper a11={a11:g} theta={t:g}"] = (paper(a11), t)
which = sys.argv[2] if len(sys.argv) > 2 else ""
out = {}
for name, (plant, theta) in cells.items():
    if which not in name: continue
    model = derive(plant)
    best = 1e9
    for _ in range(int(sys.argv[3]) if len(sys.argv) > 3 else 1):
        t0 = time.perf_counter(); s = solve(Problem(model, theta)); best = min(best, time.perf_counter() - t0)
    out[name] = (best, s.J, int(np.prod(s.points_per_dim)))
    print(f"{name:45s} {best:8.3f}s J={s.J:.8g} pts={np.prod(s.points_per_dim)}", flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
