/* splat.cl -- OpenCL entry points of the splat renderer.  All maths is in the
 * shared headers, so the CPU path (src/splat/render.cpp) computes the same
 * image.  Contraction is off so both compilers round the same way. */
#pragma OPENCL FP_CONTRACT OFF
#include "bokeh_splat.h"

/* Per-particle normalisation: nrm[i] is 1 for a valid particle on entry (0 for
 * an invalid one, which stays 0). */
__kernel void bk_norm(__constant const float* L, __global const float* geo,
                      __global float* nrm, int n) {
  int i = get_global_id(0);
  if (i >= n) return;
  if (nrm[i] == 0.0f) return;
  nrm[i] = bk_particle_norm(L, geo[4 * i], geo[4 * i + 1], geo[4 * i + 2], geo[4 * i + 3]);
}

__kernel void bk_gather(__constant const float* L, __global const float* col,
                        __global const float* geo, __global const float* nrm,
                        __global const int* lay, __global const float* bmax,
                        int pw, int ph, int pad, int width, int height, int nbx, int nby,
                        int rmax, int nlayers, __global float* out) {
  int ox = get_global_id(0), oy = get_global_id(1);
  if (ox >= width || oy >= height) return;
  float o[4];
  bk_gather_pixel(L, col, geo, nrm, lay, bmax, pw, ph, pad, nbx, nby, rmax, nlayers, ox, oy, o);
  int p = oy * width + ox;
  out[4 * p] = o[0];
  out[4 * p + 1] = o[1];
  out[4 * p + 2] = o[2];
  out[4 * p + 3] = o[3];
}

/* The memory-bound floor: read one float4 per pixel, write one. */
__kernel void bk_copy(__global const float4* in, __global float4* out, int n) {
  int i = get_global_id(0);
  if (i < n) out[i] = in[i];
}
