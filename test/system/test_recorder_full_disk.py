"""The recorder on a full disk (a 2 MiB tmpfs, a real recorder process fed over DDS): one
line saying what happened and what to do, the summary of what it flushed, exit status 3;
bag_repair, after the bag is moved to a disk with room, recovers at least that much."""
import shutil
import subprocess
import sys
import textwrap
import time

import pytest

from ros_helpers import PY, ros_env, start, stop
from small_disk import small_disk  # noqa: F401  (the fixture)
from star_ros.bags import read_messages
from star_ros.bags.repair import main as repair_main

pytestmark = [pytest.mark.dds, pytest.mark.slow]

PUBLISHER = textwrap.dedent('''
    import sys, time, rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node('big_publisher')
    pub = node.create_publisher(String, 'big', 1000)
    end = time.monotonic() + float(sys.argv[1])
    i = 0
    while time.monotonic() < end:
        pub.publish(String(data=f'{i:06d}' + 'x' * 20000))
        i += 1
        time.sleep(0.005)
    print(i)
    node.destroy_node()
    rclpy.shutdown()
''')


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_recorder_on_a_full_disk(tmp_path, small_disk, storage, capsys):  # noqa: F811
    env = ros_env(tmp_path)
    bag = small_disk / 'bag'
    rec = start([PY, '-m', 'star_ros.nodes.recorder', '--ros-args', '-p',
                 'topics:=[big=std_msgs/msg/String]', '-p', f'output:={bag}', '-p',
                 f'storage:={storage}', '-p', 'qos_reliability:=reliable'], env)
    time.sleep(2.0)
    pub = subprocess.run([PY, '-c', PUBLISHER, '6'], env=env, capture_output=True, text=True,
                         timeout=60)
    assert pub.returncode == 0, pub.stderr
    try:
        _, err = rec.communicate(timeout=30)     # it stops by itself when the disk is full
    except subprocess.TimeoutExpired:
        stop(rec)
        raise
    lines = [line for line in err.splitlines() if line.startswith('recorder: ')]
    assert rec.returncode == 3, err[-3000:]
    assert 'Traceback' not in err, err[-3000:]
    assert lines[0].startswith('recorder: error: the disk is full'), lines
    assert 'bag_repair' in lines[0] and 'what was flushed is kept' in lines[0]
    assert lines[1].startswith('recorder: wrote ')
    flushed = int(lines[1].split('wrote ')[1].split()[0])
    assert flushed > 0
    moved = tmp_path / 'moved'
    shutil.copytree(bag, moved)
    assert repair_main([str(moved)]) == 0
    recovered = sum(1 for _ in read_messages(moved))
    print(f'{storage}: published {pub.stdout.strip()}, flushed {flushed}, '
          f'recovered {recovered}', file=sys.stderr)
    assert recovered >= flushed
