/* micro.cl: micro-kernels whose costs are known by hand, to check the issue models.
 *   fn 0 FMA16  16 independent float4 mad chains per input quadword (an SPU peak test: 16 x 8 flops per
 *               quadword loaded, enough chains to cover the 6-cycle FP latency); dst = the 16 accumulators
 *   fn 1 XOR    dst = src ^ 0x5a, 8 quadwords per iteration (uchar16), pointers stepped so that every
 *               access is a constant offset from them (d-form addressing on an SPU)
 *   fn 2 CHAIN  one float4 mad chain over the input (a = mad(a, x, x)): each mad waits for the last, so
 *               an SPU is bound by the 6-cycle FP latency, not by its pipes
 */
#include "spe.h"

#define MAD16(x) a0 = mad(a0, x, x); a1 = mad(a1, x, x); a2 = mad(a2, x, x); a3 = mad(a3, x, x); \
    a4 = mad(a4, x, x); a5 = mad(a5, x, x); a6 = mad(a6, x, x); a7 = mad(a7, x, x);                 \
    a8 = mad(a8, x, x); a9 = mad(a9, x, x); a10 = mad(a10, x, x); a11 = mad(a11, x, x);             \
    a12 = mad(a12, x, x); a13 = mad(a13, x, x); a14 = mad(a14, x, x); a15 = mad(a15, x, x);

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    const int nq = nbytes >> 4;
    if (fn == 0) {
        __local const float4 *x = (__local const float4 *)src;
        __local float4 *acc = (__local float4 *)dst;
        if (lid == 0) {
            float4 a0 = 0, a1 = 0, a2 = 0, a3 = 0, a4 = 0, a5 = 0, a6 = 0, a7 = 0;
            float4 a8 = 0, a9 = 0, a10 = 0, a11 = 0, a12 = 0, a13 = 0, a14 = 0, a15 = 0;
            for (int i = 0; i < nq; ++i) {
                const float4 v = x[i];
                MAD16(v)
            }
            acc[0] = a0; acc[1] = a1; acc[2] = a2; acc[3] = a3; acc[4] = a4; acc[5] = a5;
            acc[6] = a6; acc[7] = a7; acc[8] = a8; acc[9] = a9; acc[10] = a10; acc[11] = a11;
            acc[12] = a12; acc[13] = a13; acc[14] = a14; acc[15] = a15;
        }
    } else if (fn == 2) {
        __local const float4 *x = (__local const float4 *)src;
        if (lid == 0) {
            float4 a = 0;
            for (int i = 0; i < nq; ++i) a = mad(a, x[i], x[i]);
            ((__local float4 *)dst)[0] = a;
        }
    } else if (fn == 1) {
        __local const uchar16 *s = (__local const uchar16 *)src;
        __local uchar16 *d = (__local uchar16 *)dst;
        const uchar16 k = (uchar16)(0x5a);
        const int step = 8 * lsz;
        __local const uchar16 *end = s + (nq & ~7);
        for (s += 8 * lid, d += 8 * lid; s < end; s += step, d += step) {
            d[0] = s[0] ^ k; d[1] = s[1] ^ k; d[2] = s[2] ^ k; d[3] = s[3] ^ k;
            d[4] = s[4] ^ k; d[5] = s[5] ^ k; d[6] = s[6] ^ k; d[7] = s[7] ^ k;
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(micro)
