"""bag_player: re-publishes a bag with the recorded timing (``ftc-ros replay`` as a node).

Parameters: ``bag.path`` (a bag directory or .mcap file), ``bag.rate``,
``bag.loop``, ``bag.topics`` (default all), ``bag.start_offset`` (s of bag
time skipped), ``bag.clock`` (publish /clock from the bag at
``bag.clock_rate`` Hz), ``bag.wait_for_subscribers`` (start once the played
contract topics have this many subscribers each, at most
``bag.wait_timeout`` s), ``bag.stats_file`` (write the playback figures as
JSON at the end). The serialized messages are published as recorded, with
the QoS the bag recorded as offered (:func:`ftc_ros.bag_tools.replay_qos`).
The node exits when the bag is played (not with ``bag.loop``); SIGINT stops it.
With ``foxglove.address`` (``[HOST:]PORT``, '' = off; ``foxglove.rate``,
``foxglove.allow_remote``, ``foxglove.info_file``: :func:`ftc_ros.foxglove.schema`)
the played messages are also served live over the Foxglove WebSocket protocol.
"""
from __future__ import annotations

import json

from rclpy.node import Node

from ..bag import BagError
from ..bag_tools import Playback, Player, PlayOptions, stats_text
from ..foxglove import from_params as foxglove_from_params
from ..foxglove import schema as foxglove_schema
from ..params import Field, ParamsError, validate
from .common import create_timer, declare_schema, run_node

PLAYER_SCHEMA = {
    'bag.path': Field('str', doc='bag directory (or .mcap file) to play'),
    'bag.rate': Field('float', required=False, default=1.0, min=0.0, min_exclusive=True,
                      doc='playback rate (2: twice as fast)'),
    'bag.loop': Field('bool', required=False, default=False, doc='play again at the end'),
    'bag.topics': Field('str[]', required=False, default=None,
                        doc='topics to play (default: all)'),
    'bag.start_offset': Field('float', required=False, default=0.0, min=0.0,
                              doc='skip this much bag time at the start (s)'),
    'bag.clock': Field('bool', required=False, default=False,
                       doc='publish /clock with the bag time'),
    'bag.clock_rate': Field('float', required=False, default=100.0, min=0.0,
                            min_exclusive=True, doc='/clock messages per second of wall time'),
    'bag.wait_for_subscribers': Field('int', required=False, default=0, min=0,
                                      doc='start once every played contract topic has this '
                                          'many subscribers'),
    'bag.wait_timeout': Field('float', required=False, default=30.0, min=0.0,
                              doc='longest wait for subscribers (s), then play anyway'),
    'bag.stats_file': Field('str', required=False, default='',
                            doc='write playback figures (timing error...) here as JSON'),
    **foxglove_schema(),
}


class BagPlayer(Node):
    """Player node: a bag's messages back onto their topics, with the recorded timing."""

    def __init__(self):
        super().__init__('bag_player')
        p = validate(declare_schema(self, PLAYER_SCHEMA), PLAYER_SCHEMA,
                     '<parameters of bag_player>')
        self.stats_file = p['bag.stats_file']
        opts = PlayOptions(rate=p['bag.rate'], loop=p['bag.loop'], topics=p['bag.topics'],
                           start_offset=p['bag.start_offset'], clock=p['bag.clock'],
                           clock_rate=p['bag.clock_rate'],
                           wait_for_subscribers=p['bag.wait_for_subscribers'],
                           wait_timeout=p['bag.wait_timeout'])
        try:
            self.player = Player(self, Playback(p['bag.path'], opts.topics), opts)
        except (BagError, ValueError) as exc:
            raise ParamsError('<parameters of bag_player>', 'bag.path', 'a bag that can be '
                              'played', f'{p["bag.path"]}: {exc}') from None
        live = foxglove_from_params(p, '<parameters of bag_player>', 'ftc_ros bag_player',
                                    self.player.played_types())
        if live is not None:
            self.player.attach_live(live)
            self.get_logger().info(live.serving_line())
        self.finished = False
        self.timer = create_timer(self, 0.05, self._poll)
        self.get_logger().info(f'playing {len(self.player.pb)} messages of {p["bag.path"]} at '
                               f'rate {opts.rate:g}')
        self.player.start()

    def _poll(self) -> None:
        if self.player.done.is_set():
            self.finished = True

    def on_shutdown(self) -> None:
        """Stop the playback thread; report the figures."""
        self.player.stop()
        st = self.player.stats()
        self.get_logger().info(stats_text(st))
        if self.player.live is not None:
            self.get_logger().info(self.player.live.summary())
            self.player.live.stop()
        if self.stats_file:
            with open(self.stats_file, 'w', encoding='utf-8') as fh:
                json.dump(st, fh, indent=2)


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros bag_player`)."""
    return run_node(BagPlayer, argv)


if __name__ == '__main__':
    raise SystemExit(main())
