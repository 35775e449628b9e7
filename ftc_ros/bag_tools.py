"""Working with recorded bags: replay, repair, the controller-in-the-loop check, reports.

Commands (dispatched by :mod:`ftc_ros.cli`):

* ``ftc-ros replay BAG [--rate R] [--loop] [--topics T ...] [--start-offset S] [--clock]
  [--wait-for-subscribers N]``: :func:`cmd_replay`, the same playback as the
  ``bag_player`` node (:class:`Player`). Messages go out as the serialized bytes
  the bag holds (no decode and re-encode), in log-time order, each at
  ``wall start + (log time - start) / R``, with the QoS the bag recorded as
  offered (see :func:`replay_qos`). ``--clock`` publishes ``/clock`` (the bag
  time of the moment) at 100 Hz of wall time. ``--foxglove [HOST:]PORT`` also
  serves the played topics live over the Foxglove WebSocket protocol
  (:mod:`ftc_ros.foxglove`, :meth:`Player.attach_live`).
* ``ftc-ros bag repair BAG``: :func:`cmd_repair`, :func:`ftc_ros.bag.repair.repair_bag`.
* ``ftc-ros bag check-controller BAG [--set KEY=VALUE ...]``:
  :func:`cmd_check_controller`, :func:`check_controller`: feeds the bag's recorded
  ``plant/state`` and ``reference/state`` into the scenario's controller (built
  from the scenario text the bag records, with ``--set`` applied) and compares
  its commands with the recorded ``actuators/command``.
* ``ftc-ros report BAG``: :func:`write_bag_report` (via ``cli.cmd_report``),
  for offline bags (``ftc_ros.series`` record) and graph bags (lockstep,
  realtime, recorded replays) alike.

The live recorder (``nodes/bag_recorder.py``) uses the ``step`` counters here;
the QoS helpers live in :mod:`ftc_ros.bag.qos` (re-exported here). rclpy is
imported only where a command needs it.
"""
from __future__ import annotations

import importlib
import json
import math
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .bag import (CONTRACT_TOPICS, META_SERIES, BagError, RawMessages, bag_files, bag_path,
                  contract_columns, decode_columns, fq, guess_mode, msgtype_name,
                  offered_qos_yaml, parse_qos, qos_compatible, qos_dict, read_info,
                  read_messages, recording_info, recording_qos, replay_qos, result_from_bag,
                  scan_mcap, scenario_text, typestore)

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2

#: the player starts once every awaited subscription has been matched this long (s)
SETTLE_S = 0.5


# --------------------------------------------------------------------------------------
# The step counters of the control topics (recorder hot path: no decoding)
# --------------------------------------------------------------------------------------

#: Types whose second field (after std_msgs/Header) is ``uint64 step``, published every step.
STEP_TYPES = frozenset({'ftc_msgs/msg/PlantState', 'ftc_msgs/msg/ReferenceState',
                        'ftc_msgs/msg/ActuatorCommand', 'ftc_msgs/msg/ControllerStatus'})


def step_of(data: bytes) -> int | None:
    """``step`` of a serialized message that starts with a Header then ``uint64 step``.

    Read from the CDR bytes (XCDR1 aligns the uint64 to 8, XCDR2 to 4); None if
    the bytes are too short.
    """
    if len(data) < 16:
        return None
    fmt = '<' if data[1] & 1 else '>'
    n, = struct.unpack_from(fmt + 'I', data, 12)     # header.frame_id length
    align = 4 if data[1] >= 6 else 8
    pos = (8 + 4 + n + align - 1) & -align           # offsets count from the CDR body
    if 4 + pos + 8 > len(data):
        return None
    return struct.unpack_from(fmt + 'Q', data, 4 + pos)[0]


class StepGaps:
    """Counts gaps in one topic's ``step`` sequence as messages arrive.

    ``missing``: steps skipped over (a jump from 7 to 10 misses 2); ``jumps``:
    how many such jumps; ``repeats``: messages whose step is not above the last
    (lockstep resends).
    """

    __slots__ = ('count', 'first', 'jumps', 'last', 'missing', 'repeats')

    def __init__(self) -> None:
        """Start empty."""
        self.count = 0
        self.first: int | None = None
        self.last: int | None = None
        self.missing = 0
        self.jumps = 0
        self.repeats = 0

    def add(self, step: int | None) -> None:
        """Note one message's step (None: unreadable, ignored)."""
        if step is None:
            return
        self.count += 1
        last = self.last
        if last is None:
            self.first = self.last = step
        elif step == last + 1:
            self.last = step
        elif step > last:
            self.missing += step - last - 1
            self.jumps += 1
            self.last = step
        else:
            self.repeats += 1

    def as_dict(self) -> dict[str, int | None]:
        """The counters as a dict."""
        return {'messages': self.count, 'first_step': self.first, 'last_step': self.last,
                'missing_steps': self.missing, 'gaps': self.jumps, 'repeats': self.repeats}


