/* host.cl: the steps the PPE runs (a K8 core on the PC): the apps' serial work between SPE phases.
 *
 * Each function is C as a PowerPC or x86 programmer would write it: byte-parallel steps in 128-bit vectors
 * (VMX on the PPE, SSE2 on a K8), the rest scalar, tables hoisted out of loops; one work-item does the
 * whole step (the PPE thread), through the cache, so src and dst stand for main memory as the cache sees
 * it. The numpy references are in kernels/host.py; tests/test_host.py runs every function on PoCL
 * against them. Units (what a profile is per) are named per function.
 *
 *   fn 0 ERODE3, fn 1 DILATE3  3 x 3 min (max) of a W x H byte image, separable, 16 pixels a step,
 *                 pixels outside ignored (cv2.erode / cv2.dilate with a 3 x 3 kernel). src W*H, dst W*H;
 *                 arg = W, a multiple of 16. units: pixels.
 *   fn 2 RESAMPLE bilinear resize of a 0/1 byte mask, thresholded at 1/2 (cv2.resize INTER_LINEAR on
 *                 floats, then >= 0.5). params int: sw, sh, dw, dh; float inverse scale at word 4.
 *                 src sw*sh, dst dw*dh. units: output pixels.
 *   fn 3 CHAMFER  3 x 3 chamfer distance to the nearest zero pixel (cv2.distanceTransform DIST_L2, mask 3:
 *                 0.955 and 1.3693), outside the image counting as zero. src W*H bytes, dst W*H floats;
 *                 arg = W. units: pixels.
 *   fn 4 MAXFILT  r x r grey dilation of a float image (cv2.dilate, ones(r, r)), van Herk / Gil-Werman
 *                 (3 compares a pixel a pass whatever r), four lines at a time in float4. src W*H floats, dst W*H floats; arg = r;
 *                 params int W at word 0. units: pixels.
 *   fn 5 ALIGN    silhouette features: the fine mask and thickness shifted by (dx, dy) with bilinear
 *                 weights at 1/32 pixel (cv2.warpAffine's INTER_TAB_SIZE), k x k block sums, the
 *                 coverage test, centre and thickness weights, 16-level quantisation
 *                 (apps/mocap/silhouette.py align). params int fw, fh, S, k; float dx, dy at words 4, 5.
 *                 src fw*fh mask bytes then fw*fh thickness floats (16-aligned); dst S*S mask then S*S
 *                 weight bytes. units: fine output pixels (kS)^2.
 *   fn 6 PACK     mask and 4 weight bit planes (np.packbits order). src S*S mask then S*S weight bytes;
 *                 dst 5 planes of S*S/8 bytes. units: pixels.
 *   fn 7 SELECT   a tree level's posteriors: per node the log-sum-exp of its members' log priors plus its
 *                 log likelihood, and the nodes within a threshold of the best. src K floats (log
 *                 likelihoods), K ints (members per node), then the members' log priors (floats);
 *                 arg = K; params float threshold at word 0. dst K floats (posteriors) then K bytes
 *                 (kept). units: nodes + members.
 *   fn 8 LEAVES   the leaf samples: posterior = owner likelihood + own prior, normalised; the best, and
 *                 the fewest best samples holding a mass fraction (at most N), as new particles.
 *                 src L floats (likelihoods) then L floats (priors); params int N, float mass at
 *                 word 1. dst int best, int n, N ints (samples), N floats (log weights). units: samples.
 *   fn 9 RESIZE8  bilinear resize of a byte image, OpenCV's bit-exact fixed point (INTER_LINEAR_EXACT:
 *                 8-bit coefficients, 16-bit products rounded). params int sw, sh, dw, dh, dst stride.
 *                 units: output pixels.
 *   fn 10 PREP    the camera's RGB to grey (cv2.COLOR_RGB2GRAY: 4899, 9617, 1868 / 2^14) and to RGBA in
 *                 32 x 32 tiles (apps/face/makeup.py to_tiles), 16 pixels a step. src W*H*3; arg = W (a
 *                 multiple of 32); dst W*H grey then W*H*4 tiled. units: pixels.
 *   fn 11 SOLVE   a Gauss-Newton step of the face pose (apps/face/pose.py solve_step): the SPEs' parts
 *                 of J^T W J and J^T W r summed, Levenberg damping (lambda at params word 0) and the
 *                 expression ridge, the 9 x 9 Cholesky solve, the Rodrigues update of the header. src arg
 *                 parts of 64 floats then the 96-byte header; dst the new header (24 floats), the cost and
 *                 weight sums. units: parts.
 *   fn 12 RESID   each point's reprojection residual (the pose kernel's projection: kernels/pose.cl), and
 *                 whether it is an inlier (|r| <= threshold). src the 96-byte header then n records of
 *                 16 floats; dst n floats |r| then n bytes. units: points.
 *   fn 13 TENSOR  Shi-Tomasi score at points (cv2.cornerMinEigenVal, block 8, Sobel 3): the structure
 *                 tensor over the 8 x 8 block and its smaller eigenvalue. src n patches of 10 x 10 bytes
 *                 (x-5..x+4, y-5..y+4); dst n floats. units: points.
 *   fn 14 PROJECT the face mesh's vertices to the screen: (R X + t), perspective divide, viewport. src a
 *                 64-byte header (R 9, t 3, f, cx, cy, pad) then n float4 vertices; dst n float4
 *                 (x, y, 1/z, z). units: vertices.
 *   fn 15 BIN     triangles into screen tiles (apps/face/makeup.py records, drawn, bin_tiles): per
 *                 triangle (three vertex indices and an eye flag, int4) whether it is drawn (skin, facing
 *                 the camera), and for the drawn ones, numbered in order, the 64-byte record and a count in
 *                 every TS x TS tile its box meets; then (a counting sort) each tile's drawn triangles in
 *                 order and the aligned 4-pixel quads their boxes cover in it. src n int4 triangles, the
 *                 projected float4 vertices, their float2 texture coordinates; params int W, H, TS,
 *                 vertices (TS a power of two); dst n records (the drawn ones first), T + 1 ints (each
 *                 tile's first entry, T = (W / TS) (H / TS), row by row), T ints (quads), n bytes (drawn),
 *                 (16-aligned) n int4 boxes, then the entries (drawn triangles' numbers). units: triangles.
 *   fn 16 SURFACE the face's nearest surface at wanted pixels (apps/face/render.py surface_at, the
 *                 tracker's visibility and its seeds' skin test): per triangle its screen box and 1/area,
 *                 and at each wanted pixel in the box the edge functions, the inside test and the
 *                 interpolated 1/z, the nearest kept (largest 1/z; a tie keeps the lower triangle); then
 *                 each pixel's perspective-correct barycentrics. src nv float4 projected vertices (sx, sy,
 *                 1/z, z), nt int4 triangles (three vertex indices, pad), np ints (the wanted pixels,
 *                 y W + x, ascending, distinct); params int W, H, nv, np. dst np int4 (triangle or -1,
 *                 then the three barycentrics as floats), np floats (the nearest 1/z), H + 1 ints (each
 *                 row's first wanted pixel), H rows of (W + 255) / 256 uints (a bit a block of 8 pixels:
 *                 whether it holds a wanted pixel). units: triangles.
 *   fn 17 NORMALS the face's vertices that face the camera (apps/face/track.py facing): area-weighted
 *                 vertex normals (each triangle's edge cross product added to its three corners), then per
 *                 vertex the cosine between its normal and its direction from the camera. src nv float4
 *                 camera-space vertices (x, y, z, pad), nt int4 triangles; params int nv. dst nv float4 (the
 *                 summed normals), nv floats (the cosines). units: triangles.
 *   fn 18 PEAK    each tracked point's match (apps/face/track.py _subpix): the first smallest of its 13 x 13
 *                 scores, and along each axis where it has both neighbours the parabola's vertex through
 *                 the three (0.5 (a - c) / (a - 2 b + c) when that curves upward). src n x 176 uints (the
 *                 matcher's scores as it puts them); dst n float4 (dx + its offset, dy + its offset, the
 *                 smallest score, 1 when it lies on the window's edge). units: points.
 *   fn 19 BLEND   the face model's expression (apps/face/model.py FaceModel.shape): per vertex X0 + e_jaw
 *                 B_jaw + e_blink B_blink + e_smile B_smile. src n x 12 floats (X0, then the three blend
 *                 offsets); params float e (3). dst n float4 (X, pad). units: vertices.
 *   fn 20 GAP     the re-seeding's gap test (apps/face/track.py seed_candidates): which candidates lie at
 *                 least a gap from every kept point, through a grid of gap-sized cells (the kept points
 *                 counting-sorted by cell, each candidate measured against its cell's and the eight
 *                 around it). src k float2 kept points, then n float2 candidates; params int k, float gap.
 *                 dst n bytes (1: clear), then (16-aligned) the cells' starts (ints) and the kept points'
 *                 order (ints). units: candidates.
 *   fn 21 MEDIAN  np.median (the pose fit's outlier threshold after each round, apps/face/track.py fit, and
 *                 the threshold of the points kept after the fit): the values' order-mapped bits radix
 *                 sorted (the same work whatever the values: a selection's varies by a fifth), the mean of
 *                 the two middle values for an even count. src n floats; dst the median (16 bytes), then
 *                 2n keys and 256 counts. units: values.
 *   fn 22 EXCLUDE the seeding's candidates that are not kept points (track.not_kept, np.isin): marks in a
 *                 table of the mesh's vertices. src k kept vertex ints, n candidate ints; params int k, nv
 *                 (a multiple of 16). dst int count (16 bytes), the candidates left (ints), then the marks.
 *                 units: candidates.
 *   fn 23 RANK    the candidates best-scored first, ties in order (track.rank, a stable np.argsort): an
 *                 LSD radix sort of the scores' order-mapped bits. src n floats; dst n ints (the order),
 *                 then n ints, 2n keys and 256 counts. units: candidates.
 *   fn 24 PLACE   the seeding's greedy placement (track.place): in order, while fewer than want are added,
 *                 each candidate a gap clear of those added before, on a grid of gap-sized cells over the
 *                 frame. src n float2; params int want, float gap, int W, H. dst int examined (16 bytes), n
 *                 bytes (1: added), the cells' lists (shorts). units: candidates examined.
 *   fn 25 GATHER  the pose fit's point records (apps/face/pose.py records): each point's row of the model's
 *                 table (rest position, jaw, blink and smile offsets) and its observed position. src nv x 12
 *                 floats, n vertex ints, n float2; params int nv. dst n x 16 floats. units: points.
 *   fn 26 HAIRPLACE where the hair goes at each pose (apps/face/hair.py hair_place, mip_level), in double:
 *                 the head's angles, the four database views around them and their weights, the frame to
 *                 hair-image map, the level. src 32 doubles of constants, then per pose R and t (12
 *                 doubles); dst per pose 112 bytes (views, weights, level, the map). units: poses.
 *   fn 27 COVER   the frame's four views' hair cover at its level (hair_footprint: the union of their
 *                 cover_blocks) as a summed-area table, and its box. src 4 maps of n x n bytes; arg n.
 *                 dst int4 box, (n + 1)^2 ints. units: blocks.
 *   fn 28 HAIRTILES the frame tiles that can sample hair and their texel boxes (hair_tiles, footprint), in
 *                 double. src the level's map (6 doubles) then COVER's dst; params int W, H, FT, S, B. dst
 *                 int count (16 bytes), per tile kept 8 ints (tile x, y, box x0, y0, x1, y1, pad).
 *                 units: tiles tested (those of the cover's footprint).
 *   fn 29 AREAX   an area-averaging downscale of a byte image, its first pass (apps/gesture/detect.py
 *                 area_resize): each output column's exact share of each row, in integers. Output column x
 *                 covers input [x sw/dw, (x+1) sw/dw); scaled by dw, input pixel i covers [i dw, (i+1) dw)
 *                 and the overlaps are whole numbers, at most two columns a pixel (dw <= sw). src rows of
 *                 sw bytes a stride apart; params (row arg of 8 ints) sw, rows, dw, stride; dst rows * dw
 *                 uints. units: input pixels.
 *   fn 30 AREAY   its second pass: the rows' shares the same way (dh <= sh), two output rows of sums at a
 *                 time, each finished row rounded to bytes as (sum * M + 2^31) >> 32, M = round(2^32 /
 *                 (sw sh)). A band: output rows y0 .. y0+ny-1 from input rows j0 = y0 sh / dh on. src
 *                 AREAX's dst for those rows; params (row arg) sw, sh, dw, dh, dst stride, j0, y0, ny; dst
 *                 ny rows of the stride, then 2 dw uints of work. units: AREAX's outputs read (rows * dw);
 *                 the rounding and the zeroing per output pixel ride on them at the counted ratio (sh / dh
 *                 = 1.18; a smaller output is charged a little more than it does).
 */
