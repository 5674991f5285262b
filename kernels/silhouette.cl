/* silhouette.cl: the normalised centre-weighted XOR silhouette distance, SPU-style (uchar16).
 *   fn 0 XORDIST  src: the observation (mask, then weights; `arg` bytes each), then K templates laid out the
 *                 same way (2 * arg bytes each); nbytes = K * 2 * arg. dst: K uint numerators,
 *                 num = sum_p (w_x & m_x & ~m_o) + (w_o & m_o & ~m_x), masks 0x00 / 0xff.
 * Work-items share the templates. Byte sums are widened to ushort8 and flushed to uint4 every 64 quadwords,
 * so nothing overflows for any silhouette size.
 */
#include "spe.h"

inline uint4 widen(ushort8 s) {
    return convert_uint4(s.lo) + convert_uint4(s.hi);
}

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        const int nq = arg >> 4, k = nbytes / (2 * arg);
        __local const uchar16 *mo = (__local const uchar16 *)src;
        __local const uchar16 *wo = mo + nq;
        __local uint *out = (__local uint *)dst;
        for (int t = lid; t < k; t += lsz) {
            __local const uchar16 *mx = (__local const uchar16 *)(src + 2 * arg * (t + 1));
            __local const uchar16 *wx = mx + nq;
            uint4 acc = 0;
            for (int q0 = 0; q0 < nq; q0 += 64) {
                ushort8 part = 0;
                const int q1 = min(nq, q0 + 64);
                for (int q = q0; q < q1; ++q) {
                    const uchar16 a = mx[q], b = mo[q];
                    const uchar16 s = (wx[q] & a & ~b) | (wo[q] & b & ~a);  /* disjoint: | is + */
                    part += convert_ushort8(s.lo) + convert_ushort8(s.hi);
                }
                acc += widen(part);
            }
            out[t] = acc.x + acc.y + acc.z + acc.w;
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(silhouette)
