"""bag_recorder: records the run's topics to a rosbag2 bag with the MCAP storage plugin.

Records the contract topics (design.md), ``failures/state``, ``/diagnostics``
and any named in ``bag.topics``. A topic is subscribed once discovery shows a
publisher, with a QoS that matches every offered profile (reliable KEEP_ALL
when all publishers are reliable, else best effort with a queue of 1000;
transient local when all are), and the offered profiles are what the bag
records (``offered_qos_profiles``, as rosbag2 does). Callbacks are raw: the
serialized bytes go to the MCAP file as they arrive, no decode and re-encode.
In realtime, alone in its process, the recorder takes them every ``bag.poll_period``
s (:mod:`ftc_ros.nodes.polled`) instead of waking once per message.

Log time: with ``bag.stamp_time`` (lockstep) the header stamp, read from the
CDR bytes, for messages stamped with simulated time, and the newest such stamp
for the rest (``/diagnostics`` carries wall-clock stamps, a String none);
otherwise (realtime) the receive time. Gaps in the ``step`` counters of the
control topics are counted per topic: logged at the end, on ``/diagnostics``,
and in the bag's ``ftc_ros.recording`` record (MCAP metadata and
metadata.yaml custom_data), which also holds the mode and message counts.

The writer is :class:`ftc_ros.bag.live.LiveBagWriter` (``mcap.writer.Writer``
frames the MCAP records; ``bench/bench_bag.py`` measures it against the
hand-framed :class:`ftc_ros.bag.writer.BagWriter`: both hold 30 000 msg/s in
one process, see the bench). Crash safety: chunks go to disk when full and at
least every ``bag.flush_period`` s, so a SIGKILL loses at most the chunk in
progress (``ftc-ros bag repair`` rebuilds the index and metadata.yaml from the
rest).
SIGINT/SIGTERM: take what is queued (until the topics are quiet for 0.3 s,
or, while a run goes on, until nothing is queued; at most
``bag.drain_timeout`` s; a second signal skips this), then finalize the bag.
Without ``bag.scenario_file`` the scenario is recorded from ``/ftc/scenario``
(a replay publishes it).

Live view: with ``foxglove.address`` (``[HOST:]PORT``; '' = off) the recorder
also serves every topic it records over the Foxglove WebSocket protocol
(:mod:`ftc_ros.foxglove`: ros2msg schemas, the received CDR bytes forwarded
as they are, at most ``foxglove.rate`` messages a second per topic, failures
and latched topics always). A non-loopback host needs
``foxglove.allow_remote``. The port in use is logged (``foxglove: serving on
ws://...``) and written to ``foxglove.info_file`` when one is given.
"""
from __future__ import annotations

import json
import signal
import struct
import time
from typing import Dict, List

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from ..bag import (CONTRACT_TOPICS, META_RECORDING, META_SCENARIO, SCENARIO_TOPIC, BagError,
                   LiveBagWriter, offered_qos_yaml, provenance_info, qos_dict, qos_yaml,
                   recording_qos, typestore)
from ..bag_tools import STEP_TYPES, StepGaps, msg_class, step_of
from ..foxglove import from_params as foxglove_from_params
from ..foxglove import schema as foxglove_schema
from ..params import Field, ParamsError, validate
from . import intra
from .common import Diagnostics, ReadyReporter, create_timer, declare_schema, run_node
from .checkpoint import CHECKPOINTED, checkpoint_topic
from .polled import PolledSubscriptions

RECORDER_SCHEMA = {
    'bag.path': Field('str', doc='output bag directory (must not exist or be empty)'),
    'bag.topics': Field('str[]', required=False, default=None,
                        doc='extra topics to record (name:type, e.g. /joint_states:'
                            'sensor_msgs/msg/JointState; the type may be left out)'),
    'bag.stamp_time': Field('bool', required=False, default=True,
                            doc='log time = header stamp (lockstep); false: receive time'),
    'bag.scenario_file': Field('str', required=False, default='',
                               doc='scenario file recorded into the bag'),
    'bag.flush_period': Field('float', required=False, default=0.5, min=0.0,
                              min_exclusive=True,
                              doc='write the chunk in progress to disk at least this often (s)'),
    'bag.compression': Field('str', required=False, default='none', choices=['none', 'zstd'],
                             doc='chunk compression (none, as ros2 bag record; zstd: '
                                 'about 3.5x smaller)'),
    'bag.drain_timeout': Field('float', required=False, default=10.0, min=0.0,
                               doc='on SIGINT/SIGTERM: take queued messages for at most this '
                                   'long (s) before closing'),
    'bag.poll_period': Field('float', required=False, default=0.02, min=0.0, max=1.0,
                             doc='realtime, recorder in a process of its own: take the '
                                 'recorded topics every this many seconds, not a wake per '
                                 'message (0: a callback per message; log time stays the '
                                 'receive time)'),
    'graph.mode': Field('str', required=False, default='lockstep',
                        choices=['lockstep', 'realtime']),
    **foxglove_schema(),
}

