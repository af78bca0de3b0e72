"""Dask distributed: a client (a scheduler address, or a local cluster of N worker
processes) and shards as actors living on the workers, round-robin.

Each actor loads its own data on its worker (bags are read where the workers are; give paths
the workers can open), so only the loader's arguments travel there and only small arrays
come back (see ``sharded.py``).
"""
from __future__ import annotations

__all__ = ['connect', 'make_shards', 'round_robin', 'round_robin_order', 'worker_peak_memory']


def connect(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: to ``scheduler`` (an address such as tcp://host:8786), or to a
    new local cluster of ``workers`` single-threaded worker processes."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise RuntimeError("distributed training needs Dask: pip install 'dask[distributed]'") \
            from None
    if scheduler:
        return Client(scheduler)
    cluster = LocalCluster(n_workers=int(workers or 1), threads_per_worker=1, processes=True,
                           dashboard_address=':0')   # any free port, never a clash
    return Client(cluster)


def make_shards(client, loader: str, loader_args: list, options: dict):
    """One EMShard actor per entry of ``loader_args``, spread over the workers round-robin."""
    from .shard import EMShard
    workers = sorted(client.scheduler_info()['workers'])
    if not workers:
        raise RuntimeError('the Dask cluster has no workers')
    futures = [client.submit(EMShard, loader, args, options, actor=True,
                             workers=[workers[i % len(workers)]], pure=False)
               for i, args in enumerate(loader_args)]
    return [f.result() for f in futures]


def round_robin(items: list, n_groups: int) -> list[list]:
    """``items`` dealt out to ``min(n_groups, len(items))`` groups: item j to group j % n."""
    return [items[i::n_groups] for i in range(min(n_groups, len(items)))]


def round_robin_order(episodes_per_source: list[list[int]]) -> list[tuple[int, int]]:
    """The global trajectory order ``[(shard, index in the shard)]`` of sources dealt out by
    :func:`round_robin`: source j (in the order given) is source j // n of shard j % n, and
    its episodes follow one another.  ``episodes_per_source[shard]`` lists the episode count
    of each source of that shard, in its order."""
    n = len(episodes_per_source)
    starts = [[sum(c[:i]) for i in range(len(c))] for c in episodes_per_source]
    order = []
    for j in range(sum(len(c) for c in episodes_per_source)):
        shard, src = j % n, j // n
        order += [(shard, starts[shard][src] + e)
                  for e in range(episodes_per_source[shard][src])]
    return order


def worker_peak_memory(client) -> dict:
    """Peak resident memory (MiB) of every worker process."""
    def peak():
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return client.run(peak)
