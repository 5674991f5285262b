/* haar.cl: cascades of (Joint) Haar-like features on an SPE, over image tiles in its local store,
 * four windows per SIMD instruction.
 *
 * A tile is a block of window positions (tw x th of them, `step` pixels apart, step 1 or 2) and the
 * pixels they cover. It arrives by DMA list as a 32-byte descriptor and then `ch` rows of `rw` bytes:
 *   int ox, cw, ch, rw, tw, th, step, pad   (ox: first used byte of a row; cw x ch: pixels used)
 *
 *   fn 0 INTEGRAL  src: the tile; dst: the descriptor again, then the tile-local integral images of the
 *                  pixels and of their squares, (ch+1) rows of `stride` uints each plus 8 of padding (a
 *                  leading row and column of zeros). Columns are stored so that four windows `step`
 *                  apart read four consecutive uints: column c at c (step 1), or at (c & 1) * h +
 *                  (c >> 1) (step 2: even and odd columns in two half rows). stride: step 1,
 *                  ceil4(cw + 4); step 2, 2 * h with h = ceil4((cw + 2) / 2 + 3). units: pixels.
 *   fn 1 CASCADE   src: fn 0's dst; arg: the packed cascade's local-store offset from src (see
 *                  apps/gesture/cascade.py `Cascade.pack`); dst: tw * th bytes, the stages each window
 *                  passes (all of them: detected), padded to 16, then tw * th floats: a detected
 *                  window's summed stage margins (each stage's sum less its threshold), 0 for the rest
 *                  (the score the app groups detections by: apps/gesture/detect.py). Four horizontally adjacent windows run in the lanes of
 *                  one vector: every corner of a rectangle is two aligned quadword loads and a shuffle
 *                  (as an SPU reads an unaligned quadword), the stage tests are lane masks, and a group
 *                  leaves the cascade when no lane is alive. Variance normalisation as OpenCV's: the inner
 *                  rectangle (1, 1, W-2, H-2), area * sum(x^2) - sum(x)^2 in 64-bit integers. units:
 *                  feature evaluations of window groups (a group evaluates a stage while any of its
 *                  lanes is alive; the host counts them from the stages each window passed).
 * Work-items split rows (fn 0's row pass), columns (its column pass) and window groups (fn 1).
 *
 * The host variant (built with CELLSIM_HOST, cellsim/runtime/ocl.py VARIANTS) computes the same bytes by
 * another route that a CPU runs faster: fn 0 in one pass (each row's running sums plus the row above: a
 * work-group is one host thread, so the SPU's split into a row pass and a column pass only adds the
 * column walk), and fn 1 with eight windows per vector, unaligned loads (an SPU has neither AVX's
 * width nor unaligned loads), an unused third rectangle skipped and a stump's two leaves chosen by a mask.
 * A window's result does not depend on which windows share its vector: a lane stops changing when it
 * fails a stage. The machine models count the SPU program; tests/test_gesture.py holds the variants'
 * results equal.
 */
#include "spe.h"

/* the packed cascade's header (apps/gesture/cascade.py Cascade.pack): stages, window, section offsets */
#define CASCADE_HEADER(C)                                                                                 \
    const int nst = C[1], W = C[2], H = C[3];                                                             \
    __local const int *feat = C + C[5];                                                                   \
    __local const int *stg = C + C[6];                                                                    \
    __local const int *weak = C + C[7];                                                                   \
    __local const float *tab = (__local const float *)(C + C[8]);                                         \
    const long area = (long)((W - 2) * (H - 2));

inline int haar_stride(int cw, int step) {
    return step == 1 ? ((cw + 4 + 3) & ~3) : 2 * ((((cw + 2) >> 1) + 3 + 3) & ~3);
}

inline int haar_col(int c, int step, int hrow) {
    return step == 1 ? c : (c & 1) * hrow + (c >> 1);
}

/* four consecutive uints from any offset, as an SPU reads an unaligned quadword: two aligned loads and a
 * shuffle whose mask comes from a table indexed by the misalignment */
__constant uint4 SHIFT4[4] = {(uint4)(0u, 1u, 2u, 3u), (uint4)(1u, 2u, 3u, 4u), (uint4)(2u, 3u, 4u, 5u),
                              (uint4)(3u, 4u, 5u, 6u)};

inline uint4 load4(__local const uint *base, int idx) {
    __local const uint4 *q = (__local const uint4 *)(base + (idx & ~3));
    return shuffle2(q[0], q[1], SHIFT4[idx & 3]);
}

