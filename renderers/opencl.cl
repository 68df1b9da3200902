// raybench `opencl`: brute-force ray casting, one work-item per ray (the paper's "GPU" row).
//
// The triangle test, the tile order of camera rays (ray_of) and the writing of a closest hit
// (store_closest) are also used by the tree kernels (opencl-kd, opencl-bvh, opencl-cwbvh),
// which prepend this file with -DRAYBENCH_TRIANGLE_ONLY so that only that shared part of it is
// compiled there, without the brute-force kernels.
// -D ROBUST swaps Möller–Trumbore for the watertight test (triangles then [p0, p1, p2]).
//
// Triangles: three float4 per triangle, [p0, e1 = p1 - p0, e2 = p2 - p0] (w unused), so each
// triangle is three aligned 16-byte loads and no per-test subtraction.
// Rays: structure of arrays, origins/directions as packed float triples (vload3).
//
// IEEE semantics on purpose: no fast-math, no FMA contraction, so that the NaN-rejecting
// comparisons hold and results match the float32 numba renderers (renderers/_numba_tri.py)
// operation for operation.
#pragma OPENCL FP_CONTRACT OFF

// pbrt's gamma(3) = 3u / (1 - 3u), u = 2^-24: a slab or split distance (p - o) * (1 / d) is three
// float32 roundings away from the exact one, so within a relative gamma(3) of it. The OpenCL
// kernels' one definition (the numba kernels' is in renderers/_lanes.py): this file is prepended
// to opencl-kd's and opencl-bvh's, which widen their slab distances by multiples of it.
#define GAMMA3 ((3.0f * 0x1p-24f) / (1.0f - 3.0f * 0x1p-24f))

#ifdef COUNTERS
#define COUNT(x) ((x)++)
#else
#define COUNT(x)
#endif

#ifdef ROBUST
// Robust mode (-D ROBUST): the watertight test of Woop, Benthin & Wald (JCGT 2013), the same
// operations in the same order as renderers/_watertight.py. Triangles are raw vertices
// [p0, p1, p2] (a precomputed edge is rounded differently in the two triangles sharing it).
// The ray is sheared so that it becomes the +z axis of its dominant component; a shared vertex
// goes through identical operations in every triangle, and an edge function evaluated from the
// other side is exactly its negation, so a ray cannot pass between two triangles. FP_CONTRACT
// OFF above keeps a*b - c*d from becoming an FMA, which would break that antisymmetry.
#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
// Per-ray shear constants, computed once per ray (RAY_SETUP below) rather than per test.
typedef struct { int kx, ky, kz; float sx, sy, sz; } WtRay;

int wt_setup(float dx, float dy, float dz, WtRay *r) {
    const float ax = fabs(dx), ay = fabs(dy), az = fabs(dz);
    if (!(ax > 0.0f || ay > 0.0f || az > 0.0f)) return 0;  // zero (or NaN) direction
    int kz = 0;
    if (ay > ax) { kz = 1; if (az > ay) kz = 2; }
    else if (az > ax) kz = 2;
    int kx = kz + 1 == 3 ? 0 : kz + 1;
    int ky = kx + 1 == 3 ? 0 : kx + 1;
    const float d[3] = {dx, dy, dz};
    const float dkz = d[kz];
    if (dkz < 0.0f) { const int k = kx; kx = ky; ky = k; }  // keep the winding
    r->kx = kx;
    r->ky = ky;
    r->kz = kz;
    r->sx = d[kx] / dkz;
    r->sy = d[ky] / dkz;
    r->sz = 1.0f / dkz;
    return 1;
}

int tri_hit_wt(float ox, float oy, float oz, const WtRay *r, float tmin, float tmax,
               __global const float4 *restrict tri, uint i, float *t_out, float *u_out, float *v_out) {
    const int kx = r->kx, ky = r->ky, kz = r->kz;
    const float sx = r->sx, sy = r->sy, sz = r->sz;
    const float4 p0 = tri[3 * i], p1 = tri[3 * i + 1], p2 = tri[3 * i + 2];
    const float a[3] = {p0.x - ox, p0.y - oy, p0.z - oz};
    const float b[3] = {p1.x - ox, p1.y - oy, p1.z - oz};
    const float c[3] = {p2.x - ox, p2.y - oy, p2.z - oz};
    const float akz = a[kz], bkz = b[kz], ckz = c[kz];
    const float axs = a[kx] - sx * akz, ays = a[ky] - sy * akz;
    const float bxs = b[kx] - sx * bkz, bys = b[ky] - sy * bkz;
    const float cxs = c[kx] - sx * ckz, cys = c[ky] - sy * ckz;
    float U = cxs * bys - cys * bxs;
    float V = axs * cys - ays * cxs;
    float W = bxs * ays - bys * axs;
#ifdef cl_khr_fp64
    if (U == 0.0f || V == 0.0f || W == 0.0f) {  // products of floats are exact in double
        U = (float)((double)cxs * (double)bys - (double)cys * (double)bxs);
        V = (float)((double)axs * (double)cys - (double)ays * (double)cxs);
        W = (float)((double)bxs * (double)ays - (double)bys * (double)axs);
    }
#endif
    if ((U < 0.0f || V < 0.0f || W < 0.0f) && (U > 0.0f || V > 0.0f || W > 0.0f)) return 0;
    const float det = U + V + W;
    if (!(det != 0.0f)) return 0;
    const float T = U * (sz * akz) + V * (sz * bkz) + W * (sz * ckz);
    const float inv = 1.0f / det;
    const float t = T * inv;
    if (!(t >= tmin && t <= tmax)) return 0;
    *t_out = t;
    *u_out = V * inv;
    *v_out = W * inv;
    return 1;
}

