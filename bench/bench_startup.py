"""Benchmark: node cold start and engine µs/step, this tree against a baseline revision.

For each node executable's class (plant_sim, failure_injector, adaptive_controller,
reference_model) it starts a fresh interpreter that imports the node module,
initialises rclpy with the Kamali scenario as its params file and builds the
node (parameters declared and validated, its role built, kernels loaded from
numba's on-disk cache), and prints the median wall time of that (three tries,
the cache warm) and of the whole process. It also prints the offline engine's
µs per step on the 200 s scenario at dt = 1e-3 (best of 3 runs in each of
``--tries`` alternating processes). Every figure is measured for
this working tree and, in the same run, for a baseline revision checked out
into a temporary git worktree (``--baseline REV``, default the commit before
the System interface: ``e69cc98``), so the ratio is taken on the same machine
at the same time. Figures, not asserts.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / 'config' / 'kamali2017.yaml'
NODES = [('plant_sim', 'PlantSim'), ('failure_injector', 'FailureInjector'),
         ('adaptive_controller', 'AdaptiveController'), ('reference_model', 'ReferenceModelNode')]

NODE_SNIPPET = r"""
import json, sys, time
t0 = time.perf_counter()
import importlib
import rclpy
mod = importlib.import_module('ftc_ros.nodes.{exe}')
t_imp = time.perf_counter()
rclpy.init(args=['x', '--ros-args', '--params-file', {cfg!r}])
node = getattr(mod, {cls!r})()
t_node = time.perf_counter()
node.destroy_node()
rclpy.shutdown()
print(json.dumps({{'import_s': t_imp - t0, 'build_s': t_node - t_imp}}))
"""

ENGINE_SNIPPET = r"""
import json, time
from ftc_ros.scenario import load_scenario
scn = load_scenario({cfg!r}, ['scenario.dt=0.001'])
try:
    from ftc_ros.systems import system_of
    run = system_of(scn).run_offline
except ImportError:
    from ftc_ros.core.engine import run_offline as run
run(scn, duration=1.0)
best = 1e9
for _ in range(3):
    t = time.perf_counter()
    res = run(scn)
    best = min(best, time.perf_counter() - t)
print(json.dumps({{'us_per_step': best / res.steps * 1e6, 'steps': int(res.steps)}}))
"""


def run_snippet(tree: Path, code: str) -> tuple[dict, float]:
    """Run code in a fresh interpreter that imports ftc_ros from ``tree``; (output, wall s)."""
    import time
    env = dict(os.environ)
    env['PYTHONPATH'] = str(tree) + os.pathsep + env.get('PYTHONPATH', '')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', '97')
    t = time.perf_counter()
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                       cwd=tree, timeout=600)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f'{tree}: {p.stderr[-1500:]}')
    return json.loads(p.stdout.strip().splitlines()[-1]), wall


def measure(trees: dict, tries: int) -> dict:
    """Node start-up medians and engine µs/step for each tree, tries alternating between them."""
    out = {name: {} for name in trees}
    for exe, cls in NODES:
        code = NODE_SNIPPET.format(exe=exe, cls=cls, cfg=str(CFG))
        rows = {name: [] for name in trees}
        for tree in trees.values():
            run_snippet(tree, code)              # warm numba's cache for this tree
        for _ in range(tries):
            for name, tree in trees.items():
                rows[name].append(run_snippet(tree, code))
        for name, rs in rows.items():
            out[name][exe] = {'build_s': statistics.median(r[0]['build_s'] for r in rs),
                              'import_s': statistics.median(r[0]['import_s'] for r in rs),
                              'process_s': statistics.median(r[1] for r in rs)}
    eng = {name: [] for name in trees}
    for _ in range(tries):                      # alternating: the machine's load hits both
        for name, tree in trees.items():
            eng[name].append(run_snippet(tree, ENGINE_SNIPPET.format(cfg=str(CFG)))[0])
    for name, rows in eng.items():
        out[name]['engine'] = min(rows, key=lambda r: r['us_per_step'])
    return out


def main() -> int:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--baseline', default='e69cc98', help='git revision to compare against')
    ap.add_argument('--tries', type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / 'baseline'
        subprocess.run(['git', '-C', str(ROOT), 'worktree', 'add', '--detach', str(base),
                        args.baseline], check=True, capture_output=True)
        try:
            res = measure({'baseline': base, 'this tree': ROOT}, args.tries)
        finally:
            subprocess.run(['git', '-C', str(ROOT), 'worktree', 'remove', '--force', str(base)],
                           capture_output=True)
    b, c = res['baseline'], res['this tree']
    print(f'node cold start (median of {args.tries}, numba cache warm), baseline '
          f'{args.baseline} vs this tree:')
    print(f'  {"node":22s} {"build s":>16s} {"import s":>16s} {"process s":>16s}')
    for exe, _ in NODES:
        cells = ' '.join(f'{b[exe][k]:7.3f} {c[exe][k]:7.3f}'.rjust(16)
                         for k in ('build_s', 'import_s', 'process_s'))
        print(f'  {exe:22s} {cells}')
    be, ce = b['engine']['us_per_step'], c['engine']['us_per_step']
    print(f'engine (200 s at dt = 1e-3, best of {3 * args.tries}): {be:.2f} -> {ce:.2f} us/step '
          f'(ratio {ce / be:.2f})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
