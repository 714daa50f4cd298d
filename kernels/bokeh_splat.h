/* bokeh_splat.h -- the splat renderer's per-pixel work, written once for the
 * OpenCL kernels and the C++ path (see bokeh_math.h for the conventions).
 *
 * Every input pixel is a particle: premultiplied colour + alpha (col, 4 floats),
 * geometry (geo: signed radius R in pixels, squeeze s, radial direction ex, ey),
 * a normalisation factor nrm (1 / the sum of its pixel weights, so it carries
 * exactly its pixel's energy; 0 for an invalid particle) and a depth layer.
 *
 * The sum over particles is evaluated per output stripe (bk_stripe below): a
 * stripe is owned by one work-item, visits the particles that can reach it in
 * a fixed order and adds their sprites into difference rows, so the result is
 * deterministic and the same on both paths; no float atomics are needed
 * (on OpenCL an int counter only hands the stripes out, splat.cl).
 *
 * Per layer l the pixel accumulates C_l (premultiplied rgb) and A_l (alpha
 * coverage).  Layers composite front to back (docs/renderer.md):
 *     P_l = C_l * min(1, 1/A_l),  alpha_l = min(A_l, 1),
 *     out = sum_l T_l P_l,  T_{l+1} = T_l (1 - alpha_l),
 * The particle grid is the frame padded on every side by `pad` particles that
 * repeat the edge pixels (colour and depth), so sprites near the border see a
 * continued scene rather than a hole; a second grid holds the hidden-background
 * particles and the far parts of split edge pixels (src/splat/render.cpp).
 */
#ifndef BOKEH_SPLAT_H
#define BOKEH_SPLAT_H

#include "bokeh_math.h"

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

/* One layer of a pixel's front-to-back composite: its accumulated colour and
 * coverage a[4] over what is in front, o[4] (the composite so far) and *T
 * (the transmittance so far; 1 and o = 0 before the first layer). */
BK_FN void bk_composite_step(BK_GLOBAL const float* a, BK_GLOBAL float* T, BK_GLOBAL float* o) {
  float A = a[3];
  if (A <= 0.0f && a[0] == 0.0f && a[1] == 0.0f && a[2] == 0.0f) return;
  /* where sprites of one layer overlap to more than full coverage, take their mean */
  float k = A > 1.0f ? 1.0f / A : 1.0f;
  float al = A * k;
  al = al < 0.0f ? 0.0f : al; /* rounding in the row sums */
  float t = *T;
  o[0] += t * a[0] * k;
  o[1] += t * a[1] * k;
  o[2] += t * a[2] * k;
  o[3] += t * al;
  *T = t * (1.0f - al);
}

/* ---------------------------------------------------------------------------
 * Stripe renderer.  An output stripe of `sh` rows is owned by one work-item
 * (one CPU task) at a time, so no float atomics are needed and the result is
 * deterministic.
 * Every particle whose footprint meets the stripe adds its sprite, row by
 * row, into a per-layer difference buffer D (row length width + 1, 4
 * channels); a prefix sum along each row then gives the layer's colour and
 * coverage, and the layers composite front to back.
 *
 * A sprite is added one of two ways:
 *   direct: every pixel's weight from bk_pixel_weight (exact; sprites below
 *           `span_radius`, and all of them on the exact path);
 *   spans:  the outline as a convex polygon, the profile as nested flat rings
 *           (Lens block BK_L_OUT / BK_L_R*); each ring, integrated exactly
 *           over each pixel row, gives the row one span whose two ends get
 *           fractional coverage, four writes per span.  Cost O(R * rings)
 *           instead of O(R^2); normalisation O(1) (bk_span_area).  Below
 *           BK_STAMP_RMAX at full resolution the spans come from cached
 *           stamps of them ("Stamps" below).
 * -------------------------------------------------------------------------*/

/* Adds value v over the continuous span [a, b] of a difference row (pixel i
 * covers [i - 0.5, i + 0.5]); coverage at the two ends is fractional.  ch:
 * floats per entry, 4 (colour c) or 1 (a stamp: channel 0 of c only). */
BK_FN_INLINE void bk_span_add(BK_GLOBAL float* D, int width, float a, float b, bk_float4 c, float v, int ch) {
  if (a < -0.5f) a = -0.5f;
  if (b > (float)width - 0.5f) b = (float)width - 0.5f;
  if (!(b > a)) return;
  /* a, b >= -0.5 here, so truncation is floor */
  int il = (int)(a + 0.5f), ir = (int)(b + 0.5f);
  if (ir > width - 1) ir = width - 1;
  float w0, w1, w2, w3; /* added at il, il + 1, ir, ir + 1 */
  if (il == ir) {
    w0 = (b - a) * v;
    w1 = 0.0f;
    w2 = 0.0f;
    w3 = -w0;
  } else {
    float fl = ((float)il + 0.5f - a) * v, fr = (b - ((float)ir - 0.5f)) * v;
    w0 = fl;
    w1 = v - fl;
    w2 = fr - v;
    w3 = -fr;
  }
  if (ch == 1) {
    const float c0 = bk_e4(c, 0);
    D[il] += c0 * w0;
    D[il + 1] += c0 * w1;
    D[ir] += c0 * w2;
    D[ir + 1] += c0 * w3;
    return;
  }
  BK_GLOBAL float* d0 = D + 4 * il;
  BK_GLOBAL float* d2 = D + 4 * ir;
  bk_st4(bk_ld4(d0) + c * w0, d0);
  bk_st4(bk_ld4(d0 + 4) + c * w1, d0 + 4);
  bk_st4(bk_ld4(d2) + c * w2, d2);
  bk_st4(bk_ld4(d2 + 4) + c * w3, d2 + 4);
}

/* The segment of a monotone chain (bk_chain_make: cy non-decreasing, its
 * last entry a sentinel) that holds y, walking down from segment j.  The
 * sentinel stops the walk at the last segment, for any y up to the bottom
 * vertex's: one test per step instead of two (this loop took 6% of a 1080p
 * frame's instructions). */
BK_FN int bk_chain_seek(const float* cy, int j, float y) {
  while (cy[j + 1] <= y) ++j;
  return j;
}

/* One monotone chain of a convex outline (M vertices px, py, y down): from
 * the top vertex t to the bottom one b, stepping dir (+1 or -1) around it.
 * Writes its vertices cx, cy, the slopes dx/dy cs and each segment's
 * integral of x over y cI (for bands that cross whole segments).  cy's
 * last entry (cy[n - 1] for n >= 2 vertices, else cy[n]) is +inf instead of
 * the bottom vertex's y: bk_chain_seek's sentinel, which stops every walk
 * (no reader needs that y: the sprite clips its bands to py[b]; the arrays
 * hold M + 1). */
BK_FN void bk_chain_make(const float* px, const float* py, int M, int t, int b, int dir, float* cx, float* cy,
                         float* cs, float* cI) {
  int n = 0;
  for (int i = t;; i = dir > 0 ? (i + 1 == M ? 0 : i + 1) : (i == 0 ? M - 1 : i - 1)) {
    cx[n] = px[i];
    cy[n] = py[i];
    ++n;
    if (i == b) break;
  }
  for (int i = 0; i + 1 < n; ++i) {
    float h = cy[i + 1] - cy[i];
    cs[i] = h > 0.0f ? (cx[i + 1] - cx[i]) / h : 0.0f;
    cI[i] = h * (0.5f * (cx[i] + cx[i + 1]));
  }
  cs[n - 1] = 0.0f;
  cy[n > 1 ? n - 1 : n] = INFINITY;
}

/* Integral over [y0, y1] of x(y) along segment j of a chain (x = cx[j] at
 * cy[j], slope cs[j]): the height times the mean x */
BK_FN float bk_seg_int(const float* cx, const float* cy, const float* cs, int j, float y0, float y1) {
  return (y1 - y0) * (cx[j] + (0.5f * (y0 + y1) - cy[j]) * cs[j]);
}

/* Integral over [y0, y1] of x(y) along a monotone chain (bk_chain_make:
 * vertices top to bottom, y non-decreasing, cs the slopes dx/dy, cI[j] the
 * integral over segment j), for y0 <= y1 between the top and bottom
 * vertices' y (the last y is the sentinel there), where *i is
 * the segment holding y0 on entry and is left at the one holding y1: the
 * next band starts there, so a ring's bands walk each chain once.  Within
 * one segment the integral is its mean x times the height; a band across
 * vertices adds its two end pieces and the whole segments between, so no
 * term is larger than the band's own (no cancellation of running sums). */
BK_FN float bk_chain_int(const float* cx, const float* cy, const float* cs, const float* cI, int* i, float y0,
                         float y1) {
  int j = *i, k = bk_chain_seek(cy, j, y1);
  *i = k;
  if (k == j) return bk_seg_int(cx, cy, cs, j, y0, y1);
  float acc = bk_seg_int(cx, cy, cs, j, y0, cy[j + 1]);
  for (int q = j + 1; q < k; ++q) acc += cI[q];
  float t = y1 - cy[k];
  return acc + t * (cx[k] + 0.5f * t * cs[k]);
}