# --------------------------------------------------------------------------------------
# Message classes
# --------------------------------------------------------------------------------------

def msg_class(msgtype: str) -> Any:
    """The Python message class of ``pkg/msg/Type`` (BagError if it is not installed)."""
    name = msgtype_name(msgtype)
    parts = name.split('/')
    if len(parts) != 3:
        raise BagError(f'message type {msgtype!r}: expected pkg/msg/Type')
    pkg, sub, cls = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.{sub}'), cls)
    except (ImportError, AttributeError):
        raise BagError(f'unknown message type {name!r}: no Python package {pkg} provides it '
                       f'here, so it cannot be published') from None


# --------------------------------------------------------------------------------------
# Playback
# --------------------------------------------------------------------------------------

class Playback:
    """A bag's messages in log-time order (serialized), with their topics' types and QoS.

    MCAP bags are scanned directly (no decoding); other storage goes through
    rosbags. ``topics``: names to keep (relative or absolute); a name the bag
    lacks raises :class:`BagError`.
    """

    def __init__(self, path: str | Path, topics: Sequence[str] | None = None):
        """Read the bag's index of messages (the payloads stay in the loaded file)."""
        p = bag_path(path)
        self.path = p
        files = bag_files(p)
        names: list[str] = []
        types: list[str] = []
        profiles: list[list[dict[str, Any]]] = []
        if all(f.suffix == '.mcap' for f in files):
            scan = scan_mcap(files, None)
            cids, times, raws = scan.in_file_order()
            index: dict[int, int] = {}
            for cid, (topic, msgtype, meta) in sorted(scan.channels.items()):
                t = fq(topic)
                if t not in names:
                    names.append(t)
                    types.append(msgtype_name(msgtype))
                    try:
                        profiles.append(parse_qos(meta.get('offered_qos_profiles', '')))
                    except BagError:
                        profiles.append([])
                index[cid] = names.index(t)
            tidx = np.asarray([index[int(c)] for c in cids], dtype=np.int64)
        else:
            items: list[bytes] = []
            tl: list[int] = []
            ti: list[int] = []
            info = read_info(p)
            for topic, (msgtype, _) in info['topics'].items():
                names.append(fq(topic))
                types.append(msgtype_name(msgtype))
                profiles.append([])
            for topic, t, data in read_messages(p, raw=True):
                items.append(data)
                tl.append(t)
                ti.append(names.index(fq(topic)))
            raws = RawMessages(items)
            times = np.asarray(tl, dtype=np.uint64)
            tidx = np.asarray(ti, dtype=np.int64)
        self.topic_names = names
        self.types = types
        self.profiles = profiles
        self.start_ns = int(times.min()) if len(times) else 0
        self.end_ns = int(times.max()) if len(times) else 0
        keep = list(range(len(names)))
        if topics:
            want = [fq(t) for t in topics]
            if missing := [t for t in want if t not in names]:
                raise BagError(f'{p}: no topic {", ".join(missing)} in the bag; it holds '
                               f'{", ".join(names)}')
            keep = [names.index(t) for t in want]
        sel = np.nonzero(np.isin(tidx, keep))[0]
        order = sel[np.argsort(times[sel], kind='stable')]
        self._raws = raws
        self.order = order
        self.times = times[order].astype(np.int64)
        self.topic_index = tidx[order]
        self.selected = sorted(set(keep))

    def start_at(self, offset_s: float) -> int:
        """Bag time (ns) ``offset_s`` after the start; ValueError beyond the end."""
        t = self.start_ns + round(float(offset_s) * 1e9)
        if len(self.times) and t > self.end_ns:
            raise ValueError(f"start offset {offset_s:g} s: beyond the bag's end "
                             f'({(self.end_ns - self.start_ns) / 1e9:g} s)')
        return t

    def __len__(self) -> int:
        """Messages selected for playback."""
        return len(self.order)

    def data(self, i: int) -> bytes:
        """Serialized bytes of the i-th message (in playback order)."""
        return self._raws.get(int(self.order[i]))


@dataclass
class PlayOptions:
    """How to play a bag (``ftc-ros replay`` options, ``bag_player`` parameters)."""

    rate: float = 1.0
    loop: bool = False
    topics: Sequence[str] | None = None
    start_offset: float = 0.0
    clock: bool = False
    clock_rate: float = 100.0
    wait_for_subscribers: int = 0
    wait_timeout: float = 30.0

    def check(self) -> None:
        """Raise ValueError for options that cannot be played."""
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f'rate: expected a positive number, found {self.rate!r}')
        if not (math.isfinite(self.start_offset) and self.start_offset >= 0):
            raise ValueError(f'start offset: expected seconds >= 0, found {self.start_offset!r}')
        if not (math.isfinite(self.clock_rate) and self.clock_rate > 0):
            raise ValueError(f'clock rate: expected a positive number, found {self.clock_rate!r}')
        if self.wait_for_subscribers < 0:
            raise ValueError('wait for subscribers: expected a count >= 0')


