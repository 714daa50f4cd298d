/* bokeh_splat.h -- the splat renderer's per-pixel work, written once for the
 * OpenCL kernels and the C++ path (see bokeh_math.h for the conventions).
 *
 * Every input pixel is a particle: premultiplied colour + alpha (col, 4 floats),
 * geometry (geo: signed radius R in pixels, squeeze s, radial direction ex, ey),
 * a normalisation factor nrm (1 / the sum of its pixel weights, so it carries
 * exactly its pixel's energy; 0 for an invalid particle) and a depth layer.
 *
 * The sum over particles is evaluated as a gather: an output pixel visits the
 * 8x8 particle blocks that can reach its 16x16 tile (per-block maximum radius
 * culls the rest), then each particle of those blocks whose footprint holds the
 * pixel.  The visiting order is fixed, so the result is deterministic and the
 * same on both paths; no atomics are needed.
 *
 * Per layer l the pixel accumulates C_l (premultiplied rgb) and A_l (alpha
 * coverage).  Layers composite front to back (docs/renderer.md):
 *     P_l = C_l * min(1, 1/A_l),  alpha_l = min(A_l, 1),
 *     out = sum_l T_l P_l,  T_{l+1} = T_l (1 - alpha_l),
 * The particle grid is the frame padded on every side by `pad` particles that
 * repeat the edge pixels (colour and depth), so sprites near the border see a
 * continued scene rather than a hole.  Background hidden in the input behind a
 * nearer layer is not filled here (docs/renderer.md, "Known limits").
 */
#ifndef BOKEH_SPLAT_H
#define BOKEH_SPLAT_H

#include "bokeh_math.h"

#define BK_BLOCK 8
#define BK_TILE 16
#define BK_MAX_LAYERS 16
/* Sprites below this radius are normalised by the exact sum of their pixel
 * weights; above it the analytic integral is within 5e-4 of that sum (lattice
 * effects of the antialiased outline fall off with R; measured 5e-3 at R = 12,
 * 1.1e-3 at R = 32 for a bright rim). */
#define BK_NORM_EXACT_RADIUS 48.0f

/* Normalisation of one particle: 1 / sum of pixel weights over the footprint. */
BK_FN float bk_particle_norm(BK_CONST const float* L, float R, float s, float ex, float ey) {
  float aR = bk_fabs(R);
  if (aR <= 0.5f) return -1.0f; /* a point: its own pixel (bk_pixel_weight) */
  if (aR >= BK_NORM_EXACT_RADIUS) {
    BK_CONST const float* P = L + (R > 0.0f ? BK_L_FAR : BK_L_NEAR);
    return P[BK_P_NORM] / (R * R * s);
  }
  int h = bk_footprint(R);
  float sum = 0.0f;
  for (int j = -h; j <= h; ++j)
    for (int i = -h; i <= h; ++i) sum += bk_pixel_weight(L, (float)i, (float)j, R, s, ex, ey);
  /* a donut sprite smaller than its hole has no weight: treat it as a point */
  return sum > 1.0e-12f ? 1.0f / sum : -1.0f;
}

/* Composite the per-layer accumulators of one pixel into out[4]. */
BK_FN void bk_composite(const float* acc, int nlayers, float* out) {
  float T = 1.0f;
  float o0 = 0.0f, o1 = 0.0f, o2 = 0.0f, o3 = 0.0f;
  for (int l = 0; l < nlayers; ++l) {
    const float* a = acc + 4 * l;
    float A = a[3];
    if (A <= 0.0f && a[0] == 0.0f && a[1] == 0.0f && a[2] == 0.0f) continue;
    /* where sprites of one layer overlap to more than full coverage, take their mean */
    float k = A > 1.0f ? 1.0f / A : 1.0f;
    float al = A * k;
    o0 += T * a[0] * k;
    o1 += T * a[1] * k;
    o2 += T * a[2] * k;
    o3 += T * al;
    T *= 1.0f - al;
  }
  out[0] = o0;
  out[1] = o1;
  out[2] = o2;
  out[3] = o3;
}