/* asin(y / Y) for |y| <= Y (Cephes' asinf polynomial, about 1e-7), with
 * 1 - |y| / Y taken as (Y - |y|) / Y: near the ends, where asin is steep, the
 * rounding of y / Y would cost up to 2e-4 of a sprite's energy.  The same on
 * both paths and cheaper than a library call. */
BK_FN float bk_asin_poly(float z) {
  return (((4.2163199048e-2f * z + 2.4181311049e-2f) * z + 4.5470025998e-2f) * z + 7.4953002686e-2f) * z +
         1.6666752422e-1f;
}
/* asin(x) - x for 0 <= x <= 1/2 */
BK_FN float bk_asin_tail(float x) {
  float z = x * x;
  return x * z * bk_asin_poly(z);
}
/* asin(1 - 2 z) for 0 <= z <= 1/4 */
BK_FN float bk_asin_1m2z(float z) {
  float t = bk_sqrt(z);
  return 1.57079632679489662f - 2.0f * (t + t * z * bk_asin_poly(z));
}
BK_FN float bk_asin_ratio(float y, float Y) {
  float a = bk_fabs(y), r;
  if (a >= Y) {
    r = 1.57079632679489662f;
  } else if (a > 0.5f * Y) {
    r = bk_asin_1m2z(0.5f * (Y - a) / Y);
  } else {
    float x = a / Y;
    r = x + bk_asin_tail(x);
  }
  return y < 0.0f ? -r : r;
}

/* sqrt(Y^2 - y^2) for |y| <= Y, as sqrt((Y - y)(Y + y)) (no rounding of y^2) */
BK_FN float bk_ellipse_s(float Y, float y) {
  float r = (Y - y) * (Y + y);
  return bk_sqrt(r > 0.0f ? r : 0.0f);
}

/* Antiderivative of sb sqrt(Y^2 - y^2) (= sqrt(a - b y^2) with b = sb^2,
 * a = b Y^2) for |y| <= Y.  Rows telescope through it, so a sprite's total
 * is exact whatever the rounding inside. */
BK_FN float bk_sqrt_int(float sb, float Y, float y) {
  return 0.5f * sb * (y * bk_ellipse_s(Y, y) + Y * Y * bk_asin_ratio(y, Y));
}

/* Integral over [y0, y1] (y0 < y1, both in [-Y, Y]) of sb sqrt(Y^2 - y^2),
 * given the square roots s0, s1 at the ends and iY2 = 1 / Y^2.  Differencing
 * bk_sqrt_int loses digits as Y grows (its values reach Y^2: a band's mean
 * half-width off by 5.5e-4 px at Y = 64, 7e-3 px at 256, 0.15 px at 700,
 * worst over band offsets); instead, with
 * y = Y sin(theta), the band spans delta = theta1 - theta0 around
 * sigma = theta1 + theta0 and the integral is
 *     (Y^2 / 2) (delta - sin delta) + (N / 2) (1 + cos sigma),
 * N = Y^2 sin delta = y1 s0 - y0 s1: two positive terms, each formed without
 * cancellation.  N = h (s0 + y0 (y1 + y0) / (s0 + s1)); delta - sin delta is
 * the tail of asin's series (Cephes' asinf polynomial) up to sin delta = 0.5;
 * Y^2 (1 + cos sigma) = Y^2 - y1 y0 + s1 s0, with Y^2 - y1 y0 taken from the
 * distances to the nearer end.  For Y >= BK_ELLIPSE_DIRECT_Y only (bands
 * are at most 1 px tall, so delta <= pi / 3 and s0 + s1 > 0): per band it
 * costs more (a 1080p frame of 32-64 px round sprites took 6-22% longer),
 * and smaller ellipses lose at most 2.3e-3 px by differencing. */
#define BK_ELLIPSE_DIRECT_Y 128.0f
BK_FN float bk_ellipse_band(float sb, float Y, float iY2, float y0, float y1, float s0, float s1) {
  float h = y1 - y0, Y2 = Y * Y;
  float N = h * (s0 + y0 * (y1 + y0) / (s0 + s1));
  float x = N * iY2; /* sin delta, delta <= pi / 3 */
  /* delta - sin delta */
  float dms = x <= 0.5f ? bk_asin_tail(x) : bk_asin_1m2z(0.5f * (1.0f - x)) - x;
  float q; /* Y^2 - y1 y0 */
  if (y0 >= 0.0f) {
    float u0 = Y - y0, u1 = Y - y1;
    q = Y * (u0 + u1) - u0 * u1;
  } else if (y1 <= 0.0f) {
    float v0 = Y + y0, v1 = Y + y1;
    q = Y * (v0 + v1) - v0 * v1;
  } else {
    q = Y2 - y1 * y0;
  }
  return 0.5f * sb * (Y2 * dms + N * ((q + s1 * s0) * iY2));
}

/* Image y (down, relative to the sprite's row, centre oy rows below it) of
 * the top edge of sub-row band sr of sprite row dy; band (dy, nsub - 1) ends
 * where band (dy + 1, 0) begins, and both sides take this same value. */
BK_FN float bk_band_top(int dy, int sr, float oy, float hsub) {
  return (((float)dy - oy) - 0.5f) + (float)sr * hsub;
}
/* ... and of its bottom edge: the next band's top */
BK_FN float bk_band_bottom(int dy, int sr, int nsub, float oy, float hsub) {
  return sr + 1 < nsub ? bk_band_top(dy, sr + 1, oy, hsub) : bk_band_top(dy + 1, 0, oy, hsub);
}

/* sub-rows per pixel row: small sprites, whose outline spans few rows, are
 * integrated over 4 (below 3 px) or 2 (below 8 px) bands per row, each with
 * its own span, so the outline's slope inside a row still shows */
#define BK_SUBROWS_OF(aR) ((aR) < 3.0f ? 4 : ((aR) < 8.0f ? 2 : 1))
/* ... but one band per row at the coarse levels (bk_stripe_lod): a coarse
 * sprite (4-8 level px) is read back through a tent 2 level px wide, which
 * smooths the outline's slope inside a level row away.  0.6-0.7x the coarse
 * levels' time; the blur sweep's errors against the ray-traced references
 * stay the same or lower to four digits (docs/renderer.md, "Levels of
 * detail"). */
#define BK_COARSE_SUBROWS 1
/* ... and the ring class (profile rings and outline vertices) of a sprite
 * 2 px smaller: the same tent, 2 level px wide, hides ring and vertex detail
 * that a full-resolution sprite of the coarse sprite's radius shows.  At
 * --detail 4 every coarse sprite (4-8 level px) so takes class 0 (3 rings and
 * 14 vertices for the benchmark's lens, instead of up to 6 and 28): 0.62x the
 * coarse levels' instructions at 1080p R = 64; so does every one at the
 * default 3 (3-6 level px, class 0 by its own radius already); at --detail 8
 * (8-16 level px) only 12-14 px change class (docs/renderer.md, "Levels of
 * detail", for the errors). */
#define BK_COARSE_RING_CLASS_OF(aR) BK_RING_CLASS_OF((aR) - 2.0f)

/* Span path for one sprite.  Emits sprite rows dy in [dy0, dy1] (image rows
 * down, relative to the sprite's row) into D (D points at row dy0; rows
 * `rstride` floats apart), the sprite centre at output column cx and oy rows
 * below its row (oy = 0 on the pixel grid; coarse levels place merged
 * particles in between), colour c (already scaled by the particle's
 * normalisation), `subrows` bands per row (0: BK_SUBROWS_OF its radius),
 * the rings and outline of ring class cls (-1: BK_RING_CLASS_OF its radius),
 * ch floats per difference entry (bk_span_add: 4, or 1 for a stamp).
 *
 * Each ring's outline is integrated exactly over each pixel row (or
 * sub-row): it gets one span whose value is the ring's covered height there
 * and whose ends are the outline's mean x over it, so the row carries exactly
 * the ring's area inside it and a sprite's weights sum to the analytic area
 * of its ring staircase (bk_span_area): its normalisation is O(1). */
