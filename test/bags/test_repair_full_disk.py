"""bag_repair on a full disk (a 2 MiB tmpfs): one line saying so and what to do, the bag
unchanged, no ``.<stem>.repair/`` left behind; run again with room, it completes the bag
(a leftover of an interrupted repair is cleaned, never ``File exists``)."""
import shutil

from small_disk import fill, small_disk  # noqa: F401  (the fixture)
from star_ros.bags import BagWriter, read_messages, typestore
from star_ros.bags.repair import main as repair_main

N = 600


def _killed_bag(path, storage, n=N):
    """A bag whose writer was never closed (as after SIGKILL): flushed, no metadata.yaml."""
    String = typestore().types['std_msgs/msg/String']
    w = BagWriter(path, storage=storage)
    w.add_topic('/big', 'std_msgs/msg/String')
    for i in range(n):
        w.write('/big', 1_000_000 + i, String(data=f'{i:06d}' + 'x' * 1500))
    w.flush()
    return path


def _repair(capsys, bag):
    rc = repair_main([str(bag)])
    cap = capsys.readouterr()
    return rc, cap.out.strip(), cap.err.strip().splitlines()


def test_mcap_repair_on_a_full_disk_then_with_room(tmp_path, small_disk, capsys):  # noqa: F811
    bag = small_disk / 'bag'
    shutil.copytree(_killed_bag(tmp_path / 'src', 'mcap'), bag)
    f = next(bag.glob('*.mcap'))
    before = f.read_bytes()
    assert len(before) > 0.4 * 2 ** 20
    filler = fill(small_disk, leave=len(before) // 2)
    rc, _, err = _repair(capsys, bag)
    assert rc == 2 and len(err) == 1 and 'the disk is full' in err[0], err
    assert 'run bag_repair again' in err[0] and 'unchanged' in err[0]
    assert f.read_bytes() == before and not (bag / f'.{f.stem}.repair').exists()
    assert not (bag / 'metadata.yaml').exists()
    # an interrupted repair's leftover is cleaned; with room the repair completes
    filler.unlink()
    (bag / f'.{f.stem}.repair').mkdir()
    (bag / f'.{f.stem}.repair' / 'junk').write_text('x')
    rc, out, err = _repair(capsys, bag)
    assert rc == 0 and f'recovered {N} messages' in out, (out, err)
    assert not (bag / f'.{f.stem}.repair').exists()
    assert sum(1 for _ in read_messages(bag)) == N


def test_sqlite3_repair_on_a_full_disk_names_the_disk(tmp_path, small_disk, capsys):  # noqa: F811
    src = _killed_bag(tmp_path / 'src', 'sqlite3', N // 2)     # WAL + file must fit in 2 MiB
    bag = small_disk / 'bag'
    shutil.copytree(src, bag)
    assert list(bag.glob('*.db3-wal')), 'the killed bag keeps its write-ahead log'
    filler = fill(small_disk, leave=0)
    rc, _, err = _repair(capsys, bag)
    assert rc == 2 and len(err) == 1, err
    assert 'the disk is full' in err[0] and 'not a readable' not in err[0], err
    filler.unlink()
    rc, out, err = _repair(capsys, bag)
    assert rc == 0 and f'{N // 2} messages' in out, (out, err)
    assert sum(1 for _ in read_messages(bag)) == N // 2
