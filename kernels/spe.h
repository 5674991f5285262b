/* spe.h: the device side of cellsim's SPE model.
 *
 * One OpenCL work-group is one SPE; its __local buffer is the SPE's local store. The host passes each
 * work-group its DMA plan (the same plan the timed model runs) as int8 records, and spe_run() executes it:
 * MFC commands become async_work_group_copy() chained on one event per tag group, so a WAIT on a tag mask is
 * wait_group_events() on those tags, exactly as an SPU waits on MFC tag groups.
 *
 * A kernel file defines
 *     void spe_compute(int fn, __local uchar *src, __local uchar *dst, int nbytes, int arg,
 *                      __global const uchar *params);
 * (all work-items of the group call it; it must end with a local barrier) and then writes SPE_KERNEL(name).
 *
 * Record layout (keep in sync with cellsim/runtime/executor.py):
 *   s0 op, s1 tag (WAIT: tag mask), s2 ls, s3 ea, s4 size, s5 peer / list index / fn, s6 list length / arg,
 *   s7 unused. Local-store offsets (s2, and s3 of COMPUTE) are relative to the task's data area (the local
 *   store above its reserved code/stack), which is all the __local buffer holds; image offsets (s3 of a peer
 *   transfer, IMPORT, EXPORT) are absolute local-store addresses.
 * Local-store images (lsimg, one slot of ls_bytes per SPE) stand for the memory-mapped LS alias: a peer's
 * get reads the peer's image; EXPORT/IMPORT publish and reload it. They cost nothing in the timed model.
 */
#ifndef CELLSIM_SPE_H
#define CELLSIM_SPE_H

#define OP_GET 1
#define OP_PUT 2
#define OP_GETL 3
#define OP_PUTL 4
#define OP_WAIT 5
#define OP_COMPUTE 6
#define OP_IMPORT 7
#define OP_EXPORT 8

/* One transfer. The copy stands for the MFC, not for SPU code, so it may use the host's widest vectors:
 * 64-byte elements when both ends and the size allow it, else 16-byte quadwords, else bytes. */
inline event_t spe_copy_in(__local uchar *ls, __global const uchar *src, int n, event_t ev) {
    if (((n | (int)((size_t)src & 63) | (int)((size_t)ls & 63)) & 63) == 0)
        return async_work_group_copy((__local ulong8 *)ls, (__global const ulong8 *)src, n >> 6, ev);
    if (((n | (int)((size_t)src & 15) | (int)((size_t)ls & 15)) & 15) == 0)
        return async_work_group_copy((__local uchar16 *)ls, (__global const uchar16 *)src, n >> 4, ev);
    return async_work_group_copy(ls, src, n, ev);
}

inline event_t spe_copy_out(__global uchar *dst, __local const uchar *ls, int n, event_t ev) {
    if (((n | (int)((size_t)dst & 63) | (int)((size_t)ls & 63)) & 63) == 0)
        return async_work_group_copy((__global ulong8 *)dst, (__local const ulong8 *)ls, n >> 6, ev);
    if (((n | (int)((size_t)dst & 15) | (int)((size_t)ls & 15)) & 15) == 0)
        return async_work_group_copy((__global uchar16 *)dst, (__local const uchar16 *)ls, n >> 4, ev);
    return async_work_group_copy(dst, ls, n, ev);
}

/* NAME_cost: the compute function alone, for instruction counting (cellsim calibrate). The local store is
 * filled from `in` and written back to `out` in both runs; only `run` = 1 calls spe_compute, so the
 * difference of two counted launches is the compute function's own instruction stream. Launched with one
 * work-item, that stream is what one SPU executes. */
