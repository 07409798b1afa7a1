"""Batches made ahead by forked worker processes (numpy only; `train.data_workers` > 0, GPU runs)."""

import collections
import multiprocessing
import signal

from .batching import batch_arrays_for_step, to_tensors

_WORKER = None


def _worker_init(dataset, tcfg, n_cloud, shard=None):
    global _WORKER
    _WORKER = (dataset, tcfg, n_cloud, shard)
    # a fork inherits main's save-and-stop handler; workers just end (SIGTERM) and leave Ctrl-C to main
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_batch(step):
    dataset, tcfg, n_cloud, shard = _WORKER
    if shard is not None:  # a torchrun rank's share of the global batch (nsdp_train.distributed)
        from .distributed import shard_arrays_for_step
        return shard_arrays_for_step(dataset, tcfg, n_cloud, step, *shard)
    return batch_arrays_for_step(dataset, tcfg, n_cloud, step)


class Prefetcher:
    """Batches start, start+1, ... made ahead by forked worker processes, handed out in order; `shard` (first
    example, count): only those examples of each batch (a torchrun rank's share)."""

    def __init__(self, dataset, tcfg, n_cloud, workers, start, shard=None):
        self.pool = multiprocessing.get_context("fork").Pool(workers, _worker_init, (dataset, tcfg, n_cloud, shard))
        self.ahead, self.next_step, self.pending = 2 * workers, start, collections.deque()
        self._fill()

    def _fill(self):
        while len(self.pending) < self.ahead:
            self.pending.append(self.pool.apply_async(_worker_batch, (self.next_step,)))
            self.next_step += 1

    def get(self):
        arrays = self.pending.popleft().get()
        self._fill()
        return to_tensors(arrays)

    def close(self):
        self.pool.terminate()
        self.pool.join()