// The Möller–Trumbore-shaped call (setup per test), for callers that do not hoist it.
int tri_hit(float ox, float oy, float oz, float dx, float dy, float dz, float tmin, float tmax,
            __global const float4 *restrict tri, uint i, float *t_out, float *u_out, float *v_out) {
    WtRay r;
    if (!wt_setup(dx, dy, dz, &r)) return 0;
    return tri_hit_wt(ox, oy, oz, &r, tmin, tmax, tri, i, t_out, u_out, v_out);
}
// RAY_SETUP after `o` and `d` are loaded; TRI_TEST(tmax, i) then tests triangle i into t, u, v.
#define RAY_SETUP WtRay wt_ray; const int wt_ok = wt_setup(d.x, d.y, d.z, &wt_ray);
#define TRI_TEST(tmax_, i_) (wt_ok && tri_hit_wt(o.x, o.y, o.z, &wt_ray, tmin, (tmax_), tris, (i_), &t, &u, &v))
#else
// Möller–Trumbore, float32. Returns 1 and writes t, u, v on a hit with tmin <= t <= tmax.
// Every rejection is written `!(lo <= x && x <= hi)`, so a NaN (a determinant that underflows
// to a subnormal makes 1/det infinite, and 0 * inf is NaN) rejects instead of slipping through.
// (Plain functions, not `inline`: C99 inline semantics give no external definition, and a
// compiler that declines to inline would fail to link.)
int tri_hit(float ox, float oy, float oz, float dx, float dy, float dz, float tmin, float tmax,
            __global const float4 *restrict tri, uint i, float *t_out, float *u_out, float *v_out) {
    const float4 p0 = tri[3 * i];
    const float4 e1 = tri[3 * i + 1];
    const float4 e2 = tri[3 * i + 2];
    // pvec = d x e2, written out so the operation order matches _numba_tri.py
    const float px = dy * e2.z - dz * e2.y;
    const float py = dz * e2.x - dx * e2.z;
    const float pz = dx * e2.y - dy * e2.x;
    const float det = e1.x * px + e1.y * py + e1.z * pz;
    if (det == 0.0f) return 0;
    const float inv = 1.0f / det;
    const float tx = ox - p0.x;
    const float ty = oy - p0.y;
    const float tz = oz - p0.z;
    const float u = (tx * px + ty * py + tz * pz) * inv;
    if (!(u >= 0.0f && u <= 1.0f)) return 0;
    // qvec = tvec x e1
    const float qx = ty * e1.z - tz * e1.y;
    const float qy = tz * e1.x - tx * e1.z;
    const float qz = tx * e1.y - ty * e1.x;
    const float v = (dx * qx + dy * qy + dz * qz) * inv;
    if (!(v >= 0.0f && u + v <= 1.0f)) return 0;
    const float t = (e2.x * qx + e2.y * qy + e2.z * qz) * inv;
    if (!(t >= tmin && t <= tmax)) return 0;
    *t_out = t;
    *u_out = u;
    *v_out = v;
    return 1;
}
#define RAY_SETUP
#define TRI_TEST(tmax_, i_) tri_hit(o.x, o.y, o.z, d.x, d.y, d.z, tmin, (tmax_), tris, (i_), &t, &u, &v)
#endif  // ROBUST

// What the tree kernels (opencl-kd, opencl-bvh, opencl-cwbvh) share besides the triangle test.
//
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