#include "spe.h"
#include "pixels.h"

#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define CHAMFER_A 0.955f
#define CHAMFER_B 1.3693f
#define BIG 1.0e20f
#define MAXW 1088

inline int P(__global const uchar *params, int i) { return ((__global const int *)params)[i]; }
inline float PF(__global const uchar *params, int i) { return ((__global const float *)params)[i]; }

/* 3 x 3 min or max, 16 pixels a step (VMX / SSE2 byte min and max): the vertical pass from src into dst,
 * then the horizontal pass in place, each row's neighbours shifted in from the vectors beside it (the
 * image's ends replicated, which leaves a min or max unchanged). W is a multiple of 16. */
#define MM(a, b) (is_max ? max((a), (b)) : min((a), (b)))
static void minmax3(__local uchar *src, __local uchar *dst, int W, int H, int is_max) {
    const int n16 = W / 16;
    for (int y = 0; y < H; ++y) {
        __local const uchar16 *up = (__local const uchar16 *)(src + max(y - 1, 0) * W);
        __local const uchar16 *mid = (__local const uchar16 *)(src + y * W);
        __local const uchar16 *dn = (__local const uchar16 *)(src + min(y + 1, H - 1) * W);
        __local uchar16 *out = (__local uchar16 *)(dst + y * W);
        for (int i = 0; i < n16; ++i) out[i] = MM(MM(up[i], mid[i]), dn[i]);
    }
    const uchar16 L = (uchar16)(15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30);
    const uchar16 R = (uchar16)(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16);
    for (int y = 0; y < H; ++y) {
        __local uchar16 *row = (__local uchar16 *)(dst + y * W);
        uchar16 cur = row[0];
        uchar16 prev = (uchar16)(cur.s0);
        for (int i = 0; i < n16; ++i) {
            const uchar16 next = i + 1 < n16 ? row[i + 1] : (uchar16)(cur.sf);
            const uchar16 left = shuffle2(prev, cur, L), right = shuffle2(cur, next, R);
            row[i] = MM(MM(left, cur), right);
            prev = cur;
            cur = next;
        }
    }
}

static void resample(__local const uchar *src, __local uchar *dst, __global const uchar *params) {
    const int sw = P(params, 0), sh = P(params, 1), dw = P(params, 2), dh = P(params, 3);
    const float inv = PF(params, 4);
    int xs0[MAXW], xs1[MAXW];
    float ax[MAXW];
    for (int x = 0; x < dw; ++x) {                      /* the columns' taps, once per image */
        float fx = ((float)x + 0.5f) * inv - 0.5f;
        int x0 = (int)floor(fx);
        float a = fx - (float)x0;
        if (x0 < 0) { x0 = 0; a = 0.0f; }
        if (x0 >= sw - 1) { x0 = sw - 1; a = 0.0f; }
        xs0[x] = x0;
        xs1[x] = min(x0 + 1, sw - 1);
        ax[x] = a;
    }
    for (int y = 0; y < dh; ++y) {
        float fy = ((float)y + 0.5f) * inv - 0.5f;
        int y0 = (int)floor(fy);
        float by = fy - (float)y0;
        if (y0 < 0) { y0 = 0; by = 0.0f; }
        if (y0 >= sh - 1) { y0 = sh - 1; by = 0.0f; }
        __local const uchar *r0 = src + y0 * sw, *r1 = src + min(y0 + 1, sh - 1) * sw;
        for (int x = 0; x < dw; ++x) {
            const float a = ax[x];
            const float top = (float)r0[xs0[x]] * (1.0f - a) + (float)r0[xs1[x]] * a;
            const float bot = (float)r1[xs0[x]] * (1.0f - a) + (float)r1[xs1[x]] * a;
            dst[y * dw + x] = (top * (1.0f - by) + bot * by) >= 0.5f;
        }
    }
}

static void chamfer(__local const uchar *src, __local float *d, int W, int H) {
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            const int i = y * W + x;
            if (!src[i]) { d[i] = 0.0f; continue; }
            /* outside the image is background: a border pixel is one step from it */
            float v = BIG;
            if (x == 0 || y == 0 || x == W - 1 || y == H - 1) v = CHAMFER_A;
            if (x > 0) v = min(v, d[i - 1] + CHAMFER_A);
            if (y > 0) {
                v = min(v, d[i - W] + CHAMFER_A);
                if (x > 0) v = min(v, d[i - W - 1] + CHAMFER_B);
                if (x + 1 < W) v = min(v, d[i - W + 1] + CHAMFER_B);
            }
            d[i] = v;
        }
    for (int y = H - 1; y >= 0; --y)
        for (int x = W - 1; x >= 0; --x) {
            const int i = y * W + x;
            float v = d[i];
            if (v == 0.0f) continue;
            if (x + 1 < W) v = min(v, d[i + 1] + CHAMFER_A);
            if (y + 1 < H) {
                v = min(v, d[i + W] + CHAMFER_A);
                if (x + 1 < W) v = min(v, d[i + W + 1] + CHAMFER_B);
                if (x > 0) v = min(v, d[i + W - 1] + CHAMFER_B);
            }
            d[i] = v;
        }
}

/* one line of a van Herk / Gil-Werman running max: a[0..n) (window r, odd) to out[i * st]. The line is
 * padded with -inf by r / 2 at the front (and to whole blocks at the back), so the window of pixel i is
 * [i, i + r - 1] in the padded line: the suffix max of its block from i and the prefix max of the next
 * block to i + r - 1. Block boundaries are counted, not divided. */
static void vhgw(const float *a, int n, int r, __local float *out, int st) {
    float g[MAXW], h[MAXW];
    const int c = r / 2;
    int N = n + 2 * c;
    N += (r - N % r) % r;
    for (int i = 0, j = 0; i < N; ++i) {
        const float v = (i >= c && i < c + n) ? a[i - c] : -BIG;
        g[i] = j == 0 ? v : max(g[i - 1], v);
        h[i] = v;
        if (++j == r) j = 0;
    }
    for (int i = N - 2, j = (N - 1) % r; i >= 0; --i) {  /* j: position of i + 1 in its block */
        if (j != 0) h[i] = max(h[i], h[i + 1]);
        j = j == 0 ? r - 1 : j - 1;
    }
    for (int i = 0; i < n; ++i) out[i * st] = max(h[i], g[i + r - 1]);
}

