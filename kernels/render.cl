/* render.cl: part-labelled projection of a posed body, one band of image rows per SPE task.
 *   fn 0 RENDER  src: V vertices as float4 (x, y, z, 0) in camera space (z > 0 in front), then T faces as
 *                int2 (i0 | i1 << 16, i2 | part << 16). dst: the band's labels (W x BH bytes), then its
 *                z-buffer (W x BH floats). params (floats): f, cx, cy, y0, BH, W, V, T.
 * Pixel centres are sampled (x + 0.5, y + 0.5); a pixel takes the part of the nearest covering triangle
 * (smaller z), 0 where none covers it. Each work-item owns the band rows y = lid (mod lsz), so work-items
 * never write the same pixel.
 */
#include "spe.h"

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        __global const float *P = (__global const float *)params;
        const float f = P[0], cx = P[1], cy = P[2];
        const int y0 = (int)P[3], bh = (int)P[4], W = (int)P[5], nv = (int)P[6], nt = (int)P[7];
        __local const float4 *V = (__local const float4 *)src;
        __local const int2 *T = (__local const int2 *)(src + 16 * nv);
        __local uchar *lab = dst;
        __local float *zb = (__local float *)(dst + ((W * bh + 15) & ~15));
        for (int i = lid; i < W * bh; i += lsz) { lab[i] = 0; zb[i] = INFINITY; }
        barrier(CLK_LOCAL_MEM_FENCE);
        for (int t = 0; t < nt; ++t) {
            const int2 fc = T[t];
            const float4 a = V[fc.x & 0xffff], b = V[fc.x >> 16], c = V[fc.y & 0xffff];
            const uchar part = (uchar)(fc.y >> 16);
            if (a.z <= 0.0f || b.z <= 0.0f || c.z <= 0.0f) continue;
            /* project */
            const float ax = cx + f * a.x / a.z, ay = cy - f * a.y / a.z;
            const float bx = cx + f * b.x / b.z, by = cy - f * b.y / b.z;
            const float cx2 = cx + f * c.x / c.z, cy2 = cy - f * c.y / c.z;
            const float area = (bx - ax) * (cy2 - ay) - (by - ay) * (cx2 - ax);
            if (fabs(area) < 1e-12f) continue;
            int xmin = max(0, (int)floor(fmin(ax, fmin(bx, cx2))));
            int xmax = min(W - 1, (int)ceil(fmax(ax, fmax(bx, cx2))));
            int ymin = max(y0, (int)floor(fmin(ay, fmin(by, cy2))));
            int ymax = min(y0 + bh - 1, (int)ceil(fmax(ay, fmax(by, cy2))));
            const float inv = 1.0f / area;
            /* first row this work-item owns at or after ymin */
            int ys = ymin + ((lid - (ymin - y0)) % lsz + lsz) % lsz;
            for (int y = ys; y <= ymax; y += lsz) {
                const float py = y + 0.5f;
                for (int x = xmin; x <= xmax; ++x) {
                    const float px = x + 0.5f;
                    const float w0 = ((bx - px) * (cy2 - py) - (by - py) * (cx2 - px)) * inv;
                    const float w1 = ((cx2 - px) * (ay - py) - (cy2 - py) * (ax - px)) * inv;
                    const float w2 = 1.0f - w0 - w1;
                    if (w0 < 0.0f || w1 < 0.0f || w2 < 0.0f) continue;
                    const float z = w0 * a.z + w1 * b.z + w2 * c.z;
                    const int i = (y - y0) * W + x;
                    if (z < zb[i]) { zb[i] = z; lab[i] = part; }
                }
            }
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(render)
