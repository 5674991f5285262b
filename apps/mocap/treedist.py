"""The tree builder's distance computations on PoCL (``kernels/treedist.cl``)."""
from __future__ import annotations

import numpy as np


class TreeDistances:
    """Device copies of one dictionary's bit planes and areas, and the two distance kernels."""

    def __init__(self, packed: np.ndarray, area: np.ndarray, device=None):
        from cellsim.runtime import get_device
        self.dev = dev = device or get_device()
        cl = dev.cl
        mf = cl.mem_flags
        self.W = packed.shape[-1]
        self.P = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(packed))
        self.A = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=area.astype(np.int32))
        self.k_one = dev.kernel("treedist", "dist_one")
        self.k_near = dev.kernel("treedist", "nearest")
        self._cache = {}

    def _buf(self, name, n, dtype):
        cl = self.dev.cl
        key = (name, dtype)
        b = self._cache.get(key)
        if b is None or b[1] < n:
            b = (cl.Buffer(self.dev.ctx, cl.mem_flags.READ_WRITE, max(1, n) * np.dtype(dtype).itemsize), n)
            self._cache[key] = b
        return b[0]

    def upload_index(self, idx: np.ndarray):
        cl = self.dev.cl
        buf = self._buf("idx", len(idx), np.int32)
        cl.enqueue_copy(self.dev.queue, buf, idx.astype(np.int32))
        return buf

    def dist_one(self, idx_buf, idx: np.ndarray, rep: int, area: np.ndarray) -> np.ndarray:
        """Distances (float64, exactly as ``silhouette.distance_packed``) of samples ``idx`` to ``rep``."""
        cl = self.dev.cl
        n = len(idx)
        out = self._buf("out", n, np.uint32)
        self.k_one(self.dev.queue, (-(-n // 64) * 64,), None, self.P, idx_buf, np.int32(n), np.int32(rep), self.A,
                   out, np.int32(self.W))
        res = np.empty(n, np.uint32)
        cl.enqueue_copy(self.dev.queue, res, out)
        return res.astype(np.int64) / np.maximum(1, area[idx] + area[rep])

    def nearest(self, samples: np.ndarray, reps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cl = self.dev.cl
        q = self.dev.queue
        s = self._buf("samples", len(samples), np.int32)
        cl.enqueue_copy(q, s, samples.astype(np.int32))
        r = cl.Buffer(self.dev.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=reps.astype(np.int32))
        best = self._buf("best", len(samples), np.int32)
        bestd = self._buf("bestd", len(samples), np.float32)
        n = len(samples)
        self.k_near(q, (-(-n // 64) * 64,), None, self.P, s, np.int32(n), r, np.int32(len(reps)), self.A, best,
                    bestd, np.int32(self.W))
        b, d = np.empty(n, np.int32), np.empty(n, np.float32)
        cl.enqueue_copy(q, b, best)
        cl.enqueue_copy(q, d, bestd)
        return b.astype(np.int64), d