BK_FN void bk_span_sprite(BK_CONST const float* L, float R, float s, float ex, float ey,
                          int dy0, int dy1, BK_GLOBAL float* D, int rstride, int width, float cx,
                          float oy, const float* cc, int subrows, int cls, int ch) {
  const bk_float4 c = bk_f4(cc[0], cc[1], cc[2], cc[3]);
  float aRc = bk_fabs(R);
  if (cls < 0) cls = BK_RING_CLASS_OF(aRc);
  BK_CONST const float* rg = L + (R > 0.0f ? BK_L_RFAR : BK_L_RNEAR) + cls * BK_R_SIZE;
  int K = (int)rg[BK_R_COUNT];
  int M = (int)L[BK_L_NOUT];
  const int nsub = subrows > 0 ? subrows : BK_SUBROWS_OF(aRc);
  const float hsub = 1.0f / (float)nsub;
  if (M == 0) {
    /* a circular aperture: the squeezed sprite is an ellipse, d^T Q d <= (rho R)^2
     * with Q = I + (1/s^2 - 1) e e^T (d in camera coordinates): across a row
     * at camera height y, x = (-q12 y -+ sqrt(q11 rr^2 - det y^2)) / q11 */
    float beta = 1.0f / (s * s) - 1.0f;
    float q11 = 1.0f + beta * ex * ex, q12 = beta * ex * ey, q22 = 1.0f + beta * ey * ey;
    float iq11 = 1.0f / q11, det = q11 * q22 - q12 * q12;
    for (int k = 0; k < K; ++k) {
      float rr = rg[BK_R_RHO + k] * R, amp = rg[BK_R_AMP + k];
      if (amp == 0.0f) continue;
      float a = q11 * rr * rr, Y = bk_sqrt(a / det), sb = bk_sqrt(det);
      /* the rows the ring reaches, one more each side against rounding
       * (row dy covers image y [dy - oy - 0.5, dy - oy + 0.5), camera y is
       * its negative) */
      int ra = (int)bk_floor(oy + 0.5f - Y) - 1, rb = (int)bk_floor(oy + 0.5f + Y) + 1;
      if (ra < dy0) ra = dy0;
      if (rb > dy1) rb = dy1;
      /* the bands' camera-y edges, clipped to the ellipse; consecutive bands
       * share an edge bit for bit, and what is taken there: the square root
       * (large ellipses, integrated per band) or the antiderivative */
      const int direct = Y >= BK_ELLIPSE_DIRECT_Y;
      float iY2 = direct ? 1.0f / (Y * Y) : 0.0f;
      float y1 = -bk_band_top(ra, 0, oy, hsub);
      y1 = y1 > Y ? Y : (y1 < -Y ? -Y : y1);
      float w1 = direct ? bk_ellipse_s(Y, y1) : bk_sqrt_int(sb, Y, y1);
      for (int dy = ra; dy <= rb; ++dy)
        for (int sr = 0; sr < nsub; ++sr) {
          float y0 = -bk_band_bottom(dy, sr, nsub, oy, hsub);
          y0 = y0 > Y ? Y : (y0 < -Y ? -Y : y0);
          float h = y1 - y0;
          if (!(h > 0.0f)) continue;
          float mid = -q12 * 0.5f * (y1 + y0); /* mean of -q12 y */
          float w0 = direct ? bk_ellipse_s(Y, y0) : bk_sqrt_int(sb, Y, y0);
          float hw = (direct ? bk_ellipse_band(sb, Y, iY2, y0, y1, w0, w1) : w1 - w0) / h; /* mean sqrt */
          y1 = y0;
          w1 = w0;
          if (!(hw > 0.0f)) continue;
          bk_span_add(D + (dy - dy0) * rstride, width, cx + (mid - hw) * iq11, cx + (mid + hw) * iq11, c,
                      amp * h, ch);
        }
    }
    return;
  }
  float px[BK_MAX_OUTLINE], py[BK_MAX_OUTLINE];
  int t = 0, b = 0;
  int ost = (int)L[BK_L_OSTRIDE + cls];
  if (ost < 1) ost = 1;
  M /= ost;
  if (M < 3) return; /* no outline (a malformed lens block) */
  for (int i = 0; i < M; ++i) {
    float ux = L[BK_L_OUT + 2 * ost * i], uy = L[BK_L_OUT + 2 * ost * i + 1];
    float d = (s - 1.0f) * (ux * ex + uy * ey);
    /* squeeze along e, scale by the signed radius (near = point mirror), y down */
    px[i] = R * (ux + d * ex);
    py[i] = -R * (uy + d * ey);
    if (py[i] < py[t]) t = i;
    if (py[i] > py[b]) b = i;
  }
  /* the two monotone chains from the top vertex to the bottom one */
  float ax[BK_MAX_OUTLINE + 1], ay[BK_MAX_OUTLINE + 1], bx[BK_MAX_OUTLINE + 1], by[BK_MAX_OUTLINE + 1];
  float as[BK_MAX_OUTLINE + 1], bs[BK_MAX_OUTLINE + 1], sega[BK_MAX_OUTLINE + 1], segb[BK_MAX_OUTLINE + 1];
  bk_chain_make(px, py, M, t, b, 1, ax, ay, as, sega);
  bk_chain_make(px, py, M, t, b, -1, bx, by, bs, segb);
  float ytop = py[t], ybot = py[b];
  for (int k = 0; k < K; ++k) {
    float rho = rg[BK_R_RHO + k], amp = rg[BK_R_AMP + k];
    if (amp == 0.0f) continue;
    float inv = 1.0f / rho;
    /* the rows this ring's outline reaches (row dy covers image y
     * [dy - oy - 0.5, dy - oy + 0.5)), one more each side against rounding:
     * bands outside the outline clip to nothing */
    int ra = (int)bk_floor(ytop * rho + oy + 0.5f) - 1, rb = (int)bk_floor(ybot * rho + oy + 0.5f) + 1;
    if (ra < dy0) ra = dy0;
    if (rb > dy1) rb = dy1;
    /* the bands' edges in unit-outline y, clipped to the outline;
     * consecutive bands share an edge bit for bit */
    float y0 = bk_band_top(ra, 0, oy, hsub) * inv;
    y0 = y0 < ytop ? ytop : (y0 > ybot ? ybot : y0);
    int ia = bk_chain_seek(ay, 0, y0), ib = bk_chain_seek(by, 0, y0);
    for (int dy = ra; dy <= rb; ++dy)
      for (int sr = 0; sr < nsub; ++sr) {
        float y1 = bk_band_bottom(dy, sr, nsub, oy, hsub) * inv;
        y1 = y1 < ytop ? ytop : (y1 > ybot ? ybot : y1);
        if (!(y1 > y0)) continue;
        float ih = rho / (y1 - y0);
        float xa = bk_chain_int(ax, ay, as, sega, &ia, y0, y1) * ih;
        float xb = bk_chain_int(bx, by, bs, segb, &ib, y0, y1) * ih;
        float xl = xa < xb ? xa : xb, xr = xa < xb ? xb : xa;
        bk_span_add(D + (dy - dy0) * rstride, width, cx + xl, cx + xr, c, amp * (y1 - y0) * rho, ch);
        y0 = y1;
      }
  }
}

/* The sum of a span-path sprite's weights: its ring staircase's area,
 * sum_k amp_k rho_k^2 * (the outline's area at ring class cls) * R^2 s
 * (cls -1: the class of its radius, as bk_span_sprite). */
BK_FN float bk_span_area(BK_CONST const float* L, float R, float s, int cls) {
  if (cls < 0) cls = BK_RING_CLASS_OF(bk_fabs(R));
  BK_CONST const float* rg = L + (R > 0.0f ? BK_L_RFAR : BK_L_RNEAR) + cls * BK_R_SIZE;
  int K = (int)rg[BK_R_COUNT];
  float acc = 0.0f;
  for (int k = 0; k < K; ++k) acc += rg[BK_R_AMP + k] * rg[BK_R_RHO + k] * rg[BK_R_RHO + k];
  return acc * L[BK_L_OAREA + cls] * R * R * s;
}

/* ---------------------------------------------------------------------------
 * Stamps (docs/renderer.md, "Stamps").  A full-resolution span-path sprite
 * below BK_STAMP_RMAX px is drawn from cached stamps: a stamp is the
 * sprite's single-channel difference rows (weights summing to one), made by
 * bk_span_sprite itself at a radius node (bk_stamp_node) and a
 * node of the squeeze vector q = (1 - s) e (a square grid of spacing
 * 1 / BK_STAMP_IDQ).  A particle blends the stamps of the two radius nodes about
 * its R linearly and takes its q's nearest node, then adds colour x weight
 * over the stamp's entries: no per-band arithmetic, and neighbours with the
 * same nodes share the stamps.  A stamp depends only on its nodes, never on
 * which particle made it, so the result does not depend on the cache.
 * -------------------------------------------------------------------------*/
#define BK_STAMP_RMAX 8.0f
/* radius nodes: every 1/64 px below 2 px, every 1/16 px above (powers of
 * two: the keys are exact, the same on both paths) */
#define BK_STAMP_RFINE 2.0f
#define BK_STAMP_IDR_FINE 64.0f
#define BK_STAMP_IDR 16.0f
#define BK_STAMP_NFINE 128 /* BK_STAMP_RFINE * BK_STAMP_IDR_FINE */
#define BK_STAMP_IDQ 64.0f  /* 1 / the squeeze-vector grid's spacing */
#define BK_STAMP_H 9         /* footprint of the largest node, 8 px */
#define BK_STAMP_ROWS (2 * BK_STAMP_H + 1)
#define BK_STAMP_COLS (2 * BK_STAMP_H + 3) /* difference entries; centre column BK_STAMP_H + 1 */
#define BK_STAMP_SIZE (BK_STAMP_ROWS * BK_STAMP_COLS)
/* a slot: the entries, then per row the first and last column that is not
 * zero (ints, their bits stored in the float slot: bk_int_as_float; first >
 * last: none), so that an add skips the corners */
#define BK_STAMP_SLOT (BK_STAMP_SIZE + 2 * BK_STAMP_ROWS)
#define BK_STAMP_SLOTS 4096 /* direct-mapped; a power of two */
/* floats of scratch the stamps take after a stripe's difference rows */
#define BK_STAMP_SCRATCH (BK_STAMP_SLOTS * BK_STAMP_SLOT)