// A BVH leaf, triangles [first, end) in leaf order (ids tri_index[j]), each tested up to the
// closest hit so far, bt: the leaf loop of opencl-bvh's and opencl-cwbvh's traversal functions,
// in their names (the ray and tris for TRI_TEST, tri_index, any_hit, the outputs t_out, u_out,
// v_out, the best hit bt, bu, bv, bp and its leaf-order index bj, and t, u, v). Closest hit: an
// equal-t hit replaces the closest one only with a lower triangle id (bvh-cpu's rule), so the
// answer is the lowest (t, prim) over the leaves in any visiting order. Any hit: the function
// returns j at the first hit, its t, u, v written out.
#define BVH_LEAF_HITS(first, end)                         \
    for (uint j = (first); j < (end); ++j) {               \
        if (TRI_TEST(bt, j)) {                             \
            const int p = tri_index[j];                    \
            if (any_hit) {                                 \
                *t_out = t; *u_out = u; *v_out = v;        \
                return (int)j;                             \
            }                                              \
            if (bp < 0 || t < bt || p < bp) {              \
                bt = t; bu = u; bv = v; bp = p; bj = (int)j; \
            }                                              \
        }                                                  \
    }

// Parameter lists of the tree kernels: the rays (n of them, structure of arrays), and a
// closest-hit kernel's outputs, with COUNTERS also the nodes visited and triangles tested per
// ray, which STORE_COUNTERS writes from the kernel's n_nodes and n_tris.
#define RAY_PARAMS const uint n, __global const float *restrict org, __global const float *restrict dir, \
                   __global const float *restrict tmin_a, __global const float *restrict tmax_a
#ifdef COUNTERS
#define HIT_PARAMS __global float *t_out, __global int *prim_out, __global float *u_out, __global float *v_out, \
                   __global int *nodes_out, __global int *tris_out
#define STORE_COUNTERS(gid) do { nodes_out[gid] = n_nodes; tris_out[gid] = n_tris; } while (0)
#else
#define HIT_PARAMS __global float *t_out, __global int *prim_out, __global float *u_out, __global float *v_out
#define STORE_COUNTERS(gid) do { } while (0)
#endif

// Ray gid's closest hit from a traversal's answer: ref >= 0 is the leaf-order index of the
// triangle hit (its id tri_index[ref]) with t, u, v, -1 no hit, -2 a stack overflow, stored as
// prim -2 for the host to raise.
inline void store_closest(const uint gid, const int ref, const float t, const float u, const float v,
                          __global const int *restrict tri_index, __global float *t_out,
                          __global int *prim_out, __global float *u_out, __global float *v_out) {
    t_out[gid] = ref >= 0 ? t : INFINITY;
    prim_out[gid] = ref >= 0 ? tri_index[ref] : ref;
    u_out[gid] = ref >= 0 ? u : 0.0f;
    v_out[gid] = ref >= 0 ? v : 0.0f;
}

#ifndef RAYBENCH_TRIANGLE_ONLY

// Closest hit over all m triangles. Ties in t keep the lowest triangle index (first found).
__kernel void intersect_brute(const uint n, __global const float *restrict org, __global const float *restrict dir,
                              __global const float *restrict tmin_a, __global const float *restrict tmax_a,
                              __global const float4 *restrict tris, const uint m,
                              __global float *t_out, __global int *prim_out,
                              __global float *u_out, __global float *v_out
#ifdef COUNTERS
                              , __global int *tris_out
#endif
) {
    const uint gid = get_global_id(0);
    if (gid >= n) return;
    const float3 o = vload3(gid, org);
    const float3 d = vload3(gid, dir);
    const float tmin = tmin_a[gid];
    float best = tmax_a[gid];
    int prim = -1;
    float bu = 0.0f, bv = 0.0f;
    int ntris = 0;
    RAY_SETUP
    for (uint i = 0; i < m; ++i) {
        float t, u, v;
        COUNT(ntris);
        if (TRI_TEST(best, i) && (prim < 0 || t < best)) {
            best = t;
            prim = (int)i;
            bu = u;
            bv = v;
        }
    }
    t_out[gid] = prim >= 0 ? best : INFINITY;
    prim_out[gid] = prim;
    u_out[gid] = bu;
    v_out[gid] = bv;
#ifdef COUNTERS
    tris_out[gid] = ntris;
#endif
}

// Any hit with tmin <= t <= tmax: stops at the first.
__kernel void occluded_brute(const uint n, __global const float *restrict org, __global const float *restrict dir,
                             __global const float *restrict tmin_a, __global const float *restrict tmax_a,
                             __global const float4 *restrict tris, const uint m, __global uchar *occ_out) {
    const uint gid = get_global_id(0);
    if (gid >= n) return;
    const float3 o = vload3(gid, org);
    const float3 d = vload3(gid, dir);
    const float tmin = tmin_a[gid];
    const float tmax = tmax_a[gid];
    uchar occ = 0;
    RAY_SETUP
    for (uint i = 0; i < m; ++i) {
        float t, u, v;
        if (TRI_TEST(tmax, i)) {
            occ = 1;
            break;
        }
    }
    occ_out[gid] = occ;
}

#endif  // RAYBENCH_TRIANGLE_ONLY