#ifdef CELLSIM_HOST
inline uint8 load8(__local const uint *base, int idx) {      /* merged by the compiler into one load */
    __local const uint *p = base + idx;
    return (uint8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}

inline void integral_host(__local const uchar *px, __local uint *I, __local uint *Q, int ox, int cw, int ch,
                          int rw, int step, int stride, int hrow) {
    for (int c = 0; c <= cw; ++c) { I[haar_col(c, step, hrow)] = 0u; Q[haar_col(c, step, hrow)] = 0u; }
    for (int r = 0; r < ch; ++r) {
        __local const uchar *row = px + r * rw + ox;
        __local uint *ir = I + (r + 1) * stride, *qr = Q + (r + 1) * stride;
        __local const uint *ip = I + r * stride, *qp = Q + r * stride;
        uint s = 0u, q = 0u;
        ir[0] = 0u; qr[0] = 0u;
        for (int c = 0; c < cw; ++c) {
            const uint v = row[c];
            s += v; q += v * v;
            const int k = step == 1 ? c + 1 : ((c + 1) & 1) * hrow + ((c + 1) >> 1);
            ir[k] = ip[k] + s; qr[k] = qp[k] + q;
        }
    }
}

/* the variance normalisation of four windows, as fn 1 computes it (long8 is not a CPU vector) */
inline float4 norm_host(uint4 s4, uint4 q4, long area) {
    const long4 sl = convert_long4(s4), ql = convert_long4(q4);
    const long4 nf = area * ql - sl * sl;
    return select((float4)(1.0f), (float4)(1.0f) / sqrt(convert_float4(nf)), convert_int4(nf > 0));
}

inline uint4 load4u(__local const uint *base, int idx) {     /* merged by the compiler into one load */
    __local const uint *p = base + idx;
    return (uint4)(p[0], p[1], p[2], p[3]);
}

inline float4 leaves4(__local const float *tab, int t0, int4 c) {
    return (float4)(tab[t0 + c.x], tab[t0 + c.y], tab[t0 + c.z], tab[t0 + c.w]);
}

inline float8 leaves8(__local const float *tab, int t0, int8 c) {
    return (float8)(leaves4(tab, t0, c.lo), leaves4(tab, t0, c.hi));
}

/* One stage's sum for N windows from column gx of window row row0 (the SPU's fn 1 loop body, N wide):
 * an unused third rectangle (0 x 0, weight 0) is skipped, as it adds +0; a rectangle's sum is below 2^31,
 * so converted as signed it is the same float; a stump's two leaves are chosen by a mask. */
#define STAGE_SUM(N, LOAD)                                                                                 \
inline float##N stage_sum##N(__local const uint *I, __local const int *feat, __local const int *wp,        \
                             int nweak, __local const float *tab, int row0, int gx, int stride, int step,  \
                             int hrow, float##N inv) {                                                     \
    float##N sum = (float##N)(0.0f);                                                                       \
    for (int k = 0; k < nweak; ++k) {                                                                      \
        const int F = wp[0] & 15, t0 = wp[0] >> 4;                                                         \
        int##N code = (int##N)(0);                                                                         \
        for (int f = 0; f < F; ++f) {                                                                      \
            __local const int *fr = feat + 6 * wp[1 + 2 * f];                                              \
            float##N v = (float##N)(0.0f);                                                                 \
            const int nr = fr[5] == 0 ? 2 : 3;                                                             \
            for (int r = 0; r < nr; ++r) {                                                                 \
                const uint g = (uint)fr[2 * r];                                                            \
                const int x = g & 255u, y = (g >> 8) & 255u, w = (g >> 16) & 255u, h = g >> 24;            \
                const int ra = row0 + y * stride, rc = ra + h * stride;                                    \
                const int ca = haar_col(x, step, hrow) + gx, cb = haar_col(x + w, step, hrow) + gx;        \
                const uint##N rs = LOAD(I, rc + cb) - LOAD(I, ra + cb) - LOAD(I, rc + ca) + LOAD(I, ra + ca); \
                v += as_float(fr[2 * r + 1]) * convert_float##N(as_int##N(rs));                            \
            }                                                                                              \
            code |= (v * inv >= (float##N)(as_float(wp[2 + 2 * f]))) & (1 << f);                           \
        }                                                                                                  \
        sum += F == 1 ? select((float##N)(tab[t0]), (float##N)(tab[t0 + 1]), code != 0)                    \
                      : leaves##N(tab, t0, code);                                                          \
        wp += 1 + 2 * F;                                                                                   \
    }                                                                                                      \
    return sum;                                                                                            \
}
STAGE_SUM(4, load4u)
STAGE_SUM(8, load8)

/* fn 1 on the host: eight windows a vector while both halves have a live window, then the live half
 * four wide. Reads past a tile's last window column stay inside the work buffer: a row has 4 uints of
 * padding (step 1; the half rows of step 2 likewise), the next row or the plane's 8 trailing uints take
 * the rest, and such lanes are dead from the start. */
inline void cascade_host(__local const uint *I, __local const uint *Q, __local const int *C, __local uchar *dst,
                         int tw, int th, int step, int stride, int hrow, int lid, int lsz) {
    CASCADE_HEADER(C)
    const int groups = (tw + 7) >> 3;
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    for (int gi = lid; gi < groups * th; gi += lsz) {
        const int gx = (gi % groups) * 8, wy = gi / groups;
        const int8 live0 = (lane + gx) < tw;
        const int row0 = wy * step * stride;
        const int c1 = haar_col(1, step, hrow) + gx, cW = haar_col(W - 1, step, hrow) + gx;
        const int r1 = row0 + stride, rH = row0 + (H - 1) * stride;
        const uint8 s8 = load8(I, rH + cW) - load8(I, r1 + cW) - load8(I, rH + c1) + load8(I, r1 + c1);
        const uint8 q8 = load8(Q, rH + cW) - load8(Q, r1 + cW) - load8(Q, rH + c1) + load8(Q, r1 + c1);
        const float8 inv = (float8)(norm_host(s8.lo, q8.lo, area), norm_host(s8.hi, q8.hi, area));
        int8 alive = live0, passed = (int8)(0);
        float8 marg = (float8)(0.0f);
        int si = 0;
        while (si < nst && any(alive.lo) && any(alive.hi)) {
            __local const int *sr = stg + 4 * si;
            const float8 sum = stage_sum8(I, feat, weak + sr[0], sr[1], tab, row0, gx, stride, step, hrow, inv);
            alive &= sum >= (float8)(as_float(sr[2]));
            marg += sum - (float8)(as_float(sr[2]));
            ++si;
            passed = select(passed, (int8)(si), alive);
        }
        if (si < nst && any(alive)) {
            const int hi = !any(alive.lo);
            int4 a4 = hi ? alive.hi : alive.lo, p4 = hi ? passed.hi : passed.lo;
            float4 m4 = hi ? marg.hi : marg.lo;
            const float4 inv4 = hi ? inv.hi : inv.lo;
            for (; si < nst; ++si) {
                __local const int *sr = stg + 4 * si;
                const float4 sum = stage_sum4(I, feat, weak + sr[0], sr[1], tab, row0, gx + 4 * hi, stride, step,
                                              hrow, inv4);
                a4 &= sum >= (float4)(as_float(sr[2]));
                m4 += sum - (float4)(as_float(sr[2]));
                p4 = select(p4, (int4)(si + 1), a4);
                if (!any(a4)) break;
            }
            if (hi) { passed.hi = p4; marg.hi = m4; } else { passed.lo = p4; marg.lo = m4; }
        }
        const int o = wy * tw + gx;
        const int n = min(8, tw - gx);
        __local float *mf = (__local float *)(dst + ((tw * th + 15) & ~15));
        for (int l = 0; l < n; ++l) {
            dst[o + l] = (uchar)passed[l];
            mf[o + l] = passed[l] == nst ? marg[l] : 0.0f;
        }
    }
}
#endif

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    __local const int *d = (__local const int *)src;
    const int ox = d[0], cw = d[1], ch = d[2], rw = d[3], step = d[6];
    const int stride = haar_stride(cw, step), hrow = stride >> 1;
    const int plane = (ch + 1) * stride + 8;
    if (fn == 0) {
        __local int *od = (__local int *)dst;
        for (int i = lid; i < 8; i += lsz) od[i] = d[i];     /* the descriptor, with any work-group size */
        __local uint *I = (__local uint *)(dst + 32);
        __local uint *Q = I + plane;
        __local const uchar *px = src + 32;
#ifdef CELLSIM_HOST
        if (lid == 0) integral_host(px, I, Q, ox, cw, ch, rw, step, stride, hrow);
#else
        for (int c = lid; c <= cw; c += lsz) { I[haar_col(c, step, hrow)] = 0u; Q[haar_col(c, step, hrow)] = 0u; }
        for (int r = lid; r < ch; r += lsz) {           /* row pass: running sums along each row */
            __local const uchar *row = px + r * rw + ox;
            __local uint *ir = I + (r + 1) * stride;
            __local uint *qr = Q + (r + 1) * stride;
            uint s = 0u, q = 0u;
            ir[0] = 0u; qr[0] = 0u;
            for (int c = 0; c < cw; ++c) {
                const uint v = row[c];
                s += v; q += v * v;
                const int k = haar_col(c + 1, step, hrow);
                ir[k] = s; qr[k] = q;
            }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
        for (int c = lid; c <= cw; c += lsz) {           /* column pass: add the row above */
            const int k = haar_col(c, step, hrow);
            for (int r = 1; r <= ch; ++r) {
                I[r * stride + k] += I[(r - 1) * stride + k];
                Q[r * stride + k] += Q[(r - 1) * stride + k];
            }
        }
#endif
    } else if (fn == 1) {
        const int tw = d[4], th = d[5];
#ifdef CELLSIM_HOST
        cascade_host((__local const uint *)(src + 32), (__local const uint *)(src + 32) + plane,
                     (__local const int *)(src + arg), dst, tw, th, step, stride, hrow, lid, lsz);
#else
        __local const uint *I = (__local const uint *)(src + 32);
        __local const uint *Q = I + plane;
        __local const int *C = (__local const int *)(src + arg);
        CASCADE_HEADER(C)
        const int groups = (tw + 3) >> 2;
        const int4 lane = (int4)(0, 1, 2, 3);
        int rowoff[33], coloff[33];              /* a rectangle's corners by table, not by multiply */
        for (int k = 0; k <= H && k < 33; ++k) rowoff[k] = k * stride;
        for (int k = 0; k <= W && k < 33; ++k) coloff[k] = haar_col(k, step, hrow);
        for (int gi = lid; gi < groups * th; gi += lsz) {
            const int gx = (gi % groups) * 4, wy = gi / groups;
            const int4 live0 = (lane + gx) < tw;               /* lanes past the tile's last column */
            const int row0 = wy * step * stride;                /* the window row's first integral row */
            /* corner offsets are rowbase + colbase + lane (the column layout makes lanes consecutive) */
            const int c1 = haar_col(1, step, hrow) + gx, cW = haar_col(W - 1, step, hrow) + gx;
            const int r1 = row0 + stride, rH = row0 + (H - 1) * stride;
            const uint4 s4 = load4(I, rH + cW) - load4(I, r1 + cW) - load4(I, rH + c1) + load4(I, r1 + c1);
            const uint4 q4 = load4(Q, rH + cW) - load4(Q, r1 + cW) - load4(Q, rH + c1) + load4(Q, r1 + c1);
            const long4 sl = convert_long4(s4), ql = convert_long4(q4);
            const long4 nf = area * ql - sl * sl;
            const float4 inv = select((float4)(1.0f), (float4)(1.0f) / sqrt(convert_float4(nf)), convert_int4(nf > 0));
            int4 alive = live0;
            int4 passed = (int4)(0);
            float4 marg = (float4)(0.0f);                       /* the summed stage margins */
            for (int si = 0; si < nst; ++si) {
                __local const int *sr = stg + 4 * si;
                __local const int *wp = weak + sr[0];
                float4 sum = (float4)(0.0f);
                for (int k = 0; k < sr[1]; ++k) {
                    const int F = wp[0] & 15, t0 = wp[0] >> 4;
                    int4 code = (int4)(0);
                    for (int f = 0; f < F; ++f) {
                        __local const int *fr = feat + 6 * wp[1 + 2 * f];
                        float4 v = (float4)(0.0f);
                        #pragma unroll
                        for (int r = 0; r < 3; ++r) {     /* an unused third rectangle is 0 x 0, weight 0 */
                            const uint g = (uint)fr[2 * r];
                            const int x = g & 255u, y = (g >> 8) & 255u, w = (g >> 16) & 255u, h = g >> 24;
                            const int ra = row0 + rowoff[y], rc = row0 + rowoff[y + h];
                            const int ca = coloff[x] + gx, cb = coloff[x + w] + gx;
                            const uint4 rs = load4(I, rc + cb) - load4(I, ra + cb) - load4(I, rc + ca) + load4(I, ra + ca);
                            v += as_float(fr[2 * r + 1]) * convert_float4(rs);
                        }
                        code |= (v * inv >= (float4)(as_float(wp[2 + 2 * f]))) & (1 << f);
                    }
                    sum += (float4)(tab[t0 + code.x], tab[t0 + code.y], tab[t0 + code.z], tab[t0 + code.w]);
                    wp += 1 + 2 * F;
                }
                alive &= sum >= (float4)(as_float(sr[2]));
                marg += sum - (float4)(as_float(sr[2]));
                passed = select(passed, (int4)(si + 1), alive);
                if (!any(alive)) break;
            }
            const int o = wy * tw + gx;
            __local float *mf = (__local float *)(dst + ((tw * th + 15) & ~15));
            marg = select((float4)(0.0f), marg, passed == (int4)(nst));
            if (live0.x) { dst[o] = (uchar)passed.x; mf[o] = marg.x; }
            if (live0.y) { dst[o + 1] = (uchar)passed.y; mf[o + 1] = marg.y; }
            if (live0.z) { dst[o + 2] = (uchar)passed.z; mf[o + 2] = marg.z; }
            if (live0.w) { dst[o + 3] = (uchar)passed.w; mf[o + 3] = marg.w; }
        }
#endif
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(haar)
