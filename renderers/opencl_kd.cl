// raybench `opencl-kd`: iterative traversal of the flattened KD-tree (renderers/_kdtree.py
// layout, uploaded as-is), one work-item per ray (the paper's "GPU + KD-tree" row).
//
// Compiled after opencl.cl (built with -DRAYBENCH_TRIANGLE_ONLY), which supplies tri_hit().
// Build-time defines:
//   STACK_SIZE  entries of the private traversal stack = tree max_depth + 1, set per tree by
//               the host, which refuses trees deeper than its hard cap before any launch.
//   COUNTERS    (optional) count nodes visited and triangles tested per ray.
//   ROBUST      (optional) watertight triangle test on raw vertices [p0, p1, p2] and
//               conservatively widened slab / split intervals (see KD_WUP below).
//
// Node layout (8 bytes, depth-first, root = 0):
//   interior: x = float bits of the split, y = axis | (above_child << 2), below child = i + 1
//   leaf    : y = 3 | (n_prims << 2), x = first entry of the leaf's range
// Triangles are uploaded in leaf order (tris[j] is triangle tri_index[j]), so a leaf's tests
// read one contiguous run with no indirection; tri_index is read for the final hit and on
// exact ties in t (the lowest triangle id wins, as in the brute-force oracle).
//
// Traversal is pbrt's KdTreeAccel::Intersect made iterative, with two changes:
//   - early exit only when the closest hit so far lies within the current node's interval
//     (a hit in a leaf beyond the leaf's far plane can still be beaten by a nearer leaf);
//     the paper's Algorithm 1 returns the first leaf's hit, which can be a non-closest one.
//   - the near child is picked by the direction's sign (below if d > 0, above if d < 0); for
//     t >= 0 this is pbrt's belowFirst rule (o < split || (o == split && d <= 0)). A plane hit
//     exactly at an end of the interval visits both children, and a ray lying in the split
//     plane (d == 0, o == split) visits both with its whole interval (the builder may put a
//     triangle touching the plane in either child), and the early exit waits for both.
// Read-only inputs are `const restrict`, so NVIDIA's compiler may route them through the
// read-only data cache.
// Divisions by zero direction components give +-inf; every comparison on values that can be
// NaN (0 * inf at a slab boundary) is written so that NaN keeps the wider interval.

#ifndef STACK_SIZE
#error "STACK_SIZE must be defined (tree max_depth + 1)"
#endif

#define KD_LEAF 3u
// pbrt's gamma(3) = 3 eps / (1 - 3 eps): the slab test's far distance is widened by 1 + 2 gamma(3)
// so a ray grazing the root box at a face or edge is not lost to rounding.
#define KD_FAR_WIDEN 1.0000007152557373f

#ifdef ROBUST
// Robust mode (-D ROBUST, with the watertight tri_hit from opencl.cl): every slab and split
// distance (p - o) * (1 / d) is within gamma(3) of the exact one, so it is moved outward by
// 2 gamma(3), sign-aware by multiplication (+-inf stays infinite, NaN stays NaN): the root
// interval on both ends, the near child up to tp * (1 + 2 gamma(3)), the far child from
// tp * (1 - 2 gamma(3)). A hit on or near a split plane then lies in a visited interval.
#define KD_WUP 1.0000007152557373f
#define KD_WDN 0.9999992847442627f
#define KD_OUT_HI(x) ((x) >= 0.0f ? (x) * KD_WUP : (x) * KD_WDN)
#define KD_OUT_LO(x) ((x) >= 0.0f ? (x) * KD_WDN : (x) * KD_WUP)
// Pending nodes start no earlier than t1 * (1 - 2 gamma(3)) / (1 + 2 gamma(3)); the cube of
// KD_WDN is below that by far more than the rounding of the product.
#define KD_EXIT(x) ((x) >= 0.0f ? (x) * KD_WDN * KD_WDN * KD_WDN : (x) * KD_WUP * KD_WUP * KD_WUP)
#endif

#define SEL(a, v) ((a) == 0u ? (v).x : ((a) == 1u ? (v).y : (v).z))

