/* splat.cl -- OpenCL entry points of the splat renderer.  All maths is in the
 * shared headers, so the CPU path (src/splat/render.cpp) computes the same
 * image.  Contraction is off so both compilers round the same way. */
#pragma OPENCL FP_CONTRACT OFF
#include "bokeh_splat.h"

/* Per-particle normalisation, BK_NORM_RUN particles per work-item. */
__kernel void bk_norm(__constant const float* L, __global const float* geo,
                      __global float* nrm, int n, float span_radius, int stamps) {
  int first = get_global_id(0) * BK_NORM_RUN;
  if (first >= n) return;
  bk_norm_run(L, geo, nrm, first, n - first < BK_NORM_RUN ? n - first : BK_NORM_RUN, span_radius, stamps);
}

/* Normalisation of coarse-level particles, BK_NORM_RUN per work-item. */
__kernel void bk_norm_lod(__constant const float* L, __global const float* geo, __global float* nrm, int n) {
  int first = get_global_id(0) * BK_NORM_RUN;
  if (first >= n) return;
  bk_norm_list(L, geo, nrm, first, n - first < BK_NORM_RUN ? n - first : BK_NORM_RUN);
}

/* The stripes of a launch, order[first .. first + count) (the host lists
 * them dearest first), are handed out by a counter (*next, 0 at the
 * launch): each work-item takes the next one when it has finished its last,
 * so the compute units stay busy however unevenly the work lies along the
 * frame (a CPU driver may give each thread a fixed run of work-items).
 * Which work-item draws a stripe, and when, changes nothing in the image: a
 * stripe writes only its own rows and sets its scratch before reading it. */
int bk_next_stripe(volatile __global int* next, int count) {
  int i = atomic_inc(next);
  return i < count ? i : -1;
}

/* Coarse-level tasks (bk_stripe_lod_task); scratch holds `per` floats per
 * work-item. */
__kernel void bk_stripes_lod(__constant const float* L, __global const float* col, __global const float* geo,
                             __global const float* pos, __global const float* nrm, __global const int* lay,
                             __global const int* rowstart, __global const int* rowmax,
                             __global const int* lvinfo, int nlevels, int sh, int per, int first_task,
                             int ntasks, __global float* scratch, __global float* lod, __global int* flags,
                             volatile __global int* next, __global const int* order) {
  __global float* D = scratch + (size_t)get_global_id(0) * (size_t)per;
  for (int i = bk_next_stripe(next, ntasks); i >= 0; i = bk_next_stripe(next, ntasks))
    bk_stripe_lod_task(L, col, geo, pos, nrm, lay, rowstart, rowmax, lvinfo, nlevels, order[first_task + i], sh, D,
                       lod, flags);
}

/* Output stripes of `sh` rows (handed out as above); scratch holds
 * bk_stripe_scratch floats per work-item. */
__kernel void bk_stripes(__constant const float* L, __global const float* col,
                         __global const float* geo, __global const float* nrm,
                         __global const int* lay, __global const int* rowmax,
                         int pw, int ph, int pad, int ngrids, int width, int height, int nslots,
                         int nlayers, int ncoarse, __global const int* lmeta, __global const float* lod,
                         __global const int* lodflags, int rmax, float span_radius, int stamps, int sh,
                         int first_stripe, int nstripes, __global float* scratch, __global float* out,
                         volatile __global int* next, __global const int* order) {
  __global float* D = scratch + get_global_id(0) * bk_stripe_scratch(nslots, sh, width, stamps);
  for (int i = bk_next_stripe(next, nstripes); i >= 0; i = bk_next_stripe(next, nstripes)) {
    int y0 = order[first_stripe + i] * sh;
    if (y0 < height)
      bk_stripe(L, col, geo, nrm, lay, rowmax, pw, ph, pad, ngrids, width, height, nslots, nlayers, ncoarse, lmeta,
                lod, lodflags, rmax, span_radius, stamps, y0, sh, D, out);
  }
}

/* The memory floor of a frame (bench_render): every input pixel (colour and
 * depth) read once, every output pixel written once, nothing else. */
__kernel void bk_memory_floor(__global const float4* rgba, __global const float* z, __global float4* out, int n) {
  int i = get_global_id(0);
  if (i >= n) return;
  out[i] = z[i] > 0.0f ? rgba[i] : (float4)(0.0f);
}
