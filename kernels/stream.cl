/* stream.cl: the runtime's own SPE test programs, written as an SPU programmer would (128-bit vectors).
 *   fn 0 COPY   dst = src
 *   fn 1 XOR    dst = src ^ key            (uchar16; key = params[0..15])
 *   fn 2 SAXPY  dst = a * src + b          (float4; a, b = params as float[0], float[1])
 *   fn 3 ADDU8  dst = sat(src + arg)       (uchar16, saturating)
 *   fn 4 XORRED dst[lid] ^= XOR of src quadwords lid, lid + lsz, ... (arg = 1 starts from zero) (uchar16 streaming-read reduction; dst
 *               holds one 16-byte accumulator per work-item)
 */
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    const int nq = nbytes >> 4;
    __local uchar16 *s16 = (__local uchar16 *)src, *d16 = (__local uchar16 *)dst;
    if (fn == 0) {
        for (int i = lid; i < nq; i += lsz) d16[i] = s16[i];
    } else if (fn == 1) {
        const uchar16 key = vload16(0, params);
        for (int i = lid; i < nq; i += lsz) d16[i] = s16[i] ^ key;
    } else if (fn == 2) {
        const float a = ((__global const float *)params)[0], b = ((__global const float *)params)[1];
        __local float4 *s4 = (__local float4 *)src, *d4 = (__local float4 *)dst;
        for (int i = lid; i < nq; i += lsz) d4[i] = mad((float4)(a), s4[i], (float4)(b));
    } else if (fn == 3) {
        const uchar16 k = (uchar16)((uchar)arg);
        for (int i = lid; i < nq; i += lsz) d16[i] = add_sat(s16[i], k);
    } else if (fn == 4) {
        uchar16 acc = arg ? (uchar16)(0) : d16[lid];   /* arg = 1: first chunk, start from zero */
        for (int i = lid; i < nq; i += lsz) acc ^= s16[i];
        d16[lid] = acc;
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(stream)
