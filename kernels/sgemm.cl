/* sgemm.cl: single-precision matrix multiply, written for the SPU (float4, 4x4 register blocking).
 *   fn 0 TILE  C(32x32) += A(32xK) * B(Kx32), row-major floats, K = arg (a multiple of 4).
 *              src -> A then B (contiguous), dst -> C. Work-items share the 16 blocks of 4 rows x 16 columns.
 *   fn 1 ZERO  dst[0:nbytes] = 0 (float4 stores)
 * Per 4 values of k a block does 64 float4 mads (512 flops) from 4 A loads, 16 B loads and 16 splats; every
 * access is a constant offset from a stepped pointer (d-form addressing on an SPU).
 */
#include "spe.h"

#define SPLAT(v, i) ((float4)((v).s##i))
#define ROW(r, av)                                                                                  \
    c##r##0 = mad(SPLAT(av, 0), b00, c##r##0); c##r##1 = mad(SPLAT(av, 0), b01, c##r##1);          \
    c##r##2 = mad(SPLAT(av, 0), b02, c##r##2); c##r##3 = mad(SPLAT(av, 0), b03, c##r##3);          \
    c##r##0 = mad(SPLAT(av, 1), b10, c##r##0); c##r##1 = mad(SPLAT(av, 1), b11, c##r##1);          \
    c##r##2 = mad(SPLAT(av, 1), b12, c##r##2); c##r##3 = mad(SPLAT(av, 1), b13, c##r##3);          \
    c##r##0 = mad(SPLAT(av, 2), b20, c##r##0); c##r##1 = mad(SPLAT(av, 2), b21, c##r##1);          \
    c##r##2 = mad(SPLAT(av, 2), b22, c##r##2); c##r##3 = mad(SPLAT(av, 2), b23, c##r##3);          \
    c##r##0 = mad(SPLAT(av, 3), b30, c##r##0); c##r##1 = mad(SPLAT(av, 3), b31, c##r##1);          \
    c##r##2 = mad(SPLAT(av, 3), b32, c##r##2); c##r##3 = mad(SPLAT(av, 3), b33, c##r##3);

#define LOADC(r) float4 c##r##0 = cp[8 * r], c##r##1 = cp[8 * r + 1], c##r##2 = cp[8 * r + 2],      \
    c##r##3 = cp[8 * r + 3];
#define STOREC(r) cp[8 * r] = c##r##0; cp[8 * r + 1] = c##r##1; cp[8 * r + 2] = c##r##2;            \
    cp[8 * r + 3] = c##r##3;
#define LOADB(t) const float4 b##t##0 = bp[8 * t], b##t##1 = bp[8 * t + 1], b##t##2 = bp[8 * t + 2], \
    b##t##3 = bp[8 * t + 3];

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        const int K = arg, kq = arg >> 2;
        __local const float4 *A = (__local const float4 *)src;                /* 32 rows of K/4 float4 */
        __local const float4 *B = (__local const float4 *)(src + 32 * K * 4); /* K rows of 8 float4 */
        __local float4 *C = (__local float4 *)dst;                            /* 32 rows of 8 float4 */
        for (int blk = lid; blk < 16; blk += lsz) {
            const int i = (blk >> 1) * 4, j = (blk & 1) * 4;
            __local float4 *cp = C + i * 8 + j;
            __local const float4 *ap = A + i * kq, *bp = B + j;
            __local const float4 *aend = ap + kq;
            LOADC(0) LOADC(1) LOADC(2) LOADC(3)
            for (; ap < aend; ap += 1, bp += 32) {
                const float4 a0 = ap[0], a1 = ap[kq], a2 = ap[2 * kq], a3 = ap[3 * kq];
                LOADB(0) LOADB(1) LOADB(2) LOADB(3)
                ROW(0, a0) ROW(1, a1) ROW(2, a2) ROW(3, a3)
            }
            STOREC(0) STOREC(1) STOREC(2) STOREC(3)
        }
    } else if (fn == 1) {
        __local float4 *d = (__local float4 *)dst;
        for (int i = lid; i < (nbytes >> 4); i += lsz) d[i] = (float4)(0.0f);
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(sgemm)
