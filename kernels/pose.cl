/* pose.cl: head pose and expression by Gauss-Newton (apps/face/pose.py): one iteration's normal equations.
 *
 *   fn 0 NORMALS  src: a 96-byte header (floats: R row-major 9, t 3, e 3, f, cx, cy, Huber threshold k,
 *                 pad) then n point records of 16 floats (X0 3, B0 3, B1 3, B2 3, obs 2, pad 2);
 *                 nbytes = 96 + 64 n. dst: arg slots of 64 floats; slot 0 ends as the sum: the upper
 *                 triangle of J^T W J (45, row by row), J^T W r (9), sum of w |r|^2, sum of w.
 *                 units: points.
 * Per point: X = X0 + e0 B0 + e1 B1 + e2 B2, Y = R X, Z = Y + t, p = (f Z.x / Z.z + cx, f Z.y / Z.z + cy),
 * r = obs - p; J = D [-[Y]x | I | R B0 | R B1 | R B2] with D = dp/dZ; Huber weight w = 1 if |r| <= k else
 * k / |r|. Work-items below arg take points i = lid (mod arg) into their own slot; slot 0 then adds them.
 */
#include "spe.h"

#define NPAR 9
#define PART 64

void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
                 __global const uchar *params) {
    const int lid = get_local_id(0), lsz = get_local_size(0);
    if (fn == 0) {
        __local const float *h = (__local const float *)src;
        __local const float *rec = h + 24;
        __local float *part = (__local float *)dst;
        const int n = (nbytes - 96) / 64;
        const int slots = min(arg, lsz);
        if (lid < slots) {
            float A[45], b[NPAR], cost = 0.0f, wsum = 0.0f;
            for (int j = 0; j < 45; ++j) A[j] = 0.0f;
            for (int j = 0; j < NPAR; ++j) b[j] = 0.0f;
            const float f = h[15], cx = h[16], cy = h[17], k = h[18];
            for (int i = lid; i < n; i += slots) {
                __local const float *q = rec + 16 * i;
                float X[3], Y[3], RB[3][3];
                for (int c = 0; c < 3; ++c) X[c] = q[c] + h[12] * q[3 + c] + h[13] * q[6 + c] + h[14] * q[9 + c];
                for (int r = 0; r < 3; ++r) {
                    Y[r] = h[3 * r] * X[0] + h[3 * r + 1] * X[1] + h[3 * r + 2] * X[2];
                    for (int m = 0; m < 3; ++m)
                        RB[m][r] = h[3 * r] * q[3 + 3 * m] + h[3 * r + 1] * q[4 + 3 * m] + h[3 * r + 2] * q[5 + 3 * m];
                }
                const float zx = Y[0] + h[9], zy = Y[1] + h[10], zz = Y[2] + h[11];
                const float iz = 1.0f / zz;
                const float r0 = q[12] - (f * zx * iz + cx), r1 = q[13] - (f * zy * iz + cy);
                const float d00 = f * iz, d02 = -f * zx * iz * iz, d11 = f * iz, d12 = -f * zy * iz * iz;
                /* G = [-[Y]x | I | RB0 | RB1 | RB2] (3 x 9), J = D G (2 x 9) */
                float G[3][NPAR] = {{0.0f, Y[2], -Y[1], 1.0f, 0.0f, 0.0f, RB[0][0], RB[1][0], RB[2][0]},
                                    {-Y[2], 0.0f, Y[0], 0.0f, 1.0f, 0.0f, RB[0][1], RB[1][1], RB[2][1]},
                                    {Y[1], -Y[0], 0.0f, 0.0f, 0.0f, 1.0f, RB[0][2], RB[1][2], RB[2][2]}};
                float J0[NPAR], J1[NPAR];
                for (int j = 0; j < NPAR; ++j) {
                    J0[j] = d00 * G[0][j] + d02 * G[2][j];
                    J1[j] = d11 * G[1][j] + d12 * G[2][j];
                }
                const float rn = sqrt(r0 * r0 + r1 * r1);
                const float w = rn <= k ? 1.0f : k / rn;
                int u = 0;
                for (int a = 0; a < NPAR; ++a) {
                    const float wa0 = w * J0[a], wa1 = w * J1[a];
                    for (int c = a; c < NPAR; ++c) A[u++] += wa0 * J0[c] + wa1 * J1[c];
                    b[a] += wa0 * r0 + wa1 * r1;
                }
                cost += w * rn * rn;
                wsum += w;
            }
            __local float *mine = part + PART * lid;
            for (int j = 0; j < 45; ++j) mine[j] = A[j];
            for (int j = 0; j < NPAR; ++j) mine[45 + j] = b[j];
            mine[54] = cost;
            mine[55] = wsum;
        }
        barrier(CLK_LOCAL_MEM_FENCE);
        if (lid == 0)
            for (int s = 1; s < slots; ++s)
                for (int j = 0; j < 56; ++j) part[j] += part[PART * s + j];
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

SPE_KERNEL(pose)