/* Floats of scratch one stripe of sh rows takes (bk_stripe, bk_stripe_lod):
 * nslots layers of difference rows, then the stamps' room when drawn with
 * stamps, then bk_stripe's composite rows (5 floats per column).  The
 * kernels and the C++ path size and place it with this. */
BK_FN size_t bk_stripe_scratch(int nslots, int sh, int width, int stamps) {
  return (size_t)nslots * sh * 4 * (width + 1) + (stamps ? (size_t)BK_STAMP_SCRATCH : 0) + 5 * (size_t)width;
}

/* Whether a full-resolution sprite of radius R is added from stamps (when
 * the frame draws with them): the span path's, below BK_STAMP_RMAX. */
BK_FN int bk_stamped(float R, float span_radius) {
  return bk_fabs(R) >= span_radius && bk_fabs(R) < BK_STAMP_RMAX;
}

/* The radius of node n (of |R|). */
BK_FN float bk_stamp_node(int n) {
  return n < BK_STAMP_NFINE ? (float)n * (1.0f / BK_STAMP_IDR_FINE)
                            : BK_STAMP_RFINE + (float)(n - BK_STAMP_NFINE) * (1.0f / BK_STAMP_IDR);
}

/* The band path's choices that change with the radius (ring class, and with
 * it the outline's points; sub-rows): a stamp blends two nodes of one class */
BK_FN int bk_stamp_class(float aR) { return BK_RING_CLASS_OF(aR) * 8 + BK_SUBROWS_OF(aR); }
#define BK_STAMP_NUDGE 0.000244140625f /* 2^-12 px */

/* A squeeze-vector node (iqx, iqy) as the squeeze and direction it stands for. */
BK_FN float bk_stamp_squeeze(int iqx, int iqy, float* ex, float* ey) {
  float qx = (float)iqx * (1.0f / BK_STAMP_IDQ), qy = (float)iqy * (1.0f / BK_STAMP_IDQ);
  float m = bk_sqrt(qx * qx + qy * qy);
  if (!(m > 0.0f)) {
    *ex = 1.0f;
    *ey = 0.0f;
    return 1.0f;
  }
  *ex = qx / m;
  *ey = qy / m;
  return m < 0.95f ? 1.0f - m : 0.05f;
}

/* Draws the stamp of radius node R and squeeze s, e into slot S (its
 * footprint h and one row and column of zeros about it), one float per
 * entry straight into the slot's rows. */
BK_FN void bk_stamp_build(BK_CONST const float* L, float R, float s, float ex, float ey, BK_GLOBAL float* S) {
  const int h = bk_footprint(R);
  /* one row and column more each side, zero: the other node of a bin reaches
   * at most that far (bk_stamp_add reads the larger footprint of the two);
   * the sprite itself stays in columns [H + 1 - h, H + 2 + h] */
  const int e = h + 1 < BK_STAMP_H ? h + 1 : BK_STAMP_H;
  const int j0 = BK_STAMP_H - h > 0 ? BK_STAMP_H - h : 0;
  const int j1 = BK_STAMP_H + 3 + h < BK_STAMP_COLS - 1 ? BK_STAMP_H + 3 + h : BK_STAMP_COLS - 1;
  for (int dy = -e; dy <= e; ++dy) {
    BK_GLOBAL float* o = S + (dy + BK_STAMP_H) * BK_STAMP_COLS;
    for (int j = j0; j <= j1; ++j) o[j] = 0.0f;
  }
  float area = bk_span_area(L, R, s, -1);
  float c[4] = {area > 1.0e-12f ? 1.0f / area : 0.0f, 0.0f, 0.0f, 0.0f};
  bk_span_sprite(L, R, s, ex, ey, -h, h, S + (BK_STAMP_H - h) * BK_STAMP_COLS, BK_STAMP_COLS, BK_STAMP_COLS - 1,
                 (float)(BK_STAMP_H + 1), 0.0f, c, 0, -1, 1);
  for (int dy = -e; dy <= e; ++dy) {
    BK_GLOBAL const float* o = S + (dy + BK_STAMP_H) * BK_STAMP_COLS;
    int first = BK_STAMP_COLS, last = -1;
    for (int j = j0; j <= j1; ++j)
      if (o[j] != 0.0f) {
        if (first > j) first = j;
        last = j;
      }
    S[BK_STAMP_SIZE + 2 * (dy + BK_STAMP_H)] = bk_int_as_float(first);
    S[BK_STAMP_SIZE + 2 * (dy + BK_STAMP_H) + 1] = bk_int_as_float(last);
  }
}

/* A sprite blends the stamps at the vertices of one simplex of the node
 * lattice (radius node, squeeze node across, squeeze node down): at most
 * BK_STAMP_NV of them (bk_stamp_sprite). */
#define BK_STAMP_NV 4

/* The columns [j, je] of row dy of a blend of stamps S0..S3 (h the largest
 * footprint; a simplex of fewer vertices repeats its last) where any of them
 * is not zero, within the sprite's [ja, jb] (the rest add nothing); j > je:
 * none. */
BK_FN void bk_stamp_row_cols(BK_GLOBAL const float* S0, BK_GLOBAL const float* S1, BK_GLOBAL const float* S2,
                             BK_GLOBAL const float* S3, int h, int dy, int* j, int* je) {
  const int r = BK_STAMP_SIZE + 2 * (dy + BK_STAMP_H);
  const int f0 = bk_float_as_int(S0[r]), f1 = bk_float_as_int(S1[r]);
  const int f2 = bk_float_as_int(S2[r]), f3 = bk_float_as_int(S3[r]);
  const int l0 = bk_float_as_int(S0[r + 1]), l1 = bk_float_as_int(S1[r + 1]);
  const int l2 = bk_float_as_int(S2[r + 1]), l3 = bk_float_as_int(S3[r + 1]);
  const int fa = f0 < f1 ? f0 : f1, fb = f2 < f3 ? f2 : f3, f = fa < fb ? fa : fb;
  const int la = l0 > l1 ? l0 : l1, lb = l2 > l3 ? l2 : l3, l = la > lb ? la : lb;
  const int ja = BK_STAMP_H + 1 - h, jb = BK_STAMP_H + 2 + h;
  *j = ja > f ? ja : f;
  *je = jb < l ? jb : l;
}

/* The last simplex of stamps a stripe added (bk_stamp_sprite), ints:
 * its slots at BK_SP_SLOT + k (k < BK_STAMP_NV; the first -1: none yet),
 * per row dy in [-h, h] (h their largest footprint, which the nodes fix) at
 * BK_SP_COLS + 2 (dy + BK_STAMP_H) its columns (bk_stamp_row_cols), then the
 * base node's key, the simplex's code (its vertex order and count) and h.
 * Neighbouring particles mostly take the same simplex (the same radius bin,
 * squeeze cell and order of their fractions), and then share the slots and
 * the rows' columns. */
#define BK_SP_SLOT 0
#define BK_SP_COLS BK_STAMP_NV
#define BK_SP_KEY (BK_STAMP_NV + 2 * BK_STAMP_ROWS)
#define BK_SP_CODE (BK_SP_KEY + 1)
#define BK_SP_H (BK_SP_KEY + 2)
#define BK_STAMP_LAST (BK_SP_KEY + 3)
BK_FN void bk_stamp_last_init(int* pc) {
  for (int k = 0; k < BK_STAMP_NV; ++k) pc[BK_SP_SLOT + k] = -1;
}

/* Entry j's weight in the blend w0 S0 + w1 S1 (+ w2 S2 + w3 S3 when four),
 * one entry; the loops of bk_stamp_add round four at a time the same. */
BK_FN float bk_stamp_w1(BK_GLOBAL const float* S0, BK_GLOBAL const float* S1, BK_GLOBAL const float* S2,
                        BK_GLOBAL const float* S3, const float* w, int four, int j) {
  return four ? (S0[j] * w[0] + S1[j] * w[1]) + (S2[j] * w[2] + S3[j] * w[3]) : S0[j] * w[0] + S1[j] * w[1];
}

/* Adds colour pair c2 times four entries' weights wv at p (two pixels per
 * bk_float8). */
BK_FN_INLINE void bk_stamp_acc4(BK_GLOBAL float* p, bk_float8 c2, bk_float4 wv) {
  bk_st8(bk_ld8(p) + c2 * bk_pair8(wv, 0, 1), p);
  bk_st8(bk_ld8(p + 8) + c2 * bk_pair8(wv, 2, 3), p + 8);
}

/* Adds colour cc times the blend of stamps S0..S3 (weights w; a simplex of
 * nv < 4 vertices repeats its last with weight 0) over sprite rows
 * [dy0, dy1] (D at row dy0, rows rstride apart) about column cx, h the
 * largest footprint, cols the simplex's row columns (BK_STAMP_LAST, from
 * BK_SP_COLS).  Entries left of the frame fold into its first column (a
 * clipped span's start), entries right of its last difference entry are
 * dropped, as bk_span_add clips. */
