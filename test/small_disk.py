"""A 2 MiB tmpfs for the disk-full tests (root only; the tests skip with the reason else)."""
import subprocess

import pytest


@pytest.fixture
def small_disk(tmp_path):
    d = tmp_path / 'small_disk'
    d.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(d)],
                       capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f'no small tmpfs (mount failed: {r.stderr.strip() or r.returncode}; '
                    f'needs root)')
    try:
        yield d
    finally:
        subprocess.run(['umount', '-l', str(d)], capture_output=True)


def fill(disk, leave: int = 0):
    """Fill ``disk`` up to ``leave`` bytes free; returns the filler file."""
    import os
    filler = disk / 'filler'
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    with open(filler, 'wb') as f:
        try:
            f.write(b'\0' * max(0, free - leave))
        except OSError:
            pass
    return filler