EXTRA_TOPICS = {'failures/state': 'ftc_msgs/msg/FailureState',
                '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
                # the stateful nodes' checkpoints (nodes/checkpoint.py): what a respawned
                # node restored, and the estimates' history at the checkpoint period
                **{checkpoint_topic(n): 'ftc_msgs/msg/Checkpoint' for n in CHECKPOINTED}}

#: stamped with the wall clock even in lockstep (log time: the newest simulated stamp)
_WALL_STAMPED = {'diagnostic_msgs/msg/DiagnosticArray'}


def header_stamp_ns(data: bytes) -> int:
    """header.stamp (first field) of a CDR message in integer ns."""
    sec, nsec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)
    return sec * 1_000_000_000 + nsec


def _sim_stamped(msgtype: str) -> bool:
    """True when the type's first field is a Header or a Time (and not wall-stamped)."""
    if msgtype in _WALL_STAMPED:
        return False
    try:
        fields = typestore().fielddefs[msgtype][1]
    except KeyError:
        return False
    if not fields:
        return False
    _, (_, detail) = fields[0]
    return detail in ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')


def _cdr_string(data: bytes) -> str:
    """The text of a serialized std_msgs/String."""
    n, = struct.unpack_from('<I' if data[1] & 1 else '>I', data, 4)
    return bytes(data[8:8 + max(0, n - 1)]).decode('utf-8', errors='replace')


