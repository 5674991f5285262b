"""The compute functions of the SPE kernels: what each one's ``units`` counts and how to lay out a small
real input for counting its instructions (``cellsim calibrate``).

``layout(n)`` returns ``(ls_bytes, src_off, dst_off, nbytes, arg)`` for the cost harness (``spe.h``): the
local-store bytes to fill, where the function reads and writes, its ``nbytes`` argument and its ``arg``.
``sizes`` are the unit counts: the first two fit the per-call and per-unit counts, the third checks them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class FnSpec:
    """One compute function of an SPE kernel and how to count it (``cellsim calibrate``): what a ``unit``
    is, ``layout(n)`` -> (local-store bytes, src offset, dst offset, nbytes, arg) of a call on n units,
    the three unit counts (two to fit, one to check), and the ``params`` bytes the call reads."""
    kernel: str
    fn: int
    name: str
    unit: str
    layout: Callable[[int], tuple[int, int, int, int, int]]
    sizes: tuple[int, int, int] = (1024, 4096, 2048)
    params: bytes = bytes(64)
    description: str = ""
    inputs: str | None = None   # "module:function", n -> (local-store bytes, params bytes): real input data
    tolerance: float = 0.02     # the linear fit's largest error at the check size (data-dependent work: more)


def _in_place(n):
    return n, 0, 0, n, 0


def _reduce(n):            # src then one 16-byte accumulator (one work-item in the harness)
    return n + 16, 0, n, n, 1


def _mad(n):               # n bytes of float4 input, 16 accumulators written after it
    return n + 256, 0, n, n, 0


def _sgemm(k):             # C(32x32) += A(32xk) B(kx32), floats; units = k
    a, b, c = 32 * k * 4, k * 32 * 4, 32 * 32 * 4
    return a + b + c, 0, a + b, a, k


FUNCTIONS: dict[tuple[str, int], FnSpec] = {}


def _add(spec: FnSpec) -> None:
    FUNCTIONS[(spec.kernel, spec.fn)] = spec


_add(FnSpec("stream", 0, "copy", "byte", _in_place, description="dst = src (uchar16)"))
_add(FnSpec("stream", 1, "xor", "byte", _in_place, params=bytes(range(1, 17)) * 4,
            description="dst = src ^ key (uchar16)"))
_add(FnSpec("stream", 2, "saxpy", "byte", _in_place, params=bytes(64),
            description="dst = a*src + b (float4 mad)"))
_add(FnSpec("stream", 3, "addu8", "byte", _in_place, description="dst = sat(src + arg) (uchar16)"))
_add(FnSpec("stream", 4, "xor-reduce", "byte", _reduce, description="acc ^= src (uchar16)"))
_add(FnSpec("micro", 0, "fma16", "byte", _mad, sizes=(1024, 4096, 2048),
            description="16 independent float4 mad chains over the input (SPU peak test)"))
_add(FnSpec("micro", 1, "xor", "byte", _in_place, description="uchar16 xor, 8-way unrolled"))
_add(FnSpec("micro", 2, "chain", "byte", _mad, description="one dependent float4 mad chain (latency-bound)"))
_add(FnSpec("micro", 3, "dfma16", "byte", _mad, description="16 independent double2 mad chains (SPU DP stall test)"))
_add(FnSpec("micro", 4, "dual", "byte", _mad, description="8 shuffle-fed float4 mad chains (even and odd pipes)"))


def _branchy(n):           # n bytes of float4 input, one float4 written per four quadwords after it
    return n + n // 4 + 16, 0, n, n, 0


_add(FnSpec("micro", 5, "branch", "byte", _branchy, description="a branch taken every fourth quadword"))
_add(FnSpec("sgemm", 0, "tile", "k", _sgemm, sizes=(16, 32, 24),
            description="C(32x32) += A(32xk) B(kx32), 4x4 float4 register blocking"))
_add(FnSpec("sgemm", 1, "zero", "byte", _in_place, description="dst = 0 (float4)"))


def _render(n):            # a posed body's first n (shuffled) triangles meeting a 16-row band of a 64-wide image
    from cellsim.apps.mocap.render import cost_layout
    return cost_layout(n)


_add(FnSpec("render", 0, "render", "triangle", _render, sizes=(200, 500, 350),   # 508 meet the band
            inputs="cellsim.apps.mocap.render:cost_input",
            description="part-labelled z-buffered rasterisation of a posed body (M170-92, golf swing)"))


def _host(fn):             # the host steps' layouts are their real inputs' (kernels/host.py)
    def layout(n):
        from cellsim.kernels import host
        return host.layout(fn, n)
    return layout


def _add_host() -> None:
    from cellsim.kernels import host
    for fn, name in host.NAMES.items():
        _add(FnSpec("host", fn, name, host.UNITS[fn], _host(fn), sizes=host.SIZES[fn],
                    inputs=f"cellsim.kernels.host:input_{fn}", tolerance=host.TOLERANCE.get(fn, 0.02),
                    description=f"PPE / PC-core step: {name} (kernels/host.cl fn {fn})"))


_add_host()


def functions_of(kernel: str) -> list[FnSpec]:
    return [s for (k, _), s in sorted(FUNCTIONS.items()) if k == kernel]


# units = pixels compared (templates x S^2); counted as 1 and 2 templates of 64 x 64, checked on 3 of 48 x 48
XORDIST_SHAPES = {4096: (1, 64), 8192: (2, 64), 6912: (3, 48)}


def _xordist(n):           # the observation then k templates of an S x S silhouette
    k, S = XORDIST_SHAPES[n]
    px = S * S
    return 2 * px * (k + 1) + 4 * k, 0, 2 * px * (k + 1), 2 * px * k, px


_add(FnSpec("silhouette", 0, "xordist", "pixel", _xordist, sizes=(4096, 8192, 6912),
            inputs="cellsim.apps.mocap.silhouette:cost_input",
            description="normalised centre-weighted XOR numerators of templates against one observation"))


XORBITS_SHAPES = {4: (4, 48), 16: (16, 48), 8: (8, 48)}  # templates -> (templates, S)


def _xorbits(k):           # the observation's 5 bit planes then k templates' (S = 48: 288 bytes a plane)
    n, S = XORBITS_SHAPES[k]
    plane = S * S // 8
    return 5 * plane * (n + 1) + 4 * n, 0, 5 * plane * (n + 1), 5 * plane * n, plane


_add(FnSpec("silhouette", 1, "xorbits", "template", _xorbits, sizes=(4, 16, 8),
            inputs="cellsim.apps.mocap.silhouette:cost_input_bits",
            description="the same numerators from 5-bit-plane templates (48 x 48)"))



def _prior(n):             # 32 particles (positions, inverse variances, log-weights), then n / 32 candidates
    M, k = 32, n // 32
    head = 2 * 192 * M + 4 * M
    return head + 192 * k + 4 * k, 0, head + 192 * k, 192 * k, M


_add(FnSpec("motion", 0, "prior", "pair", _prior, sizes=(512, 2048, 1024),
            inputs="cellsim.apps.mocap.timing:prior_cost_input",
            description="log prior of candidates under the random walk from weighted particles, each with its "
                        "own sigmas; a unit is one candidate-particle pair (32 particles in the harness: Oclgrind's 32 KB local memory)"))


def _bgsub(n):             # n pixels of RGB frame and background
    return 6 * n + n, 0, 6 * n, 3 * n, 40


_add(FnSpec("bgsub", 0, "bgsub", "pixel", _bgsub, sizes=(1024, 4096, 2048),
            inputs="cellsim.apps.mocap.timing:bgsub_cost_input",
            description="|frame - background| summed over RGB, thresholded, 16 pixels a step"))


def _haar_integral(n):     # a 56-pixel-wide tile of n / 56 rows (descriptor, rows, then its sums)
    from cellsim.apps.gesture.detect import integral_cost_layout
    return integral_cost_layout(n)


def _haar_cascade(n):      # 16 groups of 4 windows through n / 16 stumps each (integrals, then the cascade)
    from cellsim.apps.gesture.detect import cascade_cost_layout
    return cascade_cost_layout(n)


_add(FnSpec("haar", 0, "integral", "pixel", _haar_integral, sizes=(896, 2688, 1792),
            inputs="cellsim.apps.gesture.detect:integral_cost_input",
            description="tile-local sum and squared-sum integral images (row pass, then column pass)"))
_add(FnSpec("haar", 1, "cascade", "group feature evaluation", _haar_cascade, sizes=(128, 512, 256),
            inputs="cellsim.apps.gesture.detect:cascade_cost_input",
            description="Joint Haar-like cascade over a tile's windows, four per vector: variance "
                        "normalisation, features (2-3 rectangle sums each), joint codes, tables, stage "
                        "masks; real photograph, OpenCV's frontal-face stumps"))


def _match(k):             # k points: template + 20 rows of 32 bytes each, then their scores
    from cellsim.apps.face.match import cost_layout
    return cost_layout(k)


_add(FnSpec("match", 0, "sqdiff", "point", _match, sizes=(4, 16, 8),
            inputs="cellsim.apps.face.match:cost_input",
            description="8 x 8 template against 169 positions of its 20 x 20 window, sum of squared "
                        "differences (TM_SQDIFF), uchar16 rows shuffled from aligned quadwords"))
_add(FnSpec("match", 1, "sqdiff scalar", "point", _match, sizes=(4, 16, 8),
            inputs="cellsim.apps.face.match:cost_input",
            description="the same scores a byte at a time, no vectors (the SIMD baseline)"))


def _face(fn):             # the face kernels' harness layouts live with their real inputs
    def layout(n):
        from cellsim.apps.face import costs
        return getattr(costs, f"{fn}_layout")(n)
    return layout


_add(FnSpec("raster", 0, "setup", "triangle", _face("setup"), sizes=(16, 64, 32),
            inputs="cellsim.apps.face.costs:setup_input",
            description="per triangle: signed area, 1/area, pixel-centre box clipped to the tile"))
_add(FnSpec("raster", 1, "visibility", "aligned 4-pixel quad", _face("visibility"), sizes=(64, 256, 128),
            inputs="cellsim.apps.face.costs:visibility_input",
            description="edge functions, inside test and 1/z of an aligned quad of pixels a step (float4), "
                        "nearest kept by select; real face-mesh triangles in a 16 x 16 cheek tile"))
_add(FnSpec("raster", 2, "shade", "tile pixel", _face("shade"), sizes=(64, 256, 144),
            inputs="cellsim.apps.face.costs:shade_input",
            description="perspective-correct barycentrics, bilinear RGBA make-up sample, alpha blend; a "
                        "fully covered tile"))
_add(FnSpec("hair", 0, "blend", "pixel", _face("blend"), sizes=(128, 512, 256),
            inputs="cellsim.apps.face.costs:blend_input",
            description="weighted sum of four premultiplied RGBA hairstyle views"))
_add(FnSpec("hair", 1, "composite", "pixel", _face("composite"), sizes=(64, 256, 128),
            inputs="cellsim.apps.face.costs:composite_input",
            description="inverse-similarity bilinear sample of the blended hair, premultiplied alpha over"))


def _pose(k):              # the header, then k points' records (real tracked points of the built-in clip)
    from cellsim.apps.face.pose import cost_layout
    return cost_layout(k)


_add(FnSpec("pose", 0, "normals", "point", _pose, sizes=(16, 64, 32),
            inputs="cellsim.apps.face.pose:cost_input",
            description="per point: shape, project, 2 x 9 Jacobian, Huber weight, normal equations"))