BK_FN_INLINE void bk_stamp_add(BK_GLOBAL const float* S0, BK_GLOBAL const float* S1, BK_GLOBAL const float* S2,
                        BK_GLOBAL const float* S3, const float* w, int nv, int h, int dy0, int dy1,
                        BK_GLOBAL float* D, int rstride, int width, int cx, const float* cc, const int* cols) {
  const bk_float4 c = bk_f4(cc[0], cc[1], cc[2], cc[3]);
  const bk_float8 c2 = bk_f8(c, c);
  const float w0 = w[0], w1 = w[1], w2 = w[2], w3 = w[3];
  const int four = nv > 2;
  const int off = cx - (BK_STAMP_H + 1);
  int ja = BK_STAMP_H + 1 - h, jb = BK_STAMP_H + 2 + h;
  /* inside the frame, neither fold nor clip: the rows' columns as they are */
  const int inside = off + ja >= 0 && off + jb <= width;
  if (off + jb > width) jb = width - off;
  for (int dy = dy0; dy <= dy1; ++dy) {
    const int ro = (dy + BK_STAMP_H) * BK_STAMP_COLS;
    BK_GLOBAL const float *a0 = S0 + ro, *a1 = S1 + ro;
    BK_GLOBAL float* d = D + (dy - dy0) * rstride;
    int j, je;
    if (inside) {
      j = cols[2 * (dy + BK_STAMP_H)];
      je = cols[2 * (dy + BK_STAMP_H) + 1];
    } else {
      bk_stamp_row_cols(S0, S1, S2, S3, h, dy, &j, &je);
      if (je > jb) je = jb;
      if (off + j < 0) {
        float wf = 0.0f;
        for (; j <= je && off + j <= 0; ++j) wf += bk_stamp_w1(a0, a1, S2 + ro, S3 + ro, w, four, j);
        bk_st4(bk_ld4(d) + c * wf, d);
      }
    }
    /* four entries' weights at a time, then two, then one (element-wise:
     * the same rounding as bk_stamp_w1) */
    if (four) {
      BK_GLOBAL const float *a2 = S2 + ro, *a3 = S3 + ro;
      for (; j + 3 <= je; j += 4)
        bk_stamp_acc4(d + 4 * (off + j), c2,
                      (bk_ld4(a0 + j) * w0 + bk_ld4(a1 + j) * w1) + (bk_ld4(a2 + j) * w2 + bk_ld4(a3 + j) * w3));
    } else {
      for (; j + 3 <= je; j += 4) bk_stamp_acc4(d + 4 * (off + j), c2, bk_ld4(a0 + j) * w0 + bk_ld4(a1 + j) * w1);
    }
    if (j + 1 <= je) {
      const float v0 = bk_stamp_w1(a0, a1, S2 + ro, S3 + ro, w, four, j);
      const float v1 = bk_stamp_w1(a0, a1, S2 + ro, S3 + ro, w, four, j + 1);
      BK_GLOBAL float* p = d + 4 * (off + j);
      bk_st8(bk_ld8(p) + c2 * bk_two8(v0, v1), p);
      j += 2;
    }
    if (j <= je) {
      const float v = bk_stamp_w1(a0, a1, S2 + ro, S3 + ro, w, four, j);
      BK_GLOBAL float* p = d + 4 * (off + j);
      bk_st4(bk_ld4(p) + c * v, p);
    }
  }
}

/* A stamp's cache key: its radius node n, drawn a hair inside its bin
 * (alt), sign neg and squeeze node qkey (below 2^20). */
BK_FN int bk_stamp_key(int n, int alt, int neg, int qkey) { return ((n * 2 + alt) * 2 + neg) * 1048576 + qkey; }
BK_FN int bk_stamp_qkey(int iqx, int iqy) { return (iqx + 512) * 1024 + (iqy + 512); }

/* One sprite from stamps (bk_stripe: sprite rows [dy0, dy1], D at row dy0,
 * colour cc not yet normalised).  tag[] holds each cache slot's key (-1:
 * empty); sts the slots; pc the last simplex (BK_STAMP_LAST;
 * bk_stamp_last_init before the first sprite).
 *
 * The sprite's stamp is interpolated linearly over the lattice of nodes
 * (radius node n, squeeze nodes iqx, iqy: the fractions u of its place in
 * their cell) on the cell's Kuhn simplex: from the cell's base
 * node, one step along each axis in the order of falling fraction, the
 * vertex weights the differences of the sorted fractions.  The squeeze
 * cells are those of |q| in each quadrant, mirrored into the others, so that
 * a mirrored frame takes mirrored stamps (the Kuhn simplices are not
 * symmetric about an axis; Symmetry.MirroredFrameGivesMirroredRender).
 * The blend is continuous across cells in all three, so neighbours on
 * either side of a squeeze cell's edge take the same stamp there (a nearest
 * node showed the cells' edges in flat fields as curves of up to 0.5%), and
 * it needs only the vertices of non-zero weight: two without a cat's eye,
 * as the radius blend alone. */
BK_FN_INLINE void bk_stamp_sprite(BK_CONST const float* L, float R, float s, float ex, float ey, int dy0, int dy1,
                           BK_GLOBAL float* D, int rstride, int width, int cx, const float* cc, int* tag,
                           BK_GLOBAL float* sts, int* pc) {
  /* the node cell about (|R|, q): keys and fractions come from differences
   * and products that are exact or rounded the same on both paths */
  const float a = bk_fabs(R), sg = R < 0.0f ? -1.0f : 1.0f;
  int n;
  float u[3];
  if (a < BK_STAMP_RFINE) {
    float f = a * BK_STAMP_IDR_FINE;
    n = (int)bk_floor(f);
    u[0] = f - (float)n;
  } else {
    float f = (a - BK_STAMP_RFINE) * BK_STAMP_IDR;
    int k = (int)bk_floor(f);
    u[0] = f - (float)k;
    n = BK_STAMP_NFINE + k;
  }
  /* the squeeze cell of |q| in each quadrant, mirrored into the others (a
   * sprite mirrored across the frame's centre lines takes the mirrored
   * stamps: the same simplex about the same nodes, which the signs map) */
  const float gx = (1.0f - s) * ex * BK_STAMP_IDQ, gy = (1.0f - s) * ey * BK_STAMP_IDQ;
  const int sx = gx < 0.0f ? -1 : 1, sy = gy < 0.0f ? -1 : 1;
  const float agx = bk_fabs(gx), agy = bk_fabs(gy);
  const int iqx = (int)bk_floor(agx), iqy = (int)bk_floor(agy);
  u[1] = agx - (float)iqx;
  u[2] = agy - (float)iqy;
  /* the axes in the order of falling fraction (ties keep the axis order),
   * and the vertices that weigh anything */
  int o0 = 0, o1 = 1, o2 = 2, tmp;
  if (u[o1] > u[o0]) { tmp = o0; o0 = o1; o1 = tmp; }
  if (u[o2] > u[o1]) { tmp = o1; o1 = o2; o2 = tmp; }
  if (u[o1] > u[o0]) { tmp = o0; o0 = o1; o1 = tmp; }
  const int nv = u[o2] > 0.0f ? 4 : u[o1] > 0.0f ? 3 : u[o0] > 0.0f ? 2 : 1;
  float w[BK_STAMP_NV];
  w[0] = 1.0f - u[o0];
  w[1] = nv > 1 ? u[o0] - u[o1] : 0.0f;
  w[2] = nv > 2 ? u[o1] - u[o2] : 0.0f;
  w[3] = nv > 3 ? u[o2] : 0.0f;
  const int neg = R < 0.0f;
  const int key0 = bk_stamp_key(n, 0, neg, bk_stamp_qkey(sx * iqx, sy * iqy));
  const int code = (((o0 * 3 + o1) * 8 + nv) * 2 + (sx < 0)) * 2 + (sy < 0);
  /* the base key and the code fix the simplex: the last one's again, its
   * slots still hold it (only a sprite's own misses redraw a slot, and the
   * last sprite's simplex is this one) */
  if (!(pc[BK_SP_SLOT] >= 0 && pc[BK_SP_KEY] == key0 && pc[BK_SP_CODE] == code)) {
    /* the bin's class: its middle's, which is its lower node's, since the
     * band path's classes (rings, outline points, sub-rows) change only at
     * nodes (Stamps.ClassesChangeOnlyAtNodes) */
    const int bin = bk_stamp_class(bk_stamp_node(n));
    /* so only the upper radius node can start another class; then it is
     * drawn in the bin's class, a hair inside the bin (alt) */
    float an1 = bk_stamp_node(n + 1);
    const int alt1 = bk_stamp_class(an1) != bin;
    if (alt1) an1 -= BK_STAMP_NUDGE;
    int vn = 0, vx = sx * iqx, vy = sy * iqy, miss = 0, same = 1;
    for (int k = 0; k < 4; ++k) {
      if (k > 0) {
        const int ax = k == 1 ? o0 : k == 2 ? o1 : o2;
        vn += ax == 0;
        vx += ax == 1 ? sx : 0;
        vy += ax == 2 ? sy : 0;
      }
      int slot;
      if (k < nv) {
        const int alt = vn && alt1;
        const int key = bk_stamp_key(n + vn, alt, neg, bk_stamp_qkey(vx, vy));
        /* direct-mapped; a simplex's vertices never share a slot (along its
         * path the index moves by 73 or 584, +-31 and +-17, and no run of
         * those steps sums to 0 or to the slot count) */
        slot = (int)((unsigned)((n + vn) * 73 + alt * 511 + neg * 257 + vx * 31 + vy * 17) &
                     (unsigned)(BK_STAMP_SLOTS - 1));
        if (tag[slot] != key) {
          float qex, qey;
          const float qs = bk_stamp_squeeze(vx, vy, &qex, &qey);
          bk_stamp_build(L, sg * (vn ? an1 : bk_stamp_node(n)), qs, qex, qey, sts + slot * BK_STAMP_SLOT);
          tag[slot] = key;
          miss = 1;
        }
      } else {
        slot = pc[BK_SP_SLOT + k - 1]; /* the last vertex again, weight 0 */
      }
      if (pc[BK_SP_SLOT + k] != slot) same = 0;
      pc[BK_SP_SLOT + k] = slot;
    }
    const int hn = bk_footprint(bk_stamp_node(n + 1));
    /* the simplex's row columns, unless they are the last one's (a slot's
     * content, and with it the nodes and hn, changes only when a sprite misses
     * it, and then that sprite's simplex is the last) */
    if (miss || !same) {
      BK_GLOBAL const float* S0 = sts + pc[BK_SP_SLOT] * BK_STAMP_SLOT;
      BK_GLOBAL const float* S1 = sts + pc[BK_SP_SLOT + 1] * BK_STAMP_SLOT;
      BK_GLOBAL const float* S2 = sts + pc[BK_SP_SLOT + 2] * BK_STAMP_SLOT;
      BK_GLOBAL const float* S3 = sts + pc[BK_SP_SLOT + 3] * BK_STAMP_SLOT;
      for (int dy = -hn; dy <= hn; ++dy)
        bk_stamp_row_cols(S0, S1, S2, S3, hn, dy, &pc[BK_SP_COLS + 2 * (dy + BK_STAMP_H)],
                          &pc[BK_SP_COLS + 1 + 2 * (dy + BK_STAMP_H)]);
    }
    pc[BK_SP_KEY] = key0;
    pc[BK_SP_CODE] = code;
    pc[BK_SP_H] = hn;
  }
  const int hn = pc[BK_SP_H];
  const int sy0 = dy0 > -hn ? dy0 : -hn, sy1 = dy1 < hn ? dy1 : hn;
  if (sy0 <= sy1)
    bk_stamp_add(sts + pc[BK_SP_SLOT] * BK_STAMP_SLOT, sts + pc[BK_SP_SLOT + 1] * BK_STAMP_SLOT,
                 sts + pc[BK_SP_SLOT + 2] * BK_STAMP_SLOT, sts + pc[BK_SP_SLOT + 3] * BK_STAMP_SLOT, w, nv, hn, sy0,
                 sy1, D + (sy0 - dy0) * rstride, rstride, width, cx, cc, pc + BK_SP_COLS);
}

