"""The live view: a run's topics over the Foxglove WebSocket protocol (``foxglove-sdk``).

``ftc-ros run --mode lockstep|realtime --foxglove [HOST:]PORT`` (the server lives
in the recorder's process: ``bag_recorder`` parameters ``foxglove.*``) and
``ftc-ros replay BAG --foxglove`` serve every topic they record or play as a
channel with a ``ros2msg`` schema (the definition text as rosbag2 stores it in
the bags, :func:`ftc_ros.bag.types.msgdef_text`) and ``cdr`` messages: the
serialized bytes the recorder receives or the player reads, forwarded as they
are (no decode, no re-encode). Each message frame carries the wall-clock time
it was forwarded (Foxglove's receive time; ``header.stamp`` holds the
simulated time).

Per channel at most ``rate`` messages a second (default 50): a message that
comes sooner than 1/rate after the last one sent on its channel is dropped.
``failures/events``, ``failures/state`` and every transient-local (latched)
topic are always forwarded; the newest message of a latched topic is sent
again when a client subscribes to it, so a client that connects mid-run sees
the current failure set.

Binding: loopback by default (127.0.0.1:8765); :func:`check_address` refuses a
host that is not a loopback address unless ``allow_remote`` (the command
line's ``--foxglove-allow-remote``) says so. Port 0 takes a free port; the
port in use is read back from the server (:attr:`LiveView.port`), logged as
``foxglove: serving on ws://HOST:PORT`` and, where asked, written as JSON
(:meth:`LiveView.write_info`, ``foxglove.json`` in a run's output directory).

The sdk (0.30.3) speaks the subprotocol ``foxglove.sdk.v1`` (the same
messages as ``foxglove.websocket.v1``, which it no longer accepts in the
handshake; the Foxglove app offers both).
"""
from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import socket
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8765
DEFAULT_ADDRESS = f'{DEFAULT_HOST}:{DEFAULT_PORT}'
#: messages per second and channel (0: no cap)
DEFAULT_RATE = 50.0
#: the WebSocket subprotocol the sdk's server accepts
SUBPROTOCOL = 'foxglove.sdk.v1'
#: the file a run writes into its output directory while the live view serves
INFO_FILE = 'foxglove.json'
#: the layout shipped for the Foxglove app (config/foxglove/)
LAYOUT = 'foxglove/ftc_ros.json'
#: topics forwarded whatever the rate (rare, and each one matters)
ALWAYS = frozenset({'/failures/events', '/failures/state'})


class AddressError(ValueError):
    """A ``--foxglove`` address that cannot be parsed or may not be bound."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT``, ``HOST``, ``[V6]:PORT`` -> (host, port); defaults 127.0.0.1, 8765.

    ``PORT`` alone binds the loopback address; a host without a port takes 8765;
    port 0 asks for a free port.
    """
    s = str(text).strip()
    if not s:
        raise AddressError('expected [HOST:]PORT (e.g. 127.0.0.1:8765 or 8765), found ""')
    host, port_text = DEFAULT_HOST, str(DEFAULT_PORT)
    if s.isdigit():
        port_text = s
    elif s.startswith('['):                       # [::1]:8765 or [::1]
        end = s.find(']')
        if end < 0:
            raise AddressError(f'expected [IPV6]:PORT, found {s!r}')
        host = s[1:end]
        rest = s[end + 1:]
        if rest:
            if not rest.startswith(':'):
                raise AddressError(f'expected [IPV6]:PORT, found {s!r}')
            port_text = rest[1:]
    elif s.count(':') == 1:
        host, port_text = s.split(':')
    elif s.count(':') > 1:                        # a bare IPv6 address
        host = s
    else:
        host = s
    if not host:
        raise AddressError(f'no host in {s!r} (expected [HOST:]PORT)')
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise AddressError(f'port {port_text!r} in {s!r}: expected 0..65535 (0: any free port)')
    return host, int(port_text)


