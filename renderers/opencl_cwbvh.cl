// raybench `opencl-cwbvh`: one work-item per ray through the compressed 8-wide BVH of
// renderers/_cwbvh.py (Ylitie, Karras & Laine 2017: 80-byte nodes, child boxes quantised to the
// parent's grid, octant-ordered traversal with a hit mask, a stack of node groups), on top of the
// triangle test of renderers/opencl.cl (prepended with -DRAYBENCH_TRIANGLE_ONLY; -D ROBUST there
// swaps in the watertight test on raw vertices).
//
// Node i is five uint4, nodes[5i .. 5i+4]:
//   w0 = (p.x, p.y, p.z as float bits, e.x | e.y << 8 | e.z << 16 | imask << 24)
//   w1 = (child_base, tri_base, meta[0..3], meta[4..7])
//   w2 = (q_lo_x[0..3], q_lo_x[4..7], q_lo_y[0..3], q_lo_y[4..7])
//   w3 = (q_lo_z[0..3], q_lo_z[4..7], q_hi_x[0..3], q_hi_x[4..7])
//   w4 = (q_hi_y[0..3], q_hi_y[4..7], q_hi_z[0..3], q_hi_z[4..7])
// byte k of a word is slot k (or k + 4). meta = a leaf slot's triangle count (0: interior or
// unused); imask bit s = slot s is interior.
//
// Box test (per child, per axis a, in the paper's form): t = q · S_a + A_a with S_a = step_a / d_a
// and A_a = (p_a − o_a) / d_a once per node: one fma per plane instead of dequantising the plane
// and repeating bvh-cpu's (plane − o) · (1/d). The fma form rounds differently, and a culled box
// that bvh-cpu visits would drop a hit, so both modes make it conservative: per node and axis,
// E_a = CW_EPS · (|A_a| + 255 |S_a|) bounds the rounding of any plane's t (and of bvh-cpu's own
// slab distance, and its robust 2γ₃ widening) with room to spare, and near planes use A_a − E_a,
// far planes A_a + E_a. The dequantised box contains the child's box (renderers/_cwbvh.py), so
// every box bvh-cpu's robust slab test visits is visited here.
//
// A direction component of 0: bvh-cpu's slab distances are then ±inf (the origin outside the
// slab: a miss; inside: no constraint) or NaN (on a plane: no constraint). Here 1/d becomes
// ±CW_BIG / max|d|: outside, both distances are of one sign and huge (a miss, or a visit, which
// is only extra work); inside, near <= 0 and far >= E_a >= CW_EPS · 255 |S_a|, at least
// CW_EPS · 2^100 times the node's extent over max|d|, past any hit unless the node is flat on
// that axis, and then its triangles lie in a plane that contains the ray, which no triangle
// test hits. Where the stand-in or a product overflows, the t's become NaN or ±inf of the
// permissive sign, and fmax / fmin (which return the other operand for a NaN) leave the axis
// unconstrained.
//
// Byte to float: as_float(0x4B000000 | b) − 2^23 is b exactly (an OR and an add); a conversion
// instruction (convert_float) runs at a quarter of the FP32 rate on NVIDIA GPUs.
//
// Traversal (the paper's loop, without its triangle postponing, which needs warp votes): at a
// node, hit interior slots set bit (slot ^ oct) of an 8-bit node mask, where oct = the ray's
// direction sign bits, so the highest bit is the child nearest the ray's entry corner (slot
// order of renderers/_cwbvh.py); hit leaf slots set bit slot of a leaf mask, and their
// triangles are tested at once. Then the highest node bit is entered; the rest of the mask (with
// the node's child_base and imask: a node group) is pushed when not empty. The stack holds one
// group per level at most: STACK_SIZE (define) = max depth + 2, every push checked, and an
// overflow reported as -2 (prim) / 2 (occluded) that the host raises.
//
// Closest hit: an equal-t hit replaces the closest one only with a lower triangle id (bvh-cpu's
// rule), so the answer is the lowest (t, prim) over the hit triangles in any visit order.
// FP_CONTRACT OFF (opencl.cl) keeps the triangle test's products from fusing; the box test's
// fma() calls are explicit.

#define CW_EPS (32.0f * 0x1p-24f)
#define CW_BIG 0x1p100f

#ifndef TILE_W
#define TILE_W 8
#define TILE_H 4
#endif