// Returns the reference index (position in leaf order) of the closest hit, -1 for none, or -2
// if the stack would overflow (cannot happen for a tree of depth < STACK_SIZE; reported, never
// ignored). any_hit: stop at the first hit.
int kd_traverse(const float3 o, const float3 d, const float tmin, const float tmax,
                __global const uint2 *restrict nodes, __global const float4 *restrict tris,
                __global const int *restrict tri_index,
                const float3 lo, const float3 hi, const int any_hit,
                float *t_best, float *u_best, float *v_best, int *n_nodes, int *n_tris) {
    const float3 inv = 1.0f / d;
    RAY_SETUP  // the watertight test's per-ray shear (nothing in fast mode); see opencl.cl
    // Clip [tmin, tmax] to the root box.
    float t0 = tmin, tfar = INFINITY;
    {
        const float3 a = (lo - o) * inv;
        const float3 b = (hi - o) * inv;
        for (uint ax = 0; ax < 3; ++ax) {
            // d == 0 (either sign) takes a branch: with d = -0.0 and the origin on the lo slab,
            // (lo - o) * -inf is NaN and (hi - o) * -inf is -inf, which emptied the interval.
            if (SEL(ax, d) == 0.0f) {
                const float oa = SEL(ax, o);
                if (oa < SEL(ax, lo) || oa > SEL(ax, hi)) return -1;
                continue;
            }
            float n = SEL(ax, a), f = SEL(ax, b);
            if (n > f) { const float s = n; n = f; f = s; }
#ifdef ROBUST
            n = KD_OUT_LO(n);
            f = KD_OUT_HI(f);
#endif
            if (n > t0) t0 = n;        // NaN: keep
            if (f < tfar) tfar = f;    // NaN: keep
        }
    }
#ifdef ROBUST
    float t1 = tfar;  // widened per slab above
#else
    float t1 = tfar * KD_FAR_WIDEN;
#endif
    if (!(t1 <= tmax)) t1 = tmax;
    if (!(t0 <= t1)) return -1;

    uint st_node[STACK_SIZE];
    float st_t0[STACK_SIZE];
    float st_t1[STACK_SIZE];
    int sp = 0;
    uint n_plane = 0;   // in-plane entries on the stack
    uint node = 0;
    float best = tmax;
    int best_ref = -1;
    float bu = 0.0f, bv = 0.0f;
    while (1) {
        // A node that starts beyond the closest hit cannot hold a closer one (pbrt: `if
        // (ray.tMax < tMin) break`). Not a break: an in-plane entry below may start earlier.
        if (best_ref >= 0 && best < t0) {
            if (sp == 0) break;
            --sp;
            node = st_node[sp] & 0x7fffffffu;
            n_plane -= st_node[sp] >> 31;
            t0 = st_t0[sp];
            t1 = st_t1[sp];
            continue;
        }
        const uint2 nd = nodes[node];
        const uint kind = nd.y & 3u;
        COUNT(*n_nodes);
        if (kind != KD_LEAF) {
            const float split = as_float(nd.x);
            const uint below = node + 1u;
            const uint above = nd.y >> 2;
            const float oa = SEL(kind, o);
            const float da = SEL(kind, d);
            uint near, far;
            float tp;
            if (da == 0.0f) {
                if (oa < split) { node = below; continue; }
                if (oa > split) { node = above; continue; }
                near = below; far = above; tp = t0;    // in the plane: both, whole interval
            } else {
                tp = (split - oa) * SEL(kind, inv);
                near = da > 0.0f ? below : above;
                far = da > 0.0f ? above : below;
#ifdef ROBUST
                const float tp_lo = KD_OUT_LO(tp);
                const float tp_hi = KD_OUT_HI(tp);
                if (tp_lo > t1) { node = near; continue; }
                if (tp_hi < t0) { node = far; continue; }
                if (sp >= STACK_SIZE) return -2;
                st_node[sp] = far;
                st_t0[sp] = tp_lo > t0 ? tp_lo : t0;
                st_t1[sp] = t1;
                ++sp;
                node = near;
                if (tp_hi < t1) t1 = tp_hi;
                continue;
#else
                if (tp > t1) { node = near; continue; }
                if (tp < t0) { node = far; continue; }
#endif
            }
            if (sp >= STACK_SIZE) return -2;
            // An in-plane ray gives both children the same interval, so while such an entry
            // is pending a hit in the near child does not rule out a closer one in the far
            // child: the early exit below waits until it is popped (flag in bit 31).
            const uint in_plane = da == 0.0f;
            st_node[sp] = far | (in_plane << 31);
            st_t0[sp] = tp;
            st_t1[sp] = t1;
            ++sp;
            n_plane += in_plane;
            node = near;
            if (!in_plane) t1 = tp;
            continue;
        }
        const uint first = nd.x;
        const uint count = nd.y >> 2;
        for (uint j = first; j < first + count; ++j) {
            float t, u, v;
            COUNT(*n_tris);
            // Equal t keeps the lowest triangle id, like the brute-force oracle.
            if (TRI_TEST(best, j)
                && (best_ref < 0 || t < best || tri_index[j] < tri_index[best_ref])) {
                best = t;
                best_ref = (int)j;
                bu = u;
                bv = v;
                if (any_hit) {
                    *t_best = best;
                    return best_ref;
                }
            }
        }
        // The closest hit so far lies within this node: every node still on the stack starts
        // at or beyond this node's far end, so none can hold a closer hit. Strictly before the
        // far end, so that a hit exactly on the next node's plane still meets its ties there.
#ifdef ROBUST
        if (best_ref >= 0 && best < KD_EXIT(t1) && n_plane == 0) break;
#else
        if (best_ref >= 0 && best < t1 && n_plane == 0) break;
#endif
        if (sp == 0) break;
        --sp;
        node = st_node[sp] & 0x7fffffffu;
        n_plane -= st_node[sp] >> 31;
        t0 = st_t0[sp];
        t1 = st_t1[sp];
    }
    *t_best = best;
    *u_best = bu;
    *v_best = bv;
    return best_ref;
}

