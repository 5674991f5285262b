/* haar.cl: cascades of (Joint) Haar-like features on an SPE, over image tiles in its local store.
 *
 * A tile is a block of window positions (tw x th of them, `step` pixels apart) and the pixels they cover.
 * It arrives by DMA list as a 32-byte descriptor and then `ch` rows of `rw` bytes:
 *   int ox, cw, ch, rw, tw, th, step, pad   (ox: first used byte of a row; cw x ch: pixels used)
 *
 *   fn 0 INTEGRAL  src: the tile; dst: the descriptor again, then (ch+1) x (cw+1) uint pixel sums and the
 *                  same of squared pixels (a leading row and column of zeros; tile-local, so the sums of a
 *                  window are exact whatever the tile's place in the image). units: pixels (cw * ch).
 *   fn 1 CASCADE   src: fn 0's dst; arg: the packed cascade's local-store offset from src (see
 *                  apps/gesture/cascade.py `Cascade.pack`); dst: tw * th bytes, the stages each window
 *                  passes (all of them: detected). Variance normalisation as OpenCV's: the inner rectangle
 *                  (1, 1, W-2, H-2), area * sum(x^2) - sum(x)^2 in 64-bit integers. units: feature
 *                  evaluations (the work is data-dependent: the host counts them from the stages passed).
 * Work-items split rows (fn 0's row pass), columns (its column pass) and windows (fn 1).
 */
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    __local const int *d = (__local const int *)src;
    const int ox = d[0], cw = d[1], ch = d[2], rw = d[3];
    if (fn == 0) {
        __local int *od = (__local int *)dst;
        if (lid < 8) od[lid] = d[lid];
        const int stride = cw + 1;
        __local uint *I = (__local uint *)(dst + 32);
        __local uint *Q = I + (ch + 1) * stride;
        __local const uchar *px = src + 32;
        for (int c = lid; c < stride; c += lsz) { I[c] = 0u; Q[c] = 0u; }
        for (int r = lid; r < ch; r += lsz) {           /* row pass: running sums along each row */
            __local const uchar *row = px + r * rw + ox;
            __local uint *ir = I + (r + 1) * stride;
            __local uint *qr = Q + (r + 1) * stride;
            uint s = 0u, q = 0u;
            ir[0] = 0u; qr[0] = 0u;
            for (int c = 0; c < cw; ++c) {
                const uint v = row[c];
                s += v; q += v * v;
                ir[c + 1] = s; qr[c + 1] = q;
            }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
        for (int c = lid; c < stride; c += lsz)          /* column pass: add the row above */
            for (int r = 1; r <= ch; ++r) {
                I[r * stride + c] += I[(r - 1) * stride + c];
                Q[r * stride + c] += Q[(r - 1) * stride + c];
            }
    } else if (fn == 1) {
        const int tw = d[4], th = d[5], step = d[6];
        const int stride = cw + 1;
        __local const uint *I = (__local const uint *)(src + 32);
        __local const uint *Q = I + (ch + 1) * stride;
        __local const int *C = (__local const int *)(src + arg);
        const int nst = C[1], W = C[2], H = C[3];
        __local const int *feat = C + C[5];
        __local const int *stg = C + C[6];
        __local const int *weak = C + C[7];
        __local const float *tab = (__local const float *)(C + C[8]);
        const long area = (long)((W - 2) * (H - 2));
        int rowoff[33];                                   /* y * stride without multiplies per rectangle */
        for (int y = 0; y <= H && y < 33; ++y) rowoff[y] = y * stride;
        for (int w = lid; w < tw * th; w += lsz) {
            const int wx = (w % tw) * step, wy = (w / tw) * step;
            __local const uint *Iw = I + wy * stride + wx;
            __local const uint *Qw = Q + wy * stride + wx;
            const int n0 = rowoff[1] + 1, n1 = rowoff[1] + W - 1, n2 = rowoff[H - 1] + 1, n3 = rowoff[H - 1] + W - 1;
            const long s = (long)(Iw[n3] - Iw[n1] - Iw[n2] + Iw[n0]);
            const long q = (long)(Qw[n3] - Qw[n1] - Qw[n2] + Qw[n0]);
            const long nf = area * q - s * s;
            const float inv = nf > 0 ? 1.0f / sqrt((float)nf) : 1.0f;
            int passed = 0;
            for (int si = 0; si < nst; ++si) {
                __local const int *sr = stg + 4 * si;
                __local const int *wp = weak + sr[0];
                float sum = 0.0f;
                for (int k = 0; k < sr[1]; ++k) {
                    const int F = wp[0] & 15, t0 = wp[0] >> 4;
                    int code = 0;
                    for (int f = 0; f < F; ++f) {
                        __local const int *fr = feat + 6 * wp[1 + 2 * f];
                        float v = 0.0f;
                        for (int r = 0; r < 3; ++r) {     /* an unused third rectangle is 0 x 0, weight 0 */
                            const uint g = (uint)fr[2 * r];
                            const int x = g & 255u, y = (g >> 8) & 255u, rw_ = (g >> 16) & 255u, rh = g >> 24;
                            const int a = rowoff[y] + x, c = rowoff[y + rh] + x;
                            v += as_float(fr[2 * r + 1]) * (float)(Iw[c + rw_] - Iw[a + rw_] - Iw[c] + Iw[a]);
                        }
                        code |= (v * inv >= as_float(wp[2 + 2 * f])) << f;
                    }
                    sum += tab[t0 + code];
                    wp += 1 + 2 * F;
                }
                if (sum < as_float(sr[2])) break;
                passed = si + 1;
            }
            dst[w] = (uchar)passed;
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(haar)
