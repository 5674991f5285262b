/* raster.cl: the make-up renderer (the paper's section 3): perspective-correct texture mapping of the face
 * mesh with an RGBA make-up texture, z-buffered, alpha-blended onto the frame, one screen tile at a time.
 *
 * A tile buffer in the local store (all three functions work in place on it; nbytes is its size):
 *   [0, 16)        descriptor int4: tile x0, y0, triangle count n, tile side TS
 *   [16, +4 TS^2)  the frame's tile, RGBA bytes, row-major (the DMA list fetched TS rows)
 *   records        n x 64 bytes: per vertex (sx, sy, iz, u, v) as floats, 3 vertices, one pad float:
 *                  screen position (pixel centres at integer + 0.5), 1/z, texture coordinates
 *   setup          n x 32 bytes: inv area (float), clipped box x0, x1, y0, y1 (ints), valid, pad, pad
 *   visibility     TS^2 floats (nearest 1/z so far), then TS^2 ints (its triangle, -1 for none)
 * arg: the make-up layers' offset from the tile buffer (resident in the local store); params: int
 * layer count L, 3 pad, then per layer 8 floats: u0, v0, texels per unit u and v, width, height, byte
 * offset from arg, pad.
 *
 *   fn 0 SETUP       per triangle: signed area, 1/area, the box of pixel centres it may cover clipped to
 *                    the tile, and whether it can cover any (every z > 0, |area| > 1e-6). units: triangles.
 *   fn 1 VISIBILITY  per triangle, per box row, one aligned quad of four pixels a step (float4, as an SPU
 *                    does): edge functions, inside test, interpolated 1/z, and the quad's nearest-so-far
 *                    1/z and triangle updated by select where a lane is inside the box and the triangle
 *                    and nearer (largest 1/z; a tie keeps the earlier triangle). units: quads tested.
 *   fn 2 SHADE       per tile pixel with a triangle: perspective-correct barycentrics (screen weights times
 *                    1/z, renormalised), texture coordinates, then for each layer whose box holds them a
 *                    bilinear RGBA sample (texel centres at i + 0.5, clamped) and f = f (1 - a) + rgb a;
 *                    rounded at the end. units: tile pixels.
 * The arithmetic is the numpy reference's (apps/face/render.py, apps/face/makeup.py), in the same order,
 * with contraction off, so both give the same pixels. Work-items own tile rows y = lid (mod lsz).
 * The host build (CELLSIM_HOST, cellsim/runtime/ocl.py VARIANTS) gives the same bytes with less work on a
 * CPU: VISIBILITY by one work-item, every row of every triangle in the same triangle order (PoCL runs a
 * work-group's work-items one after another, and each of sixteen passing over every triangle cost more
 * than the quads); SHADE row by row (no division a pixel), clamp and min as selects (library calls in
 * PoCL's host build), and a layer skipped where its four taps are clear (they leave the pixel as it is).
 * The SPU program the models count is the plain loops.
 */
#pragma OPENCL FP_CONTRACT OFF
#include "spe.h"
#include "sample.h"