/* the same running max over four lines at once (VMX / SSE float4): a[0..n) to a[0..n) */
static void vhgw4(float4 *a, int n, int r) {
    float4 g[MAXW], h[MAXW];
    const int c = r / 2;
    int N = n + 2 * c;
    N += (r - N % r) % r;
    for (int i = 0, j = 0; i < N; ++i) {
        const float4 v = (i >= c && i < c + n) ? a[i - c] : (float4)(-BIG);
        g[i] = j == 0 ? v : fmax(g[i - 1], v);
        h[i] = v;
        if (++j == r) j = 0;
    }
    for (int i = N - 2, j = (N - 1) % r; i >= 0; --i) {
        if (j != 0) h[i] = fmax(h[i], h[i + 1]);
        j = j == 0 ? r - 1 : j - 1;
    }
    for (int i = 0; i < n; ++i) a[i] = fmax(h[i], g[i + r - 1]);
}

/* rows four at a time (gathered into float4 lines), then columns four at a time (contiguous float4);
 * the lines left over one at a time */
static void maxfilt(__local const float *src, __local float *dst, int W, int H, int r) {
    float4 line[MAXW];
    float one[MAXW];
    int y = 0;
    for (; y + 4 <= H; y += 4) {
        for (int x = 0; x < W; ++x)
            line[x] = (float4)(src[y * W + x], src[(y + 1) * W + x], src[(y + 2) * W + x], src[(y + 3) * W + x]);
        vhgw4(line, W, r);
        for (int x = 0; x < W; ++x) {
            dst[y * W + x] = line[x].x;
            dst[(y + 1) * W + x] = line[x].y;
            dst[(y + 2) * W + x] = line[x].z;
            dst[(y + 3) * W + x] = line[x].w;
        }
    }
    for (; y < H; ++y) {
        for (int x = 0; x < W; ++x) one[x] = src[y * W + x];
        vhgw(one, W, r, dst + y * W, 1);
    }
    int x = 0;
    for (; x + 4 <= W; x += 4) {
        for (int q = 0; q < H; ++q) line[q] = vload4(0, dst + q * W + x);
        vhgw4(line, H, r);
        for (int q = 0; q < H; ++q) vstore4(line[q], 0, dst + q * W + x);
    }
    for (; x < W; ++x) {
        for (int q = 0; q < H; ++q) one[q] = dst[q * W + x];
        vhgw(one, H, r, dst + x, W);
    }
}

/* cv2.warpAffine's source position of output pixel x for a shift d: 1/32-pixel fixed point, as
 * AB_BITS = 10 and INTER_BITS = 5 round it */
inline int warp_pos(int x, float d) {
    return ((int)rint((float)x * 1024.0f) + (int)rint(-d * 1024.0f) + 16) >> 5;
}

static void align(__local const uchar *src, __local uchar *dst, __global const uchar *params) {
    const int fw = P(params, 0), fh = P(params, 1), S = P(params, 2), k = P(params, 3);
    const float dx = PF(params, 4), dy = PF(params, 5);
    __local const uchar *fine = src;
    __local const float *tau = (__local const float *)(src + ((fw * fh + 15) & ~15));
    const float sig2 = 2.0f * (S / 4.0f) * (S / 4.0f), tref = 6.0f * S / 64.0f;
    /* a translation: every pixel has the same 1/32-pixel fraction, so the four tap weights are constants
     * and each fine column and row has one source index (a tap outside the fine image weighs 0) */
    const int X0 = warp_pos(0, dx), Y0 = warp_pos(0, dy);
    const float a = (float)(X0 & 31) / 32.0f, b = (float)(Y0 & 31) / 32.0f;
    const float w[4] = {(1.0f - a) * (1.0f - b), a * (1.0f - b), (1.0f - a) * b, a * b};
    int cx[MAXW / 2];
    float vx[MAXW / 2];
    for (int x = 0; x <= k * S; ++x) {
        const int xx = (X0 >> 5) + x;
        cx[x] = clamp(xx, 0, fw - 1);
        vx[x] = (xx >= 0 && xx < fw) ? 1.0f : 0.0f;
    }
    for (int by = 0; by < S; ++by)
        for (int bx = 0; bx < S; ++bx) {
            float cs = 0.0f, ts = 0.0f;
            for (int j = 0; j < k; ++j) {
                const int yy = (Y0 >> 5) + by * k + j;
                const int r0 = clamp(yy, 0, fh - 1) * fw, r1 = clamp(yy + 1, 0, fh - 1) * fw;
                const float v0 = (yy >= 0 && yy < fh) ? 1.0f : 0.0f, v1 = (yy + 1 >= 0 && yy + 1 < fh) ? 1.0f : 0.0f;
                for (int i = 0; i < k; ++i) {
                    const int x = bx * k + i;
                    const int o[4] = {r0 + cx[x], r0 + cx[x + 1], r1 + cx[x], r1 + cx[x + 1]};
                    const float v[4] = {v0 * vx[x], v0 * vx[x + 1], v1 * vx[x], v1 * vx[x + 1]};
                    for (int q = 0; q < 4; ++q) {
                        const float wq = w[q] * v[q] * (float)fine[o[q]];
                        cs += wq;
                        ts += wq * tau[o[q]];
                    }
                }
            }
            const int on = cs >= (float)(k * k) / 2.0f;
            const float t = max(1.0f, ts / max(1e-6f, cs) / (float)k);
            const float rx = bx + 0.5f - S / 2.0f, ry = by + 0.5f - S / 2.0f;
            const float cw = 0.5f + exp(-(rx * rx + ry * ry) / sig2);
            const float wt = cw * min(4.0f, tref / t);
            const int q = clamp((int)rint(wt * 2.5f), 0, 15);
            dst[by * S + bx] = on ? 255 : 0;
            dst[S * S + by * S + bx] = on ? q : 0;
        }
}

static void pack(__local const uchar *src, __local uchar *dst, int n) {
    const int nb = n / 8;
    for (int b = 0; b < nb; ++b) {
        uchar m = 0, p0 = 0, p1 = 0, p2 = 0, p3 = 0;
        for (int j = 0; j < 8; ++j) {
            const uchar mk = src[8 * b + j] != 0, w = src[n + 8 * b + j];
            m = (m << 1) | mk;
            p0 = (p0 << 1) | (w & 1);
            p1 = (p1 << 1) | ((w >> 1) & 1);
            p2 = (p2 << 1) | ((w >> 2) & 1);
            p3 = (p3 << 1) | ((w >> 3) & 1);
        }
        dst[b] = m;
        dst[nb + b] = p0;
        dst[2 * nb + b] = p1;
        dst[3 * nb + b] = p2;
        dst[4 * nb + b] = p3;
    }
}

static void select_level(__local const uchar *src, __local uchar *dst, int K, float thr) {
    __local const float *ll = (__local const float *)src;
    __local const int *sizes = (__local const int *)(src + 4 * K);
    __local const float *lp = (__local const float *)(src + 8 * K);
    __local float *post = (__local float *)dst;
    __local uchar *keep = dst + 4 * K;
    int m = 0;
    float best = -BIG;
    for (int n = 0; n < K; ++n) {
        const int c = sizes[n];
        float mx = -BIG;
        for (int j = 0; j < c; ++j) mx = max(mx, lp[m + j]);
        float s = 0.0f;
        for (int j = 0; j < c; ++j) s += exp(max(lp[m + j] - mx, -80.0f));
        m += c;
        post[n] = ll[n] + mx + log(s);
        best = max(best, post[n]);
    }
    for (int n = 0; n < K; ++n) keep[n] = post[n] >= best - thr;
}

static void leaves(__local const uchar *src, __local uchar *dst, int L, int N, float mass) {
    __local const float *ll = (__local const float *)src;
    __local const float *lp = ll + L;
    __local int *out = (__local int *)dst;
    __local float *wt = (__local float *)(out + 2 + N);
    float top[64];
    int idx[64];
    int have = 0;
    float mx = -BIG;
    for (int i = 0; i < L; ++i) mx = max(mx, ll[i] + lp[i]);
    float s = 0.0f;
    for (int i = 0; i < L; ++i) s += exp(ll[i] + lp[i] - mx);
    const float norm = mx + log(s);
    for (int i = 0; i < L; ++i) {       /* the N best by insertion, earlier first among equals */
        const float v = ll[i] + lp[i] - norm;
        if (have == N && v <= top[N - 1]) continue;
        int j = have < N ? have++ : N - 1;
        while (j > 0 && top[j - 1] < v) { top[j] = top[j - 1]; idx[j] = idx[j - 1]; --j; }
        top[j] = v;
        idx[j] = i;
    }
    float cum = 0.0f;
    int n = 0;
    while (n < have) { cum += exp(top[n]); ++n; if (cum >= mass) break; }
    float t = 0.0f;
    for (int j = 0; j < n; ++j) t += exp(top[j] - top[0]);
    const float ln = top[0] + log(t);
    out[0] = idx[0];
    out[1] = n;
    for (int j = 0; j < n; ++j) { out[2 + j] = idx[j]; wt[j] = top[j] - ln; }
}

/* OpenCV's INTER_LINEAR_EXACT for bytes: coefficients of 8 fraction bits, the horizontal sums kept at 8,
 * the vertical product rounded from 16 */
