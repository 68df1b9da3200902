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
// Node i is a leaf of no triangles (its word is exactly KD_LEAF | 0 << 2). Where a closest-hit
// ray reaches both children of a split and one is such a leaf, the traversal goes to the other
// alone: it neither pushes the empty one nor visits it and pops (an SAH tree's empty-space cuts
// make most of its leaves empty). Any-hit rays enter empty leaves as before: on a GPU the extra
// load of both child words at each such split cost shadow rays more than it saved them, while
// camera rays gained. Hits are unchanged: an empty leaf tests nothing. Not with COUNTERS, so node
// counts stay those of the plain traversal, which kd-cpu's one-ray path counts too.
#define KD_EMPTY(i) (nodes[i].y == KD_LEAF)
// The slab test's far distance is widened (GAMMA3: renderers/opencl.cl) so that a ray grazing the
// root box at a face or edge is not lost to rounding. The factor is 1 + 4 gamma(3), twice kd-cpu's
// 1 + 2 gamma(3) (both conservative): a hit within that margin of the root box's far side can
// differ between the two renderers.
#define KD_FAR_WIDEN (1.0f + 4.0f * GAMMA3)

#ifdef ROBUST
// Robust mode (-D ROBUST, with the watertight tri_hit from opencl.cl): every slab and split
// distance (p - o) * (1 / d) is within gamma(3) of the exact one, so it is moved outward,
// sign-aware by multiplication (+-inf stays infinite, NaN stays NaN): the root interval on both
// ends, the near child up to tp * KD_WUP, the far child from tp * KD_WDN. A hit on or near a
// split plane then lies in a visited interval. The factors are 1 +- 4 gamma(3), twice the
// 2 gamma(3) that kd-cpu's robust mode widens by (see KD_FAR_WIDEN).
#define KD_WUP (1.0f + 4.0f * GAMMA3)
#define KD_WDN (1.0f - 4.0f * GAMMA3)
#define KD_OUT_HI(x) ((x) >= 0.0f ? (x) * KD_WUP : (x) * KD_WDN)
#define KD_OUT_LO(x) ((x) >= 0.0f ? (x) * KD_WDN : (x) * KD_WUP)
// Pending nodes start no earlier than t1 * KD_WDN / KD_WUP; the cube of KD_WDN is below that
// by far more than the rounding of the product.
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
#ifndef COUNTERS
                if (!any_hit && KD_EMPTY(far)) { node = near; if (tp_hi < t1) t1 = tp_hi; continue; }
                if (!any_hit && KD_EMPTY(near)) { node = far; if (tp_lo > t0) t0 = tp_lo; continue; }
#endif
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
            const uint in_plane = da == 0.0f;
#ifndef COUNTERS
            // Both children reached, one an empty leaf: the other alone, with its interval.
            // (An in-plane ray has tp = t0, so its far interval is the whole one.)
            if (!any_hit && KD_EMPTY(far)) { node = near; if (!in_plane) t1 = tp; continue; }
            if (!any_hit && KD_EMPTY(near)) { node = far; t0 = tp; continue; }
#endif
            if (sp >= STACK_SIZE) return -2;
            // An in-plane ray gives both children the same interval, so while such an entry
            // is pending a hit in the near child does not rule out a closer one in the far
            // child: the early exit below waits until it is popped (flag in bit 31).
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

__kernel void intersect_kd(RAY_PARAMS,
                           __global const uint2 *restrict nodes, __global const float4 *restrict tris,
                           __global const int *restrict tri_index, const float4 lo, const float4 hi,
                           const uint width,
                           HIT_PARAMS) {
    if (get_global_id(0) >= n) return;
    const uint gid = ray_of(get_global_id(0), width);
    float t = INFINITY, u = 0.0f, v = 0.0f;
    int n_nodes = 0, n_tris = 0;
    const int ref = kd_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                nodes, tris, tri_index, lo.xyz, hi.xyz, 0, &t, &u, &v, &n_nodes, &n_tris);
    store_closest(gid, ref, t, u, v, tri_index, t_out, prim_out, u_out, v_out);
    STORE_COUNTERS(gid);
}