/* Normalisation of one particle for the path it takes. */
BK_FN float bk_particle_norm2(BK_CONST const float* L, float R, float s, float ex, float ey,
                              float span_radius) {
  if (bk_fabs(R) >= span_radius) {
    float sum = bk_span_area(L, R, s, -1);
    return sum > 1.0e-12f ? 1.0f / sum : -1.0f;
  }
  return bk_particle_norm(L, R, s, ex, ey);
}

/* Normalisation of the particles [first, first + count): a run of particles
 * with identical geometry (a flat region, the sky) shares one computation.
 * nrm holds 1 for a valid particle on entry, 0 for an invalid one.  With
 * stamps, a sprite bk_stripe adds from stamps (unit stamps, its colour not
 * scaled by nrm) keeps the 1. */
#define BK_NORM_RUN 32
BK_FN void bk_norm_run(BK_CONST const float* L, BK_GLOBAL const float* geo, BK_GLOBAL float* nrm,
                       int first, int count, float span_radius, int stamps) {
  float pR = 0.0f, ps = 0.0f, pex = 0.0f, pey = 0.0f, pn = 0.0f;
  int have = 0;
  for (int i = first; i < first + count; ++i) {
    if (nrm[i] == 0.0f) continue;
    float R = geo[4 * i], s = geo[4 * i + 1], ex = geo[4 * i + 2], ey = geo[4 * i + 3];
    if (stamps && bk_stamped(R, span_radius)) continue;
    if (!(have && R == pR && s == ps && ex == pex && ey == pey)) {
      pn = bk_particle_norm2(L, R, s, ex, ey, span_radius);
      pR = R; ps = s; pex = ex; pey = ey;
      have = 1;
    }
    nrm[i] = pn;
  }
}

/* ---------------------------------------------------------------------------
 * Coarse levels (docs/renderer.md, "Levels of detail").  A layer whose
 * sprites are all large is drawn at 1/2^v resolution: its particles merge per
 * 2^v x 2^v block into one particle at the block's energy centroid (a block
 * whose radii spread by more than one coarse pixel keeps its particles), the
 * sprites shrink by 2^v, and the layer's colour and coverage are read back at
 * full resolution by bilinear interpolation before the front-to-back
 * composite.  A coarse level's frame has a one-pixel margin: level pixel
 * (X, Y) covers full-resolution pixels [(X - 1) 2^v, X 2^v) across.
 *
 * A particle's level follows its own radius: a sprite of radius |R| >=
 * 2 detail is drawn at level v = floor(log2(|R| / detail)) (so at 8-16
 * level pixels for detail 8), smaller ones at full resolution.  A layer may
 * so have a full-resolution part and coarse parts at several levels; its
 * colour and coverage are their sum (sums of sprites), composited once.
 *
 * Layer table lmeta, BK_LM_SIZE ints per layer: its full-resolution slot in
 * the scratch (-1: none), the count of its coarse parts, then per part its
 * level v, the offset of its image (w x h pixels, 4 floats each) in the
 * coarse buffer `lod` and the offset of its row flags (1: the row holds
 * something); highlights of coarse parts (src/splat/render.cpp, build_levels)
 * stay in the full-resolution slot and keep their sharp outline.
 * -------------------------------------------------------------------------*/
#define BK_LM_FULL 0
#define BK_LM_NPART 1
#define BK_LM_PART 2
#define BK_LM_MAXPART 6 /* levels 1..6 */
#define BK_LP_LEVEL 0
#define BK_LP_INDEX 1
#define BK_LP_W 2
#define BK_LP_H 3
#define BK_LP_FLAGS 4
#define BK_LP_SIZE 5
#define BK_LM_SIZE (BK_LM_PART + BK_LM_MAXPART * BK_LP_SIZE)

/* Rows [r0, r1] of a slot's difference rows (rstride floats apart) are about
 * to be written: the slot's written range [*lo, *hi] (empty: lo > hi) grows
 * to cover them, and the rows it gains are zeroed first. */
BK_FN void bk_rows_claim(BK_GLOBAL float* D, int rstride, int r0, int r1, int* lo, int* hi) {
  if (*lo > *hi) {
    for (int i = r0 * rstride; i < (r1 + 1) * rstride; ++i) D[i] = 0.0f;
    *lo = r0;
    *hi = r1;
    return;
  }
  if (r0 < *lo) {
    for (int i = r0 * rstride; i < *lo * rstride; ++i) D[i] = 0.0f;
    *lo = r0;
  }
  if (r1 > *hi) {
    for (int i = (*hi + 1) * rstride; i < (r1 + 1) * rstride; ++i) D[i] = 0.0f;
    *hi = r1;
  }
}

/* Level coordinate (margin 1) of full-resolution pixel centre x, iv = 2^-v
 * for level v: (x + 0.5) / 2^v + 0.5, the division as a multiply by 2^-v
 * (exact, the same value) */
BK_FN float bk_lod_coord_iv(int x, float iv) { return ((float)x + 0.5f) * iv + 0.5f; }
BK_FN float bk_lod_coord(int x, int v) { return bk_lod_coord_iv(x, 1.0f / (float)(1 << v)); }

/* A coarse part's read-back for one full-resolution row y (m: its record):
 * the two level rows it interpolates (offsets into lod) and the weight of
 * the lower one; returns 0 when both rows are empty (nothing to fetch). */
BK_FN int bk_lod_row(BK_GLOBAL const int* m, BK_GLOBAL const int* flags, int y, int* ra, int* rb, float* ty) {
  int v = m[BK_LP_LEVEL], lw = m[BK_LP_W], lh = m[BK_LP_H];
  float w = bk_lod_coord(y, v);
  int y0 = (int)bk_floor(w);
  *ty = w - (float)y0;
  y0 = y0 < 0 ? 0 : (y0 > lh - 2 ? lh - 2 : y0);
  BK_GLOBAL const int* f = flags + m[BK_LP_FLAGS];
  *ra = m[BK_LP_INDEX] + 4 * y0 * lw;
  *rb = *ra + 4 * lw;
  return f[y0] | f[y0 + 1];
}

/* Colour and coverage of a coarse part along the full-resolution row
 * prepared by bk_lod_row, added to o[4 x] at every column x < width. */
