"""The OpenCL device, program cache and kernel cache (the one file that knows pyopencl's API)."""
from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path

from ..errors import KernelError

KERNEL_DIR = Path(__file__).resolve().parents[2] / "kernels"
if not KERNEL_DIR.exists():  # installed non-editable: kernels live inside the package
    KERNEL_DIR = Path(__file__).resolve().parents[1] / "kernels"


def kernel_path(name: str) -> Path:
    p = KERNEL_DIR / f"{name}.cl"
    if not p.exists():
        known = sorted(q.stem for q in KERNEL_DIR.glob("*.cl"))
        raise KernelError(f"kernel {name!r}: no file {p}; kernels are {known}")
    return p


def kernel_source_hash(name: str) -> str:
    """Hash of a kernel file plus the headers it may include (what a cost profile is keyed by)."""
    h = hashlib.sha256(kernel_path(name).read_bytes())
    for hdr in sorted(KERNEL_DIR.glob("*.h")):
        h.update(hdr.read_bytes())
    return h.hexdigest()[:16]


class OclDevice:
    """A PoCL CPU device with its context, an in-order queue and caches of built programs and kernels."""

    def __init__(self, platform: str | None = None):
        import pyopencl as cl
        self.cl = cl
        platforms = cl.get_platforms()
        want = platform or os.environ.get("CELLSIM_OPENCL_PLATFORM") or "Portable Computing Language"
        chosen = [p for p in platforms if want.lower() in p.name.lower()]
        if not chosen:
            raise KernelError(f"no OpenCL platform matching {want!r}; found {[p.name for p in platforms]}")
        plat = chosen[0]
        devices = plat.get_devices()
        if not devices:
            raise KernelError(f"OpenCL platform {plat.name!r} has no devices")
        self.device = devices[0]
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)
        self._kernels: dict[tuple[str, str], object] = {}

    @property
    def description(self) -> str:
        d = self.device
        return f"{d.platform.name} {d.driver_version}: {d.name.strip()}, {d.max_compute_units} compute units"

    @property
    def local_mem_bytes(self) -> int:
        return int(self.device.local_mem_size)

    def kernel(self, name: str, entry: str | None = None):
        key = (name, entry or name)
        k = self._kernels.get(key)
        if k is None:
            prg = self._program(name, kernel_source_hash(name))
            k = self.cl.Kernel(prg, entry or name)
            self._kernels[key] = k
        return k

    @lru_cache(maxsize=None)
    def _program(self, name: str, _src_hash: str):
        src = kernel_path(name).read_text()
        try:
            return self.cl.Program(self.ctx, src).build(options=["-I", str(KERNEL_DIR), "-cl-std=CL1.2"])
        except self.cl.RuntimeError as e:
            raise KernelError(f"kernel {name!r} ({kernel_path(name)}) failed to build: {e}") from None


_DEVICE: OclDevice | None = None


def get_device() -> OclDevice:
    """The process-wide device (built on first use so that importing cellsim needs no OpenCL)."""
    global _DEVICE
    if _DEVICE is None:
        _DEVICE = OclDevice()
    return _DEVICE