static void resize8(__local const uchar *src, __local uchar *dst, __global const uchar *params) {
    const int sw = P(params, 0), sh = P(params, 1), dw = P(params, 2), dh = P(params, 3), ds = P(params, 4);
    const float scx = (float)sw / (float)dw, scy = (float)sh / (float)dh;
    int xs0[MAXW], xs1[MAXW], ca0[MAXW], ca1[MAXW];     /* the columns' taps, once per image */
    for (int x = 0; x < dw; ++x) {
        const float fx = ((float)x + 0.5f) * scx - 0.5f;
        int x0 = (int)floor(fx);
        int a1 = (int)rint((fx - (float)x0) * 256.0f);
        if (x0 < 0) { x0 = 0; a1 = 0; }
        if (x0 >= sw - 1) { x0 = sw - 1; a1 = 0; }
        xs0[x] = x0;
        xs1[x] = min(x0 + 1, sw - 1);
        ca0[x] = 256 - a1;
        ca1[x] = a1;
    }
    for (int y = 0; y < dh; ++y) {
        const float fy = ((float)y + 0.5f) * scy - 0.5f;
        int y0 = (int)floor(fy);
        int b1 = (int)rint((fy - (float)y0) * 256.0f);
        if (y0 < 0) { y0 = 0; b1 = 0; }
        if (y0 >= sh - 1) { y0 = sh - 1; b1 = 0; }
        const int b0 = 256 - b1;
        __local const uchar *r0 = src + y0 * sw, *r1 = src + min(y0 + 1, sh - 1) * sw;
        __local uchar *out = dst + y * ds;
        for (int x = 0; x < dw; ++x) {
            const int i0 = xs0[x], i1 = xs1[x], a0 = ca0[x], a1 = ca1[x];
            const int t = r0[i0] * a0 + r0[i1] * a1;
            const int b = r1[i0] * a0 + r1[i1] * a1;
            out[x] = (uchar)((t * b0 + b * b1 + (1 << 15)) >> 16);
        }
    }
}

static void areax(__local const uchar *src, __local uint *dst, __global const uchar *prm) {
    const int sw = P(prm, 0), rows = P(prm, 1), dw = P(prm, 2), ss = P(prm, 3);
    for (int y = 0; y < rows; ++y) {
        __local const uchar *r = src + y * ss;
        __local uint *o = dst + y * dw;
        for (int x = 0; x < dw; ++x) o[x] = 0u;
        int x0 = 0, b = sw;                   /* the current output column and where it ends (times dw) */
        for (int i = 0; i < sw; ++i) {
            const int lo = i * dw, hi = lo + dw;
            const uint v = r[i];
            if (hi <= b) {
                o[x0] += v * (uint)dw;
            } else {
                o[x0] += v * (uint)(b - lo);
                o[x0 + 1] += v * (uint)(hi - b);
            }
            if (hi >= b) { ++x0; b += sw; }
        }
    }
}

static void areay(__local const uint *src, __local uchar *dst, __global const uchar *prm) {
    const int sw = P(prm, 0), sh = P(prm, 1), dw = P(prm, 2), dh = P(prm, 3), ds = P(prm, 4);
    const int j0 = P(prm, 5), y0 = P(prm, 6), ny = P(prm, 7);
    const ulong den = (ulong)sw * (ulong)sh;
    const ulong M = ((1UL << 33) + den) / (2UL * den);
    __local uint *acc0 = (__local uint *)(dst + ((ny * ds + 15) & ~15)), *acc1 = acc0 + dw;
    for (int x = 0; x < dw; ++x) { acc0[x] = 0u; acc1[x] = 0u; }
    int y = y0, a = y0 * sh, b = a + sh;      /* the current output row and its span (times dh) */
    for (int j = j0; y < y0 + ny; ++j) {
        __local const uint *row = src + (j - j0) * dw;
        const int lo = j * dh, hi = lo + dh;
        const uint w0 = (uint)(min(hi, b) - max(lo, a));
        if (hi <= b) {
            for (int x = 0; x < dw; ++x) acc0[x] += w0 * row[x];
        } else {
            const uint w1 = (uint)(hi - b);
            for (int x = 0; x < dw; ++x) { acc0[x] += w0 * row[x]; acc1[x] += w1 * row[x]; }
        }
        if (hi >= b) {                        /* output row y is complete */
            __local uchar *out = dst + (y - y0) * ds;
            for (int x = 0; x < dw; ++x) {
                out[x] = (uchar)min((ulong)255, ((ulong)acc0[x] * M + (1UL << 31)) >> 32);
                acc0[x] = 0u;
            }
            __local uint *t = acc0; acc0 = acc1; acc1 = t;
            ++y; a = b; b += sh;
        }
    }
}

/* 16 pixels a step: three quadwords of RGB deinterleaved by shuffles, the grey in 32-bit lanes, the RGBA
 * quadwords interleaved back (VMX vperm / SSE2 unpacks); W is a multiple of 32 (the tiles) */
static void prep(__local const uchar *src, __local uchar *dst, int W, int n) {
    const int H = n / W, tiles_x = W / 32;
    __local uchar *tiled = dst + n;
    const uchar16 RG = (uchar16)(0, 16, 1, 17, 2, 18, 3, 19, 0, 0, 0, 0, 0, 0, 0, 0);
    const uchar16 BA = (uchar16)(0, 16, 1, 16, 2, 16, 3, 16, 0, 0, 0, 0, 0, 0, 0, 0);
    const uchar16 BQ = (uchar16)(1, 0, 1, 0, 1, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0);
    const uchar16 PX = (uchar16)(0, 1, 16, 17, 2, 3, 18, 19, 4, 5, 20, 21, 6, 7, 22, 23);
    const uchar16 opaque = (uchar16)(255);
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; x += 16) {
            const int i = y * W + x;
            __local const uchar16 *v = (__local const uchar16 *)(src + 3 * i);
            uchar16 r, g, b;
            rgb_planes(v[0], v[1], v[2], &r, &g, &b);
            const uint16 gr = (convert_uint16(r) * 4899u + convert_uint16(g) * 9617u + convert_uint16(b) * 1868u
                               + (uint16)(8192u)) >> 14;
            *(__local uchar16 *)(dst + i) = convert_uchar16(gr);
            __local uchar16 *o = (__local uchar16 *)(tiled + ((((y >> 5) * tiles_x + (x >> 5)) << 10)
                                                             + ((y & 31) << 5) + (x & 31)) * 4);
            for (int q = 0; q < 4; ++q) {           /* pixels 4q..4q+3 as (r, g, b, 255) */
                const uchar16 k = (uchar16)((uchar)(4 * q));
                o[q] = shuffle2(shuffle2(r, g, RG + k), shuffle2(b, opaque, BA + k * BQ), PX);
            }
        }
}

static void solve(__local const float *parts, __local float *out, int n, float lam) {
    float A[81], b[9], cost = 0.0f, wsum = 0.0f;
    for (int p = 0; p < n; ++p) {      /* the first part initialises (no memset: a PPE loop of stores) */
        __local const float *q = parts + 64 * p;
        int u = 0;
        for (int r = 0; r < 9; ++r)
            for (int c = r; c < 9; ++c) { A[9 * r + c] = p ? A[9 * r + c] + q[u] : q[u]; ++u; }
        for (int r = 0; r < 9; ++r) b[r] = p ? b[r] + q[45 + r] : q[45 + r];
        cost += q[54];
        wsum += q[55];
    }
    const float ridge = 1e-3f * (A[60] + A[70] + A[80]) / 3.0f;
    for (int r = 0; r < 9; ++r) {
        for (int c = 0; c < r; ++c) A[9 * r + c] = A[9 * c + r];
        A[9 * r + r] = A[9 * r + r] * (1.0f + lam) + (r >= 6 ? ridge : 0.0f) + 1e-12f;
    }
    for (int j = 0; j < 9; ++j) {                   /* Cholesky, A = L L^T in the lower triangle */
        float s = A[9 * j + j];
        for (int k = 0; k < j; ++k) s -= A[9 * j + k] * A[9 * j + k];
        const float d = sqrt(max(s, 1e-30f));
        A[9 * j + j] = d;
        for (int i = j + 1; i < 9; ++i) {
            float t = A[9 * i + j];
            for (int k = 0; k < j; ++k) t -= A[9 * i + k] * A[9 * j + k];
            A[9 * i + j] = t / d;
        }
    }
    float z[9], d[9];
    for (int i = 0; i < 9; ++i) {
        float t = b[i];
        for (int k = 0; k < i; ++k) t -= A[9 * i + k] * z[k];
        z[i] = t / A[9 * i + i];
    }
    for (int i = 8; i >= 0; --i) {
        float t = z[i];
        for (int k = i + 1; k < 9; ++k) t -= A[9 * k + i] * d[k];
        d[i] = t / A[9 * i + i];
    }
    /* the update: R <- rot(d0..2) R (Rodrigues), t += d3..5, e = clip(e + d6..8, 0, 1) */
    __local const float *h = parts + 64 * n;
    const float th = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    float Q[9];
    for (int i = 0; i < 9; ++i) Q[i] = (i % 4 == 0) ? 1.0f : 0.0f;
    if (th > 1e-12f) {
        const float kx = d[0] / th, ky = d[1] / th, kz = d[2] / th, s = sin(th), c = 1.0f - cos(th);
        const float K[9] = {0.0f, -kz, ky, kz, 0.0f, -kx, -ky, kx, 0.0f};
        for (int r = 0; r < 3; ++r)
            for (int q = 0; q < 3; ++q) {
                float kk = 0.0f;
                for (int m = 0; m < 3; ++m) kk += K[3 * r + m] * K[3 * m + q];
                Q[3 * r + q] += s * K[3 * r + q] + c * kk;
            }
    }
    for (int i = 0; i < 24; ++i) out[i] = h[i];
    for (int r = 0; r < 3; ++r)
        for (int q = 0; q < 3; ++q)
            out[3 * r + q] = Q[3 * r] * h[q] + Q[3 * r + 1] * h[3 + q] + Q[3 * r + 2] * h[6 + q];
    for (int i = 0; i < 3; ++i) {
        out[9 + i] = h[9 + i] + d[3 + i];
        out[12 + i] = clamp(h[12 + i] + d[6 + i], 0.0f, 1.0f);
    }
    out[24] = cost;
    out[25] = wsum;
}

