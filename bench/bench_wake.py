"""CPU of one step's worth of node work after the thread slept (prints figures; asserts nothing).

    python bench/bench_wake.py [--calls N]

A node of the realtime graph sleeps between two messages (5 ms at 200 Hz), and on this
machine kind (a Firecracker guest: an idle vCPU halts, and the host runs other work on
the core meanwhile) code that ran in microseconds back to back takes many times that
right after such a sleep: caches and branch predictors start cold. This measures it for
a fixed piece of work like a node's callback: decode an ActuatorCommand from its CDR
bytes (:mod:`ftc_ros.bag.decode`), a small numpy update (a 4 x 4 matrix-vector product,
a clip, a norm), build the answering message and encode it (:mod:`ftc_ros.bag.encode`).
It times the work alone (``time.thread_time``, the sleep not counted) back to back, then
after a sleep of 0.5, 2 and 5 ms, and after 5 ms of busy waiting (the vCPU never halts),
and prints the mean and the median per call and the ratio to back to back.

It explains much of the graph's CPU a step (``bench/bench_graph.py``) and why it moves
with the hour: the nodes' callbacks run cold at every step, as here after 5 ms.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--calls', type=int, default=1000, help='calls per case')
    args = ap.parse_args(argv)
    import numpy as np
    from ftc_msgs.msg import ActuatorCommand

    from ftc_ros.bag.decode import decoder_for
    from ftc_ros.bag.encode import encoder_for
    from ftc_ros.nodes.common import finite_vector, float_array
    enc, dec = encoder_for(ActuatorCommand), decoder_for(ActuatorCommand)
    names = ['u11', 'u12', 'u21', 'u22']
    data = enc(ActuatorCommand(names=names, effort=[0.1, 0.2, 0.3, 0.4], step=7))
    a = np.eye(4) * 0.5
    lo, hi = -np.ones(4) * 10, np.ones(4) * 10

    def work() -> bytes:
        msg = dec(data)
        v = finite_vector(msg.effort, 4)
        u = np.clip(a @ v, lo, hi)
        out = ActuatorCommand()
        out.header = msg.header
        out.step = msg.step
        out.names = names
        out.effort = float_array(u)
        float(np.linalg.norm(u))
        return enc(out)

    def spin(d: float) -> None:
        t_end = time.perf_counter() + d
        while time.perf_counter() < t_end:
            pass

    cases = [('back to back', None), ('after 0.5 ms asleep', lambda: time.sleep(0.0005)),
             ('after 2 ms asleep', lambda: time.sleep(0.002)),
             ('after 5 ms asleep', lambda: time.sleep(0.005)),
             ('after 5 ms busy', lambda: spin(0.005))]
    for _ in range(200):
        work()
    hot = None
    print(f"bench_wake: one callback's work (decode, numpy, build, encode), {args.calls} calls "
          f'a case; us of thread CPU a call')
    for label, wait in cases:
        ts = []
        for _ in range(args.calls):
            if wait is not None:
                wait()
            t0 = time.thread_time()
            work()
            ts.append(time.thread_time() - t0)
        mean, med = 1e6 * statistics.fmean(ts), 1e6 * statistics.median(ts)
        hot = hot or mean
        print(f'  {label:22s} mean {mean:7.1f}  median {med:7.1f}  ({mean / hot:4.1f}x)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