def is_loopback(host: str) -> bool:
    """True when every address ``host`` names is a loopback address (127.0.0.0/8, ::1)."""
    h = str(host).strip().strip('[]')
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(h, None)
    except OSError:
        return False
    addrs = {info[4][0] for info in infos}
    return bool(addrs) and all(ipaddress.ip_address(a.split('%', 1)[0]).is_loopback
                               for a in addrs)


def check_address(text: str, allow_remote: bool = False) -> tuple[str, int]:
    """(host, port) of a ``--foxglove`` value; AddressError for a host off loopback.

    A host that is not a loopback address is allowed only with ``allow_remote``.
    """
    host, port = parse_address(text)
    if not allow_remote and not is_loopback(host):
        raise AddressError(
            f'{host!r} is not a loopback address: the live view binds to loopback unless '
            f'told otherwise (anyone who can reach {host}:{port} could watch the run); '
            f'add --foxglove-allow-remote (recorder parameter foxglove.allow_remote) to '
            f'serve there')
    return host, port


def url_of(host: str, port: int) -> str:
    """ws:// URL of a host and port (IPv6 literals in brackets)."""
    h = f'[{host}]' if ':' in host else host
    return f'ws://{h}:{port}'


def layout_path() -> str:
    """Where the shipped Foxglove layout is ('' if not found)."""
    try:
        from .paths import find_config
        return str(find_config(LAYOUT))
    except FileNotFoundError:
        return ''