static void resid(__local const float *h, __local uchar *dst, int n) {
    __local const float *rec = h + 24;
    __local float *rn = (__local float *)dst;
    __local uchar *in = dst + 4 * n;
    const float f = h[15], cx = h[16], cy = h[17], k = h[18];
    for (int i = 0; i < n; ++i) {
        __local const float *q = rec + 16 * i;
        float X[3];
        for (int c = 0; c < 3; ++c) X[c] = q[c] + h[12] * q[3 + c] + h[13] * q[6 + c] + h[14] * q[9 + c];
        const float zx = h[0] * X[0] + h[1] * X[1] + h[2] * X[2] + h[9];
        const float zy = h[3] * X[0] + h[4] * X[1] + h[5] * X[2] + h[10];
        const float zz = h[6] * X[0] + h[7] * X[1] + h[8] * X[2] + h[11];
        const float r0 = q[12] - (f * zx / zz + cx), r1 = q[13] - (f * zy / zz + cy);
        rn[i] = sqrt(r0 * r0 + r1 * r1);
        in[i] = rn[i] <= k;
    }
}

/* cv2.cornerMinEigenVal(gray, 8, 3) at each point: Sobel gradients scaled by 1 / (4 * 8 * 255), their
 * products summed over the 8 x 8 block x-4..x+3, y-4..y+3, the smaller eigenvalue of the 2 x 2 tensor */
static void tensor(__local const uchar *src, __local float *dst, int n) {
    const float sc = 1.0f / (4.0f * 8.0f * 255.0f);
    for (int p = 0; p < n; ++p) {
        __local const uchar *a = src + 100 * p;
        float xx = 0.0f, xy = 0.0f, yy = 0.0f;
        for (int y = 1; y < 9; ++y)
            for (int x = 1; x < 9; ++x) {
                __local const uchar *c = a + 10 * y + x;
                const float gx = sc * (float)((c[-9] + 2 * c[1] + c[11]) - (c[-11] + 2 * c[-1] + c[9]));
                const float gy = sc * (float)((c[9] + 2 * c[10] + c[11]) - (c[-11] + 2 * c[-10] + c[-9]));
                xx += gx * gx;
                xy += gx * gy;
                yy += gy * gy;
            }
        const float ha = 0.5f * xx, hc = 0.5f * yy;
        dst[p] = (ha + hc) - sqrt((ha - hc) * (ha - hc) + xy * xy);
    }
}

static void project(__local const float *h, __local float *dst, int n) {
    __local const float *v = h + 16;
    const float f = h[12], cx = h[13], cy = h[14];
    for (int i = 0; i < n; ++i) {
        __local const float *q = v + 4 * i;
        const float zx = h[0] * q[0] + h[1] * q[1] + h[2] * q[2] + h[9];
        const float zy = h[3] * q[0] + h[4] * q[1] + h[5] * q[2] + h[10];
        const float zz = h[6] * q[0] + h[7] * q[1] + h[8] * q[2] + h[11];
        const float iz = 1.0f / zz;
        dst[4 * i] = f * zx * iz + cx;
        dst[4 * i + 1] = f * zy * iz + cy;
        dst[4 * i + 2] = iz;
        dst[4 * i + 3] = zz;
    }
}

static void bin(__local const uchar *src, __local uchar *dst, int n, __global const uchar *params) {
    const int W = P(params, 0), H = P(params, 1), TS = P(params, 2), nv = P(params, 3);
    const int tx = W / TS, T = tx * (H / TS);
    int sh = 0;                                    /* TS a power of two: tiles by shifts */
    while ((1 << sh) < TS) ++sh;
    __local const int *tri = (__local const int *)src;
    __local const float *v = (__local const float *)(src + 16 * n);
    __local const float *uv = v + 4 * nv;
    __local float *rec = (__local float *)dst;
    __local int *start = (__local int *)(dst + 64 * n);
    __local int *quads = start + T + 1;
    __local uchar *drawn = (__local uchar *)(quads + T);
    __local int *box = (__local int *)(drawn + ((n + 15) & ~15));
    __local int *list = box + 4 * n;
    for (int t = 0; t <= T; ++t) start[t] = 0;
    for (int t = 0; t < T; ++t) quads[t] = 0;
    int k = 0;                                     /* the drawn triangles, numbered in order */
    for (int t = 0; t < n; ++t) {
        __local const float *a = v + 4 * tri[4 * t], *b = v + 4 * tri[4 * t + 1], *c = v + 4 * tri[4 * t + 2];
        const float area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        /* drawn: skin facing the camera (negative area in y-down pixels) with every vertex in front */
        const int on = !tri[4 * t + 3] && area < -1e-6f && a[2] > 0.0f && b[2] > 0.0f && c[2] > 0.0f;
        drawn[t] = on;
        if (!on) continue;
        for (int j = 0; j < 3; ++j) {             /* its record: (sx, sy, 1/z, u, v) per vertex */
            const int q = tri[4 * t + j];
            for (int e = 0; e < 3; ++e) rec[16 * k + 5 * j + e] = v[4 * q + e];
            rec[16 * k + 5 * j + 3] = uv[2 * q];
            rec[16 * k + 5 * j + 4] = uv[2 * q + 1];
        }
        rec[16 * k + 15] = 0.0f;
        const int x0 = (int)floor(min(min(a[0], b[0]), c[0]) - 0.5f), x1 = (int)ceil(max(max(a[0], b[0]), c[0]) - 0.5f);
        const int y0 = (int)floor(min(min(a[1], b[1]), c[1]) - 0.5f), y1 = (int)ceil(max(max(a[1], b[1]), c[1]) - 0.5f);
        box[4 * k] = x0;
        box[4 * k + 1] = x1;
        box[4 * k + 2] = y0;
        box[4 * k + 3] = y1;
        ++k;
        if (x1 < 0 || y1 < 0 || x0 >= W || y0 >= H) continue;
        for (int j = max(0, y0) >> sh; j <= min(H - 1, y1) >> sh; ++j)
            for (int i = max(0, x0) >> sh; i <= min(W - 1, x1) >> sh; ++i) start[j * tx + i + 1] += 1;
    }
    for (int t = 0; t < T; ++t) start[t + 1] += start[t];
    for (int d = 0; d < k; ++d) {                 /* each tile's triangles in order, and its 4-pixel quads */
        const int x0 = box[4 * d], x1 = box[4 * d + 1], y0 = box[4 * d + 2], y1 = box[4 * d + 3];
        if (x1 < 0 || y1 < 0 || x0 >= W || y0 >= H) continue;
        for (int j = max(0, y0) >> sh; j <= min(H - 1, y1) >> sh; ++j) {
            const int rows = min(y1, (j << sh) + TS - 1) - max(y0, j << sh) + 1;
            for (int i = max(0, x0) >> sh; i <= min(W - 1, x1) >> sh; ++i) {
                const int t = j * tx + i, ox = i << sh;
                list[start[t]++] = d;
                quads[t] += rows * (((min(x1, ox + TS - 1) - ox) >> 2) - ((max(x0, ox) - ox) >> 2) + 1);
            }
        }
    }
    for (int t = T; t > 0; --t) start[t] = start[t - 1];   /* each start moved to its tile's end: back */
    start[0] = 0;
}

#define SMIN(a, b) ((a) < (b) ? (a) : (b))
#define SMAX(a, b) ((a) > (b) ? (a) : (b))
/* SURFACE: the float32 arithmetic of render.py's _setup and _nearest, in the same order, contraction off,
 * so that its triangles and barycentrics are the numpy reference's. */