// work-item -> ray: camera rays (width > 0) in TILE_W x TILE_H pixel tiles, one per 32 items
// (opencl-bvh's order)
inline uint ray_of(const uint gid, const uint width) {
    if (width == 0u) return gid;
    const uint tile = gid / (TILE_W * TILE_H), k = gid % (TILE_W * TILE_H);
    const uint tiles_x = width / TILE_W;
    return ((tile / tiles_x) * TILE_H + k / TILE_W) * width + (tile % tiles_x) * TILE_W + k % TILE_W;
}

// byte k (0..3) of w as an exact float
inline float qbyte(const uint w, const uint k) {
    return as_float(((w >> (8u * k)) & 0xFFu) | 0x4B000000u) - 8388608.0f;
}

// Closest (any_hit = 0) or any (any_hit = 1) hit. Returns the leaf-order index of the triangle
// hit (>= 0), -1 for none, -2 on stack overflow; writes t, u, v of the hit.
int cw_traverse(const float3 o, const float3 d, const float tmin, const float tmax,
                __global const uint4 *restrict nodes, __global const float4 *restrict tris,
                __global const int *restrict tri_index, const int any_hit,
                float *t_out, float *u_out, float *v_out, int *n_nodes, int *n_tris) {
    RAY_SETUP
#ifdef ROBUST
    if (!wt_ok) return -1;  // zero or NaN direction: nothing to hit
#endif
    if (!(d.x != 0.0f || d.y != 0.0f || d.z != 0.0f)) return -1;  // zero direction: no triangle test can hit
    // A zero component's 1/d (±inf) would make every t of its axis NaN (inf − inf in the fma
    // form) and leave the axis unconstrained: correct but blind. A finite stand-in of the same
    // sign, CW_BIG / max|d|, keeps the parallel slab test (see the header for why it stays
    // conservative); where it overflows, the NaN case takes over.
    const float big = CW_BIG / fmax(fmax(fabs(d.x), fabs(d.y)), fabs(d.z));
    const float ix = d.x != 0.0f ? 1.0f / d.x : copysign(big, d.x);
    const float iy = d.y != 0.0f ? 1.0f / d.y : copysign(big, d.y);
    const float iz = d.z != 0.0f ? 1.0f / d.z : copysign(big, d.z);
    const uint oct = (ix < 0.0f ? 1u : 0u) | (iy < 0.0f ? 2u : 0u) | (iz < 0.0f ? 4u : 0u);
    float bt = tmax, bu = 0.0f, bv = 0.0f;
    int bj = -1, bp = -1;
    uint2 stack[STACK_SIZE];
    int sp = 0;
    uint cur = 0u;
    float t, u, v;
    while (1) {
        COUNT(*n_nodes);
        const uint4 w0 = nodes[5u * cur], w1 = nodes[5u * cur + 1u], w2 = nodes[5u * cur + 2u];
        const uint4 w3 = nodes[5u * cur + 3u], w4 = nodes[5u * cur + 4u];
        const float sx = as_float((w0.w & 0xFFu) << 23) * ix;
        const float sy = as_float(((w0.w >> 8) & 0xFFu) << 23) * iy;
        const float sz = as_float(((w0.w >> 16) & 0xFFu) << 23) * iz;
        const uint imask = w0.w >> 24;
        const float ax = (as_float(w0.x) - o.x) * ix;
        const float ay = (as_float(w0.y) - o.y) * iy;
        const float az = (as_float(w0.z) - o.z) * iz;
        const float ex = CW_EPS * (fabs(ax) + 255.0f * fabs(sx));
        const float ey = CW_EPS * (fabs(ay) + 255.0f * fabs(sy));
        const float ez = CW_EPS * (fabs(az) + 255.0f * fabs(sz));
        const float lx = ax - ex, hx = ax + ex, ly = ay - ey, hy = ay + ey, lz = az - ez, hz = az + ez;
        // near / far plane bytes per axis: hi planes are near for a negative direction
        const uint2 qlx = (uint2)(w2.x, w2.y), qly = (uint2)(w2.z, w2.w), qlz = (uint2)(w3.x, w3.y);
        const uint2 qhx = (uint2)(w3.z, w3.w), qhy = (uint2)(w4.x, w4.y), qhz = (uint2)(w4.z, w4.w);
        const uint2 nx = (oct & 1u) ? qhx : qlx, fx = (oct & 1u) ? qlx : qhx;
        const uint2 ny = (oct & 2u) ? qhy : qly, fy = (oct & 2u) ? qly : qhy;
        const uint2 nz = (oct & 4u) ? qhz : qlz, fz = (oct & 4u) ? qlz : qhz;
        uint node_bits = 0u, leaf_bits = 0u;
#pragma unroll
        for (uint s = 0u; s < 8u; ++s) {
            const uint k = s & 3u;
            const int hi = s >= 4u;
            const float tn = fmax(fmax(fmax(fma(qbyte(hi ? nx.y : nx.x, k), sx, lx),
                                            fma(qbyte(hi ? ny.y : ny.x, k), sy, ly)),
                                       fma(qbyte(hi ? nz.y : nz.x, k), sz, lz)), tmin);
            const float tf = fmin(fmin(fmin(fma(qbyte(hi ? fx.y : fx.x, k), sx, hx),
                                            fma(qbyte(hi ? fy.y : fy.x, k), sy, hy)),
                                       fma(qbyte(hi ? fz.y : fz.x, k), sz, hz)), bt);
            if (tn <= tf) {
                const uint count = ((hi ? w1.w : w1.z) >> (8u * k)) & 0xFFu;
                node_bits |= ((imask >> s) & 1u) << (s ^ oct);
                leaf_bits |= (count != 0u ? 1u : 0u) << s;
            }
        }
        if (leaf_bits) {
            // running byte sums of the counts: byte k of lo_sums = slots 0..k, of hi_sums = 0..k+4
            const uint lo_sums = w1.z * 0x01010101u;
            const uint hi_sums = w1.w * 0x01010101u + (lo_sums >> 24) * 0x01010101u;
            do {
                const uint s = 31u - clz(leaf_bits);
                leaf_bits &= ~(1u << s);
                const uint k = 8u * (s & 3u);
                const uint end = w1.y + ((((s >= 4u) ? hi_sums : lo_sums) >> k) & 0xFFu);
                const uint first = end - ((((s >= 4u) ? w1.w : w1.z) >> k) & 0xFFu);
#ifdef COUNTERS
                *n_tris += (int)(end - first);
#endif
                for (uint j = first; j < end; ++j) {
                    if (TRI_TEST(bt, j)) {
                        const int p = tri_index[j];
                        if (any_hit) {
                            *t_out = t; *u_out = u; *v_out = v;
                            return (int)j;
                        }
                        if (bp < 0 || t < bt || p < bp) {
                            bt = t; bu = u; bv = v; bp = p; bj = (int)j;
                        }
                    }
                }
            } while (leaf_bits);
        }
        uint base, bits;  // the node group to continue with: child_base, hit bits | imask << 8
        if (node_bits) {
            base = w1.x;
            bits = node_bits | (imask << 8);
        } else {
            if (sp == 0) break;
            const uint2 g = stack[--sp];
            base = g.x;
            bits = g.y;
        }
        const uint b = 31u - clz(bits & 0xFFu);
        bits &= ~(1u << b);
        if (bits & 0xFFu) {
            if (sp >= STACK_SIZE) return -2;
            stack[sp++] = (uint2)(base, bits);
        }
        const uint slot = b ^ oct;
        cur = base + popcount((bits >> 8) & ((1u << slot) - 1u));
    }
    *t_out = bt; *u_out = bu; *v_out = bv;
    return bj;
}

__kernel void intersect_cwbvh(const uint n, __global const float *restrict org, __global const float *restrict dir,
                              __global const float *restrict tmin_a, __global const float *restrict tmax_a,
                              __global const uint4 *restrict nodes, __global const float4 *restrict tris,
                              __global const int *restrict tri_index, const uint width,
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
    const int ref = cw_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                nodes, tris, tri_index, 0, &t, &u, &v, &n_nodes, &n_tris);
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
__kernel void occluded_cwbvh(const uint n, __global const float *restrict org, __global const float *restrict dir,
                             __global const float *restrict tmin_a, __global const float *restrict tmax_a,
                             __global const uint4 *restrict nodes, __global const float4 *restrict tris,
                             __global const int *restrict tri_index, __global uchar *occ_out) {
    const uint gid = get_global_id(0);
    if (gid >= n) return;
    float t, u, v;
    int n_nodes = 0, n_tris = 0;
    const int ref = cw_traverse(vload3(gid, org), vload3(gid, dir), tmin_a[gid], tmax_a[gid],
                                nodes, tris, tri_index, 1, &t, &u, &v, &n_nodes, &n_tris);
    occ_out[gid] = ref == -2 ? 2 : (ref >= 0 ? 1 : 0);
}