class Player:
    """Publishes a :class:`Playback` on a node, from a thread of its own.

    Timing: message i goes out at ``wall0 + (t_i - t_start) / rate`` where
    ``t_start`` = bag start + start offset; waits use ``threading.Event.wait``
    (the achieved error is in :meth:`stats`). With ``wait_for_subscribers`` N
    the play starts once the contract topics played (all played topics if
    none is a contract topic) have N subscribers each and every subscription
    discovery shows on a played topic has matched, or after ``wait_timeout`` s
    with a warning. After the last message it waits (up to
    5 s) until reliable subscribers have acknowledged everything.
    """

    def __init__(self, node: Any, playback: Playback, opts: PlayOptions):
        """Create the publishers (in the caller's thread)."""
        opts.check()
        self.node = node
        self.pb = playback
        self.opts = opts
        self.log = node.get_logger()
        self.t_start = playback.start_at(opts.start_offset)
        self.first = int(np.searchsorted(playback.times, self.t_start, side='left'))
        self.pubs: dict[int, Any] = {}
        self.skip: set[int] = set()
        for i in playback.selected:
            topic = playback.topic_names[i]
            if opts.clock and topic == '/clock':
                self.skip.add(i)      # --clock publishes /clock itself
                continue
            self.pubs[i] = node.create_publisher(msg_class(playback.types[i]), topic,
                                                 replay_qos(playback.profiles[i]))
        self.clock_pub = None
        if opts.clock:
            from rosgraph_msgs.msg import Clock
            self._clock_type = Clock
            self.clock_pub = node.create_publisher(Clock, '/clock', 10)
        self._stop = threading.Event()
        self.done = threading.Event()
        self.error = ''
        self.published = 0
        self.loops = 0
        self.matched = True
        n = max(0, len(playback) - self.first)
        self.lateness = np.full(n, np.nan)      # first pass: publish time - scheduled time (ns)
        self.wall_s = 0.0
        #: topic index -> the live view's forwarder (attach_live)
        self.forward: dict[int, Any] = {}
        self.live: Any = None
        self.thread = threading.Thread(target=self._run, name='bag_player', daemon=True)

    def played_types(self) -> dict[str, str]:
        """Topic -> type of every topic this player publishes."""
        return {self.pb.topic_names[i]: self.pb.types[i] for i in self.pubs}

    def attach_live(self, live: Any) -> None:
        """Also hand every played message to a :class:`ftc_ros.foxglove.LiveView` (before start).

        Each played topic gets a channel (latched when the bag recorded it transient
        local); topics whose type the live view has no definition of are left out.
        """
        from rclpy.qos import DurabilityPolicy
        self.live = live
        for i, pub in self.pubs.items():
            fwd = live.add_topic(self.pb.topic_names[i], self.pb.types[i],
                                 latched=pub.qos_profile.durability ==
                                 DurabilityPolicy.TRANSIENT_LOCAL)
            if fwd is None:
                self.log.warning(f'foxglove: not serving {self.pb.topic_names[i]}: no '
                                 f'definition of {self.pb.types[i]} here')
            else:
                self.forward[i] = fwd

    # -- control --------------------------------------------------------------------------
    def start(self) -> None:
        """Start playing."""
        self.thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop playing and wait for the thread."""
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout)

    # -- the thread -----------------------------------------------------------------------
    def _wait_matched(self) -> None:
        """Wait for N subscribers on the contract topics, and for every discovered one."""
        n = self.opts.wait_for_subscribers
        if n <= 0:
            return
        names = self.pb.topic_names
        contract = {fq(t) for t in CONTRACT_TOPICS}
        watch = {i for i in self.pubs if names[i] in contract} or set(self.pubs)
        deadline = time.monotonic() + self.opts.wait_timeout
        settled: float | None = None
        while not self._stop.is_set():
            short = []
            for i, pub in self.pubs.items():
                # subscriptions discovery shows (that can match this publisher) must match too,
                # so a subscriber present from the start misses nothing
                known = sum(qos_compatible(pub.qos_profile, info.qos_profile) for info in
                            self.node.get_subscriptions_info_by_topic(names[i]))
                if pub.get_subscription_count() < max(n if i in watch else 0, known):
                    short.append(names[i])
            if not short:
                # endpoints of one subscriber are announced one by one: all matched for
                # SETTLE_S in a row before the play starts
                settled = settled or time.monotonic()
                if time.monotonic() - settled >= SETTLE_S:
                    return
            else:
                settled = None
            if time.monotonic() > deadline:
                self.matched = False
                self.log.warning(f'{len(short)} topics lack subscribers after '
                                 f'{self.opts.wait_timeout:g} s ({", ".join(short)}); playing '
                                 f'anyway')
                return
            self._stop.wait(0.02)

    def _publish_clock(self, bag_ns: int) -> None:
        bag_ns = max(0, int(bag_ns))
        if bag_ns <= self._last_clock:      # /clock never runs backwards within a pass
            return
        self._last_clock = bag_ns
        sec, nsec = divmod(bag_ns, 1_000_000_000)
        msg = self._clock_type()
        msg.clock.sec = sec
        msg.clock.nanosec = nsec
        self.clock_pub.publish(msg)

    def _play_once(self, first_pass: bool) -> None:
        pb = self.pb
        rate = self.opts.rate
        times = pb.times
        tidx = pb.topic_index
        pubs = self.pubs
        skip = self.skip
        stop = self._stop
        clock_ns = round(1e9 / self.opts.clock_rate) if self.clock_pub is not None else 0
        t0 = self.t_start
        self._last_clock = -1
        wall0 = time.monotonic_ns()
        next_clock = wall0 if clock_ns else None
        lateness = self.lateness
        forward = self.forward
        for j, i in enumerate(range(self.first, len(pb))):
            target = wall0 + int((int(times[i]) - t0) / rate)
            while True:
                now = time.monotonic_ns()
                if next_clock is not None and next_clock <= now:
                    self._publish_clock(t0 + int((now - wall0) * rate))
                    next_clock += clock_ns
                    continue
                if now >= target:
                    break
                wake = target if next_clock is None else min(target, next_clock)
                if stop.wait(min(wake - now, 100_000_000) / 1e9):
                    return
            k = int(tidx[i])
            if k in skip:
                continue
            t_pub = time.monotonic_ns()
            data = pb.data(i)
            pubs[k].publish(data)
            self.published += 1
            if first_pass:
                lateness[j] = t_pub - target
            fwd = forward.get(k)
            if fwd is not None:
                fwd(data)
        if self.clock_pub is not None and len(pb):
            self._publish_clock(int(times[-1]))

    def _run(self) -> None:
        t0 = time.monotonic()
        try:
            self._wait_matched()
            t0 = time.monotonic()
            while not self._stop.is_set():
                self._play_once(self.loops == 0)
                self.loops += 1
                if not self.opts.loop or not len(self.pb):
                    break
            self.wall_s = time.monotonic() - t0
            if not self._stop.is_set():
                from rclpy.duration import Duration
                from rclpy.qos import ReliabilityPolicy
                deadline = time.monotonic() + 5.0       # for all publishers together
                for pub in self.pubs.values():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                        pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception as exc:  # noqa: BLE001 (context shut down under us, or a real error)
            if not self._stop.is_set() and self.node.context.ok():
                self.error = f'{type(exc).__name__}: {exc}'
        finally:
            if not self.wall_s:
                self.wall_s = time.monotonic() - t0
            self.done.set()

    # -- results --------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Messages published, loops, wall time, timing error of the first pass (us)."""
        lat = self.lateness[np.isfinite(self.lateness)] / 1e3
        out: dict[str, Any] = {
            'bag': str(self.pb.path), 'messages': int(len(self.pb) - self.first),
            'published': self.published, 'loops': self.loops, 'wall_s': self.wall_s,
            'rate': self.opts.rate, 'bag_span_s': (self.pb.end_ns - self.t_start) / 1e9,
            'topics': [self.pb.topic_names[i] for i in self.pubs],
            'matched': self.matched, 'error': self.error,
        }
        if lat.size:
            out.update({'timing_error_median_us': float(np.median(lat)),
                        'timing_error_p99_us': float(np.percentile(lat, 99)),
                        'timing_error_max_us': float(lat.max()), 'timing_samples': int(lat.size)})
        return out