#define SPE_COST_HARNESS(NAME)                                                                           \
__kernel void NAME##_cost(__global const uchar *in, __global uchar *out, __local uchar *ls,              \
                          const int ls_bytes, const int fn, const int src_off, const int dst_off,        \
                          const int nbytes, const int arg, __global const uchar *params, const int run) { \
    __local uint4 *l4 = (__local uint4 *)ls;                                                             \
    for (int i = get_local_id(0); i < ls_bytes / 16; i += get_local_size(0))                             \
        l4[i] = ((__global const uint4 *)in)[i];                                                         \
    barrier(CLK_LOCAL_MEM_FENCE);                                                                        \
    if (run) spe_compute(fn, ls + src_off, ls + dst_off, nbytes, arg, params);                           \
    barrier(CLK_LOCAL_MEM_FENCE);                                                                        \
    for (int i = get_local_id(0); i < ls_bytes / 16; i += get_local_size(0))                             \
        ((__global uint4 *)out)[i] = l4[i];                                                              \
}

#define SPE_KERNEL(NAME) SPE_COST_HARNESS(NAME) SPE_PROGRAM(NAME)

#define SPE_PROGRAM(NAME)                                                                                \
__kernel void NAME(__global const int8 *ops, __global const int4 *groups, __global const int2 *lists,   \
                   __global uchar *mem, __global uchar *lsimg, __local uchar *ls,                        \
                   __global const uchar *params, const int ls_bytes) {                                   \
    const int4 g = groups[get_group_id(0)]; /* first op, op count, spe id, params offset */              \
    __global uchar *self_img = lsimg + (size_t)g.z * ls_bytes;                                           \
    __global const uchar *prm = params + g.w;                                                            \
    event_t ev[32];                                                                                      \
    uint pending = 0u;                                                                                   \
    for (int pc = g.x; pc < g.x + g.y; ++pc) {                                                           \
        const int8 o = ops[pc];                                                                          \
        const int tag = o.s1;                                                                            \
        if (o.s0 == OP_GET || o.s0 == OP_PUT) {                                                          \
            __global uchar *far = (o.s5 >= 0) ? lsimg + (size_t)o.s5 * ls_bytes + o.s3 : mem + o.s3;     \
            event_t e = (event_t)0;                                                                      \
            if ((pending >> tag) & 1u) e = ev[tag];                                                      \
            if (o.s0 == OP_GET) e = spe_copy_in(ls + o.s2, far, o.s4, e);                                \
            else e = spe_copy_out(far, ls + o.s2, o.s4, e);                                              \
            ev[tag] = e;                                                                                 \
            pending |= 1u << tag;                                                                        \
        } else if (o.s0 == OP_GETL || o.s0 == OP_PUTL) {                                                 \
            event_t e = (event_t)0;                                                                      \
            if ((pending >> tag) & 1u) e = ev[tag];                                                      \
            int lsoff = o.s2;                                                                            \
            for (int k = 0; k < o.s6; ++k) {                                                             \
                const int2 el = lists[o.s5 + k];                                                         \
                if (o.s0 == OP_GETL) e = spe_copy_in(ls + lsoff, mem + el.x, el.y, e);                   \
                else e = spe_copy_out(mem + el.x, ls + lsoff, el.y, e);                                  \
                lsoff += el.y;                                                                           \
            }                                                                                            \
            ev[tag] = e;                                                                                 \
            pending |= 1u << tag;                                                                        \
        } else if (o.s0 == OP_WAIT) {                                                                    \
            const uint mask = (uint)o.s1 & pending;                                                      \
            for (int t = 0; t < 32; ++t)                                                                 \
                if ((mask >> t) & 1u) wait_group_events(1, &ev[t]);                                      \
            pending &= ~mask;                                                                            \
        } else if (o.s0 == OP_COMPUTE) {                                                                 \
            spe_compute(o.s5, ls + o.s2, ls + o.s3, o.s4, o.s6, prm);                                    \
        } else if (o.s0 == OP_EXPORT) {                                                                  \
            event_t e = spe_copy_out(self_img + o.s3, ls + o.s2, o.s4, (event_t)0);                      \
            wait_group_events(1, &e);                                                                    \
        } else if (o.s0 == OP_IMPORT) {                                                                  \
            event_t e = spe_copy_in(ls + o.s2, self_img + o.s3, o.s4, (event_t)0);                       \
            wait_group_events(1, &e);                                                                    \
        }                                                                                                \
    }                                                                                                    \
}

#endif
