/* stencil.cl: a 7-point 3-D stencil written as an SPE program (the worked example of docs/API.md).
 *
 *   fn 0 STENCIL7   out = c0 * u[z][y][x] + c1 * (the six face neighbours' sum), for one z-plane
 *
 * The local store holds a ring of four input planes (the task's plan fetches plane z + 2 while plane z is
 * computed). ``src`` is the ring, ``nbytes`` its size (four planes), ``arg`` the ring slot of plane z - 1;
 * ``dst`` is one output plane. The plane's x and y edges are copied (fixed boundary); params holds c0 and
 * c1 as floats. Contraction into fused multiply-adds is off, so the result equals numpy's float32 exactly.
 */
#pragma OPENCL FP_CONTRACT OFF
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    const int plane = nbytes >> 2;               /* bytes in one plane */
    const int cells = plane >> 2;                /* floats in one plane */
    int n = (int)sqrt((float)cells);             /* the plane is n x n */
    while (n * n < cells) ++n;
    while (n * n > cells) --n;
    const float c0 = ((__global const float *)params)[0], c1 = ((__global const float *)params)[1];
    __local const float *lo = (__local const float *)(src + ((arg + 0) & 3) * plane);
    __local const float *mid = (__local const float *)(src + ((arg + 1) & 3) * plane);
    __local const float *hi = (__local const float *)(src + ((arg + 2) & 3) * plane);
    __local float *out = (__local float *)dst;
    if (fn == 0) {
        for (int i = lid; i < cells; i += lsz) {
            const int x = i % n, y = i / n;
            if (x == 0 || y == 0 || x == n - 1 || y == n - 1) {
                out[i] = mid[i];
            } else {
                const float s = mid[i - 1] + mid[i + 1] + mid[i - n] + mid[i + n] + lo[i] + hi[i];
                out[i] = c0 * mid[i] + c1 * s;
            }
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(stencil)
