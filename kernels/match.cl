/* match.cl: template matching for point tracking (the paper's section 3), an 8 x 8 template against
 * every position of its 20 x 20 search window: 13 x 13 = 169 sums of squared differences (TM_SQDIFF).
 *
 *   fn 0 SQDIFF  src: k point records, each a 16-byte header (its first int ox: the window's first byte
 *                in its rows), 64 bytes of template (8 rows of 8), then the window as 20 rows of `rw` bytes
 *                (arg = rw: the row stride as the DMA list fetched them, rows aligned to 16 bytes); dst:
 *                k x 176 uints (169 scores, padded to 16 bytes), score[dy * 13 + dx] = sum over the
 *                template of (T - W)^2, exact in integers. units: points.
 *   fn 1 SQDIFF_SCALAR  the same scores one byte at a time (no vectors, no shuffles): the baseline for
 *                the paper's "over 10x with parallelism and SIMD". units: points.
 * In fn 0 a work-item takes one (point, position row) pair; the 8-pixel rows are compared as uchar8
 * vectors (abs_diff, widen, multiply-add), as an SPU compares bytes in its 128-bit registers.
 * The host build (CELLSIM_HOST, cellsim/runtime/ocl.py VARIANTS) reads each row where it lies instead of
 * shuffling two quadwords, and squares the differences as ints, with no absolute value (PoCL's host build
 * calls abs_diff as a function, once per row and position: half the launch's time); the scores are the
 * same integers (tests/test_face.py).
 */
#include "spe.h"

#define TPL 8
#define WIN 20
#define POS (WIN - TPL + 1)
#define OUT_STRIDE 176

/* bytes m .. m + 15 of two quadwords: the SPU's shufb with a mask from a table */
__constant uchar16 SHIFT16[16] = {
    (uchar16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
    (uchar16)(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16),
    (uchar16)(2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17),
    (uchar16)(3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18),
    (uchar16)(4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19),
    (uchar16)(5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20),
    (uchar16)(6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21),
    (uchar16)(7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22),
    (uchar16)(8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23),
    (uchar16)(9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24),
    (uchar16)(10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25),
    (uchar16)(11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26),
    (uchar16)(12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27),
    (uchar16)(13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28),
    (uchar16)(14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29),
    (uchar16)(15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30)};

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0 || fn == 1) {
        const int rw = arg & 255;
        const int rec = 16 + TPL * TPL + WIN * rw;
        const int k = nbytes / rec;
        __local uint *out = (__local uint *)dst;
        for (int job = lid; job < k * POS; job += lsz) {
            const int p = job / POS, dy = job % POS;
            const int ox = ((__local const int *)(src + p * rec))[0];
            __local const uchar *tpl = src + p * rec + 16;
            __local const uchar *win = tpl + TPL * TPL;
            uint acc[POS];
            for (int dx = 0; dx < POS; ++dx) acc[dx] = 0u;
            if (fn == 0) {
#ifdef CELLSIM_HOST
                /* the host build: the same sums, each 8-byte row read where it lies (consecutive element
                 * loads, which the compiler merges into one unaligned load) instead of two aligned
                 * quadwords and a shuffle by a table's mask, which PoCL compiles to scalar code; the
                 * differences widened to ints and squared ((T - W)^2 = |T - W|^2, at most 65025) */
                for (int r = 0; r < TPL; ++r) {
                    __local const uchar *t = tpl + r * TPL;
                    const int8 ti = convert_int8((uchar8)(t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7]));
                    __local const uchar *w = win + (dy + r) * rw + ox;
                    for (int dx = 0; dx < POS; ++dx) {
                        __local const uchar *e = w + dx;
                        const uchar8 v = (uchar8)(e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7]);
                        const int8 d = convert_int8(v) - ti;
                        const int8 s = d * d;
                        const int4 h = s.lo + s.hi;
                        const int2 h2 = h.lo + h.hi;
                        acc[dx] += (uint)(h2.x + h2.y);
                    }
                }
#else
                for (int r = 0; r < TPL; ++r) {
                    const uchar16 tq = ((__local const uchar16 *)tpl)[r >> 1];    /* two template rows */
                    const uchar8 tt = (r & 1) ? tq.hi : tq.lo;
                    __local const uchar16 *q = (__local const uchar16 *)(win + (dy + r) * rw);
                    const uchar16 q0 = q[0], q1 = q[1], q2 = q[rw > 32 ? 2 : 1];
                    for (int dx = 0; dx < POS; ++dx) {
                        const int o = ox + dx;
                        const uchar16 v = (o < 16) ? shuffle2(q0, q1, SHIFT16[o]) : shuffle2(q1, q2, SHIFT16[o - 16]);
                        const ushort8 d = convert_ushort8(abs_diff(v.s01234567, tt));
                        const uint8 s = convert_uint8(d * d);
                        const uint4 h = s.lo + s.hi;
                        const uint2 h2 = h.lo + h.hi;
                        acc[dx] += h2.x + h2.y;
                    }
                }
#endif
            } else {                                    /* the scalar baseline: a byte at a time */
                for (int dx = 0; dx < POS; ++dx)
                    for (int r = 0; r < TPL; ++r)
                        for (int c = 0; c < TPL; ++c) {
                            const int d = (int)tpl[r * TPL + c] - (int)win[(dy + r) * rw + ox + dx + c];
                            acc[dx] += (uint)(d * d);
                        }
            }
            for (int dx = 0; dx < POS; ++dx) out[p * OUT_STRIDE + dy * POS + dx] = acc[dx];
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(match)