static void surface(__local const uchar *src, __local uchar *dst, int nt, __global const uchar *params) {
#pragma OPENCL FP_CONTRACT OFF
    const int W = P(params, 0), H = P(params, 1), nv = P(params, 2), np = P(params, 3);
    __local const float *v = (__local const float *)src;
    __local const int *tri = (__local const int *)(src + 16 * nv);
    __local const int *pix = tri + 4 * nt;
    __local int *out = (__local int *)dst;
    __local float *outf = (__local float *)dst;
    __local float *best = (__local float *)(dst + 16 * np);
    __local int *row = (__local int *)(dst + 20 * np);
    /* per row, a bit for each 8-pixel block holding a wanted pixel: most of a triangle's box rows hold none
       in its few columns, and are passed over in two loads instead of a search */
    const int words = (W + 255) / 256;
    __local uint *block = (__local uint *)(row + H + 1);
    for (int i = 0; i < H * words; ++i) block[i] = 0u;
    int k = 0;
    for (int y = 0; y <= H; ++y) {               /* each row's first wanted pixel */
        while (k < np && pix[k] < y * W) {
            const int b = (pix[k] - y * W + W) >> 3;    /* (the pixel lies in row y - 1) */
            block[(y - 1) * words + (b >> 5)] |= 1u << (b & 31);
            ++k;
        }
        row[y] = k;
    }
    for (int i = 0; i < np; ++i) out[4 * i] = -1;
    for (int t = 0; t < nt; ++t) {
        __local const float *a = v + 4 * tri[4 * t], *b = v + 4 * tri[4 * t + 1], *c = v + 4 * tri[4 * t + 2];
        const float ax = a[0], ay = a[1], bx = b[0], by = b[1], cx = c[0], cy = c[1];
        const float area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
        if (!(a[3] > 0.0f && b[3] > 0.0f && c[3] > 0.0f && (area > 1e-6f || area < -1e-6f))) continue;
        /* the box of pixel centres, clipped to the frame (selects, as fsel or minss: the corners of a
           triangle in front are never NaN; clamped before the cast, which cannot overflow; floor and ceil
           by the cast's truncation, as fctiwz does) */
        const float mnx = SMAX(SMIN(SMIN(ax, bx), cx) - 0.5f, -1.0e9f);
        const float mxx = SMIN(SMAX(SMAX(ax, bx), cx) - 0.5f, 1.0e9f);
        const float mny = SMAX(SMIN(SMIN(ay, by), cy) - 0.5f, -1.0e9f);
        const float mxy = SMIN(SMAX(SMAX(ay, by), cy) - 0.5f, 1.0e9f);
        const int ix0 = (int)mnx, ix1 = (int)mxx, iy0 = (int)mny, iy1 = (int)mxy;
        const int x0 = SMAX(0, ix0 - (mnx < (float)ix0)), x1 = SMIN(W - 1, ix1 + (mxx > (float)ix1));
        const int y0 = SMAX(0, iy0 - (mny < (float)iy0)), y1 = SMIN(H - 1, iy1 + (mxy > (float)iy1));
        if (x1 < x0 || y1 < y0) continue;
        const float inv = 1.0f / area;
        const int b0 = x0 >> 3, b1 = x1 >> 3;
        for (int y = y0; y <= y1; ++y) {
            __local const uint *bw = block + y * words;
            int any = 0;
            for (int b = b0; b <= b1; ++b) any |= (bw[b >> 5] >> (b & 31)) & 1u;
            if (!any) continue;
            const float fy = (float)y + 0.5f;
            int i = row[y], e = row[y + 1];
            while (i < e) {                          /* the row's first wanted pixel at or after x0 */
                const int mid = (i + e) >> 1;
                if (pix[mid] < y * W + x0) i = mid + 1;
                else e = mid;
            }
            for (; i < row[y + 1] && pix[i] <= y * W + x1; ++i) {
                const float fx = (float)(pix[i] - y * W) + 0.5f;
                const float w0 = ((bx - fx) * (cy - fy) - (by - fy) * (cx - fx)) * inv;
                const float w1 = ((cx - fx) * (ay - fy) - (cy - fy) * (ax - fx)) * inv;
                const float w2 = 1.0f - w0 - w1;
                if (!(w0 >= 0.0f && w1 >= 0.0f && w2 >= 0.0f)) continue;
                const float q0 = w0 * a[2], q1 = w1 * b[2], q2 = w2 * c[2];
                const float iz = q0 + q1 + q2;
                if (out[4 * i] < 0 || iz > best[i]) {
                    out[4 * i] = t;
                    best[i] = iz;
                    outf[4 * i + 1] = q0;
                    outf[4 * i + 2] = q1;
                    outf[4 * i + 3] = q2;
                }
            }
        }
    }
    for (int i = 0; i < np; ++i) {
        if (out[4 * i] < 0) {
            outf[4 * i + 1] = outf[4 * i + 2] = outf[4 * i + 3] = 0.0f;
            continue;
        }
        const float rz = 1.0f / best[i];
        outf[4 * i + 1] = outf[4 * i + 1] * rz;
        outf[4 * i + 2] = outf[4 * i + 2] * rz;
        outf[4 * i + 3] = outf[4 * i + 3] * rz;
    }
}

/* NORMALS: facing's normals in float32 (numpy sums them in float64: equal to rounding) */
static void normals(__local const uchar *src, __local uchar *dst, int nt, __global const uchar *params) {
    const int nv = P(params, 0);
    __local const float4 *v = (__local const float4 *)src;
    __local const int4 *tri = (__local const int4 *)(src + 16 * nv);
    __local float4 *n = (__local float4 *)dst;
    __local float *cosv = (__local float *)(dst + 16 * nv);
    for (int i = 0; i < nv; ++i) n[i] = (float4)(0.0f);
    for (int t = 0; t < nt; ++t) {
        const int4 q = tri[t];
        const float4 a = v[q.x], e1 = v[q.y] - a, e2 = v[q.z] - a;
        const float4 c = (float4)(e1.y * e2.z - e1.z * e2.y, e1.z * e2.x - e1.x * e2.z,
                                  e1.x * e2.y - e1.y * e2.x, 0.0f);
        n[q.x] += c;
        n[q.y] += c;
        n[q.z] += c;
    }
    for (int i = 0; i < nv; ++i) {
        const float4 m = n[i], p = v[i];
        const float ln = sqrt(m.x * m.x + m.y * m.y + m.z * m.z), lp = sqrt(p.x * p.x + p.y * p.y + p.z * p.z);
        cosv[i] = (m.x * p.x + m.y * p.y + m.z * p.z) / (SMAX(ln, 1e-12f) * lp);
    }
}

/* PEAK: _subpix's float32 arithmetic, in its order */
static void peak(__local const uint *s, __local float *dst, int n) {
#pragma OPENCL FP_CONTRACT OFF
    for (int p = 0; p < n; ++p) {
        __local const uint *q = s + 176 * p;
        int k = 0;
        uint b = q[0];
        for (int i = 1; i < 169; ++i)
            if (q[i] < b) {
                b = q[i];
                k = i;
            }
        const int dy = k / 13, dx = k % 13;
        const float bf = (float)b;
        float ox = 0.0f, oy = 0.0f;
        if (dx > 0 && dx < 12) {
            const float a = (float)q[k - 1], c = (float)q[k + 1], den = a - 2.0f * bf + c;
            ox = den > 0.0f ? 0.5f * (a - c) / SMAX(den, 1e-9f) : 0.0f;
        }
        if (dy > 0 && dy < 12) {
            const float a = (float)q[k - 13], c = (float)q[k + 13], den = a - 2.0f * bf + c;
            oy = den > 0.0f ? 0.5f * (a - c) / SMAX(den, 1e-9f) : 0.0f;
        }
        dst[4 * p] = (float)dx + ox;
        dst[4 * p + 1] = (float)dy + oy;
        dst[4 * p + 2] = bf;
        dst[4 * p + 3] = (dx == 0 || dy == 0 || dx == 12 || dy == 12) ? 1.0f : 0.0f;
    }
}

static void blend(__local const float *v, __local float *dst, int n, __global const uchar *params) {
    const float e0 = PF(params, 0), e1 = PF(params, 1), e2 = PF(params, 2);
    for (int i = 0; i < n; ++i) {
        __local const float *q = v + 12 * i;
        for (int c = 0; c < 3; ++c) dst[4 * i + c] = q[c] + e0 * q[3 + c] + e1 * q[6 + c] + e2 * q[9 + c];
        dst[4 * i + 3] = 0.0f;
    }
}

static void gap(__local const float *src, __local uchar *dst, int n, __global const uchar *params) {
    const int k = P(params, 0);
    const float g = PF(params, 1);
    __local const float *kp = src, *cp = src + 2 * k;
    float x0 = BIG, y0 = BIG, x1 = -BIG, y1 = -BIG;
    for (int i = 0; i < k + n; ++i) {
        const float x = src[2 * i], y = src[2 * i + 1];
        x0 = SMIN(x0, x); x1 = SMAX(x1, x);
        y0 = SMIN(y0, y); y1 = SMAX(y1, y);
    }
    const int w = (int)((x1 - x0) / g) + 3, h = (int)((y1 - y0) / g) + 3;   /* a border cell either side */
    __local int *start = (__local int *)(dst + ((n + 15) & ~15));
    __local int *order = start + w * h + 1;
    for (int i = 0; i <= w * h; ++i) start[i] = 0;
    for (int i = 0; i < k; ++i) {
        const int c = ((int)((kp[2 * i + 1] - y0) / g) + 1) * w + (int)((kp[2 * i] - x0) / g) + 1;
        start[c + 1] += 1;
    }
    for (int c = 0; c < w * h; ++c) start[c + 1] += start[c];
    for (int i = 0; i < k; ++i) {               /* placed in order; each cell's start moves to its end */
        const int c = ((int)((kp[2 * i + 1] - y0) / g) + 1) * w + (int)((kp[2 * i] - x0) / g) + 1;
        order[start[c]++] = i;
    }
    for (int c = w * h; c > 0; --c) start[c] = start[c - 1];
    start[0] = 0;
    for (int j = 0; j < n; ++j) {
        const float px = cp[2 * j], py = cp[2 * j + 1];
        const int cx = (int)((px - x0) / g) + 1, cy = (int)((py - y0) / g) + 1;
        int clear = 1;
        for (int dy = -1; dy <= 1 && clear; ++dy)
            for (int dx = -1; dx <= 1 && clear; ++dx) {
                const int c = (cy + dy) * w + cx + dx;
                for (int e = start[c]; e < start[c + 1]; ++e) {
                    const float ex = px - kp[2 * order[e]], ey = py - kp[2 * order[e] + 1];
                    if (sqrt(ex * ex + ey * ey) < g) {
                        clear = 0;
                        break;
                    }
                }
            }
        dst[j] = (uchar)clear;
    }
}

/* Order-mapped bits: an unsigned key whose order is the floats' ascending order (-0 taken as +0, as
 * numpy's comparisons take it), and back. */
inline uint up_key(float v) {
    const uint b = as_uint(v + 0.0f);
    return (b & 0x80000000u) ? ~b : (b | 0x80000000u);
}
inline float up_value(uint u) { return as_float((u & 0x80000000u) ? (u & 0x7fffffffu) : ~u); }

/* An LSD radix sort of n keys, 8 bits a pass, each pass stable; with `carry`, the ints in ord move with
 * their keys. The result is back in key (and ord): four passes. kt, tmp: n of scratch; cnt: 256. */
