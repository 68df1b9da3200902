// raybench `opencl-bvh`: one work-item per ray through the flattened BVH2 of renderers/_bvh.py
// (pbrt-v4's 32-byte depth-first nodes, the arrays bvh-cpu traverses), on top of the triangle
// test of renderers/opencl.cl (prepended with -DRAYBENCH_TRIANGLE_ONLY; -D ROBUST there swaps in
// the watertight test on raw vertices).
//
// Node i is two float4: nodes[2i] = (lo.x, lo.y, lo.z, hi.x), nodes[2i+1] = (hi.y, hi.z, w6, w7)
// with w6, w7 uint bit patterns: w6 = first triangle (leaf) or second child (interior), w7 =
// n_tris | axis << 16 (axis 3: leaf). The left child of an interior node is i + 1.
//
// The arithmetic is bvh-cpu's single-ray path (_trace2 / _span / _widen) operation for operation,
// so the hits are the same bit for bit: slab distances (plane - o) * (1/d) with the planes picked
// by the sign of 1/d, combined by fmax / fmin, which ignore a NaN (0 * inf: origin on a plane of
// a zero direction component; numba's max(acc, t) does the same since acc is never NaN); the far
// end widened by 1 + 2 gamma(3) (robust: both ends outward, sign-aware); near child first by
// direction sign on the split axis; a node is visited when near <= far with the interval
// clipped to [tmin, closest hit]; an equal-t hit replaces the closest one only with a lower
// triangle id. FP_CONTRACT OFF (opencl.cl) keeps the products from fusing.
//
// STACK_SIZE (define) = the tree's max_depth + 2: one pending child per level. The kernel checks
// every push and reports -2 (prim) / 2 (occluded) on overflow; the host raises.

// bvh-cpu's widening factors, 1 +- 2 gamma(3) (GAMMA3: renderers/opencl.cl)
#define WUP (1.0f + 2.0f * GAMMA3)
#define WDN (1.0f - 2.0f * GAMMA3)
#define LEAF_AXIS 3u

// Closest (any_hit = 0) or any (any_hit = 1) hit. Returns the leaf-order index of the triangle
// hit (>= 0), -1 for none, -2 on stack overflow; writes t, u, v of the hit.
int bvh_traverse(const float3 o, const float3 d, const float tmin, const float tmax,
                 __global const float4 *restrict nodes, __global const float4 *restrict tris,
                 __global const int *restrict tri_index, const int any_hit,
                 float *t_out, float *u_out, float *v_out, int *n_nodes, int *n_tris) {
    RAY_SETUP
#ifdef ROBUST
    if (!wt_ok) return -1;  // zero direction: nothing to hit (bvh-cpu returns before traversal too)
#endif
    const float ix = 1.0f / d.x, iy = 1.0f / d.y, iz = 1.0f / d.z;
    const int nx = ix < 0.0f, ny = iy < 0.0f, nz = iz < 0.0f;
    float bt = tmax, bu = 0.0f, bv = 0.0f;
    int bj = -1, bp = -1;
    int stack[STACK_SIZE];
    int sp = 0;
    uint cur = 0u;
    float t, u, v;
    while (1) {
        COUNT(*n_nodes);
        const float4 a = nodes[2u * cur], b = nodes[2u * cur + 1u];
        const float t0x = ((nx ? a.w : a.x) - o.x) * ix, t1x = ((nx ? a.x : a.w) - o.x) * ix;
        const float t0y = ((ny ? b.x : a.y) - o.y) * iy, t1y = ((ny ? a.y : b.x) - o.y) * iy;
        const float t0z = ((nz ? b.y : a.z) - o.z) * iz, t1z = ((nz ? a.z : b.y) - o.z) * iz;
        float near = fmax(fmax(fmax(-INFINITY, t0x), t0y), t0z);
        float far = fmin(fmin(fmin(INFINITY, t1x), t1y), t1z);
#ifdef ROBUST
        near = near * (near >= 0.0f ? WDN : WUP);
        far = far * (far >= 0.0f ? WUP : WDN);
#else
        far = far * WUP;
#endif
        near = fmax(near, tmin);
        far = fmin(far, bt);
        if (near <= far) {
            const uint w6 = as_uint(b.z), w7 = as_uint(b.w);
            if ((w7 >> 16) == LEAF_AXIS) {
                const uint first = w6, count = w7 & 0xFFFFu;
#ifdef COUNTERS
                *n_tris += (int)count;
#endif
                BVH_LEAF_HITS(first, first + count);
            } else {
                const uint axis = w7 >> 16;
                const int neg = axis == 0u ? nx : (axis == 1u ? ny : nz);
                if (sp >= STACK_SIZE) return -2;
                if (neg) { stack[sp++] = (int)cur + 1; cur = w6; }
                else { stack[sp++] = (int)w6; cur = cur + 1u; }
                continue;
            }
        }
        if (sp == 0) break;
        cur = (uint)stack[--sp];
    }
    *t_out = bt; *u_out = bu; *v_out = bv;
    return bj;
}

__kernel void intersect_bvh(RAY_PARAMS,
                            __global const float4 *restrict nodes, __global const float4 *restrict tris,
                            __global const int *restrict tri_index, const uint width,
                            HIT_PARAMS) {
    if (get_global_id(0) >= n) return;
    const uint gid = ray_of(get_global_id(0), width);
    float t = INFINITY, u = 0.0f, v = 0.0f;
    int n_nodes = 0, n_tris = 0;
    const int ref = bvh_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                 nodes, tris, tri_index, 0, &t, &u, &v, &n_nodes, &n_tris);
    store_closest(gid, ref, t, u, v, tri_index, t_out, prim_out, u_out, v_out);
    STORE_COUNTERS(gid);
}

// occ_out: 1 = a hit with tmin <= t <= tmax, 0 = none, 2 = stack overflow (host raises).
__kernel void occluded_bvh(RAY_PARAMS,
                           __global const float4 *restrict nodes, __global const float4 *restrict tris,
                           __global const int *restrict tri_index, __global uchar *occ_out) {
    const uint gid = get_global_id(0);
    if (gid >= n) return;
    float t, u, v;
    int n_nodes = 0, n_tris = 0;
    const int ref = bvh_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                 nodes, tris, tri_index, 1, &t, &u, &v, &n_nodes, &n_tris);
    occ_out[gid] = ref == -2 ? 2 : (ref >= 0 ? 1 : 0);
}