// occ_out: 1 = a hit with tmin <= t <= tmax, 0 = none, 2 = stack overflow (host raises).
__kernel void occluded_kd(RAY_PARAMS,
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

#ifdef PACKETS
// ---------------------------------------------------------------------------------------------
// CPU packet kernel (-D PACKETS; parameter `packets`, on by default for CPU devices): one
// work-item traces 16 rays together in float16 vectors, which PoCL maps onto the CPU's SIMD
// registers (it does not vectorise the divergent one-ray-per-work-item kernel across
// work-items). The same algorithm, operation for operation, as kd-cpu's _trace_packet
// (renderers/kd_cpu.py, where the reasons are written down): lanes keep their own intervals, the
// packet visits a node if any lane does, a leaf's triangles are tested against all 16 lanes,
// and a packet whose active lanes disagree on a split's near / far order (or has an origin on a
// split plane) is traced lane by lane with kd_traverse instead. Packets are 4 x 4 pixel tiles
// of camera rays (width > 0, ragged at the right and bottom edges), else 16 consecutive rays.
#define PK_TILE 4

// 1: done, hits in *bt.. ; 0: lanes disagree (nothing decided); -2: stack overflow.
int kd_packet(const int *lane, __global const float *restrict org, __global const float *restrict dir,
              __global const float *restrict tmin_a, __global const float *restrict tmax_a,
              __global const uint2 *restrict nodes, __global const float4 *restrict tris,
              __global const int *restrict tri_index, const float3 lo, const float3 hi,
              float16 *bt_out, float16 *bu_out, float16 *bv_out, int16 *bp_out) {
    float a_o[3][16], a_d[3][16], a_i[3][16], a_t0[16], a_t1[16], a_tmin[16], a_bt[16];
    int alive = 0;
    for (int k = 0; k < 16; ++k) {
        float t0 = INFINITY, t1 = -INFINITY, bt0 = 0.0f, tmn = 0.0f;
        const int r = lane[k];
        for (int a = 0; a < 3; ++a) { a_o[a][k] = 0.0f; a_d[a][k] = 0.0f; a_i[a][k] = 0.0f; }
        if (r >= 0) {
            int ok = 1;
            t0 = tmin_a[r];
            t1 = tmax_a[r];
            tmn = t0;
            bt0 = t1;
            for (int a = 0; a < 3; ++a) {
                const float oa = org[3 * r + a], da = dir[3 * r + a], inv = 1.0f / da;
                const float la = a == 0 ? lo.x : (a == 1 ? lo.y : lo.z);
                const float ha = a == 0 ? hi.x : (a == 1 ? hi.y : hi.z);
                a_o[a][k] = oa; a_d[a][k] = da; a_i[a][k] = inv;
                if (da == 0.0f) {
                    if (oa < la || oa > ha) ok = 0;
                } else {
                    float ta = (la - oa) * inv, tb = (ha - oa) * inv;
                    if (ta > tb) { const float tc = ta; ta = tb; tb = tc; }
                    tb = tb * KD_FAR_WIDEN;
                    if (ta > t0) t0 = ta;
                    if (tb < t1) t1 = tb;
                }
            }
            if (!ok || !(t0 <= t1)) { t0 = INFINITY; t1 = -INFINITY; } else ++alive;
        }
        a_t0[k] = t0; a_t1[k] = t1; a_tmin[k] = tmn; a_bt[k] = bt0;
    }
    const float16 ox = vload16(0, a_o[0]), oy = vload16(0, a_o[1]), oz = vload16(0, a_o[2]);
    const float16 dx = vload16(0, a_d[0]), dy = vload16(0, a_d[1]), dz = vload16(0, a_d[2]);
    const float16 ix = vload16(0, a_i[0]), iy = vload16(0, a_i[1]), iz = vload16(0, a_i[2]);
    const float16 tmn = vload16(0, a_tmin);
    float16 t0 = vload16(0, a_t0), t1 = vload16(0, a_t1), bt = vload16(0, a_bt);
    float16 bu = (float16)(0.0f), bv = (float16)(0.0f);
    int16 bp = (int16)(-1);
    const float16 PINF = (float16)(INFINITY), NINF = (float16)(-INFINITY);
    uint st_node[STACK_SIZE];
    float16 st_a[STACK_SIZE], st_b[STACK_SIZE], st_c[STACK_SIZE];
    uint node = 0;
    int sp = alive ? 0 : -1;   // -1: straight to the output
    while (sp >= 0) {
        const uint2 nd = nodes[node];
        const uint ax = nd.y & 3u;
        if (ax != KD_LEAF) {
            const float s = as_float(nd.x);
            const float16 oa = ax == 0u ? ox : (ax == 1u ? oy : oz);
            const float16 ia = ax == 0u ? ix : (ax == 1u ? iy : iz);
            const float16 tp = (s - oa) * ia;
            const float16 c = select(PINF, tp, tp > 0.0f);
            const float16 nt1 = select(t1, c, c < t1);    // min(t1, c)
            const float16 ft0 = select(t0, c, c > t0);    // max(t0, c)
            const int16 act = t0 <= t1;
            const int any_lt = any(act & (oa < s)), any_ge = any(act & (oa >= s));
            if (any(act & (oa == s)) || (any_lt && any_ge)) return 0;
            const int any_near = any(t0 <= nt1), any_far = any(ft0 <= t1);
            const uint below = node + 1u, above = nd.y >> 2;
            const uint first = any_lt ? below : above, second = any_lt ? above : below;
            // an empty leaf is not entered (KD_EMPTY; kd-cpu's packets do the same); a packet
            // that reaches neither child goes on to its next stack entry
            const int go_near = any_near && !KD_EMPTY(first);
            const int go_far = any_far && !KD_EMPTY(second);
            if (go_near) {
                if (go_far) {
                    if (sp >= STACK_SIZE) return -2;
                    st_node[sp] = second;
                    st_a[sp] = ft0;
                    st_b[sp] = t1;
                    st_c[sp] = select(NINF, c, c >= t0);   // pruning bound (-inf: never)
                    ++sp;
                }
                t1 = nt1;
                node = first;
                continue;
            }
            if (go_far) {
                t0 = ft0;   // far child only: every active lane descends straight into it
                node = second;
                continue;
            }
        } else {
            // leaf: every triangle against every lane
            const int16 act = t0 <= t1;
            const uint start = nd.x, count = nd.y >> 2;
            for (uint j = start; j < start + count; ++j) {
                const float4 p0 = tris[3 * j], e1 = tris[3 * j + 1], e2 = tris[3 * j + 2];
                const int p = tri_index[j];
                const float16 px = dy * e2.z - dz * e2.y;
                const float16 py = dz * e2.x - dx * e2.z;
                const float16 pz = dx * e2.y - dy * e2.x;
                const float16 det = e1.x * px + e1.y * py + e1.z * pz;
                const int16 nonzero = det != 0.0f;
                const float16 inv = 1.0f / select((float16)(1.0f), det, nonzero);
                const float16 tx = ox - p0.x, ty = oy - p0.y, tz = oz - p0.z;
                const float16 u = (tx * px + ty * py + tz * pz) * inv;
                const float16 qx = ty * e1.z - tz * e1.y;
                const float16 qy = tz * e1.x - tx * e1.z;
                const float16 qz = tx * e1.y - ty * e1.x;
                const float16 v = (dx * qx + dy * qy + dz * qz) * inv;
                const float16 t = (e2.x * qx + e2.y * qy + e2.z * qz) * inv;
                const int16 upd = act & nonzero & (u >= 0.0f) & (u <= 1.0f) & (v >= 0.0f) & (u + v <= 1.0f)
                                  & (t >= tmn) & (t <= bt) & ((bp < 0) | (t < bt) | ((int16)(p) < bp));
                bt = select(bt, t, upd);
                bu = select(bu, u, upd);
                bv = select(bv, v, upd);
                bp = select(bp, (int16)(p), upd);
            }
        }
        // pop; a lane skips the entry where the single-ray path would
        while (1) {
            if (sp == 0) { sp = -1; break; }
            --sp;
            const float16 a = st_a[sp], b = st_b[sp];
            const int16 prune = (bp >= 0) & (bt < st_c[sp]);
            t0 = select(a, PINF, prune);
            t1 = select(b, NINF, prune);
            if (any(~prune & (a <= b))) { node = st_node[sp]; break; }
        }
    }
    *bt_out = bt; *bu_out = bu; *bv_out = bv; *bp_out = bp;
    return 1;
}

__kernel void intersect_kd_packet(RAY_PARAMS,
                                  __global const uint2 *restrict nodes, __global const float4 *restrict tris,
                                  __global const int *restrict tri_index, const float4 lo, const float4 hi,
                                  const uint width, const uint n_packets,
                                  __global float *t_out, __global int *prim_out,
                                  __global float *u_out, __global float *v_out) {
    const uint q = get_global_id(0);
    if (q >= n_packets) return;
    int lane[16];
    if (width == 0u) {
        for (int k = 0; k < 16; ++k) lane[k] = q * 16u + k < n ? (int)(q * 16u + k) : -1;
    } else {
        const uint height = n / width, tiles_x = (width + PK_TILE - 1) / PK_TILE;
        const uint row0 = (q / tiles_x) * PK_TILE, col0 = (q % tiles_x) * PK_TILE;
        for (int k = 0; k < 16; ++k) {
            const uint row = row0 + k / PK_TILE, col = col0 + k % PK_TILE;
            lane[k] = (row < height && col < width) ? (int)(row * width + col) : -1;
        }
    }
    float16 bt, bu, bv;
    int16 bp;
    const int res = kd_packet(lane, org, dir, tmin_a, tmax_a, nodes, tris, tri_index, lo.xyz, hi.xyz,
                              &bt, &bu, &bv, &bp);
    float a_t[16], a_u[16], a_v[16];
    int a_p[16];
    if (res == 1) {
        vstore16(bt, 0, a_t); vstore16(bu, 0, a_u); vstore16(bv, 0, a_v); vstore16(bp, 0, a_p);
    }
    for (int k = 0; k < 16; ++k) {
        const int r = lane[k];
        if (r < 0) continue;
        if (res == 1) {
            const int hit = a_p[k] >= 0;
            t_out[r] = hit ? a_t[k] : INFINITY;
            prim_out[r] = hit ? a_p[k] : -1;
            u_out[r] = hit ? a_u[k] : 0.0f;
            v_out[r] = hit ? a_v[k] : 0.0f;
        } else if (res == -2) {
            prim_out[r] = -2;   // stack overflow: the host raises
        } else {
            float t = INFINITY, u = 0.0f, v = 0.0f;
            int n_nodes = 0, n_tris = 0;
            const int ref = kd_traverse(vload3(r, org), vload3(r, dir), tmin_a[r], tmax_a[r],
                                        nodes, tris, tri_index, lo.xyz, hi.xyz, 0, &t, &u, &v, &n_nodes, &n_tris);
            store_closest(r, ref, t, u, v, tri_index, t_out, prim_out, u_out, v_out);
        }
    }
}
#endif  // PACKETS