def stats_text(st: Mapping[str, Any]) -> str:
    """One line about a finished playback."""
    text = (f"replayed {st['published']} messages on {len(st['topics'])} topics in "
            f"{st['wall_s']:.2f} s at rate {st['rate']:g}")
    if st.get('loops', 1) > 1:
        text += f" ({st['loops']} loops)"
    if 'timing_error_median_us' in st:
        text += (f"; publish time - recorded time: median {st['timing_error_median_us']:.0f} us, "
                 f"p99 {st['timing_error_p99_us']:.0f} us")
    if st.get('error'):
        text += f"; error: {st['error']}"
    return text


# --------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------

def _err(cmd: str, exc: Exception) -> int:
    print(f'ftc-ros {cmd}: {exc}', file=sys.stderr)
    return EXIT_USAGE


def cmd_replay(args: Any) -> int:
    """``ftc-ros replay``: play a bag on the ROS graph (in this process)."""
    from .cli import check_foxglove_args
    if (bad := check_foxglove_args(args, 'replay')) is not None:
        return bad
    opts = PlayOptions(rate=float(args.rate), loop=bool(args.loop), topics=args.topics or None,
                       start_offset=float(args.start_offset), clock=bool(args.clock),
                       wait_for_subscribers=int(getattr(args, 'wait_for_subscribers', 0) or 0))
    try:
        opts.check()
        pb = Playback(args.bag, opts.topics)
        pb.start_at(opts.start_offset)
        for i in pb.selected:       # every type importable before anything starts
            msg_class(pb.types[i])
    except (BagError, ValueError) as exc:
        return _err('replay', exc)
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .nodes.common import LOCALHOST_NOTE, localhost_default
    set_localhost = localhost_default()     # unset: LOCALHOST, as every node (run_nodes)
    rclpy.init(args=sys.argv)
    if set_localhost:
        rclpy.logging.get_logger('ftc_ros').info(LOCALHOST_NOTE)
    node = rclpy.create_node('bag_player')
    code = EXIT_OK
    player = None
    try:
        try:
            player = Player(node, pb, opts)
        except (BagError, ValueError) as exc:
            return _err('replay', exc)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        if getattr(args, 'foxglove', None) is not None:
            from .foxglove import AddressError, serve
            rate = getattr(args, 'foxglove_rate', None)
            try:
                live = serve(args.foxglove, 50.0 if rate is None else float(rate),
                             bool(getattr(args, 'foxglove_allow_remote', False)),
                             name='ftc_ros replay', topics=player.played_types())
            except AddressError as exc:
                return _err('replay', AddressError(f'--foxglove {args.foxglove}: {exc}'))
            player.attach_live(live)
            print(live.serving_line(), flush=True)
        print(f'replaying {len(pb) - player.first} messages of {pb.path} ({len(player.pubs)} '
              f'topics, '
              f'{(pb.end_ns - player.t_start) / 1e9:.3g} s of bag time) at rate {opts.rate:g}'
              f'{", looping" if opts.loop else ""}', flush=True)
        from .progress import Progress
        total = max(1, len(pb) - player.first)
        player.start()
        try:
            with Progress(total=total, dt=None, unit='msg', desc='replay') as bar:
                while rclpy.ok() and not player.done.is_set():
                    ex.spin_once(timeout_sec=0.05)
                    bar.update(player.published % total if opts.loop else player.published)
                if not opts.loop:
                    bar.update(player.published)
        except (KeyboardInterrupt, ExternalShutdownException):
            code = 130
        player.stop()
        st = player.stats()
        print(stats_text(st))
        if player.live is not None:
            print(player.live.summary())
        if st['error']:
            code = EXIT_FAILED
    finally:
        if player is not None:
            player.stop()
            if player.live is not None:
                player.live.stop()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def repair_text(rep: Mapping[str, Any]) -> str:
    """Console lines about a repair."""
    if not rep.get('repaired'):
        return f"{rep['bag']}: {rep['message']} ({rep['recovered_messages']} messages)"
    lines = [f"{rep['bag']}: recovered {rep['recovered_messages']} messages on "
             f"{len(rep['topics'])} topics; rebuilt the MCAP index and metadata.yaml"]
    span = ''
    if rep.get('first_ns') is not None:
        span = f", log times {rep['first_ns'] / 1e9:.3f} .. {rep['last_ns'] / 1e9:.3f} s"
    lines.append(f"  read {rep['valid_bytes']} of {rep['file_bytes']} bytes "
                 f"({rep['lost_bytes']} unreadable at the end: the chunk being written when "
                 f"the writer died){span}")
    for topic, n in rep['topics'].items():
        lines.append(f'  {topic}: {n}')
    if rep.get('own_definitions'):
        lines.append("  schemas taken from the project's .msg definitions for: " +
                     ', '.join(rep['own_definitions']))
    lines.append('  kept the damaged originals as ' + ', '.join(rep['backups']))
    return '\n'.join(lines)


