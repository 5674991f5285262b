/* bgsub.cl: background subtraction of interleaved RGB frames, 16 pixels per step (uchar16, SPU-style).
 *   fn 0 BGSUB  src: nbytes of frame (RGB, a multiple of 48) then nbytes of background; dst: nbytes / 3
 *               mask bytes, 0xff where |R-R'| + |G-G'| + |B-B'| > arg (saturating sum), else 0.
 * The three channel planes of 16 pixels are gathered from three quadwords with shuffles (the SPU's shufb).
 */
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        const int groups = nbytes / 48;
        __local const uchar16 *f = (__local const uchar16 *)src;
        __local const uchar16 *b = (__local const uchar16 *)(src + nbytes);
        __local uchar16 *m = (__local uchar16 *)dst;
        const uchar16 thr = (uchar16)((uchar)arg);
        /* byte i of R is byte 3i of the 48; split over the three quadwords */
        const uchar16 r01 = (uchar16)(0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 0, 0, 0, 0, 0);
        const uchar16 g01 = (uchar16)(1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 0, 0, 0, 0, 0);
        const uchar16 b01 = (uchar16)(2, 5, 8, 11, 14, 17, 20, 23, 26, 29, 0, 0, 0, 0, 0, 0);
        const uchar16 r2 = (uchar16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 17, 20, 23, 26, 29);
        const uchar16 g2 = (uchar16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 18, 21, 24, 27, 30);
        const uchar16 b2 = (uchar16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 19, 22, 25, 28, 31);
        for (int g = lid; g < groups; g += lsz) {
            const uchar16 d0 = abs_diff(f[3 * g], b[3 * g]);
            const uchar16 d1 = abs_diff(f[3 * g + 1], b[3 * g + 1]);
            const uchar16 d2 = abs_diff(f[3 * g + 2], b[3 * g + 2]);
            const uchar16 R = shuffle2(shuffle2(d0, d1, r01), d2, r2);
            const uchar16 G = shuffle2(shuffle2(d0, d1, g01), d2, g2);
            const uchar16 B = shuffle2(shuffle2(d0, d1, b01), d2, b2);
            const uchar16 s = add_sat(add_sat(R, G), B);
            m[g] = as_uchar16(s > thr);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(bgsub)
