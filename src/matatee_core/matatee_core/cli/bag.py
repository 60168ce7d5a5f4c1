"""matatee bag info BAG | matatee bag repair BAG [--out DIR]

info: topics, types, message counts, rates, QoS and time span of a rosbag2 bag.
repair: recover a bag whose recorder was killed (no metadata.yaml, no MCAP summary): keep
every complete chunk, write a valid bag (in place, the damaged file kept as *.damaged, or
into --out).
"""

from __future__ import annotations

import argparse
import json
from datetime import datetime, timezone
from pathlib import Path

HELP = 'inspect or repair a bag'


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest='bag_command', metavar='ACTION')
    sub.required = True
    info = sub.add_parser('info', help='what a bag holds')
    info.add_argument('bag', type=Path)
    info.add_argument('--json', action='store_true', help='print JSON')
    rep = sub.add_parser('repair', help='recover a bag left unclosed by a killed recorder')
    rep.add_argument('bag', type=Path)
    rep.add_argument(
        '--out', type=Path, metavar='DIR', help='write the repaired bag here (default: in place)'
    )


def run(args: argparse.Namespace) -> int:
    return {'info': run_info, 'repair': run_repair}[args.bag_command](args)


def _qos_text(ti):
    if not ti.qos:
        return '-'
    q = ti.qos[0]
    return f'{q.reliability.name.lower()}, {q.durability.name.lower()}'


def _time(t):
    if t != t:
        return '-'
    return datetime.fromtimestamp(t, tz=timezone.utc).isoformat(timespec='milliseconds')


def run_info(args: argparse.Namespace) -> int:
    from matatee_core.bags.read import bag_info

    info = bag_info(args.bag)
    if args.json:
        out = {
            'path': str(info.path),
            'storage': info.storage,
            'version': info.version,
            'start': info.start,
            'end': info.end,
            'duration': info.duration,
            'messages': info.message_count,
            'size_bytes': info.size_bytes,
            'custom_data': info.custom,
            'ros_distro': info.ros_distro,
            'topics': {
                n: {'type': t.msgtype, 'count': t.count, 'latched': t.latched, 'qos': _qos_text(t)}
                for n, t in sorted(info.topics.items())
            },
        }
        print(json.dumps(out, indent=2, default=lambda o: None if o != o else o))
        return 0
    d = info.duration
    print(f'Bag:        {info.path}')
    print(
        f'Storage:    {info.storage} (metadata version {info.version}, {info.size_bytes / 1e6:.2f} '
        'MB)'
    )
    print(f'Duration:   {d:.3f} s')
    print(f'Start:      {_time(info.start)}')
    print(f'End:        {_time(info.end)}')
    print(f'Messages:   {info.message_count}')
    for k, v in sorted(info.custom.items()):
        print(f'  {k}: {v}')
    print('Topics:')
    w = max([len(n) for n in info.topics] + [5])
    tw = max([len(t.msgtype) for t in info.topics.values()] + [4])
    print(f'  {"topic":<{w}}  {"type":<{tw}}  {"count":>7}  {"avg Hz":>8}  qos')
    for name, ti in sorted(info.topics.items()):
        rate = (
            f'{(ti.count - 1) / d:8.1f}'
            if d > 0 and ti.count > 1 and not ti.latched
            else '       -'
        )
        print(
            f'  {name:<{w}}  {ti.msgtype:<{tw}}  {ti.count:>7}  {rate}  '
            f'{_qos_text(ti)}{" (latched)" if ti.latched else ""}'
        )
    return 0


def run_repair(args: argparse.Namespace) -> int:
    from matatee_core.bags.repair import repair_bag

    r = repair_bag(args.bag, args.out)
    if r.action == 'none':
        print(f'{r.path}: {r.note}')
        return 0
    print(
        f'repaired {r.path} -> {r.output}: {r.messages} messages in {r.chunks} chunks recovered'
        + (
            f', {r.dropped_bytes} bytes after the last complete record dropped'
            if r.dropped_bytes
            else ''
        )
    )
    print(f'  stopped at: {r.note}')
    for topic, n in sorted(r.topics.items()):
        print(f'  {topic}: {n}')
    if r.backup:
        print(f'  damaged original kept as {r.backup}')
    return 0
