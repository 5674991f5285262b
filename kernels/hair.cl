/* hair.cl: image-based hairstyle rendering (the paper's section 3).
 *
 *   fn 0 BLEND      src: K (= arg) chunks of the same rows of K database images, premultiplied RGBA bytes,
 *                   each nbytes / K long (params: K float weights). dst: per pixel, the alpha of the
 *                   most opaque view that covers it (alpha > 0, weight > 0), faded by the covering views'
 *                   weight below one half (alpha x min(1, cover / 0.5)); the colour, the weighted mean
 *                   of the views' premultiplied colours over their weighted alpha, times that alpha;
 *                   rounded. So the hair is as opaque as its densest view wherever views carrying half
 *                   the weight have it, instead of turning translucent where the views disagree, and
 *                   its outline moves smoothly from one view's to the next's. units: pixels (of one image).
 *   fn 1 COMPOSITE  src: a 32-byte descriptor (int4: tile x0, y0, width, rows; int4: its box's texel x0,
 *                   y0, width, rows), then the tile's frame pixels, RGBA; the tile's box of the blended
 *                   hair (premultiplied RGBA, fn 0's output) at arg bytes from src. params: the four
 *                   weights, then float inverse affine (a, b, c, d, e, f: hair texel = (a x + b y + c,
 *                   d x + e y + f) of frame pixel centre (x + 0.5, y + 0.5)), then int HS. Each pixel
 *                   samples the hair bilinearly (texel centres at i + 0.5; outside the HS x HS image is
 *                   clear; the box holds every texel the tile's pixels sample) and takes
 *                   out = frame (1 - alpha) + hair, rounded. units: pixels.
 * The numpy reference (apps/face/hair.py) does the same float32 operations in the same order. The host
 * build (CELLSIM_HOST, cellsim/runtime/ocl.py VARIANTS) blends four views without branches (selects
 * for fmax and fmin, which PoCL's host build calls as library functions) and skips the texels clear in
 * all four (40% of a frame's boxes; they blend to zero either way), composites row by row (no
 * division a pixel), and skips the pixels whose taps are all clear, which those operations leave
 * unchanged; the SPU program the models count is the plain loops.
 */
#pragma OPENCL FP_CONTRACT OFF
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        __global const float *w = (__global const float *)params;
        const int k = arg, per = nbytes / k;
#ifdef CELLSIM_HOST
        /* host build, four views (the app's blend): the loop below without its branches, so that PoCL
           keeps it in registers: a view that does not cover the texel adds +0 to cover, and offers amax
           +0 (amax is at least +0, and neither is ever NaN), so the same float operations in the same
           order give the same bytes; a clear texel blends to zero as below. (fmax and fmin are library
           calls in PoCL's host build: the selects are not.) */
        if (k == 4) {
            for (int i = lid; i < per / 4; i += lsz) {
                /* a texel clear in all four views blends to zero, as below: skip the arithmetic */
                if (!(((__local const uint *)src)[i] | ((__local const uint *)(src + per))[i] |
                      ((__local const uint *)(src + 2 * per))[i] | ((__local const uint *)(src + 3 * per))[i])) {
                    ((__local uint *)dst)[i] = 0;
                    continue;
                }
                float4 acc = (float4)(0.0f);
                float cover = 0.0f, amax = 0.0f;
#pragma unroll
                for (int j = 0; j < 4; ++j) {
                    const uchar4 v = ((__local const uchar4 *)(src + j * per))[i];
                    const float wj = w[j];
                    const int on = v.w && wj > 0.0f;
                    acc = acc + convert_float4(v) * wj;
                    cover = cover + (on ? wj : 0.0f);
                    const float a = on ? (float)v.w : 0.0f;
                    amax = a > amax ? a : amax;
                }
                const float c2 = cover / 0.5f;
                const float alpha = amax * (c2 < 1.0f ? c2 : 1.0f);
                const float4 o = acc.w > 0.0f ? (float4)(acc.xyz / acc.w * alpha, alpha) : (float4)(0.0f);
                ((__local uchar4 *)dst)[i] = convert_uchar4_sat(o + 0.5f);
            }
        } else
