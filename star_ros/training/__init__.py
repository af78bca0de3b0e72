"""Training beyond one process: sharded EM (``sharded.py``, the driver), the worker side
(``shard.py``) and Dask distributed clusters (``dask_cluster.py``, imported lazily: Dask is an
optional dependency, ``pip install 'star_ros[distributed]'``)."""
from .shard import EMShard
from .sharded import fit_sharded

__all__ = ['EMShard', 'fit_sharded']
