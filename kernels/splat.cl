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

/* One work-item per stripe of a coarse level, stripes first_stripe + id;
 * scratch holds bk_stripe_scratch floats per work-item (no stamps); the
 * level's layer images start at out + obase. */
__kernel void bk_stripes_lod(__constant const float* L, __global const float* col, __global const float* geo,
                             __global const float* pos, __global const float* nrm, __global const int* lay,
                             __global const int* rowstart, __global const int* rowmax, int nrows, int roff,
                             int width, int height, int nslots, int rmax, float scale, int sh,
                             int first_stripe, int nstripes, __global float* scratch, __global float* out,
                             int obase, __global int* flags, int fbase) {
  int id = get_global_id(0);
  if (id >= nstripes) return;
  int y0 = (first_stripe + id) * sh;
  if (y0 >= height) return;
  __global float* D = scratch + id * bk_stripe_scratch(nslots, sh, width, 0);
  bk_stripe_lod(L, col, geo, pos, nrm, lay, rowstart, rowmax, nrows, roff, width, height, nslots, rmax, scale,
                y0, sh, D, out + obase, flags + fbase);
}

/* One work-item per output stripe of `sh` rows, stripes first_stripe + id;
 * scratch holds bk_stripe_scratch floats per work-item. */
__kernel void bk_stripes(__constant const float* L, __global const float* col,
                         __global const float* geo, __global const float* nrm,
                         __global const int* lay, __global const int* rowmax,
                         int pw, int ph, int pad, int ngrids, int width, int height, int nslots,
                         int nlayers, int ncoarse, __global const int* lmeta, __global const float* lod,
                         __global const int* lodflags, int rmax, float span_radius, int stamps, int sh,
                         int first_stripe, int nstripes, __global float* scratch, __global float* out) {
  int id = get_global_id(0);
  if (id >= nstripes) return;
  int y0 = (first_stripe + id) * sh;
  if (y0 >= height) return;
  __global float* D = scratch + id * bk_stripe_scratch(nslots, sh, width, stamps);
  bk_stripe(L, col, geo, nrm, lay, rowmax, pw, ph, pad, ngrids, width, height, nslots, nlayers, ncoarse, lmeta, lod, lodflags,
            rmax, span_radius, stamps, y0, sh, D, out);
}

/* The memory floor of a frame (bench_render): every input pixel (colour and
 * depth) read once, every output pixel written once, nothing else. */
__kernel void bk_memory_floor(__global const float4* rgba, __global const float* z, __global float4* out, int n) {
  int i = get_global_id(0);
  if (i >= n) return;
  out[i] = z[i] > 0.0f ? rgba[i] : (float4)(0.0f);
}