#endif
        for (int i = lid; i < per / 4; i += lsz) {          /* one RGBA pixel a step */
#ifdef CELLSIM_HOST
            /* host build: a texel clear in every view (premultiplied, so all four bytes zero) blends to
               zero, as the loop below would make it; skip the loop */
            uint any = 0;
            for (int j = 0; j < k; ++j)
                any |= ((__local const uint *)(src + j * per))[i];
            if (!any) {
                ((__local uint *)dst)[i] = 0;
                continue;
            }
#endif
            float4 acc = (float4)(0.0f);
            float cover = 0.0f, amax = 0.0f;
            for (int j = 0; j < k; ++j) {
                const uchar4 v = ((__local const uchar4 *)(src + j * per))[i];
                acc = acc + convert_float4(v) * w[j];
                if (v.w && w[j] > 0.0f) {
                    cover = cover + w[j];
                    amax = fmax(amax, (float)v.w);
                }
            }
            const float alpha = amax * fmin(1.0f, cover / 0.5f);
            const float4 o = acc.w > 0.0f ? (float4)(acc.xyz / acc.w * alpha, alpha) : (float4)(0.0f);
            ((__local uchar4 *)dst)[i] = convert_uchar4_sat(o + 0.5f);
        }
    } else if (fn == 1) {
        __global const float *A = (__global const float *)params + 4;
        const int hs = ((__global const int *)params)[10];
        const int4 d = ((__local const int4 *)src)[0], b = ((__local const int4 *)src)[1];
        __local uchar4 *px = (__local uchar4 *)(src + 32);
        __local const uchar4 *box = (__local const uchar4 *)(src + arg);
        const float lim = (float)hs - 1.0f;
#ifdef CELLSIM_HOST
        /* host build: the same pixels row by row (no division per pixel; which work-item takes a pixel
           does not change it), and min() written out (a library call in PoCL's host build) */
        for (int r = 0; r < d.w; ++r)
        for (int cx = lid; cx < d.z; cx += lsz) {
            const int i = r * d.z + cx;
            const float fx = (float)(d.x + cx) + 0.5f, fy = (float)(d.y + r) + 0.5f;
#define HAIR_MIN(a, b) ((a) < (b) ? (a) : (b))
#else
        for (int i = lid; i < d.z * d.w; i += lsz) {
            const float fx = (float)(d.x + i % d.z) + 0.5f, fy = (float)(d.y + i / d.z) + 0.5f;
#define HAIR_MIN(a, b) min(a, b)
#endif
            const float hx = A[0] * fx + A[1] * fy + A[2] - 0.5f;
            const float hy = A[3] * fx + A[4] * fy + A[5] - 0.5f;
            if (!(hx >= 0.0f && hy >= 0.0f && hx <= lim && hy <= lim)) continue;
            /* sample.h's bilinear sample of the whole image, read from the tile's box */
            const int xi = HAIR_MIN((int)hx, hs - 2), yi = HAIR_MIN((int)hy, hs - 2);
            const float ox = hx - (float)xi, oy = hy - (float)yi;
            __local const uchar4 *r0 = box + (yi - b.y) * b.z + (xi - b.x), *r1 = r0 + b.z;
#ifdef CELLSIM_HOST
            /* host build: four clear taps leave the pixel as it is (its bytes are integers, so
               convert_uchar_sat(f + 0.5) is f); skip the sample */
            if (!(as_uint(r0[0]) | as_uint(r0[1]) | as_uint(r1[0]) | as_uint(r1[1]))) continue;
#endif
            const float4 c = (convert_float4(r0[0]) * (1.0f - ox) + convert_float4(r0[1]) * ox) * (1.0f - oy)
                           + (convert_float4(r1[0]) * (1.0f - ox) + convert_float4(r1[1]) * ox) * oy;
            const float a = c.w / 255.0f;
            const float4 f = convert_float4(px[i]);
            const float4 o = f * (1.0f - a) + c + 0.5f;
            px[i] = (uchar4)(convert_uchar_sat(o.x), convert_uchar_sat(o.y), convert_uchar_sat(o.z), px[i].w);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(hair)