def cmd_repair(args: Any) -> int:
    """``ftc-ros bag repair``: rebuild metadata.yaml and the index after a crash."""
    from .bag import repair_bag
    try:
        rep = repair_bag(args.bag)
    except BagError as exc:
        return _err('bag repair', exc)
    print(repair_text(rep))
    return EXIT_OK


# --------------------------------------------------------------------------------------
# Scenario and run of a bag
# --------------------------------------------------------------------------------------

def load_bag_scenario(path: str | Path, sets: Sequence[str] = (), scenario: str | None = None,
                      info: Mapping[str, Any] | None = None) -> Any:
    """The scenario a bag was run with (its recorded text, or ``scenario``), ``sets`` applied."""
    from .scenario import load_scenario
    if scenario:
        return load_scenario(scenario, list(sets))
    text = scenario_text(path, info)
    if not text:
        raise BagError(f'{path}: the bag records no scenario (no ftc_ros.scenario record, no '
                       f'/ftc/scenario message); pass the scenario file')
    with tempfile.TemporaryDirectory(prefix='ftc_ros_scn_') as tmp:
        f = Path(tmp) / 'scenario.yaml'
        f.write_text(text, encoding='utf-8')
        return load_scenario(f, list(sets))


def _topic_times(p: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, log times) of a step-carrying topic, in log-time order."""
    files = bag_files(p)
    if all(f.suffix == '.mcap' for f in files):
        found = scan_mcap(files, [topic]).topic(topic)
        if found is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        msgtype, _, raws, times = found
        cols, _ = decode_columns(msgtype_name(msgtype), raws, typestore())
        return cols['step'].astype(np.int64), times.astype(np.int64)
    steps, times = [], []
    for _, t, msg in read_messages(p, [topic]):
        steps.append(int(msg.step))
        times.append(int(t))
    return np.asarray(steps, np.int64), np.asarray(times, np.int64)


def timing_from_bag(path: str | Path, steps: np.ndarray, dt: float) -> dict[str, Any]:
    """Latency and missed periods of a realtime run, from the recorder's receive times.

    For step k: latency = receive time of actuators/applied k - receive time of
    plant/state k (both at the recorder, so the recorder's own delivery delay
    mostly cancels); missed = applied k arrived after plant/state k + 1 (the
    next tick's state), or never. Watchdog events come from failures/events
    (actuator ``*``).
    """
    p = bag_path(path)
    s_steps, s_t = _topic_times(p, 'plant/state')
    a_steps, a_t = _topic_times(p, 'actuators/applied')

    def first_time(st: np.ndarray, tt: np.ndarray) -> dict[int, int]:
        out: dict[int, int] = {}
        for s, t in zip(st.tolist(), tt.tolist(), strict=True):
            out.setdefault(s, t)
        return out

    ts = first_time(s_steps, s_t)
    ta = first_time(a_steps, a_t)
    steps = [int(k) for k in steps]
    lat = np.full(len(steps), np.nan)
    missed = np.zeros(len(steps), dtype=bool)
    for i, k in enumerate(steps):
        if k in ts and k in ta:
            lat[i] = (ta[k] - ts[k]) / 1e9
        nxt = ts.get(k + 1)
        missed[i] = k not in ta or (nxt is not None and ta[k] > nxt)
    watchdog = []
    for _, _, ev in read_messages(p, ['failures/events']):
        if ev.actuator == '*':
            watchdog.append({'t': float(ev.start_time), 'step': round(ev.start_time / dt)
                             if dt else 0, 'message': str(ev.message),
                             'engaged': int(ev.mode) != 0})
    return {'latency_s': lat, 'missed': missed, 'watchdog': watchdog,
            'source': 'bag: recorder receive times (applied k - state k)'}


def load_run(path: str | Path, scenario: str | None = None) -> tuple[Any, dict[str, Any]]:
    """RunResult of any bag ftc_ros wrote, and its recording information.

    Every bag goes through :func:`ftc_ros.bag.result_from_bag`: offline bags
    (with the ``ftc_ros.series`` record) with their own record; graph bags
    (lockstep, realtime, recorded replays) with the scenario they record (or
    ``scenario``) and the mode the recorder recorded. A lockstep bag whose
    steps do not start at 0 (a replay started past step 0) is read with the
    realtime rules; realtime ones get timing from :func:`timing_from_bag`.
    """
    p = bag_path(path)
    info = read_info(p)
    rec = recording_info(info)
    if info['custom_data'].get(META_SERIES) or info['metadata'].get(META_SERIES):
        return result_from_bag(p, None, 'offline', info=info), rec
    scn = load_bag_scenario(p, (), scenario, info)
    mode = rec.get('mode') or guess_mode(p)
    res = result_from_bag(p, scn, mode, info=info)
    if mode == 'lockstep' and res.steps == 0:
        res = result_from_bag(p, scn, 'realtime', info=info)   # a replay started past step 0
        res.mode = 'lockstep'
    if mode == 'realtime' and res.steps:
        steps = np.rint(np.asarray(res.t) / scn.dt).astype(np.int64)
        res.timing = timing_from_bag(p, steps, scn.dt)
    return res, rec


def write_bag_report(path: str | Path, out: str | Path | None = None, csv: bool = False,
                     scenario: str | None = None) -> tuple[dict[str, Any], Path]:
    """Figures, metrics.json (and series.csv) of a bag; refuses an output directory in use.

    ``out`` defaults to ``report/`` beside the bag. The recorder's gap counts
    go to ``metrics['recording']``.
    """
    from .report import write_csv, write_report
    p = Path(path)
    out_dir = Path(out) if out else p.resolve().parent / 'report'
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise FileExistsError(f'{out_dir} exists already and is not empty; pass --out NEW_DIR '
                              f'(nothing was overwritten)')
    from .bag.scan import scan_progress
    from .cpus import usable_cpus
    from .progress import Progress
    with Progress(total=sum(f.stat().st_size for f in bag_files(p)), dt=None, unit='B',
                  desc='reading bag') as bar, scan_progress(lambda done, _n: bar.update(done)):
        res, rec = load_run(p, scenario)
    metrics = write_report(res, out_dir, processes=min(2, usable_cpus()))
    if rec:
        metrics['recording'] = rec
        with open(out_dir / 'metrics.json', 'w', encoding='utf-8') as fh:
            json.dump(metrics, fh, indent=2, allow_nan=False, default=str)
            fh.write('\n')
    if csv:
        write_csv(res, out_dir / 'series.csv')
    return metrics, out_dir


# --------------------------------------------------------------------------------------
# Controller in the loop
# --------------------------------------------------------------------------------------

def _first_per_step(cols: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    steps = cols['step'].astype(np.int64)
    uniq, first = np.unique(steps, return_index=True)
    return uniq, first


def check_controller(path: str | Path, sets: Sequence[str] = (), scenario: str | None = None,
                     kind: str | None = None, atol: float = 0.0, rtol: float = 0.0
                     ) -> dict[str, Any]:
    """Feed a bag's recorded plant and reference states into a controller; compare commands.

    The controller is the scenario's (the text the bag records, or
    ``scenario``) with ``sets`` applied, of ``kind`` (default: the scenario's).
    For every step k with a recorded plant/state, reference/state and
    actuators/command (first message per step), in step order, the controller
    computes v_k from x_k, y_k, y_dot_k (as measured: sensors/measured where the bag
    has it, invalid samples held), r_k, y_m,k and its derivatives, as the node does;
    a step differs where ``|v - v_rec| > atol + rtol |v_rec|`` (or one is NaN and the
    other not). Returns the counts, the first
    differing step and the largest difference. The controller's state depends
    on every earlier step: the bag must start at step 0. Realtime bags: the
    controller used the newest reference it had, not necessarily reference k,
    so differences there need not mean a changed controller.
    """
    from .systems import system_of
    p = bag_path(path)
    info = read_info(p)
    rec = recording_info(info)
    scn = load_bag_scenario(p, sets, scenario, info)
    cols = contract_columns(p)
    for rel in ('plant/state', 'reference/state', 'actuators/command'):
        if rel not in cols:
            raise BagError(f'{p}: no {rel} messages: cannot run a controller on this bag')
    pc, rc, vc = (cols[r][0] for r in ('plant/state', 'reference/state', 'actuators/command'))
    ps, pi = _first_per_step(pc)
    rs, ri = _first_per_step(rc)
    vs, vi = _first_per_step(vc)
    steps = np.intersect1d(np.intersect1d(ps, rs), vs)
    if not len(steps):
        raise BagError(f'{p}: no step has a plant state, a reference and a command')
    if steps[0] != 0:
        raise BagError(f"{p}: the recorded steps start at {int(steps[0])}: the controller's "
                       f'state there is unknown (a replay from an offset?); need a bag from '
                       f'step 0')

    def pick(c: Mapping[str, np.ndarray], idx: np.ndarray, allsteps: np.ndarray, key: str,
             ) -> np.ndarray:
        rows = idx[np.searchsorted(allsteps, steps)]
        a = c.get(key)
        if a is None:
            return np.zeros((len(steps), 0))
        a = a.reshape(len(a), -1) if a.ndim == 1 else a
        return np.asarray(a[rows], dtype=float)

    x, y, yd = (pick(pc, pi, ps, k) for k in ('x', 'y', 'y_dot'))
    held = 0
    if 'sensors/measured' in cols:
        # the controller read sensors/measured (the sensor layer's output), not the truth:
        # feed that, its invalid samples held as the node holds them
        mc, consts, _ = cols['sensors/measured']
        ms, mi = _first_per_step(mc)
        if np.isin(steps, ms).all():
            x, y, yd = (pick(mc, mi, ms, k) for k in ('x', 'y', 'y_dot'))
            sensed = str(consts.get('sensed') or '')
            z = {'x': x, 'y': y}.get(sensed)
            if z is not None and 'valid' in mc:
                from .core.sensors import SensorHold
                valid = pick(mc, mi, ms, 'valid').astype(bool)
                hold = SensorHold(z.shape[1])
                for i in range(len(steps)):
                    hold.apply(z[i], valid[i])
                held = hold.held
    r, ym, ymd, ymdd = (pick(rc, ri, rs, k) for k in ('r', 'y_m', 'y_m_dot', 'y_m_ddot'))
    v_rec = pick(vc, vi, vs, 'effort')
    ctrl = system_of(scn).controller(scn, kind)
    v_new = np.full_like(v_rec, np.nan)
    contiguous = bool(np.all(np.diff(steps) == 1))
    for i, k in enumerate(steps.tolist()):
        if not contiguous:
            ctrl.set_step(k)
        v, _ = ctrl.step(x[i], y[i], yd[i], r[i], ym[i], ymd[i], ymdd[i])
        v = np.asarray(v, dtype=float)
        if v.shape != v_rec[i].shape:
            raise BagError(f'{p}: the controller gives {v.shape[0]} commands, the bag records '
                           f'{v_rec.shape[1]} (a different actuator set?)')
        v_new[i] = v
    diff = np.abs(v_new - v_rec)
    nan_mismatch = np.isnan(v_new) != np.isnan(v_rec)
    with np.errstate(invalid='ignore'):
        bad = (diff > atol + rtol * np.abs(v_rec)) | nan_mismatch
    bad_rows = np.flatnonzero(bad.any(axis=1))
    finite = np.where(np.isfinite(diff), diff, 0.0)
    imax = np.unravel_index(int(np.argmax(finite)), finite.shape) if finite.size else (0, 0)
    names = list((cols['actuators/command'][1].get('names') or
                  [f'u{j}' for j in range(v_rec.shape[1])]))
    out: dict[str, Any] = {
        'bag': str(p), 'scenario': scn.name, 'controller': ctrl.kind, 'sets': list(sets),
        'mode': rec.get('mode') or ('offline' if info['custom_data'].get(META_SERIES)
                                    else guess_mode(p)),
        'steps': int(len(steps)), 'first_step': int(steps[0]), 'last_step': int(steps[-1]),
        'contiguous': contiguous, 'atol': atol, 'rtol': rtol, 'held_samples': held,
        'differing_steps': int(len(bad_rows)), 'equal': not len(bad_rows),
        'max_abs_diff': float(finite[imax]) if finite.size else 0.0,
        'max_diff_step': int(steps[imax[0]]) if finite.size else None,
        'max_diff_actuator': names[imax[1]] if finite.size and imax[1] < len(names) else None,
        'dt': scn.dt,
    }
    if len(bad_rows):
        i = int(bad_rows[0])
        j = int(np.flatnonzero(bad[i])[0])
        out['first_difference'] = {
            'step': int(steps[i]), 't': float(steps[i] * scn.dt),
            'actuator': names[j] if j < len(names) else str(j),
            'recorded': float(v_rec[i, j]), 'computed': float(v_new[i, j]),
            'abs_diff': float(diff[i, j]) if np.isfinite(diff[i, j]) else None}
    return out


def check_text(res: Mapping[str, Any]) -> str:
    """Console lines about a controller-in-the-loop check."""
    head = (f"{res['bag']}: {res['scenario']}, controller {res['controller']}"
            f"{' with ' + ' '.join(res['sets']) if res['sets'] else ''}; {res['steps']} steps "
            f"({res['first_step']} .. {res['last_step']}; {res['mode']} bag)")
    tol = f" (tolerance {res['atol']:g} + {res['rtol']:g} |v|)" if res['atol'] or res['rtol'] \
        else ' (bit for bit)'
    if res['equal']:
        lines = [head, f"  commands equal to the recorded ones at every step{tol}; max |dv| "
                       f"{res['max_abs_diff']:.3g}"]
    else:
        f = res['first_difference']
        lines = [head,
                 f"  commands differ first at step {f['step']} (t = {f['t']:.6g} s), actuator "
                 f"{f['actuator']}: recorded {f['recorded']:.17g}, now {f['computed']:.17g}",
                 f"  {res['differing_steps']} of {res['steps']} steps differ{tol}; max |dv| "
                 f"{res['max_abs_diff']:.3g} at step {res['max_diff_step']} "
                 f"({res['max_diff_actuator']})"]
    if res['mode'] == 'realtime':
        lines.append('  note: realtime bag: the controller used the newest reference it held, '
                     'not necessarily reference k; differences need not mean a changed law')
    if not res['contiguous']:
        lines.append('  note: steps are missing in the bag; the controller skipped them too')
    return '\n'.join(lines)


def cmd_check_controller(args: Any) -> int:
    """``ftc-ros bag check-controller``: exit 0 when the commands match, 1 when they differ."""
    if getattr(args, 'json', None) and Path(args.json).exists():
        return _err('bag check-controller', FileExistsError(
            f'--json: {args.json} exists already (nothing was overwritten)'))
    try:
        res = check_controller(args.bag, args.set or [], getattr(args, 'scenario', None),
                               getattr(args, 'controller', None), float(args.atol),
                               float(args.rtol))
    except BagError as exc:
        return _err('bag check-controller', exc)
    print(check_text(res))
    if getattr(args, 'json', None):
        Path(args.json).write_text(json.dumps(res, indent=2) + '\n', encoding='utf-8')
    return EXIT_OK if res['equal'] else EXIT_FAILED


__all__ = [
    'STEP_TYPES', 'PlayOptions', 'Playback', 'Player', 'StepGaps', 'check_controller',
    'check_text', 'cmd_check_controller', 'cmd_repair', 'cmd_replay', 'load_bag_scenario',
    'load_run', 'msg_class', 'offered_qos_yaml', 'qos_dict', 'recording_qos', 'repair_text',
    'replay_qos', 'stats_text', 'step_of', 'timing_from_bag', 'write_bag_report',
]
