/* silhouette.cl: the normalised centre-weighted XOR silhouette distance, SPU-style (uchar16).
 *   fn 0 XORDIST  src: the observation (mask, then weights; `arg` bytes each), then K templates laid out the
 *                 same way (2 * arg bytes each); nbytes = K * 2 * arg. dst: K uint numerators,
 *                 num = sum_p (w_x & m_x & ~m_o) + (w_o & m_o & ~m_x), masks 0x00 / 0xff.
 * Work-items share the templates. Byte sums are widened to ushort8 (each byte pair's low byte plus its
 * high byte: an and and a shift, no shuffles) and flushed to uint4 every 64 quadwords, so nothing
 * overflows for any silhouette size.
 *   fn 1 XORBITS  the same numerators from bit planes (5 bits a pixel: how templates are stored in main
 *                 memory): src: the observation's planes then K templates' (mask, w0, w1, w2, w3; each
 *                 plane `arg` bytes, a multiple of 16); nbytes = K * 5 * arg; dst: K uint.
 *                 num = sum_b 2^b (popcount(w_x,b & ~m_o) + popcount(w_o,b & ~m_x)), popcount per byte
 *                 (the SPU's cntb), summed in ushort8 the same way.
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
                    const ushort8 v = as_ushort8(s);      /* byte pairs: low byte + high byte */
                    part += (v & (ushort8)0xff) + (v >> (ushort8)8);
                }
                acc += widen(part);
            }
            out[t] = acc.x + acc.y + acc.z + acc.w;
        }
    } else if (fn == 1) {
        const int nq = arg >> 4, k = nbytes / (5 * arg);
        __local const uchar16 *o = (__local const uchar16 *)src;
        __local uint *out = (__local uint *)dst;
        for (int t = lid; t < k; t += lsz) {
            __local const uchar16 *x = (__local const uchar16 *)(src + 5 * arg * (t + 1));
            uint total = 0;
            for (int b = 0; b < 4; ++b) {
                ushort8 part = 0;
                for (int q = 0; q < nq; ++q) {
                    const uchar16 c = popcount(x[(1 + b) * nq + q] & ~o[q]) + popcount(o[(1 + b) * nq + q] & ~x[q]);
                    const ushort8 v = as_ushort8(c);
                    part += (v & (ushort8)0xff) + (v >> (ushort8)8);
                }
                const uint4 s4 = widen(part);
                total += (s4.x + s4.y + s4.z + s4.w) << b;
            }
            out[t] = total;
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(silhouette)
