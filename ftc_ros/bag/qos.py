"""QoS: rosbag2's ``offered_qos_profiles`` YAML, and the rclpy profiles to record and replay with.

A bag's channels carry the publishers' offered QoS as rosbag2 (metadata
version 9) writes it: a YAML list of profile dicts. :func:`qos_dict` turns an
rclpy QoSProfile (from discovery) into that form; :func:`recording_qos` and
:func:`replay_qos` choose the subscription and publisher profiles. rclpy is
imported only inside the functions that build rclpy profiles.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import yaml

from .common import BagError

#: RMW_DURATION_INFINITE as rosbag2 writes it
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_INF_NS = 2 ** 63 - 1
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def qos_profiles(reliability: str = 'reliable', durability: str = 'volatile',
                 history: str = 'keep_last', depth: int = 10) -> list[dict[str, Any]]:
    """One offered QoS profile in rosbag2's version-9 form (a list of one dict)."""
    return [{
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(INFINITE),
        'lifespan': dict(INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(INFINITE),
        'avoid_ros_namespace_conventions': False,
    }]


def dump_qos(profiles: Sequence[Mapping[str, Any]]) -> str:
    """offered_qos_profiles YAML text of a list of profiles."""
    return yaml.safe_dump([dict(p) for p in profiles], sort_keys=False,
                          default_flow_style=False).rstrip('\n')


def qos_yaml(reliability: str = 'reliable', durability: str = 'volatile',
             history: str = 'keep_last', depth: int = 10) -> str:
    """offered_qos_profiles YAML text as rosbag2 puts it in the MCAP channel metadata."""
    return dump_qos(qos_profiles(reliability, durability, history, depth))


def default_qos_yaml() -> str:
    """Reliable, volatile, keep-last 10: what a topic gets when no QoS is given."""
    return qos_yaml()


def parse_qos(text: str) -> list[dict[str, Any]]:
    """The profiles of an offered_qos_profiles YAML text (:class:`BagError` if malformed)."""
    try:
        profiles = yaml.safe_load(text) if text.strip() else []
    except yaml.YAMLError as exc:
        raise BagError(f'offered QoS profiles: not YAML: {exc}') from None
    if not isinstance(profiles, list) or not all(isinstance(p, dict) for p in profiles):
        raise BagError('offered QoS profiles: expected a YAML list of profiles')
    for prof in profiles:
        if missing := [k for k in _QOS_KEYS if k not in prof]:
            raise BagError(f'offered QoS profile lacks {missing}')
    return profiles


# --------------------------------------------------------------------------------------
# rclpy QoSProfile <-> rosbag2's form
# --------------------------------------------------------------------------------------

def _duration_dict(d: Any) -> dict[str, int]:
    ns = int(getattr(d, 'nanoseconds', d))
    if ns >= _INF_NS or ns < 0:
        return dict(INFINITE)
    sec, nsec = divmod(ns, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def _policy_name(value: Any) -> str:
    name = getattr(value, 'name', None)
    return str(name).lower() if name else str(value).lower()


def qos_dict(qos: Any) -> dict[str, Any]:
    """An rclpy QoSProfile (e.g. an offered one from discovery) in rosbag2's version-9 form."""
    return {
        'history': _policy_name(qos.history),
        'depth': int(qos.depth),
        'reliability': _policy_name(qos.reliability),
        'durability': _policy_name(qos.durability),
        'deadline': _duration_dict(qos.deadline),
        'lifespan': _duration_dict(qos.lifespan),
        'liveliness': _policy_name(qos.liveliness),
        'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def offered_qos_yaml(infos: Iterable[Any]) -> str:
    """offered_qos_profiles text of the publishers found by discovery (TopicEndpointInfo)."""
    return dump_qos([qos_dict(i.qos_profile) for i in infos])


def _all(profiles: Sequence[Mapping[str, Any]], key: str, value: str) -> bool:
    return bool(profiles) and all(str(p.get(key, '')) == value for p in profiles)


def recording_qos(profiles: Sequence[Mapping[str, Any]]) -> Any:
    """Subscription QoS that matches every offered profile and loses nothing it can keep.

    Reliable when every publisher offers reliable (then KEEP_ALL), else best
    effort with a queue of 1000; transient local when every publisher offers it.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliable = _all(profiles, 'reliability', 'reliable')
    latched = _all(profiles, 'durability', 'transient_local')
    durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    if reliable:
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=durability)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=durability)


def replay_qos(profiles: Sequence[Mapping[str, Any]]) -> Any:
    """Publisher QoS for replaying a topic recorded with these offered profiles.

    Reliability and durability as recorded (reliable / transient local only
    when every recorded publisher offered it). History: KEEP_ALL when recorded
    so, or when unknown (discovery does not tell) on a reliable topic, so a
    reliable subscriber gets every message; otherwise KEEP_LAST with the
    recorded depth (at least 10). No profile recorded: reliable, volatile,
    KEEP_LAST 10.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if not profiles:
        return QoSProfile(depth=10)
    reliable = _all(profiles, 'reliability', 'reliable')
    latched = _all(profiles, 'durability', 'transient_local')
    hist = {str(p.get('history', 'unknown')) for p in profiles}
    depth = max(int(p.get('depth', 0) or 0) for p in profiles)
    kw = {'reliability': ReliabilityPolicy.RELIABLE if reliable else
          ReliabilityPolicy.BEST_EFFORT,
          'durability': DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE}
    if 'keep_all' in hist or (reliable and not latched and not hist & {'keep_last'}):
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, **kw)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth, 1000 if latched else 10),
                      **kw)


def qos_compatible(offered: Any, requested: Any) -> bool:
    """Whether a publisher's QoS can match a subscription's (reliability, durability)."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    if (requested.reliability == ReliabilityPolicy.RELIABLE
            and offered.reliability == ReliabilityPolicy.BEST_EFFORT):
        return False
    return not (requested.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and offered.durability == DurabilityPolicy.VOLATILE)
