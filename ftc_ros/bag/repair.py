"""``ftc-ros bag repair``: rebuild a bag whose writer died (index, summary, metadata.yaml)."""
from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from .common import (MCAP_MAGIC, META_PROVENANCE, META_RECORDING, META_REPAIR, META_SCENARIO,
                     META_SERIES, BagError, fq)
from .reader import bag_path, read_info
from .scan import scan_mcap
from .types import known, type_hash
from .writer import BagWriter


def _intact(bag_dir: Path, files: Sequence[Path]) -> bool:
    """True when metadata.yaml and every MCAP file are finished and their counts agree."""
    from mcap.reader import make_reader
    try:
        bag_path(bag_dir)
        meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text(encoding='utf-8'))
        want = int(meta['rosbag2_bagfile_information']['message_count'])
        have = 0
        for f in files:
            with open(f, 'rb') as fh:
                summary = make_reader(fh).get_summary()
            if summary is None or summary.statistics is None:
                return False
            have += summary.statistics.message_count
    except (BagError, OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return False
    except Exception:  # noqa: BLE001 (any mcap reader failure: not intact)
        return False
    return want == have


def repair_bag(path: os.PathLike | str) -> dict[str, Any]:
    """Rebuild a bag whose writer died: a finished MCAP file (index, summary) and metadata.yaml.

    ``path``: the bag directory (or one .mcap file in it). The MCAP file is read
    record by record up to the first truncated or corrupt record (what a killed
    writer leaves); every complete chunk's messages are written, in file order
    with their log and publish times, to a new MCAP file of the same name, with
    the channels' offered QoS, the metadata records (scenario, provenance) and
    metadata.yaml (counts, custom_data rebuilt from the metadata records). A
    schema the file lacks (empty data) is taken from the project's own .msg
    definitions (ftc_msgs, or the installed ROS 2 types).

    Nothing is deleted: the damaged file is renamed ``<name>.mcap.damaged`` (and
    an old metadata.yaml ``metadata.yaml.damaged``). Raises :class:`BagError`,
    changing nothing, for a path that is not an MCAP bag, a channel of an
    unknown type without a definition, a non-CDR channel, or a backup name that
    exists already. A bag already intact is left alone (``repaired`` False).
    Returns a summary: ``recovered_messages``, ``topics`` (topic -> count),
    ``lost_bytes`` (the unreadable tail), ``own_definitions``, ``backups``...
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag (neither a directory nor a file)')
    if p.is_file():
        if p.suffix != '.mcap':
            raise BagError(f'{p}: not a bag: expected a rosbag2 directory or an MCAP file')
        bag_dir, files = p.parent, [p]
    else:
        bag_dir = p
        files = []
        with contextlib.suppress(OSError, KeyError, TypeError, yaml.YAMLError):
            meta = yaml.safe_load((p / 'metadata.yaml').read_text(encoding='utf-8'))
            files = [p / Path(x).name for x in
                     meta['rosbag2_bagfile_information']['relative_file_paths']]
            files = [f for f in files if f.is_file()]
        files = files or sorted(x for x in p.glob('*.mcap') if x.is_file())
        if not files:
            raise BagError(f'{p}: not a bag: no .mcap file in it (bag repair rebuilds rosbag2 '
                           f'bags with the MCAP storage plugin)')
    for f in files:
        with open(f, 'rb') as fh:
            head = fh.read(8)
        if head != MCAP_MAGIC:
            raise BagError(f'{f}: not an MCAP file (no MCAP magic at the start); nothing was '
                           f'changed')
    meta_file = bag_dir / 'metadata.yaml'
    if meta_file.is_file() and _intact(bag_dir, files):
        info = read_info(bag_dir)
        return {'bag': str(bag_dir), 'repaired': False, 'files': [f.name for f in files],
                'recovered_messages': info['message_count'],
                'topics': {t: c for t, (_, c) in info['topics'].items()},
                'message': 'the bag is intact (finished MCAP file, metadata.yaml agrees): '
                           'nothing to repair'}
    backups = [f.with_name(f.name + '.damaged') for f in files]
    if meta_file.is_file():
        backups.append(meta_file.with_name('metadata.yaml.damaged'))
    tmp = bag_dir / '.repair-tmp'
    if clash := [str(b) for b in [*backups, tmp] if b.exists()]:
        raise BagError(f'{bag_dir}: {", ".join(clash)} exists already (an earlier repair?); move '
                       f'it away first; nothing was changed')

    scan = scan_mcap(files, None, tolerant=True)
    topics: list[tuple[int, str, str, str | None, str, str | None]] = []
    own, problems = [], []
    for cid, (topic, sname, meta) in sorted(scan.channels.items()):
        sid, enc = scan.channel_info.get(cid, (0, 'cdr'))
        if enc != 'cdr':
            problems.append(f'{topic}: message encoding {enc!r} (only cdr is supported)')
            continue
        name, senc, sdata = scan.schemas.get(sid, (sname, '', b''))
        text = None
        if senc == 'ros2msg' and sdata.strip():
            text = sdata.decode('utf-8', errors='replace')
        elif known(name):
            own.append(fq(topic))
        else:
            problems.append(f'{topic}: unknown message type {name!r}: the file holds no '
                            f'definition and ftc_ros does not know it')
            continue
        thash = meta.get('topic_type_hash') or (type_hash(name) if known(name) else None)
        topics.append((cid, fq(topic), name, meta.get('offered_qos_profiles') or None,
                       text, thash))
    if problems:
        raise BagError(f'{bag_dir}: cannot repair: ' + '; '.join(problems) +
                       '; nothing was changed')

    custom: dict[str, str] = {}
    for rec_name, data in scan.metadata:
        if rec_name == META_SCENARIO and 'text' in data:
            custom[META_SCENARIO] = data['text']
        elif rec_name == META_PROVENANCE:
            custom[META_PROVENANCE] = json.dumps(data, sort_keys=True)
        elif rec_name in (META_SERIES, META_RECORDING) and 'json' in data:
            custom[rec_name] = data['json']
    with contextlib.suppress(OSError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        old = yaml.safe_load(meta_file.read_text(encoding='utf-8'))
        custom.update({str(k): str(v) for k, v in
                       (old['rosbag2_bagfile_information'].get('custom_data') or {}).items()})
    cids, times, raws = scan.in_file_order()
    counts: dict[str, int] = {}
    topic_of = {cid: t for cid, t, *_ in topics}
    summary = {
        'bag': str(bag_dir), 'repaired': True, 'files': [f.name for f in files],
        'recovered_messages': len(raws), 'topics': counts,
        'file_bytes': sum(scan.file_bytes), 'valid_bytes': sum(scan.valid_bytes),
        'lost_bytes': sum(scan.file_bytes) - sum(scan.valid_bytes),
        'complete_before': scan.complete, 'own_definitions': own,
        'first_ns': int(times.min()) if len(times) else None,
        'last_ns': int(times.max()) if len(times) else None,
        'backups': [b.name for b in backups],
    }
    comp = 'zstd' if scan.compressions - {''} else None
    try:
        writer = BagWriter(tmp, mcap_name=files[0].name, compression=comp)
        with writer:
            for _, topic, name, qos_text, text, thash in topics:
                writer.add_topic(topic, name, qos_text, schema_text=text, topic_type_hash=thash)
                counts[topic] = 0
            for rec_name, data in scan.metadata:
                if rec_name != 'rosbag2':
                    writer.add_metadata(rec_name, data)
            for i in range(len(raws)):
                topic = topic_of[int(cids[i])]
                writer.write_raw(topic, int(times[i]), raws.get(i), scan.publish_time(raws, i))
                counts[topic] += 1
            for key, value in custom.items():
                writer.set_custom_data(key, value)
            writer.set_custom_data(META_REPAIR, json.dumps(
                {k: v for k, v in summary.items() if k != 'topics'}, sort_keys=True))
    except BaseException:
        with contextlib.suppress(OSError):
            for x in tmp.iterdir():
                x.unlink()
            tmp.rmdir()
        raise
    for f, b in zip(files, backups, strict=False):
        f.rename(b)
    if meta_file.is_file():
        meta_file.rename(backups[-1])
    (tmp / files[0].name).rename(bag_dir / files[0].name)
    (tmp / 'metadata.yaml').rename(meta_file)
    tmp.rmdir()
    return summary
