"""Benchmark of the generated CDR encoders against rclpy's serialize_message (prints figures).

    python bench/bench_encode.py [--calls N]

For each message type the project publishes, with contents of the size a run
has (Kamali plant: 12 states, 6 outputs, 6 actuators; diagnostics: 3 statuses
of 4 key/values), prints the median microseconds per message of
``serialize_message`` and of ``encoder_for(type)``, and their ratio. Asserts
nothing.
"""
from __future__ import annotations

import argparse
import array
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:          # run from a checkout without the colcon environment
    sys.path.insert(0, str(ROOT))

from rclpy.serialization import serialize_message  # noqa: E402

from ftc_ros.bag.encode import encoder_for  # noqa: E402


def _d(n, k=1.0):
    return array.array('d', [k * (i + 0.5) for i in range(n)])


def _messages():
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from ftc_msgs.msg import (ActuatorCommand, ControllerStatus, FailureEvent, FailureState,
                              PlantState, ReferenceState)
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header, String

    def hdr():
        return Header(stamp=Time(sec=12, nanosec=345000000), frame_id='world')
    names = ['u%d' % i for i in range(6)]
    yield 'PlantState', PlantState(header=hdr(), step=1234, x=_d(12), y=_d(6), y_dot=_d(6))
    yield 'ReferenceState', ReferenceState(header=hdr(), step=1234, r=_d(6), y_m=_d(6),
                                           y_m_dot=_d(6), y_m_ddot=_d(6))
    yield 'ActuatorCommand', ActuatorCommand(header=hdr(), step=1234, names=names, effort=_d(6))
    yield 'ControllerStatus', ControllerStatus(
        header=hdr(), step=1234, controller='adaptive', e=_d(6), e_norm=0.25,
        estimate_names=['theta_%d' % i for i in range(4)], estimate_norms=_d(4),
        adapting=True, status=0, message='')
    yield 'FailureEvent', FailureEvent(header=hdr(), event_id=3, actuator='u2', index=2, mode=1,
                                       value=0.5, applied_value=0.5, start_time=5.0,
                                       duration=0.0, source=0, message='u2 stuck at 0.5')
    yield 'FailureState', FailureState(header=hdr(), step=1234, names=names,
                                       groups=array.array('I', [0, 0, 1, 1, 2, 2]),
                                       modes=array.array('B', [0, 1, 0, 0, 0, 0]),
                                       values=_d(6), since=_d(6))
    yield 'DiagnosticArray', DiagnosticArray(header=hdr(), status=[
        DiagnosticStatus(level=b'\x00', name='ftc/node%d' % k, message='ok', hardware_id='sim',
                         values=[KeyValue(key='key%d' % i, value='%.3f' % i) for i in range(4)])
        for k in range(3)])
    yield 'String', String(data='scenario: kamali\n' * 20)
    yield 'Clock', Clock(clock=Time(sec=12, nanosec=345000000))
    yield 'JointState', JointState(header=hdr(), name=['j%d' % i for i in range(7)],
                                   position=_d(7), velocity=_d(7), effort=_d(7))
    ps = PoseStamped(header=hdr())
    ps.pose.position.x, ps.pose.orientation.w = 1.0, 1.0
    yield 'PoseStamped', ps


def _medians_us(fns, msg, calls: int):
    """Median us per call of each of ``fns``, timed in interleaved batches.

    The machine's load then weighs on all of them alike.
    """
    for fn in fns:
        for _ in range(min(500, calls)):
            fn(msg)
    reps = [[] for _ in fns]
    batch = 50
    for _ in range(max(1, calls // batch)):
        for fn, r in zip(fns, reps):
            t0 = time.perf_counter_ns()
            for _ in range(batch):
                fn(msg)
            r.append((time.perf_counter_ns() - t0) / batch)
    return [float(np.median(r)) / 1e3 for r in reps]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--calls', type=int, default=20000, help='calls per type and encoder')
    a = ap.parse_args()
    print('%-18s %6s %12s %12s %7s' % ('type', 'bytes', 'serialize us', 'encoder us', 'ratio'))
    for name, msg in _messages():
        enc = encoder_for(type(msg))
        if enc is None:
            print('%-18s  (no encoder: serialize_message fallback)' % name)
            continue
        t_ref, t_enc = _medians_us((serialize_message, enc), msg, a.calls)
        print('%-18s %6d %12.2f %12.2f %6.1fx'
              % (name, len(enc(msg)), t_ref, t_enc, t_ref / t_enc))


if __name__ == '__main__':
    main()
