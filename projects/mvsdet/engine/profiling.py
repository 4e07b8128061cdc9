"""Peak-memory and time measurement for the benchmark tools (CPU and CUDA).

On Linux the kernel tracks the resident-set high-water mark (``VmHWM``) of the process and lets
a process reset it (``echo 5 > /proc/self/clear_refs``): that gives the exact peak of a block of
code, with no sampling thread that could miss a short spike. Freed memory that glibc keeps in its
free lists would make a later block look cheaper than it is, so the heap is trimmed first. Where
``clear_refs`` is not writable, a 5 ms RSS sampler stands in (and says so in ``method``).
"""
import ctypes
import threading
import time

import torch

_GIB = 2 ** 30


def _status_kib(field: str) -> int:
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith(field + ':'):
                return int(line.split()[1])
    raise KeyError(field)


def _trim_heap():
    try:
        ctypes.CDLL('libc.so.6').malloc_trim(0)
    except OSError:  # not glibc
        pass


def _reset_hwm() -> bool:
    try:
        with open('/proc/self/clear_refs', 'w') as f:
            f.write('5')
        return True
    except OSError:
        return False


class PeakMemory:
    """Peak memory of the enclosed block.

    Attributes after exit:
        gib: peak resident memory of the process (GiB) during the block.
        extra_gib: that peak minus the resident memory at entry: what the block itself needed.
        cuda_gib / cuda_extra_gib: the same from ``torch.cuda.max_memory_allocated`` (None on CPU).
        method: ``'hwm'`` (kernel high-water mark) or ``'sampled'``.
    """

    def __init__(self, device=None):
        self.cuda = torch.cuda.is_available() and (device is None or
                                                   torch.device(device).type == 'cuda')

    def __enter__(self):
        _trim_heap()
        self.method = 'hwm' if _reset_hwm() else 'sampled'
        self.base = _status_kib('VmRSS') * 1024
        if self.method == 'sampled':
            self.peak, self._stop = self.base, threading.Event()
            self._t = threading.Thread(target=self._sample, daemon=True)
            self._t.start()
        if self.cuda:
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            self.cuda_base = torch.cuda.memory_allocated()
        return self

    def _sample(self):
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, _status_kib('VmRSS') * 1024)

    def __exit__(self, *exc):
        if self.cuda:
            torch.cuda.synchronize()
        if self.method == 'hwm':
            self.peak = _status_kib('VmHWM') * 1024
        else:
            self._stop.set()
            self._t.join()
            self.peak = max(self.peak, _status_kib('VmRSS') * 1024)
        self.gib, self.extra_gib = self.peak / _GIB, (self.peak - self.base) / _GIB
        self.cuda_gib = self.cuda_extra_gib = None
        if self.cuda:
            peak = torch.cuda.max_memory_allocated()
            self.cuda_gib, self.cuda_extra_gib = peak / _GIB, (peak - self.cuda_base) / _GIB
        return False


def timed(fn, repeats: int = 1, warmup: int = 0, device=None):
    """Run ``fn`` ``warmup`` + ``repeats`` times -> (median seconds, PeakMemory of the repeats,
    last return value). CUDA work is synchronised before the clock stops."""
    sync = (torch.cuda.synchronize if torch.cuda.is_available() and device is not None
            and torch.device(device).type == 'cuda' else (lambda: None))
    for _ in range(warmup):
        out = fn()
        del out
    times = []
    with PeakMemory(device) as mem:
        for _ in range(repeats):
            out = None  # the previous result must not count towards this call's peak
            sync()
            t = time.perf_counter()
            out = fn()
            sync()
            times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2], mem, out