#define REC_FLOATS 16
#define SETUP_INTS 8

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    __local const int4 *desc = (__local const int4 *)src;
    const int4 d = desc[0];
    const int x0 = d.x, y0 = d.y, n = d.z, ts = d.w;
    __local uchar *tile = src + 16;
    __local const float *rec = (__local const float *)(src + 16 + 4 * ts * ts);
    __local int *setup = (__local int *)(src + 16 + 4 * ts * ts + 64 * n);
    __local float *best = (__local float *)(src + 16 + 4 * ts * ts + 96 * n);
    __local int *owner = (__local int *)(src + 16 + 8 * ts * ts + 96 * n);
    if (fn == 0) {
        for (int t = lid; t < n; t += lsz) {
            __local const float *r = rec + REC_FLOATS * t;
            const float ax = r[0], ay = r[1], bx = r[5], by = r[6], cx = r[10], cy = r[11];
            const float area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
            const int ok = (r[2] > 0.0f) && (r[7] > 0.0f) && (r[12] > 0.0f) && (fabs(area) > 1e-6f);
            /* 1/z > 0 stands for z > 0 (the host writes 1/z; a vertex behind the camera has 1/z <= 0) */
            const int bx0 = max(x0, (int)floor(fmin(ax, fmin(bx, cx)) - 0.5f));
            const int bx1 = min(x0 + ts - 1, (int)ceil(fmax(ax, fmax(bx, cx)) - 0.5f));
            const int by0 = max(y0, (int)floor(fmin(ay, fmin(by, cy)) - 0.5f));
            const int by1 = min(y0 + ts - 1, (int)ceil(fmax(ay, fmax(by, cy)) - 0.5f));
            __local int *s = setup + SETUP_INTS * t;
            ((__local float *)s)[0] = 1.0f / area;
            s[1] = bx0; s[2] = bx1; s[3] = by0; s[4] = by1;
            s[5] = ok && bx1 >= bx0 && by1 >= by0;
        }
    } else if (fn == 1) {
        for (int i = lid; i < ts * ts; i += lsz) { best[i] = 0.0f; owner[i] = -1; }
        barrier(CLK_LOCAL_MEM_FENCE);
        const float4 lane = (float4)(0.5f, 1.5f, 2.5f, 3.5f);
#ifdef CELLSIM_HOST
        /* host build: one work-item takes every row of every triangle, the triangles in the same order, so
           each quad sees the same updates in the same order as with the rows dealt out. PoCL runs a
           work-group's work-items one after another on one thread, where sixteen of them each passing
           over every triangle (a face triangle spans a row or two of a tile) cost more than the quads */
        const int tn = lid == 0 ? n : 0, rstep = 1;
#else
        const int tn = n, rstep = lsz;
#endif
        for (int t = 0; t < tn; ++t) {
            __local const int *s = setup + SETUP_INTS * t;
            if (!s[5]) continue;
            __local const float *r = rec + REC_FLOATS * t;
            const float ax = r[0], ay = r[1], iza = r[2], bx = r[5], by = r[6], izb = r[7];
            const float cx = r[10], cy = r[11], izc = r[12];
            const float inv = ((__local const float *)s)[0];
            const int bx0 = s[1], bx1 = s[2], by0 = s[3], by1 = s[4];
#ifdef CELLSIM_HOST
            const int ys = by0;
#else
            const int ys = by0 + ((lid - (by0 - y0)) % lsz + lsz) % lsz;
#endif
            const int qx0 = x0 + ((bx0 - x0) & ~3);        /* the box's first aligned quad */
            __local float4 *best4 = (__local float4 *)best;
            __local int4 *owner4 = (__local int4 *)owner;
            for (int y = ys; y <= by1; y += rstep) {
                const float4 fy = (float4)((float)y + 0.5f);
                for (int x = qx0; x <= bx1; x += 4) {
                    const float4 fx = (float4)((float)x) + lane;
                    const float4 w0 = ((bx - fx) * (cy - fy) - (by - fy) * (cx - fx)) * inv;
                    const float4 w1 = ((cx - fx) * (ay - fy) - (cy - fy) * (ax - fx)) * inv;
                    const float4 w2 = 1.0f - w0 - w1;
                    const float4 iz = w0 * iza + w1 * izb + w2 * izc;
                    const int4 xs = (int4)(x) + (int4)(0, 1, 2, 3);
                    const int q = ((y - y0) * ts + (x - x0)) >> 2;
                    const float4 b = best4[q];
                    /* lanes inside the triangle and its box, nearer than what the quad holds: select */
                    const int4 win = (w0 >= 0.0f) & (w1 >= 0.0f) & (w2 >= 0.0f) & (xs >= bx0) & (xs <= bx1) &
                                     (iz > b);
                    best4[q] = select(b, iz, win);
                    owner4[q] = select(owner4[q], (int4)(t), win);
                }
            }
        }
    } else if (fn == 2) {
        const int nl = ((__global const int *)params)[0];
        __global const float *lt = (__global const float *)params + 4;
        __local uchar4 *px = (__local uchar4 *)tile;
#ifdef CELLSIM_HOST
        /* host build: the same pixels row by row (no division a pixel; which work-item takes a pixel does
           not change it), and clamp written out as selects (a library call in PoCL's host build; the
           same value for the finite coordinates here) */
        for (int ry = 0; ry < ts; ++ry)
        for (int cx = lid; cx < ts; cx += lsz) {
            const int i = ry * ts + cx;
            const int t = owner[i];
            if (t < 0) continue;
            __local const float *r = rec + REC_FLOATS * t;
            const float inv = ((__local const float *)(setup + SETUP_INTS * t))[0];
            const float fx = (float)(x0 + cx) + 0.5f, fy = (float)(y0 + ry) + 0.5f;
#define RASTER_CLAMP(x, lo, hi) ((x) > (lo) ? ((x) < (hi) ? (x) : (hi)) : (lo))
#define RASTER_MIN(a, b) ((a) < (b) ? (a) : (b))
#else
        for (int i = lid; i < ts * ts; i += lsz) {
            const int t = owner[i];
            if (t < 0) continue;
            __local const float *r = rec + REC_FLOATS * t;
            const float inv = ((__local const float *)(setup + SETUP_INTS * t))[0];
            const float fx = (float)(x0 + i % ts) + 0.5f, fy = (float)(y0 + i / ts) + 0.5f;
#define RASTER_CLAMP(x, lo, hi) clamp(x, lo, hi)
#endif
            const float ax = r[0], ay = r[1], bx = r[5], by = r[6], cx = r[10], cy = r[11];
            const float w0 = ((bx - fx) * (cy - fy) - (by - fy) * (cx - fx)) * inv;
            const float w1 = ((cx - fx) * (ay - fy) - (cy - fy) * (ax - fx)) * inv;
            const float w2 = 1.0f - w0 - w1;
            const float q0 = w0 * r[2], q1 = w1 * r[7], q2 = w2 * r[12];
            const float rz = 1.0f / (q0 + q1 + q2);
            const float b0 = q0 * rz, b1 = q1 * rz, b2 = q2 * rz;
            const float u = r[3] * b0 + r[8] * b1 + r[13] * b2;
            const float v = r[4] * b0 + r[9] * b1 + r[14] * b2;
            float4 f = convert_float4(px[i]);
            for (int l = 0; l < nl; ++l) {           /* blush, eye shadow, lipstick, in turn */
                __global const float *e = lt + 8 * l;
                const float lx = (u - e[0]) * e[2], ly = (v - e[1]) * e[3];
                const float wf = e[4], hf = e[5];
                if (!(lx >= 0.0f && ly >= 0.0f && lx < wf && ly < hf)) continue;
                __local const uchar4 *tex = (__local const uchar4 *)(src + arg + (int)e[6]);
                const float xf = RASTER_CLAMP(lx - 0.5f, 0.0f, wf - 1.0f), yf = RASTER_CLAMP(ly - 0.5f, 0.0f, hf - 1.0f);
#ifdef CELLSIM_HOST
                /* host build: sample.h's bilinear sample with its four taps read first: four clear taps give
                   c = +0, which leaves f as it is (f (1 - 0) + 0 0): the layer is skipped */
                const int wi = (int)wf, hi = (int)hf;
                const int xi = RASTER_MIN((int)xf, wi - 2), yi = RASTER_MIN((int)yf, hi - 2);
                __local const uchar4 *p0 = tex + yi * wi + xi, *p1 = p0 + wi;
                if (!(as_uint(p0[0]) | as_uint(p0[1]) | as_uint(p1[0]) | as_uint(p1[1]))) continue;
                const float ox = xf - (float)xi, oy = yf - (float)yi;
                const float4 c = (convert_float4(p0[0]) * (1.0f - ox) + convert_float4(p0[1]) * ox) * (1.0f - oy)
                               + (convert_float4(p1[0]) * (1.0f - ox) + convert_float4(p1[1]) * ox) * oy;
#else
                const float4 c = bilinear_rgba(tex, (int)wf, (int)hf, xf, yf);
#endif
                const float a = c.w / 255.0f;
                f = f * (1.0f - a) + c * a;
            }
            const float4 o = f + 0.5f;
            px[i] = (uchar4)(convert_uchar_sat(o.x), convert_uchar_sat(o.y), convert_uchar_sat(o.z), px[i].w);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(raster)
