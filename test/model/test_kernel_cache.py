"""The per-K kernels' on-disk cache: an index of its own per K and per source digest (two
processes compiling different K at once could otherwise number their data files alike and
load each other's code), and a new process loads them from the cache instead of compiling."""
import json
import os
import subprocess
import sys
from pathlib import Path

from star_ros.model import kernels, rangekernels
from star_ros.model.kernelcache import source_digest

REPO = Path(__file__).resolve().parents[2]


def index_path(dispatcher) -> str:
    return dispatcher._cache._cache_file._index_path


def test_every_number_of_phases_has_its_own_cache_index():
    paths = {K: [index_path(f) for f in kernels.recursions(K)] for K in (2, 3)}
    assert len(set(paths[2] + paths[3])) == 6
    assert all('_K2_' in p for p in paths[2]) and all('_K3_' in p for p in paths[3])
    assert index_path(rangekernels.posterior_range(2)) != index_path(rangekernels.posterior_range(3))


def test_the_range_smoother_is_recompiled_when_the_kernels_it_inlines_change(tmp_path):
    mine = Path(rangekernels.__file__).read_bytes()
    edited = tmp_path / 'kernels.py'
    edited.write_bytes(Path(kernels.__file__).read_bytes() + b'\n# edited\n')
    copy = tmp_path / 'rangekernels.py'
    copy.write_bytes(mine)
    name = index_path(rangekernels.posterior_range(3))
    assert source_digest((rangekernels.__file__, kernels.__file__)) in name
    assert source_digest((str(copy), str(edited))) not in name


PROBE = """
import json, numpy as np
from star_ros.model import kernels
K = 3
fns = kernels.recursions(K)
rng = np.random.default_rng(0)
N, S = 20, 2
lengths = np.array([10, 10])
from star_ros.model.data import pack, as_trajectories
b = pack(as_trajectories([(rng.normal(size=(11, 2)), rng.normal(size=(10, 1))) for _ in range(2)]))
log_pi = np.log(np.full((S, K), 1 / K)); log_E = rng.normal(size=(b.n_samples, K))
trans = np.full((1, K, K), 1 / K)
out = fns.forward_scaled(b.batch_sizes, b.offsets, S, log_pi, log_E, trans, True)
print(json.dumps({'hits': sum(fns.forward_scaled.stats.cache_hits.values()),
                  'misses': sum(fns.forward_scaled.stats.cache_misses.values()),
                  'll': out[2].tolist()}))
"""


def test_a_new_process_loads_the_per_k_kernels_from_the_cache(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'), PYTHONPATH=str(REPO))
    runs = [json.loads(subprocess.run([sys.executable, '-c', PROBE], env=env, check=True,
                                      capture_output=True, text=True).stdout) for _ in range(2)]
    assert runs[0]['misses'] == 1 and runs[0]['hits'] == 0
    assert runs[1]['hits'] == 1 and runs[1]['misses'] == 0
    assert runs[0]['ll'] == runs[1]['ll']