BK_FN void bk_lod_fetch_row(BK_GLOBAL const float* lod, BK_GLOBAL const int* m, int ra, int rb, float ty, int width,
                            BK_GLOBAL float* o) {
  const int v = m[BK_LP_LEVEL], lw = m[BK_LP_W];
  const float iv = 1.0f / (float)(1 << v); /* (once per row) */
  for (int x = 0; x < width; ++x) {
    float u = bk_lod_coord_iv(x, iv);
    int x0 = (int)bk_floor(u);
    float tx = u - (float)x0;
    x0 = x0 < 0 ? 0 : (x0 > lw - 2 ? lw - 2 : x0);
    BK_GLOBAL const float* a = lod + ra + 4 * x0;
    BK_GLOBAL const float* b = lod + rb + 4 * x0;
    const bk_float4 a0 = bk_ld4(a), b0 = bk_ld4(b);
    const bk_float4 top = a0 + (bk_ld4(a + 4) - a0) * tx, bot = b0 + (bk_ld4(b + 4) - b0) * tx;
    bk_st4(bk_ld4(o + 4 * x) + (top + (bot - top) * ty), o + 4 * x);
  }
}

/* One stripe of a coarse level: rows [y0, y0 + sh) of its width x height
 * frame.  The level's particles are a list in row order: list row r (level
 * frame row r + roff) holds particles [rowstart[r], rowstart[r + 1]) of
 * nrows, each at column pos[2i] (fractional) and pos[2i + 1] rows below its
 * row; rowmax[r] is the row's largest footprint, rmax the largest overall.
 * Writes each of the nslots layers' colour and coverage (prefix sums, times
 * `scale` = 4^-v, so per full-resolution pixel) to out + slot * width *
 * height * 4, and per row whether it holds anything to flags[slot * height
 * + row].  D: nslots * sh * (width + 1) * 4 floats of scratch. */
BK_FN void bk_stripe_lod(BK_CONST const float* L, BK_GLOBAL const float* col, BK_GLOBAL const float* geo,
                         BK_GLOBAL const float* pos, BK_GLOBAL const float* nrm, BK_GLOBAL const int* lay,
                         BK_GLOBAL const int* rowstart, BK_GLOBAL const int* rowmax, int nrows, int roff,
                         int width, int height, int nslots, int rmax, float scale, int y0, int sh,
                         BK_GLOBAL float* D, BK_GLOBAL float* out, BK_GLOBAL int* flags) {
  if (y0 + sh > height) sh = height - y0;
  const int rstride = 4 * (width + 1);
  const int lstride = sh * rstride;
  /* per slot, the rows its sprites write, zeroed as they are claimed */
  int slo[BK_MAX_LAYERS], shi[BK_MAX_LAYERS];
  for (int l = 0; l < nslots; ++l) {
    slo[l] = sh;
    shi[l] = -1;
  }
  int r0 = y0 - rmax - roff, r1 = y0 + sh - 1 + rmax - roff;
  if (r0 < 0) r0 = 0;
  if (r1 > nrows - 1) r1 = nrows - 1;
  for (int r = r0; r <= r1; ++r) {
    int reach = rowmax[r];
    int lo = y0 - (r + roff), hi = y0 + sh - 1 - (r + roff);
    if (lo > reach || hi < -reach) continue;
    for (int p = rowstart[r]; p < rowstart[r + 1]; ++p) {
      float n = nrm[p];
      if (n <= 0.0f) continue;
      float R = geo[4 * p];
      int h = bk_footprint(R);
      int dy0 = lo > -h ? lo : -h, dy1 = hi < h ? hi : h;
      if (dy0 > dy1) continue;
      float cx = pos[2 * p];
      if (cx + (float)h < 0.0f || cx - (float)h > (float)(width - 1)) continue;
      BK_GLOBAL float* Dl = D + lay[p] * lstride + (r + roff + dy0 - y0) * rstride;
      bk_rows_claim(D + lay[p] * lstride, rstride, r + roff + dy0 - y0, r + roff + dy1 - y0, &slo[lay[p]],
                    &shi[lay[p]]);
      float c[4] = {col[4 * p] * n, col[4 * p + 1] * n, col[4 * p + 2] * n, col[4 * p + 3] * n};
      bk_span_sprite(L, R, geo[4 * p + 1], geo[4 * p + 2], geo[4 * p + 3], dy0, dy1, Dl, rstride, width, cx,
                     pos[2 * p + 1], c, BK_COARSE_SUBROWS, BK_COARSE_RING_CLASS_OF(bk_fabs(R)), 4);
    }
  }
  for (int l = 0; l < nslots; ++l)
    for (int rr = 0; rr < sh; ++rr) {
      BK_GLOBAL const float* d = D + l * lstride + rr * rstride;
      BK_GLOBAL float* o = out + 4 * ((size_t)l * width * height + (size_t)(y0 + rr) * width);
      if (rr < slo[l] || rr > shi[l]) { /* no sprite reached the row */
        for (int x = 0; x < 4 * width; ++x) o[x] = 0.0f;
        flags[l * height + y0 + rr] = 0;
        continue;
      }
      float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, a3 = 0.0f;
      int any = 0;
      for (int x = 0; x < width; ++x) {
        a0 += d[4 * x]; a1 += d[4 * x + 1]; a2 += d[4 * x + 2]; a3 += d[4 * x + 3];
        o[4 * x] = a0 * scale; o[4 * x + 1] = a1 * scale; o[4 * x + 2] = a2 * scale; o[4 * x + 3] = a3 * scale;
        any |= (d[4 * x] != 0.0f) | (d[4 * x + 1] != 0.0f) | (d[4 * x + 2] != 0.0f) | (d[4 * x + 3] != 0.0f);
      }
      flags[l * height + y0 + rr] = any;
    }
}

/* All coarse levels' stripes as one list of tasks (one launch on OpenCL,
 * one pool on the C++ path: a level's particles mostly fill a band of its
 * rows, so its own few stripes alone would leave compute units idle).  The
 * levels' particles and rows lie one after another in shared arrays;
 * lvinfo holds BK_LV_SIZE ints per level: */
#define BK_LV_V 0       /* the level v */
#define BK_LV_NROWS 1   /* its particle rows (bk_stripe_lod's nrows) */
#define BK_LV_ROFF 2    /* level frame row of particle row 0 */
#define BK_LV_W 3       /* its frame (margin included) */
#define BK_LV_H 4
#define BK_LV_NSLOTS 5  /* its coarse layer parts */
#define BK_LV_RMAX 6    /* the largest footprint */
#define BK_LV_OBASE 7   /* its first layer image in the coarse buffer (floats) */
#define BK_LV_FBASE 8   /* its first layer's row flags */
#define BK_LV_PBASE 9   /* its first particle */
#define BK_LV_RBASE 10  /* its rows' rowstart entries (nrows + 1; per level, from 0) */
#define BK_LV_MBASE 11  /* its rows' rowmax entries (nrows) */
#define BK_LV_TASK0 12  /* its first task; its stripes are tasks [TASK0, TASK0 + stripes) */
#define BK_LV_SIZE 13

/* Task `task` of the coarse levels (sh rows a stripe), D its scratch. */
BK_FN void bk_stripe_lod_task(BK_CONST const float* L, BK_GLOBAL const float* col, BK_GLOBAL const float* geo,
                              BK_GLOBAL const float* pos, BK_GLOBAL const float* nrm, BK_GLOBAL const int* lay,
                              BK_GLOBAL const int* rowstart, BK_GLOBAL const int* rowmax,
                              BK_GLOBAL const int* lvinfo, int nlevels, int task, int sh, BK_GLOBAL float* D,
                              BK_GLOBAL float* lod, BK_GLOBAL int* flags) {
  int k = 0;
  while (k + 1 < nlevels && lvinfo[(k + 1) * BK_LV_SIZE + BK_LV_TASK0] <= task) ++k;
  BK_GLOBAL const int* m = lvinfo + k * BK_LV_SIZE;
  const int y0 = (task - m[BK_LV_TASK0]) * sh;
  if (y0 >= m[BK_LV_H]) return;
  const size_t pb = (size_t)m[BK_LV_PBASE];
  /* 4^-v: per full-resolution pixel */
  const float scale = 1.0f / (float)(1 << (2 * m[BK_LV_V]));
  bk_stripe_lod(L, col + 4 * pb, geo + 4 * pb, pos + 2 * pb, nrm + pb, lay + pb, rowstart + m[BK_LV_RBASE],
                rowmax + m[BK_LV_MBASE], m[BK_LV_NROWS], m[BK_LV_ROFF], m[BK_LV_W], m[BK_LV_H], m[BK_LV_NSLOTS],
                m[BK_LV_RMAX], scale, y0, sh, D, lod + m[BK_LV_OBASE], flags + m[BK_LV_FBASE]);
}

/* Normalisation of coarse-level particles [first, first + count) (span
 * path: the staircase area, wherever the sprite sits). */
BK_FN void bk_norm_list(BK_CONST const float* L, BK_GLOBAL const float* geo, BK_GLOBAL float* nrm, int first,
                        int count) {
  for (int i = first; i < first + count; ++i) {
    if (nrm[i] == 0.0f) continue;
    float sum = bk_span_area(L, geo[4 * i], geo[4 * i + 1], BK_COARSE_RING_CLASS_OF(bk_fabs(geo[4 * i])));
    nrm[i] = sum > 1.0e-12f ? 1.0f / sum : 0.0f;
  }
}

