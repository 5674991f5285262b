/* treedist.cl: host-side kernels for building the pose tree (not SPE programs): the silhouette distance of
 * packed bit-plane silhouettes (apps/mocap/silhouette.py: [mask, w0, w1, w2, w3] x W words each).
 *   dist_one:  out[k] = numerator of d(P[idx[k]], P[rep])        one new representative vs candidates
 *   nearest:   best[k] = argmin_r d(P[samples[k]], P[reps[r]])   assignment of samples to representatives
 * d = num / den, num = sum_b 2^b (popcount(wa_b & ~mb) + popcount(wb_b & ~ma)), den = area_a + area_b.
 * Distances are compared exactly (num_a * den_b < num_b * den_a), first minimum wins, as numpy's argmin.
 */
inline uint xnum(__global const ulong *a, __global const ulong *b, const int W) {
    uint num = 0;
    for (int w = 0; w < W; ++w) {
        const ulong ma = a[w], mb = b[w];
        for (int k = 0; k < 4; ++k)
            num += (uint)(popcount(a[(1 + k) * W + w] & ~mb) + popcount(b[(1 + k) * W + w] & ~ma)) << k;
    }
    return num;
}

__kernel void dist_one(__global const ulong *P, __global const int *idx, const int n, const int rep,
                       __global const int *area, __global uint *out, const int W) {
    const int k = get_global_id(0);
    if (k >= n) return;
    out[k] = xnum(P + (size_t)idx[k] * 5 * W, P + (size_t)rep * 5 * W, W);
}

__kernel void nearest(__global const ulong *P, __global const int *samples, const int n,
                      __global const int *reps, const int nr, __global const int *area,
                      __global int *best, __global float *bestd, const int W) {
    const int k = get_global_id(0);
    if (k >= n) return;
    const int i = samples[k];
    ulong bn = 1, bden = 0;   /* "infinity": 1 / 0 */
    int bi = 0;
    for (int r = 0; r < nr; ++r) {
        const int j = reps[r];
        const ulong num = xnum(P + (size_t)i * 5 * W, P + (size_t)j * 5 * W, W);
        const ulong den = (ulong)max(1, area[i] + area[j]);
        if (num * bden < bn * den) { bn = num; bden = den; bi = r; }
    }
    best[k] = bi;
    bestd[k] = (float)bn / (float)max((ulong)1, bden);
}