// The ray work-item gid traces. width == 0: ray gid. Else the rays are a row-major image of that
// width (RayBatch.width) whose sides are multiples of TILE_W x TILE_H (the host passes 0
// otherwise), and each run of TILE_W * TILE_H work-items (one 32-wide warp) takes one
// TILE_W x TILE_H pixel tile: neighbours on screen walk nearly the same nodes, so a warp
// diverges less than along a 32-pixel row segment. A bijection on [0, n).
#ifndef TILE_W
#define TILE_W 8
#define TILE_H 4
#endif
inline uint ray_of(const uint gid, const uint width) {
    if (width == 0u) return gid;
    const uint tile = gid / (TILE_W * TILE_H), k = gid % (TILE_W * TILE_H);
    const uint tiles_x = width / TILE_W;
    return ((tile / tiles_x) * TILE_H + k / TILE_W) * width + (tile % tiles_x) * TILE_W + k % TILE_W;
}

__kernel void intersect_kd(const uint n, __global const float *restrict org, __global const float *restrict dir,
                           __global const float *restrict tmin_a, __global const float *restrict tmax_a,
                           __global const uint2 *restrict nodes, __global const float4 *restrict tris,
                           __global const int *restrict tri_index, const float4 lo, const float4 hi,
                           const uint width,
                           __global float *t_out, __global int *prim_out,
                           __global float *u_out, __global float *v_out
#ifdef COUNTERS
                           , __global int *nodes_out, __global int *tris_out
#endif
) {
    if (get_global_id(0) >= n) return;
    const uint gid = ray_of(get_global_id(0), width);
    float t = INFINITY, u = 0.0f, v = 0.0f;
    int n_nodes = 0, n_tris = 0;
    const int ref = kd_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                nodes, tris, tri_index, lo.xyz, hi.xyz, 0, &t, &u, &v, &n_nodes, &n_tris);
    t_out[gid] = ref >= 0 ? t : INFINITY;
    prim_out[gid] = ref >= 0 ? tri_index[ref] : ref;   // -2 flags a stack overflow to the host
    u_out[gid] = ref >= 0 ? u : 0.0f;
    v_out[gid] = ref >= 0 ? v : 0.0f;
#ifdef COUNTERS
    nodes_out[gid] = n_nodes;
    tris_out[gid] = n_tris;
#endif
}

// occ_out: 1 = a hit with tmin <= t <= tmax, 0 = none, 2 = stack overflow (host raises).
__kernel void occluded_kd(const uint n, __global const float *restrict org, __global const float *restrict dir,
                          __global const float *restrict tmin_a, __global const float *restrict tmax_a,
                          __global const uint2 *restrict nodes, __global const float4 *restrict tris,
                          __global const int *restrict tri_index, const float4 lo, const float4 hi,
                          __global uchar *occ_out) {
    const uint gid = get_global_id(0);
    if (gid >= n) return;
    float t = INFINITY, u = 0.0f, v = 0.0f;
    int n_nodes = 0, n_tris = 0;
    const int ref = kd_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                nodes, tris, tri_index, lo.xyz, hi.xyz, 1, &t, &u, &v, &n_nodes, &n_tris);
    occ_out[gid] = ref >= 0 ? 1 : (ref == -2 ? 2 : 0);
}
