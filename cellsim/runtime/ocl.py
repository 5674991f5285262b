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


# A kernel's variants: "spu" is the SPU program, the one the machine models count (cellsim calibrate builds
# it); "host" is the same kernel built with CELLSIM_HOST defined, where a kernel may choose a form that is
# faster on the host's CPU for a step whose SPU form stands for an SPU instruction sequence (an unaligned
# quadword load as two loads and a shuffle). A kernel's tests hold both variants to identical results.
VARIANTS = {"spu": (), "host": ("-DCELLSIM_HOST=1",)}

USER_KERNELS: dict[str, Path] = {}    # a user's own kernels (cellsim.user.register_kernel): name -> .cl file


def register_source(name: str, path: str | Path) -> Path:
    """Make ``path`` (an SPE program written against ``spe.h``) the source of kernel ``name``."""
    p = Path(path).resolve()
    if not p.is_file():
        raise KernelError(f"kernel {name!r}: no file {p}")
    if (KERNEL_DIR / f"{name}.cl").exists():
        raise KernelError(f"kernel {name!r}: the name is taken by cellsim's own kernels/{name}.cl; pick another")
    USER_KERNELS[name] = p
    return p


def kernel_path(name: str) -> Path:
    if name in USER_KERNELS:
        return USER_KERNELS[name]
    p = KERNEL_DIR / f"{name}.cl"
    if not p.exists():
        known = sorted([q.stem for q in KERNEL_DIR.glob("*.cl")] + list(USER_KERNELS))
        raise KernelError(f"kernel {name!r}: no file {p}; kernels are {known}")
    return p


def include_dirs(name: str) -> list[Path]:
    """Where a kernel's #includes are found: cellsim's kernels (spe.h) and, for a user's kernel, its folder."""
    p = kernel_path(name)
    return [KERNEL_DIR] + ([p.parent] if p.parent != KERNEL_DIR else [])


def kernel_source_hash(name: str) -> str:
    """Hash of a kernel file plus the headers it may include (what a cost profile is keyed by)."""
    h = hashlib.sha256(kernel_path(name).read_bytes())
    for d in include_dirs(name):
        for hdr in sorted(d.glob("*.h")):
            h.update(hdr.read_bytes())
    return h.hexdigest()[:16]


def device_spec() -> str | None:
    """The device the user asked for: ``--device`` (which the CLI puts in ``PYOPENCL_CTX``) or
    ``PYOPENCL_CTX`` itself, pyopencl's own convention."""
    return os.environ.get("PYOPENCL_CTX") or None


def list_devices() -> list[tuple[str, object, object]]:
    """Every OpenCL device: ``("P:D", platform, device)`` in pyopencl's numbering (``PYOPENCL_CTX``'s)."""
    import pyopencl as cl
    out = []
    for i, plat in enumerate(cl.get_platforms()):
        try:
            devs = plat.get_devices()
        except cl.Error:
            devs = []
        out.extend((f"{i}:{j}", plat, d) for j, d in enumerate(devs))
    return out


def choose_device(spec: str | None):
    """The device ``spec`` names: ``P`` or ``P:D`` (indices, as ``PYOPENCL_CTX`` takes them), or text found
    in a platform or device name (``pocl``, ``cpu``). Without a spec: the first device of PoCL's platform
    (``CELLSIM_OPENCL_PLATFORM`` picks another platform by name; the instruction counter uses it)."""
    devices = list_devices()
    known = ", ".join(f"{k} {p.name.strip()} / {d.name.strip()}" for k, p, d in devices) or "none"
    if spec is None:
        want = os.environ.get("CELLSIM_OPENCL_PLATFORM") or "Portable Computing Language"
        hit = [d for _, p, d in devices if want.lower() in p.name.lower()]
        if not hit:
            raise KernelError(f"no OpenCL platform matching {want!r}; devices: {known}")
        return hit[0]
    spec = spec.strip()
    parts = spec.split(":")
    if all(x.isdigit() for x in parts if x) and 1 <= len(parts) <= 2 and parts[0]:
        key = parts[0] + ":" + (parts[1] if len(parts) == 2 and parts[1] else "0")
        hit = [d for k, _, d in devices if k == key]
    else:
        hit = [d for _, p, d in devices if spec.lower() in p.name.lower() or spec.lower() in d.name.lower()]
    if not hit:
        raise KernelError(f"--device / PYOPENCL_CTX {spec!r}: no such OpenCL device; devices: {known} "
                          f"(`cellsim info --devices` lists them)")
    return hit[0]


class OclDevice:
    """An OpenCL device (PoCL's CPU device unless ``--device`` or ``PYOPENCL_CTX`` names another) with its
    context, an in-order queue and caches of built programs and kernels."""

    def __init__(self, spec: str | None = None):
        import pyopencl as cl
        self.cl = cl
        self.device = choose_device(spec if spec is not None else device_spec())
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)
        self._kernels: dict[tuple[str, str], object] = {}

    @property
    def identity(self) -> dict:
        """What a report records about the device: platform and its version (PoCL's), device, driver."""
        d = self.device
        return {"platform": d.platform.name.strip(), "platform_version": d.platform.version.strip(),
                "device": d.name.strip(), "driver_version": d.driver_version.strip(),
                "compute_units": int(d.max_compute_units)}

    @property
    def description(self) -> str:
        d = self.device
        return f"{d.platform.name} {d.driver_version}: {d.name.strip()}, {d.max_compute_units} compute units"

    @property
    def local_mem_bytes(self) -> int:
        return int(self.device.local_mem_size)

    def kernel(self, name: str, entry: str | None = None, variant: str = "spu"):
        key = (name, entry or name, variant)
        k = self._kernels.get(key)
        if k is None:
            if variant not in VARIANTS:
                raise KernelError(f"kernel {name!r}: no variant {variant!r}; variants are {sorted(VARIANTS)}")
            prg = self._program(name, kernel_source_hash(name), variant)
            k = self.cl.Kernel(prg, entry or name)
            self._kernels[key] = k
        return k

    @lru_cache(maxsize=None)
    def _program(self, name: str, _src_hash: str, variant: str = "spu"):
        src = kernel_path(name).read_text()
        try:
            inc = [x for d in include_dirs(name) for x in ("-I", str(d))]
            return self.cl.Program(self.ctx, src).build(options=[*inc, *VARIANTS[variant], "-cl-std=CL1.2"])
        except self.cl.RuntimeError as e:
            raise KernelError(f"kernel {name!r} ({kernel_path(name)}, {variant} variant) failed to build: {e}") \
                from None


_DEVICE: OclDevice | None = None


def get_device() -> OclDevice:
    """The process-wide device (built on first use so that importing cellsim needs no OpenCL)."""
    global _DEVICE
    if _DEVICE is None:
        _DEVICE = OclDevice()
    return _DEVICE