/* One output stripe: rows [y0, y0 + sh) of the width x height frame.
 * Particles live on ngrids pw x ph grids (the frame padded by `pad`; grid 1
 * holds the hidden-background particles, docs/renderer.md); rowmax[grid * ph
 * + gy] is the largest footprint of a particle row, rmax the largest overall.
 * lay[p] is the particle's slot among the nslots full-resolution layers; the
 * nlayers layers composite in the order of lmeta; ncoarse counts their
 * coarse parts (read from lod; 0: the slots are the layers).
 * D is this stripe's scratch: nslots * sh * (width + 1) * 4 floats. */
BK_FN void bk_stripe(BK_CONST const float* L, BK_GLOBAL const float* col, BK_GLOBAL const float* geo,
                     BK_GLOBAL const float* nrm, BK_GLOBAL const int* lay, BK_GLOBAL const int* rowmax,
                     int pw, int ph, int pad, int ngrids, int width, int height, int nslots, int nlayers,
                     int ncoarse, BK_GLOBAL const int* lmeta, BK_GLOBAL const float* lod,
                     BK_GLOBAL const int* lodflags, int rmax, float span_radius, int stamps, int y0,
                     int sh, BK_GLOBAL float* D, BK_GLOBAL float* out) {
  const int rstride = 4 * (width + 1);
  const int lstride = sh * rstride;
  /* the stamps' room follows the full stripe's difference rows */
  BK_GLOBAL float* sts = D + nslots * lstride;
  int tag[BK_STAMP_SLOTS], slast[BK_STAMP_LAST];
  bk_stamp_last_init(slast);
  if (stamps)
    for (int i = 0; i < BK_STAMP_SLOTS; ++i) tag[i] = -1;
  if (y0 + sh > height) sh = height - y0;
  /* per slot, the stripe rows [slo, shi] its sprites write, zeroed as the
   * range grows (bk_rows_claim); the rest are never read */
  int slo[BK_MAX_LAYERS], shi[BK_MAX_LAYERS];
  for (int l = 0; l < nslots; ++l) {
    slo[l] = sh;
    shi[l] = -1;
  }
  /* particle rows that can reach the stripe */
  int g0 = y0 + pad - rmax, g1 = y0 + sh - 1 + pad + rmax;
  if (g0 < 0) g0 = 0;
  if (g1 > ph - 1) g1 = ph - 1;
  /* grid 0: the pixels; grid 1 (when present): hidden-background particles */
  for (int grid = 0; grid < ngrids; ++grid)
  for (int gy = g0; gy <= g1; ++gy) {
    int reach = rowmax[grid * ph + gy];
    /* sprite rows dy = (output row + pad) - gy that fall in the stripe */
    int lo = y0 + pad - gy, hi = y0 + sh - 1 + pad - gy;
    if (lo > reach || hi < -reach) continue;
    for (int gx = 0; gx < pw; ++gx) {
      int p = (grid * ph + gy) * pw + gx;
      float n = nrm[p];
      if (n == 0.0f) continue;
      float R = geo[4 * p];
      int h = bk_footprint(R);
      int dy0 = lo > -h ? lo : -h, dy1 = hi < h ? hi : h;
      if (dy0 > dy1) continue;
      int cx = gx - pad;
      if (cx + h < 0 || cx - h > width - 1) continue;
      BK_GLOBAL float* Dl = D + lay[p] * lstride + (gy + dy0 - pad - y0) * rstride;
      {
        int l = lay[p], r0 = gy + dy0 - pad - y0, r1 = gy + dy1 - pad - y0;
        bk_rows_claim(D + l * lstride, rstride, r0, r1, &slo[l], &shi[l]);
      }
      float c[4] = {col[4 * p], col[4 * p + 1], col[4 * p + 2], col[4 * p + 3]};
      if (n < 0.0f) { /* a point: its own pixel */
        if (dy0 <= 0 && dy1 >= 0 && cx >= 0 && cx < width) {
          BK_GLOBAL float* Dr = Dl + (0 - dy0) * rstride;
          for (int k = 0; k < 4; ++k) {
            Dr[4 * cx + k] += c[k];
            Dr[4 * (cx + 1) + k] -= c[k];
          }
        }
        continue;
      }
      float s = geo[4 * p + 1], ex = geo[4 * p + 2], ey = geo[4 * p + 3];
      if (stamps && bk_stamped(R, span_radius)) {
        bk_stamp_sprite(L, R, s, ex, ey, dy0, dy1, Dl, rstride, width, cx, c, tag, sts, slast);
        continue;
      }
      if (bk_fabs(R) >= span_radius) {
        for (int k = 0; k < 4; ++k) c[k] *= n;
        bk_span_sprite(L, R, s, ex, ey, dy0, dy1, Dl, rstride, width, (float)cx, 0.0f, c, 0, -1, 4);
        continue;
      }
      int xa = cx - h < 0 ? 0 : cx - h, xb = cx + h > width - 1 ? width - 1 : cx + h;
      for (int dy = dy0; dy <= dy1; ++dy) {
        BK_GLOBAL float* Dr = Dl + (dy - dy0) * rstride;
        for (int x = xa; x <= xb; ++x) {
          /* image rows go down, camera y goes up */
          float w = n * bk_pixel_weight(L, (float)(x - cx), (float)(-dy), R, s, ex, ey);
          if (w == 0.0f) continue;
          for (int k = 0; k < 4; ++k) {
            Dr[4 * x + k] += w * c[k];
            Dr[4 * (x + 1) + k] -= w * c[k];
          }
        }
      }
    }
  }
  /* prefix sums along each row, then the front-to-back composite, over the
   * slots and layers that hold something on the row (the others are zero
   * there and the composite would skip them: the same result), one live
   * layer at a time along the whole row: its colour and coverage into the
   * row buffer lb (the slot's prefix sums, then its coarse parts added),
   * then its composite step at every pixel into the output row and the
   * transmittance row Tr.  (Per pixel, all layers at once, the loops over
   * layers and parts took twice the instructions.) */
  BK_GLOBAL float* lb = sts + (stamps ? BK_STAMP_SCRATCH : 0);
  BK_GLOBAL float* Tr = lb + 4 * width;
  for (int r = 0; r < sh; ++r) {
    int act[BK_MAX_LAYERS], nact = 0;
    for (int l = 0; l < nslots; ++l)
      if (slo[l] <= r && r <= shi[l]) act[nact++] = l;
    /* the coarse parts that hold something on this row */
    int ne = 0, el[BK_MAX_LAYERS * BK_LM_MAXPART], ep[BK_MAX_LAYERS * BK_LM_MAXPART];
    int ra[BK_MAX_LAYERS * BK_LM_MAXPART], rb[BK_MAX_LAYERS * BK_LM_MAXPART];
    float ty[BK_MAX_LAYERS * BK_LM_MAXPART];
    /* the layers live on this row, in composite order: live layer j reads
     * full-resolution slot lq[j] (-1: none, or nothing on this row) and the
     * coarse parts e with el[e] == j (in order of e) */
    int nlive = 0, lq[BK_MAX_LAYERS];
    if (ncoarse == 0) {
      /* the slots are the layers, in order */
      for (int j = 0; j < nact; ++j) lq[nlive++] = act[j];
    } else {
      for (int l = 0; l < nlayers; ++l) {
        int q = lmeta[BK_LM_SIZE * l + BK_LM_FULL];
        int qa = q >= 0 && slo[q] <= r && r <= shi[q] ? q : -1;
        int np = lmeta[BK_LM_SIZE * l + BK_LM_NPART], first = ne;
        for (int j = 0; j < np; ++j) {
          int off = BK_LM_SIZE * l + BK_LM_PART + BK_LP_SIZE * j;
          if (bk_lod_row(lmeta + off, lodflags, y0 + r, &ra[ne], &rb[ne], &ty[ne])) {
            el[ne] = nlive;
            ep[ne] = off;
            ++ne;
          }
        }
        if (qa >= 0 || ne > first) lq[nlive++] = qa;
      }
    }
    BK_GLOBAL float* op = out + 4 * (size_t)(y0 + r) * width;
    for (int x = 0; x < width; ++x) {
      bk_st4(bk_f4(0.0f, 0.0f, 0.0f, 0.0f), op + 4 * x);
      Tr[x] = 1.0f;
    }
    int e = 0;
    for (int j = 0; j < nlive; ++j) {
      if (lq[j] >= 0) {
        BK_GLOBAL const float* d = D + lq[j] * lstride + r * rstride;
        bk_float4 a = bk_f4(0.0f, 0.0f, 0.0f, 0.0f);
        for (int x = 0; x < width; ++x) {
          a = a + bk_ld4(d + 4 * x);
          bk_st4(a, lb + 4 * x);
        }
      } else {
        for (int x = 0; x < width; ++x) bk_st4(bk_f4(0.0f, 0.0f, 0.0f, 0.0f), lb + 4 * x);
      }
      for (; e < ne && el[e] == j; ++e)
        bk_lod_fetch_row(lod, lmeta + ep[e], ra[e], rb[e], ty[e], width, lb);
      for (int x = 0; x < width; ++x) bk_composite_step(lb + 4 * x, Tr + x, op + 4 * x);
    }
  }
}

#endif /* BOKEH_SPLAT_H */