/* One output pixel (ox, oy) of the frame.  Particles live on a grid of pw x ph
 * (the frame padded by `pad` on each side); bmax holds the largest footprint
 * half-size of each BK_BLOCK x BK_BLOCK particle block, nbx blocks per row;
 * rmax is the largest footprint overall. */
BK_FN void bk_gather_pixel(BK_CONST const float* L, BK_GLOBAL const float* col,
                           BK_GLOBAL const float* geo, BK_GLOBAL const float* nrm,
                           BK_GLOBAL const int* lay, BK_GLOBAL const float* bmax,
                           int pw, int ph, int pad, int nbx, int nby, int rmax, int nlayers,
                           int ox, int oy, float* out) {
  float acc[4 * BK_MAX_LAYERS];
  for (int i = 0; i < 4 * BK_MAX_LAYERS; ++i) acc[i] = 0.0f;
  /* this pixel on the particle grid */
  int gxp = ox + pad, gyp = oy + pad;
  /* the tile of this pixel: culling per tile keeps the loops uniform in a work-group */
  int tx0 = (ox / BK_TILE) * BK_TILE + pad, ty0 = (oy / BK_TILE) * BK_TILE + pad;
  int tx1 = tx0 + BK_TILE - 1, ty1 = ty0 + BK_TILE - 1;
  int bx0 = tx0 - rmax < 0 ? 0 : (tx0 - rmax) / BK_BLOCK;
  int by0 = ty0 - rmax < 0 ? 0 : (ty0 - rmax) / BK_BLOCK;
  int bx1 = (tx1 + rmax) / BK_BLOCK, by1 = (ty1 + rmax) / BK_BLOCK;
  if (bx1 > nbx - 1) bx1 = nbx - 1;
  if (by1 > nby - 1) by1 = nby - 1;
  for (int by = by0; by <= by1; ++by) {
    for (int bx = bx0; bx <= bx1; ++bx) {
      int reach = (int)bmax[by * nbx + bx];
      /* distance from this pixel to the block, per axis */
      int px0 = bx * BK_BLOCK, py0 = by * BK_BLOCK;
      int gx = gxp < px0 ? px0 - gxp : (gxp > px0 + BK_BLOCK - 1 ? gxp - px0 - BK_BLOCK + 1 : 0);
      int gy = gyp < py0 ? py0 - gyp : (gyp > py0 + BK_BLOCK - 1 ? gyp - py0 - BK_BLOCK + 1 : 0);
      if (gx > reach || gy > reach) continue;
      int jend = py0 + BK_BLOCK < ph ? py0 + BK_BLOCK : ph;
      int iend = px0 + BK_BLOCK < pw ? px0 + BK_BLOCK : pw;
      for (int iy = py0; iy < jend; ++iy) {
        for (int ix = px0; ix < iend; ++ix) {
          int p = iy * pw + ix;
          float n = nrm[p];
          if (n == 0.0f) continue;
          float R = geo[4 * p];
          int h = bk_footprint(R);
          int dxi = gxp - ix, dyi = gyp - iy;
          if (dxi > h || dxi < -h || dyi > h || dyi < -h) continue;
          float w;
          if (n < 0.0f) { /* a point */
            if (dxi != 0 || dyi != 0) continue;
            w = 1.0f;
          } else {
            /* image rows go down, camera y goes up */
            w = n * bk_pixel_weight(L, (float)dxi, (float)(-dyi), R, geo[4 * p + 1],
                                    geo[4 * p + 2], geo[4 * p + 3]);
          }
          if (w == 0.0f) continue;
          float* a = acc + 4 * lay[p];
          a[0] += w * col[4 * p];
          a[1] += w * col[4 * p + 1];
          a[2] += w * col[4 * p + 2];
          a[3] += w * col[4 * p + 3];
        }
      }
    }
  }
  bk_composite(acc, nlayers, out);
}

#endif /* BOKEH_SPLAT_H */