static void radix(__local uint *key, __local uint *kt, __local int *ord, __local int *tmp, __local int *cnt,
                  int n, int carry) {
    for (int sh = 0; sh < 32; sh += 8) {
        for (int d = 0; d < 256; ++d) cnt[d] = 0;
        for (int i = 0; i < n; ++i) cnt[(key[i] >> sh) & 255u] += 1;
        int run = 0;
        for (int d = 0; d < 256; ++d) {
            const int c = cnt[d];
            cnt[d] = run;
            run += c;
        }
        for (int i = 0; i < n; ++i) {
            const uint kk = key[i];
            const int at = cnt[(kk >> sh) & 255u]++;
            kt[at] = kk;
            if (carry) tmp[at] = ord[i];
        }
        __local uint *ku = key;
        key = kt;
        kt = ku;
        __local int *ou = ord;
        ord = tmp;
        tmp = ou;
    }
}

/* MEDIAN: np.median of n floats: the values' keys sorted (radix, above: the same work whatever the
 * values), the middle one, or for an even count the mean of the two middle ones. dst the median (16
 * bytes), then 2 n keys and 256 counts. */
static void median(__local const float *src, __local float *dst, int n) {
    __local uint *key = (__local uint *)dst + 4, *kt = key + n;
    for (int i = 0; i < n; ++i) key[i] = up_key(src[i]);
    radix(key, kt, 0, 0, (__local int *)(kt + n), n, 0);
    const float hi = up_value(key[n / 2]);
    dst[0] = n % 2 ? hi : 0.5f * (up_value(key[n / 2 - 1]) + hi);
}

/* EXCLUDE: the seeding's candidates that are not kept points (np.isin): the kept vertices marked in a
 * table of nv bytes (cleared 16 at a time), then the candidates without a mark, in order. src k ints
 * (kept vertices), n ints (candidates); params int k, nv (a multiple of 16). dst int count, then (from
 * 16 bytes) the candidates left, then (16-aligned) the marks. */
static void exclude(__local const int *src, __local uchar *dst, int n, __global const uchar *params) {
    const int k = P(params, 0), nv = P(params, 1);
    __local int *out = (__local int *)dst + 4;
    __local uchar *mark = dst + 16 + ((4 * n + 15) & ~15);
    for (int v = 0; v < nv / 16; ++v) ((__local uint4 *)mark)[v] = (uint4)(0);
    for (int i = 0; i < k; ++i) mark[src[i]] = 1;
    int c = 0;
    for (int j = 0; j < n; ++j) {
        const int v = src[k + j];
        out[c] = v;
        c += 1 - mark[v];
    }
    ((__local int *)dst)[0] = c;
}

/* RANK: the candidates best-scored first, ties in their order (np.argsort(-s, kind="stable")): the
 * scores' keys inverted (descending) and radix-sorted with their places. src n floats; dst n ints (the
 * order), then n ints, 2 n keys and 256 counts of scratch. */
static void rank(__local const float *s, __local uchar *dst, int n) {
    __local int *ord = (__local int *)dst, *tmp = ord + n;
    __local uint *key = (__local uint *)(tmp + n), *kt = key + n;
    for (int i = 0; i < n; ++i) {
        key[i] = ~up_key(s[i]);
        ord[i] = i;
    }
    radix(key, kt, ord, tmp, (__local int *)(kt + n), n, 1);
}

/* PLACE: the seeding's greedy placement (apps/face/track.py place): in order, while fewer than `want`
 * have been added, a candidate is added when it lies at least a gap from every one added before; the
 * added points are kept in a grid of gap-sized cells over the frame (a list a cell, through each added
 * point's successor, as shorts; the cells cleared 16 bytes at a time), so each candidate is measured
 * against its cell's and the eight around it. src n float2 candidates (inside the frame); params int want,
 * float gap, int W, H. dst int examined (16 bytes), n bytes (1: added; the first `examined` written), then
 * (16-aligned) the cells' first points, (W / gap + 3) x (H / gap + 3) shorts, and the points' successors.
 * units: candidates examined (up to the one that makes `want`). */
static void place(__local const float *p, __local uchar *dst, int n, __global const uchar *params) {
    const int want = P(params, 0);
    const float g = PF(params, 1);
    const int w = (int)(P(params, 2) / g) + 3, h = (int)(P(params, 3) / g) + 3;
    __local uchar *flag = dst + 16;
    __local short *head = (__local short *)(flag + ((n + 15) & ~15));
    __local short *next = head + ((w * h + 7) & ~7);
    for (int i = 0; i < (w * h + 7) / 8; ++i) ((__local short8 *)head)[i] = (short8)(-1);
    int added = 0, j = 0;
    for (; j < n && added < want; ++j) {
        const float px = p[2 * j], py = p[2 * j + 1];
        const int cx = (int)(px / g) + 1, cy = (int)(py / g) + 1;
        int clear = 1;
        for (int dy = -1; dy <= 1 && clear; ++dy)
            for (int dx = -1; dx <= 1 && clear; ++dx)
                for (int e = head[(cy + dy) * w + cx + dx]; e >= 0; e = next[e]) {
                    const float ex = p[2 * e] - px, ey = p[2 * e + 1] - py;
                    if (ex * ex + ey * ey < g * g) {
                        clear = 0;
                        break;
                    }
                }
        flag[j] = (uchar)clear;
        if (!clear) continue;
        next[j] = head[cy * w + cx];
        head[cy * w + cx] = (short)j;
        ++added;
    }
    ((__local int *)dst)[0] = j;
}

/* GATHER: the pose fit's point records (apps/face/pose.py records): per point its vertex's row of the
 * model's table (rest position and the three blend offsets, three float4) and its observed position.
 * src the table (nv rows of 12 floats), n vertex ints, n float2; params int nv. dst n records of 16
 * floats. */
static void gather(__local const float *src, __local float *dst, int n, __global const uchar *params) {
    const int nv = P(params, 0);
    __local const int *idx = (__local const int *)(src + 12 * nv);
    __local const float *obs = src + 12 * nv + n;
    for (int i = 0; i < n; ++i) {
        __local const float4 *row = (__local const float4 *)(src + 12 * idx[i]);
        __local float4 *rec = (__local float4 *)(dst + 16 * i);
        rec[0] = row[0];
        rec[1] = row[1];
        rec[2] = row[2];
        rec[3] = (float4)(obs[2 * i], obs[2 * i + 1], 0.0f, 0.0f);
    }
}

/* Floor division, and the ceiling of a / b, for any sign of a (b > 0): Python's // and -(-a // b). */
inline int fdiv(int a, int b) { return a >= 0 ? a / b : -((b - 1 - a) / b); }
inline int cdiv(int a, int b) { return -fdiv(-a, b); }

/* HAIRPLACE: where the hair goes for each pose (apps/face/hair.py hair_place, mip_level), in double (the
 * PPE's FPU): the head's yaw, pitch and roll from R (render.angles), the four database views around
 * (yaw, pitch) and their bilinear weights, the 2 x 3 map from frame pixel to hair pixel (placement), and
 * the level the frame takes (the first with at most MIP_MAX texels a frame pixel). src a header of 32
 * doubles (focal, W, H, HPX, HS, CY, MIP_MAX, levels, then the 13 yaws and the 5 pitches of the views'
 * grid, padded), then per pose R (9) and t (3) as doubles. dst per pose 112 bytes: 4 int2 views (pitch,
 * yaw index), 4 float weights, the level (int), pad, then (from 64 bytes) 6 doubles A. units: poses. */
static int bracket(double v, __local const double *g, int n, double *f) {
    v = v < g[0] ? g[0] : (v > g[n - 1] ? g[n - 1] : v);
    int i = 0;
    while (i < n && g[i] < v) ++i;                  /* numpy's searchsorted (left) */
    i = i - 1 < 0 ? 0 : (i - 1 > n - 2 ? n - 2 : i - 1);
    *f = (v - g[i]) / (g[i + 1] - g[i]);
    return i;
}

static void hairplace(__local const double *src, __local uchar *dst, int n) {
#pragma OPENCL FP_CONTRACT OFF
    const double focal = src[0], W = src[1], H = src[2], hpx = src[3], hs = src[4], cy = src[5];
    const double mipmax = src[6];
    const int levels = (int)src[7];
    __local const double *yaws = src + 8, *pitches = src + 21;
    const double deg = 180.0 / M_PI;
    for (int p = 0; p < n; ++p) {
        __local const double *R = src + 32 + 12 * p, *t = R + 9;
        /* M = C_FLIP R: rows 1 and 2 negated */
        const double m21 = -R[7], m20 = -R[6], m22 = -R[8], m01 = R[1], m11 = -R[4];
        const double pitch = asin(m21 < -1.0 ? -1.0 : (m21 > 1.0 ? 1.0 : m21)) * deg;
        const double yaw = atan2(-m20, m22) * deg, roll = atan2(-m01, m11) * deg;
        double fy, fp;
        const int yi = bracket(yaw, yaws, 13, &fy), pi = bracket(pitch, pitches, 5, &fp);
        __local int *v = (__local int *)(dst + 112 * p);
        __local float *w = (__local float *)(v + 8);
        v[0] = pi; v[1] = yi; v[2] = pi; v[3] = yi + 1; v[4] = pi + 1; v[5] = yi; v[6] = pi + 1; v[7] = yi + 1;
        w[0] = (float)((1.0 - fp) * (1.0 - fy));
        w[1] = (float)((1.0 - fp) * fy);
        w[2] = (float)(fp * (1.0 - fy));
        w[3] = (float)(fp * fy);
        const double ox = focal * t[0] / t[2] + W / 2.0, oy = focal * t[1] / t[2] + H / 2.0;
        const double k = hpx * t[2] / focal;
        const double c = cos(roll * (M_PI / 180.0)), s = sin(roll * (M_PI / 180.0));
        const double a00 = c * k, a01 = -s * k, a10 = s * k, a11 = c * k;
        __local double *A = (__local double *)(dst + 112 * p + 64);
        A[0] = a00; A[1] = a01; A[2] = -(a00 * ox + a01 * oy) + hs / 2.0;
        A[3] = a10; A[4] = a11; A[5] = -(a10 * ox + a11 * oy) + (hs / 2.0 - cy * hpx);
        const double det = a00 * a11 - a01 * a10, kk = sqrt(det < 0.0 ? -det : det);
        int L = 0;
        while (kk / (double)(1 << L) > mipmax && L < levels - 1) ++L;
        v[12] = L;
    }
}

