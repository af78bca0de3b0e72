"""MCAP writing with chunk CRCs: rosbags' writer (CRC 0), it with zlib CRC32 (ours), and the
official ``mcap`` library (CRCs on), at the recorder's durability rhythm, one process.

Each writer writes ``--messages`` messages of ``--size`` bytes on 3 channels and closes its
chunk every ``--flush-every`` messages (the recorder closes a chunk every 0.1 s: 1 kHz ->
every 100 messages), then finishes the file.  The three run interleaved, ``--repeats``
times; the minimum wall time is printed with the ratios against rosbags without CRC, and
the load.  Asserts that our files and the library's carry valid CRCs (read back by the
library with ``validate_crcs=True``).

    .venv/bin/python bench/bench_mcap_crc.py [--messages 50000] [--size 200] [--repeats 3]
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _rosbags(path: Path, n, size, every, crc: bool):
    from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, \
        MessageDefinitionFormat
    from rosbags.rosbag2.enums import CompressionMode
    from rosbags.rosbag2.storage_mcap import McapWriter

    from star_ros.bags.mcap_crc import CrcMcapWriter
    path.mkdir()
    w = (CrcMcapWriter if crc else McapWriter)(path, CompressionMode.NONE)
    conns = [Connection(id=i + 1, topic=f't{i}', msgtype='std_msgs/msg/String',
                        msgdef=MessageDefinition(MessageDefinitionFormat.MSG, 'string data'),
                        digest='', msgcount=0, ext=ConnectionExtRosbag2('cdr', []), owner=None)
             for i in range(3)]
    w.add_msgtype(conns[0])
    for c in conns:
        w.add_connection(c, '')
    data = b'\x00\x01\x00\x00' + os.urandom(size - 4)
    for k in range(n):
        w.write(conns[k % 3], 1000 + k, data)
        if (k + 1) % every == 0:
            w.close_chunk()
            w.bio.flush()
    w.close(9, '')
    return w.path


def _library(path: Path, n, size, every):
    from mcap.writer import CompressionType, Writer
    path.mkdir()
    f = path / 'lib.mcap'
    with open(f, 'wb') as out:
        w = Writer(out, compression=CompressionType.NONE)
        w.start('ros2', 'bench')
        sid = w.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
        cids = [w.register_channel(f't{i}', 'cdr', sid) for i in range(3)]
        data = b'\x00\x01\x00\x00' + os.urandom(size - 4)
        for k in range(n):
            w.add_message(cids[k % 3], 1000 + k, data, 1000 + k)
            if (k + 1) % every == 0:
                w.flush()
        w.finish()
    return f


def _crcs_valid(f: Path) -> int:
    from mcap.reader import make_reader
    with open(f, 'rb') as fh:
        return sum(1 for _ in make_reader(fh, validate_crcs=True).iter_messages())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--messages', type=int, default=50000)
    ap.add_argument('--size', type=int, default=200)
    ap.add_argument('--flush-every', type=int, default=100)
    ap.add_argument('--repeats', type=int, default=3)
    a = ap.parse_args()
    runs = {'rosbags, CRC 0': lambda p: _rosbags(p, a.messages, a.size, a.flush_every, False),
            'rosbags + zlib CRC32 (ours)': lambda p: _rosbags(p, a.messages, a.size,
                                                              a.flush_every, True),
            'mcap library (CRCs)': lambda p: _library(p, a.messages, a.size, a.flush_every)}
    try:
        import mcap  # noqa: F401
    except ImportError:
        print('mcap not installed (the [compare] extra): the library run and the CRC '
              'cross-check are skipped')
        del runs['mcap library (CRCs)']
    best = {k: float('inf') for k in runs}
    with tempfile.TemporaryDirectory() as d:
        for r in range(a.repeats):
            for i, (name, run) in enumerate(runs.items()):
                t0 = time.perf_counter()
                f = run(Path(d) / f'{r}_{i}')
                best[name] = min(best[name], time.perf_counter() - t0)
                if 'CRC 0' not in name and len(runs) == 3:
                    assert _crcs_valid(f) == a.messages, name
    base = best['rosbags, CRC 0']
    print(f'{a.messages} messages of {a.size} B, a chunk every {a.flush_every}; '
          f'load {os.getloadavg()[0]:.1f}')
    for name, t in best.items():
        print(f'  {name:<30} {t * 1e3:8.1f} ms  {t / base:5.2f}x  '
              f'({a.messages / t / 1e3:.0f} k msg/s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