class BagRecorder(Node):
    """Recorder node: the run's topics -> rosbag2/MCAP (see the module docstring)."""

    def __init__(self):
        super().__init__('bag_recorder')
        p = validate(declare_schema(self, RECORDER_SCHEMA), RECORDER_SCHEMA,
                     '<parameters of bag_recorder>')
        self.stamp_time = p['bag.stamp_time']
        self.mode = p['graph.mode']
        self.flush_period = p['bag.flush_period']
        self.drain_timeout = p['bag.drain_timeout']
        self.poll_period = p['bag.poll_period']
        self.drained = None
        # realtime alone: the topics are taken on a timer (nodes/polled.py); lockstep
        # and a container keep a callback per message
        self.polled = PolledSubscriptions(self) if (
            p['bag.poll_period'] > 0 and self.mode == 'realtime' and not intra.composed()) \
            else None
        scenario_text = None
        if p['bag.scenario_file']:
            with open(p['bag.scenario_file']) as fh:
                scenario_text = fh.read()
        topics: Dict[str, str] = {('/' + t if not t.startswith('/') else t): ty
                                  for t, ty in {**CONTRACT_TOPICS, **EXTRA_TOPICS}.items()}
        for spec in p['bag.topics'] or []:
            name, _, ty = spec.partition(':')
            topics[name if name.startswith('/') else '/' + name] = ty
        if scenario_text is None:
            topics[SCENARIO_TOPIC] = 'std_msgs/msg/String'
        self.live = self._live_view(p, topics)
        try:
            self.writer = LiveBagWriter(p['bag.path'], scenario_text=scenario_text,
                                        provenance=provenance_info(),
                                        compression=p['bag.compression'])
        except BagError as exc:
            if self.live is not None:
                self.live.stop()
            raise ParamsError('<parameters of bag_recorder>', 'bag.path',
                              'a new or empty directory', str(exc)) from None
        self.writer.add_metadata(META_RECORDING, {'json': json.dumps(self._recording(False))})
        self.topics = topics
        self.pending: Dict[str, str] = dict(topics)
        self.subs: List = []
        self.counts: Dict[str, int] = {t: 0 for t in topics}
        self.steps: Dict[str, StepGaps] = {}
        self.sim_now = 0
        self._signals = 0
        self.finished = False
        self.discovery_timer = create_timer(self, 0.1, self._discover)
        self._discover()
        self.flush_timer = create_timer(self, self.flush_period, self._flush)
        if self.polled is not None:
            self.poll_timer = create_timer(self, self.poll_period, self.polled.take_all)
        self.diag = Diagnostics(self)
        self.diag_timer = create_timer(self, 1.0, self._diagnostics)
        self.ready = ReadyReporter(self, 'bag_recorder')
        if not intra.composed():
            # alone, the first signal ends the spin loop (then drain and close); in a
            # container the process's handler ends it and every node drains in turn
            signal.signal(signal.SIGINT, self._on_signal)
            signal.signal(signal.SIGTERM, self._on_signal)
        self.get_logger().info(f'recording {len(topics)} topics to {p["bag.path"]} '
                               f'({self.mode}, log time = '
                               f'{"header stamp" if self.stamp_time else "receive time"})')

    def _live_view(self, p: dict, topics: Dict[str, str]):
        """The Foxglove server of ``foxglove.address`` (None when off); ParamsError if refused.

        The topics whose type is known have their channels from the start.
        """
        live = foxglove_from_params(p, '<parameters of bag_recorder>', 'ftc_ros bag_recorder',
                                    topics)
        if live is not None:
            self.get_logger().info(live.serving_line())
        return live

    # -- subscriptions ---------------------------------------------------------------------
    def _discover(self) -> None:
        """Subscribe to every topic whose publishers discovery shows, with their offered QoS."""
        for topic, ty in list(self.pending.items()):
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            ty = ty or infos[0].topic_type
            del self.pending[topic]
            try:
                cls = msg_class(ty)
                self.writer.add_topic(topic, ty, offered_qos_yaml(infos))
            except BagError as exc:
                self.get_logger().error(f'not recording {topic}: {exc}')
                continue
            qos = recording_qos([qos_dict(i.qos_profile) for i in infos])
            self.topics[topic] = ty
            if ty in STEP_TYPES:
                self.steps[topic] = StepGaps()
            callback = self._callback(topic, ty)
            if self.live is not None:
                callback = self._forwarding(callback, topic, ty, qos)
            if self.polled is not None:
                self.polled.add(cls, topic, qos, callback)
            else:
                self.subs.append(intra.create_subscription(self, cls, topic, callback, qos,
                                                           raw=True))
        if not self.pending:
            self.discovery_timer.cancel()

    def _forwarding(self, record, topic: str, msgtype: str, qos):
        """``record`` and then the live view's forwarder of the topic (latched: as offered)."""
        from rclpy.qos import DurabilityPolicy
        forward = self.live.add_topic(topic, msgtype,
                                      latched=qos.durability == DurabilityPolicy.TRANSIENT_LOCAL)
        if forward is None:
            self.get_logger().warning(f'foxglove: not serving {topic}: no definition of '
                                      f'{msgtype} here')
            return record

        def record_and_forward(data: bytes, received_ns=None) -> None:
            record(data, received_ns)
            forward(data)
        return record_and_forward

    def _callback(self, topic: str, msgtype: str):
        """What records a message of ``topic``: ``f(data, received_ns=None)``.

        ``received_ns``: when the middleware received it, for a message taken later
        (:mod:`ftc_ros.nodes.polled`); None: now.
        """
        write = self.writer.write_raw
        counts = self.counts
        gaps = self.steps.get(topic)
        if topic == SCENARIO_TOPIC:
            def on_scenario(data: bytes, _received_ns=None) -> None:
                text = _cdr_string(data)
                if META_SCENARIO not in self.writer.custom_data:
                    self.writer.add_metadata(META_SCENARIO, {'text': text})
                    self.writer.set_custom_data(META_SCENARIO, text)
                write(topic, self.sim_now if self.stamp_time else time.time_ns(), data)
                counts[topic] += 1
            return on_scenario
        if not self.stamp_time:
            def on_receive(data: bytes, received_ns=None) -> None:
                write(topic, time.time_ns() if received_ns is None else received_ns, data)
                counts[topic] += 1
                if gaps is not None:
                    gaps.add(step_of(data))
            return on_receive
        if not _sim_stamped(msgtype):
            def on_unstamped(data: bytes, _received_ns=None) -> None:
                write(topic, self.sim_now, data)
                counts[topic] += 1
            return on_unstamped

        def on_stamped(data: bytes, _received_ns=None) -> None:
            t = header_stamp_ns(data)
            if t < 0:
                t = self.sim_now
            elif t > self.sim_now:
                self.sim_now = t
            write(topic, t, data)
            counts[topic] += 1
            if gaps is not None:
                gaps.add(step_of(data))
        return on_stamped

    # -- housekeeping ----------------------------------------------------------------------
    def _flush(self) -> None:
        if self.writer.buffered_messages:
            self.writer.flush()

    def _missing(self) -> int:
        return sum(g.missing for g in self.steps.values())

    def _recording(self, final: bool) -> dict:
        info = {'mode': self.mode, 'stamp_time': self.stamp_time,
                'log_time': 'header stamp (simulated time)' if self.stamp_time else
                'receive time (wall clock)', 'flush_period_s': self.flush_period,
                'taken': (f'every {self.poll_period} s' if self.polled is not None
                          else 'a callback per message'),
                'finalized': final}
        if final:
            info['messages'] = dict(self.counts)
            info['steps'] = {t: g.as_dict() for t, g in self.steps.items()}
            info['missing_steps'] = self._missing()
            info['not_published'] = sorted(self.pending)
            info['drain'] = self.drained
        return info

    def _diagnostics(self) -> None:
        missing = self._missing()
        level = DiagnosticStatus.WARN if missing else DiagnosticStatus.OK
        vals = {'messages': sum(self.counts.values()), 'missing_steps': missing,
                'buffered': self.writer.buffered_messages}
        vals.update({f'missing {t}': g.missing for t, g in self.steps.items()})
        if self.live is not None:
            vals['foxglove'] = self.live.url
        self.diag.publish(level, f'{missing} steps missing' if missing else 'recording', vals)

    def _on_signal(self, signum, frame) -> None:  # noqa: ARG002 - signal handler signature
        """First SIGINT/SIGTERM: end the spin loop (drain, finalize); a second: hurry."""
        self._signals += 1
        self.finished = True
        if self._signals > 1:
            raise KeyboardInterrupt

    def drain(self, executor) -> None:
        """Take what is queued at the signal, then close.

        Ends when the topics are quiet for 0.3 s (the run is over), or, after
        0.5 s, at the first moment nothing is queued (a live run goes on: what
        arrives later was sent after the signal), or after ``bag.drain_timeout``
        s, or at a second signal. Noted in the recording record (``drain``).
        """
        t0 = quiet_since = time.monotonic()
        first = last = sum(self.counts.values())
        empty = 0
        why = 'quiet'
        while True:
            now = time.monotonic()
            if self._signals >= 2:
                why = 'second signal'
                break
            if now - quiet_since >= 0.3:
                break
            if now - t0 >= self.drain_timeout:
                why = 'timeout'
                break
            executor.spin_once(timeout_sec=0.002)
            if self.polled is not None:
                self.polled.take_all()
            n = sum(self.counts.values())
            if n != last:
                last = n
                quiet_since = time.monotonic()
                empty = 0
            else:
                empty += 1
                if empty >= 2 and time.monotonic() - t0 >= 0.5:
                    why = 'caught up'
                    break
        cut = why in ('second signal', 'timeout')
        self.drained = {'messages': last - first, 'seconds': round(time.monotonic() - t0, 3),
                        'ended': why, 'cut': cut}
        if cut:
            self.get_logger().warning(f'stopped draining ({why}) after '
                                      f'{self.drained["seconds"]} s, messages still queued')

    def linger(self, executor) -> None:
        """After a signal ended the spin loop: drain (run_node calls this)."""
        self.drain(executor)

    def on_shutdown(self) -> None:
        """Finalize the bag (index, metadata.yaml, the recording record)."""
        if self.polled is not None:
            self.polled.take_all()
            self.polled.destroy()
        fallback = qos_yaml(history='keep_all') if self.mode == 'lockstep' else \
            qos_yaml(reliability='best_effort', depth=1)
        for topic, ty in self.pending.items():
            if topic.lstrip('/') in CONTRACT_TOPICS:   # every bag holds the contract topics
                self.writer.add_topic(topic, ty, fallback)
        if self.live is not None:
            self.get_logger().info(self.live.summary())
            self.live.stop()
        rec = json.dumps(self._recording(True), sort_keys=True)
        self.writer.add_metadata(META_RECORDING, {'json': rec})
        self.writer.set_custom_data(META_RECORDING, rec)
        self.writer.close()
        gaps = ', '.join(f'{t} {g.missing}' for t, g in self.steps.items()) or 'none counted'
        self.get_logger().info(f'bag closed: {sum(self.counts.values())} messages; missing '
                               f'steps: {gaps}')


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros bag_recorder`)."""
    return run_node(BagRecorder, argv)


if __name__ == '__main__':
    raise SystemExit(main())