/* COVER: where the frame's four views hold hair (apps/face/hair.py hair_footprint: the union of their
 * cover_blocks at the frame's level) as a summed-area table, and the union's bounding box. src 4 maps of
 * n x n bytes (1: a block with hair); arg n. dst int4 box (first column, first row, last column, last
 * row; last < first when empty), then (n + 1)^2 ints (the table, row by row). units: blocks (n^2). */
static void cover(__local const uchar *src, __local int *dst, int n) {
    __local int *sat = dst + 4;
    int c0 = n, r0 = n, c1 = -1, r1 = -1;
    for (int i = 0; i <= n; ++i) sat[i] = 0;
    for (int r = 0; r < n; ++r) {
        int run = 0;
        sat[(r + 1) * (n + 1)] = 0;
        for (int c = 0; c < n; ++c) {
            const int q = r * n + c;
            const int on = (src[q] | src[n * n + q] | src[2 * n * n + q] | src[3 * n * n + q]) != 0;
            run += on;
            sat[(r + 1) * (n + 1) + c + 1] = sat[r * (n + 1) + c + 1] + run;
            if (on) {
                c0 = min(c0, c); c1 = max(c1, c);
                r0 = min(r0, r); r1 = max(r1, r);
            }
        }
    }
    dst[0] = c0; dst[1] = r0; dst[2] = c1; dst[3] = r1;
}

/* HAIRTILES: the frame tiles that can sample hair and the texel box each samples (apps/face/hair.py
 * hair_tiles, footprint), in double: the cover's box (in texels, a texel wider) mapped back to the frame
 * through the affine inverse of the level's map, to whole 4-pixel columns, then for each frame tile in
 * it its corners' pixel centres mapped to texels, the box widened by a texel each way (and one more for
 * the bilinear neighbour), clipped, its columns to whole quadwords, kept when the summed-area table
 * says it holds a block with hair. src the level's map A (6 doubles: the frame's divided by 2^level),
 * COVER's dst; params int W, H, FT, S (the level's side), B (texels a block). dst int count (16 bytes),
 * then per tile kept (tx, ty, bx0, by0, bx1, by1, pad, pad) ints. units: tiles tested (the box's). */
static void hairtiles(__local const uchar *src, __local int *dst, int nt, __global const uchar *params) {
#pragma OPENCL FP_CONTRACT OFF
    const int W = P(params, 0), H = P(params, 1), ft = P(params, 2), S = P(params, 3), B = P(params, 4);
    __local const double *A = (__local const double *)src;
    __local const int *cv = (__local const int *)(src + 48);
    __local const int *sat = cv + 4;
    const int n = S / B;
    dst[0] = 0;
    if (cv[2] < cv[0]) return;
    const double a00 = A[0], a01 = A[1], a02 = A[2], a10 = A[3], a11 = A[4], a12 = A[5];
    const double det = a00 * a11 - a01 * a10;
    const double i00 = a11 / det, i01 = -a01 / det, i10 = -a10 / det, i11 = a00 / det;
    const double t0 = -(i00 * a02 + i01 * a12), t1 = -(i10 * a02 + i11 * a12);
    const double bx[2] = {(double)max(0, cv[0] * B - 1), (double)min(S, (cv[2] + 1) * B + 1)};
    const double by[2] = {(double)max(0, cv[1] * B - 1), (double)min(S, (cv[3] + 1) * B + 1)};
    double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300;
    for (int j = 0; j < 2; ++j)
        for (int i = 0; i < 2; ++i) {
            const double x = i00 * bx[i] + i01 * by[j] + t0, y = i10 * bx[i] + i11 * by[j] + t1;
            xmin = fmin(xmin, x); xmax = fmax(xmax, x);
            ymin = fmin(ymin, y); ymax = fmax(ymax, y);
        }
    const int x0 = max(0, fdiv((int)floor(xmin), 4) * 4), y0 = max(0, (int)floor(ymin));
    const int x1 = min(W, cdiv((int)ceil(xmax), 4) * 4), y1 = min(H, (int)ceil(ymax));
    const int bw = max(0, x1 - x0), bh = max(0, y1 - y0);
    if (bw == 0 || bh == 0) return;
    const double hf = ft - 0.5;
    int k = 0;
    for (int ty = y0 / ft; ty <= (y0 + bh - 1) / ft; ++ty)
        for (int tx = x0 / ft; tx <= (x0 + bw - 1) / ft; ++tx) {
            const double xa = tx * ft + 0.5, xb = tx * ft + hf, ya = ty * ft + 0.5, yb = ty * ft + hf;
            const double h0 = a00 * xa + a01 * ya + a02 - 0.5, h1 = a00 * xb + a01 * ya + a02 - 0.5;
            const double h2 = a00 * xa + a01 * yb + a02 - 0.5, h3 = a00 * xb + a01 * yb + a02 - 0.5;
            const double v0 = a10 * xa + a11 * ya + a12 - 0.5, v1 = a10 * xb + a11 * ya + a12 - 0.5;
            const double v2 = a10 * xa + a11 * yb + a12 - 0.5, v3 = a10 * xb + a11 * yb + a12 - 0.5;
            const int hlo = (int)floor(fmin(fmin(h0, h1), fmin(h2, h3))), hhi = (int)floor(fmax(fmax(h0, h1), fmax(h2, h3)));
            const int vlo = (int)floor(fmin(fmin(v0, v1), fmin(v2, v3))), vhi = (int)floor(fmax(fmax(v0, v1), fmax(v2, v3)));
            const int bx0 = clamp(hlo - 1, 0, S) / 4 * 4, bx1 = (clamp(hhi + 3, 0, S) + 3) / 4 * 4;
            const int by0 = clamp(vlo - 1, 0, S), by1 = clamp(vhi + 3, 0, S);
            const int c0 = bx0 / B, c1 = min(n, (bx1 + B - 1) / B), r0 = by0 / B, r1 = min(n, (by1 + B - 1) / B);
            const int hair = sat[r1 * (n + 1) + c1] - sat[r0 * (n + 1) + c1] - sat[r1 * (n + 1) + c0]
                             + sat[r0 * (n + 1) + c0];
            if (bx1 > bx0 && by1 > by0 && hair > 0) {
                __local int *o = dst + 4 + 8 * k;
                o[0] = tx; o[1] = ty; o[2] = bx0; o[3] = by0; o[4] = bx1; o[5] = by1; o[6] = 0; o[7] = 0;
                ++k;
            }
        }
    dst[0] = k;
}

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    if (get_local_id(0) == 0) {
        if (fn == 0 || fn == 1) minmax3(src, dst, arg, nbytes / arg, fn == 1);
        else if (fn == 2) resample(src, dst, params);
        else if (fn == 3) chamfer(src, (__local float *)dst, arg, nbytes / arg);
        else if (fn == 4) maxfilt((__local const float *)src, (__local float *)dst, P(params, 0),
                                  nbytes / 4 / P(params, 0), arg);
        else if (fn == 5) align(src, dst, params);
        else if (fn == 6) pack(src, dst, nbytes / 2);
        else if (fn == 7) select_level(src, dst, arg, PF(params, 0));
        else if (fn == 8) leaves(src, dst, nbytes / 8, P(params, 0), PF(params, 1));
        else if (fn == 9) resize8(src, dst, params);
        else if (fn == 10) prep(src, dst, arg, nbytes / 3);
        else if (fn == 11) solve((__local const float *)src, (__local float *)dst, arg, PF(params, 0));
        else if (fn == 12) resid((__local const float *)src, dst, (nbytes - 96) / 64);
        else if (fn == 13) tensor(src, (__local float *)dst, nbytes / 100);
        else if (fn == 14) project((__local const float *)src, (__local float *)dst, (nbytes - 64) / 16);
        else if (fn == 15) bin(src, dst, arg, params);
        else if (fn == 16) surface(src, dst, arg, params);
        else if (fn == 17) normals(src, dst, arg, params);
        else if (fn == 18) peak((__local const uint *)src, (__local float *)dst, nbytes / 704);
        else if (fn == 19) blend((__local const float *)src, (__local float *)dst, nbytes / 48, params);
        else if (fn == 20) gap((__local const float *)src, dst, arg, params);
        else if (fn == 21) median((__local const float *)src, (__local float *)dst, nbytes / 4);
        else if (fn == 22) exclude((__local const int *)src, dst, arg, params);
        else if (fn == 23) rank((__local const float *)src, dst, nbytes / 4);
        else if (fn == 24) place((__local const float *)src, dst, nbytes / 8, params);
        else if (fn == 25) gather((__local const float *)src, (__local float *)dst, arg, params);
        else if (fn == 26) hairplace((__local const double *)src, dst, arg);
        else if (fn == 27) cover(src, (__local int *)dst, arg);
        else if (fn == 28) hairtiles(src, (__local int *)dst, arg, params);
        else if (fn == 29) areax(src, (__local uint *)dst, params + 32 * arg);
        else if (fn == 30) areay((__local const uint *)src, dst, params + 32 * arg);
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(host)
