"""Per-call costs of rclpy that the nodes pay every step (prints figures; asserts nothing).

    python bench/bench_rclpy.py [--calls N]

* publish of a PlantState (5 + 2 floats) with no subscriber: median time of
  ``Publisher.publish(msg)``, of publishing the same message pre-serialized, and
  of ``serialize_message`` alone, each called back to back ("hot") and with a
  0.5 ms sleep between calls ("cold", as a node is between two messages);
* a 1 kHz timer for 3 s on the EventsExecutor: CPU time per callback for a bound
  method and for :func:`ftc_ros.nodes.common.create_timer` (a plain function
  with a preset ``__signature__``, which rclpy's per-call signature inspection
  reads instead of computing), and the ratio of the two.

Runs in one process on its own ROS domain (loopback discovery).
"""
from __future__ import annotations

import argparse
import array
import os
import resource
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:          # run from a checkout
    sys.path.insert(0, str(ROOT))


def _median_us(fn, calls: int, sleep_s: float) -> float:
    ts = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
        if sleep_s:
            time.sleep(sleep_s)
    return 1e6 * statistics.median(ts)


def _timer_cpu_us(node, executor, make_timer, seconds: float) -> float:
    """CPU time per call of a 1 kHz timer whose callback only counts."""
    calls = [0]

    class Counter:
        def tick(self) -> None:
            calls[0] += 1

    timer = make_timer(node, 0.001, Counter().tick)
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.1)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    node.destroy_timer(timer)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return 1e6 * cpu / max(calls[0], 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--calls', type=int, default=3000)
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from ftc_msgs.msg import PlantState
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    from ftc_ros.nodes.common import create_timer

    rclpy.init(domain_id=int(os.environ.get('FTC_ROS_BENCH_DOMAIN', '97')))
    node = rclpy.create_node('bench_rclpy')
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(PlantState, 'bench_rclpy/state', qos)
    msg = PlantState()
    msg.x = array.array('d', [0.0] * 5)
    msg.y = array.array('d', [0.0] * 2)
    raw = serialize_message(msg)
    print(f'bench_rclpy: {os.cpu_count()} cores, load '
          f'{" ".join(Path("/proc/loadavg").read_text().split()[:3])}')
    for label, sleep_s in (('hot ', 0.0), ('cold', 0.0005)):
        t_msg = _median_us(lambda: pub.publish(msg), args.calls, sleep_s)
        t_raw = _median_us(lambda: pub.publish(raw), args.calls, sleep_s)
        t_ser = _median_us(lambda: serialize_message(msg), args.calls, sleep_s)
        print(f'publish {label}: message {t_msg:6.1f} us, pre-serialized {t_raw:6.1f} us, '
              f'serialize_message {t_ser:6.1f} us (medians, no subscriber)')
    ex = EventsExecutor()
    ex.add_node(node)
    method = _timer_cpu_us(node, ex, lambda n, p, cb: n.create_timer(p, cb), 3.0)
    preset = _timer_cpu_us(node, ex, create_timer, 3.0)
    print(f'timer 1 kHz, CPU per callback: bound method {method:6.1f} us, '
          f'create_timer {preset:6.1f} us ({method / max(preset, 1e-9):.2f}x)')
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
