/* motion.cl: the occlusion-aware random-walk prior, propagated from the previous frame's posterior samples.
 *   fn 0 PRIOR  src: M particles (12 float4 each: 16 joints x 3 coordinates), then each particle's
 *               12 float4 of -1 / (2 sigma_md^2) (its own occlusion flags set its sigmas), then M
 *               log-weights (float, padded to a multiple of 4; each includes its Gaussian's
 *               -sum_d log sigma_md), then K candidate pose vectors (12 float4 each); M = arg,
 *               nbytes = K * 192.
 *               dst: K floats, log sum_m exp(logw_m - sum_d (c_d - x_md)^2 / (2 sigma_md^2)), computed
 *               as a running log-sum-exp (max, then sum of exp of the differences).
 */
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        const int M = arg, K = nbytes / 192;
        __local const float4 *X = (__local const float4 *)src;
        __local const float4 *inv = X + 12 * M;
        __local const float *lw = (__local const float *)(inv + 12 * M);
        __local const float4 *C = (__local const float4 *)(lw + ((M + 3) & ~3));
        __local float *out = (__local float *)dst;
        for (int k = lid; k < K; k += lsz) {
            __local const float4 *c = C + 12 * k;
            float best = -INFINITY, sum = 0.0f;
            for (int m = 0; m < M; ++m) {
                __local const float4 *x = X + 12 * m, *iv = inv + 12 * m;
                float4 acc = (float4)(0.0f);
                for (int d = 0; d < 12; ++d) {
                    const float4 e = c[d] - x[d];
                    acc = mad(e * e, iv[d], acc);
                }
                const float a = lw[m] + acc.x + acc.y + acc.z + acc.w;
                if (a > best) { sum = sum * exp(best - a) + 1.0f; best = a; }
                else sum += exp(a - best);
            }
            out[k] = best + log(sum);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(motion)