class LiveView:
    """A Foxglove WebSocket server with one channel per forwarded topic.

    ``add_topic`` returns the function to call with each message's CDR bytes
    (cheap: one clock read and a compare when the message is dropped, the
    sdk's ``log`` when sent, which does nothing while no client subscribes).
    Call :meth:`stop` when done.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 rate: float = DEFAULT_RATE, allow_remote: bool = False,
                 name: str = 'ftc_ros', clock: Callable[[], int] = time.time_ns,
                 topics: Mapping[str, str] | None = None):
        """Check the address (see :func:`check_address`) and start serving.

        ``clock``: wall time in integer ns (the frames' timestamps and the rate cap).
        ``topics`` (topic -> type): channels made before the server starts, so that a
        client's first advertisement holds them. (The sdk advertises a channel made
        later to connected clients a moment before it accepts subscriptions to it: a
        client that subscribes at once may be told "Unknown channel ID" and get
        nothing on that topic; seen with 0.30.3.)
        """
        import foxglove
        addr = f'[{host}]:{port}' if ':' in str(host) else f'{host}:{port}'
        self.host, _ = check_address(addr, allow_remote)
        rate = float(rate)
        if not rate >= 0.0:
            raise AddressError(f'rate: expected messages per second >= 0 (0: no cap), '
                               f'found {rate!r}')
        self.rate = rate
        self.period_ns = round(1e9 / rate) if rate > 0 else 0
        self.clock = clock
        self.context = foxglove.Context()
        self._channels: dict[str, tuple[str, Any]] = {}   # topic -> (type, channel)
        self._latched: dict[int, list] = {}     # channel id -> [channel, newest bytes]
        self.stats: dict[str, list[int]] = {}   # topic -> [sent, dropped]
        for topic, msgtype in (topics or {}).items():
            if msgtype:
                self._channel(topic, msgtype)
        try:
            self.server = foxglove.start_server(name=name, host=self.host, port=int(port),
                                                context=self.context,
                                                server_listener=_listener(self._latched,
                                                                          clock))
        except Exception as exc:  # noqa: BLE001 - the sdk raises its own error types
            raise AddressError(f'cannot serve on {url_of(self.host, int(port))}: '
                               f'{type(exc).__name__}: {exc}') from None
        self.port = int(self.server.port)
        self.url = url_of(self.host, self.port)

    # -- channels --------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, latched: bool = False
                  ) -> Callable[[bytes], None] | None:
        """A channel for ``topic`` (ros2msg schema of ``msgtype``, cdr messages); its forwarder.

        None when the type's definition is unknown here (the topic is not served).
        Latched topics and :data:`ALWAYS` are forwarded whatever the rate.
        """
        from .bag.common import fq
        topic = fq(topic)
        if topic in self.stats:
            raise ValueError(f'{topic}: already served')
        ch = self._channel(topic, msgtype)
        if ch is None:
            return None
        log = ch.log
        now_ns = self.clock
        st = self.stats[topic] = [0, 0]
        if latched:
            slot = self._latched[ch.id()] = [ch, None]

            def forward_latched(data: bytes) -> None:
                slot[1] = data
                st[0] += 1
                log(data, log_time=now_ns())
            return forward_latched
        if topic in ALWAYS or not self.period_ns:
            def forward_all(data: bytes) -> None:
                st[0] += 1
                log(data, log_time=now_ns())
            return forward_all
        period = self.period_ns
        last = [-period]

        def forward(data: bytes) -> None:
            now = now_ns()
            if 0 <= now - last[0] < period:
                st[1] += 1
                return
            last[0] = now
            st[0] += 1
            log(data, log_time=now)
        return forward

    def _channel(self, topic: str, msgtype: str) -> Any:
        """The channel of a topic and type (made, or the one made before; None: no definition)."""
        from foxglove import Channel, Schema

        from .bag.common import BagError, fq, msgtype_name
        from .bag.types import msgdef_text
        topic, msgtype = fq(topic), msgtype_name(msgtype)
        known = self._channels.get(topic)
        if known is not None:
            if known[0] == msgtype:
                return known[1]
            known[1].close()            # made up-front with another type than discovered
        try:
            text = msgdef_text(msgtype)
        except BagError:
            self._channels.pop(topic, None)
            return None
        ch = Channel(topic, schema=Schema(name=msgtype, encoding='ros2msg',
                                          data=text.encode('utf-8')),
                     message_encoding='cdr', context=self.context)
        self._channels[topic] = (msgtype, ch)
        return ch

    @property
    def topics(self) -> list[str]:
        """The topics that have a channel."""
        return list(self._channels)

    # -- reporting -------------------------------------------------------------------------
    def info(self) -> dict[str, Any]:
        """Address and settings (what :meth:`write_info` writes)."""
        return {'url': self.url, 'host': self.host, 'port': self.port,
                'rate_hz': self.rate, 'subprotocol': SUBPROTOCOL, 'pid': os.getpid(),
                'layout': layout_path()}

    def write_info(self, path: str | Path) -> None:
        """Write :meth:`info` as JSON to ``path`` (atomically: a reader never sees half)."""
        p = Path(path)
        tmp = p.with_name(p.name + '.tmp')
        tmp.write_text(json.dumps(self.info(), indent=2) + '\n', encoding='utf-8')
        os.replace(tmp, p)

    def serving_line(self) -> str:
        """The line logged once the server listens."""
        return (f'foxglove: serving on {self.url} (at most {self.rate:g} msg/s per topic'
                if self.rate else f'foxglove: serving on {self.url} (no rate cap') + \
            '; open it in Foxglove: Open connection > Foxglove WebSocket)'

    def summary(self) -> str:
        """Messages sent and dropped, all topics together."""
        sent = sum(s for s, _ in self.stats.values())
        dropped = sum(d for _, d in self.stats.values())
        return (f'foxglove: {sent} messages forwarded, {dropped} dropped by the rate cap, on '
                f'{len(self.stats)} topics')

    def stop(self) -> None:
        """Stop serving (clients are disconnected); idempotent."""
        server, self.server = getattr(self, 'server', None), None
        if server is not None:
            with contextlib.suppress(Exception):
                server.stop()
        for _, ch in self._channels.values():
            with contextlib.suppress(Exception):
                ch.close()
        self._latched.clear()


def _listener(latched: dict[int, list], clock: Callable[[], int]) -> Any:
    """Server callbacks: a client subscribing to a latched topic gets its newest message.

    A subclass of the sdk's ``ServerListener`` (whose other callbacks do nothing).
    """
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:  # noqa: ARG002
            slot = latched.get(channel.id)
            if slot is not None and slot[1] is not None:
                # the sdk has added the subscription when it calls this: the message reaches
                # the new client (and again any other subscriber: harmless for a state topic)
                with contextlib.suppress(Exception):
                    slot[0].log(slot[1], log_time=clock())

    return Listener()


def schema() -> dict[str, Any]:
    """The ``foxglove.*`` parameters of the nodes that serve a live view (recorder, player)."""
    from .params import Field
    return {
        'foxglove.address': Field('str', required=False, default='',
                                  doc="serve the topics live to Foxglove at [HOST:]PORT "
                                      "('' = off; port 0: a free port)"),
        'foxglove.rate': Field('float', required=False, default=DEFAULT_RATE, min=0.0,
                               doc='live view: at most this many messages a second per topic '
                                   '(0: no cap; failures and latched topics always)'),
        'foxglove.allow_remote': Field('bool', required=False, default=False,
                                       doc='live view: allow a host that is not a loopback '
                                           'address'),
        'foxglove.info_file': Field('str', required=False, default='',
                                    doc='live view: write its address (JSON) here once it '
                                        'serves'),
    }


def from_params(p: dict[str, Any], where: str, name: str = 'ftc_ros',
                topics: Mapping[str, str] | None = None) -> LiveView | None:
    """The live view validated ``foxglove.*`` parameters ask for (None: off).

    ``topics``: the channels to make before the server starts (see :class:`LiveView`).

    Raises :class:`ftc_ros.params.ParamsError` naming ``foxglove.address`` when the
    address is refused or cannot be bound; writes ``foxglove.info_file``.
    """
    if not p.get('foxglove.address'):
        return None
    from .params import ParamsError
    try:
        host, port = check_address(p['foxglove.address'], p['foxglove.allow_remote'])
        live = LiveView(host, port, p['foxglove.rate'], allow_remote=p['foxglove.allow_remote'],
                        name=name, topics=topics)
    except AddressError as exc:
        raise ParamsError(where, 'foxglove.address', '[HOST:]PORT to serve on (loopback '
                          'unless foxglove.allow_remote)', f'{p["foxglove.address"]}: {exc}'
                          ) from None
    if p.get('foxglove.info_file'):
        live.write_info(p['foxglove.info_file'])
    return live


def node_args(address: str, rate: float = DEFAULT_RATE, allow_remote: bool = False,
              info_file: str | Path = '') -> list[str]:
    """``-p foxglove.*:=...`` arguments of a node (the address checked here: AddressError)."""
    host, port = check_address(address, allow_remote)
    addr = f'[{host}]:{port}' if ':' in host else f'{host}:{port}'
    # quoted: rcl reads a -p value as YAML ("8765" would be an int, "[::1]:0" a list)
    args = ['-p', f'foxglove.address:="{addr}"', '-p', f'foxglove.rate:={float(rate)!r}',
            '-p', f'foxglove.allow_remote:={"true" if allow_remote else "false"}']
    if info_file:
        args += ['-p', f'foxglove.info_file:={info_file}']
    return args


def serve(address: str, rate: float = DEFAULT_RATE, allow_remote: bool = False,
          name: str = 'ftc_ros', topics: Mapping[str, str] | None = None) -> LiveView:
    """Start a :class:`LiveView` on ``address`` (``[HOST:]PORT``) with channels for ``topics``."""
    host, port = check_address(address, allow_remote)
    return LiveView(host, port, rate, allow_remote=allow_remote, name=name, topics=topics)


__all__ = ['ALWAYS', 'DEFAULT_ADDRESS', 'DEFAULT_HOST', 'DEFAULT_PORT', 'DEFAULT_RATE',
           'INFO_FILE', 'LAYOUT', 'SUBPROTOCOL', 'AddressError', 'LiveView', 'check_address',
           'from_params', 'is_loopback', 'layout_path', 'node_args', 'parse_address', 'schema',
           'serve', 'url_of']
