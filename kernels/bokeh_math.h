/* bokeh_math.h -- the per-pixel maths of the lens model, written once.
 *
 * Included verbatim by the OpenCL kernels (kernels/splat.cl) and by the C++
 * library (src/lens, src/splat, src/trace).  It must stay valid OpenCL C 1.2
 * and valid C++17: plain functions on floats and ints, no templates, no
 * structs passed by value across the host/device boundary.  The lens is a
 * flat float block (BK_L_* offsets below) so host and device agree on layout
 * without alignment rules.
 *
 * Conventions (docs/lens-model.md):
 *   - film / camera coordinates: x right, y UP, origin at the optical centre,
 *     in pixels.  Image rows go down, so an image offset (dx, dy_img) is the
 *     camera offset (dx, -dy_img).
 *   - a far sprite (behind focus, signed radius > 0) is the aperture as seen
 *     from the front in camera coordinates; a near sprite (radius < 0) is its
 *     point mirror.
 *   - rho = |u| / r_edge(theta), u the unit-aperture lens point.
 */
#ifndef BOKEH_MATH_H
#define BOKEH_MATH_H

#ifdef __OPENCL_VERSION__
#define BK_FN inline
/* (forced: PoCL's compiler left the stamp functions and bk_span_add as calls
 * through private arrays; inlined, the stripes take 9% fewer instructions
 * at 1080p, R = 8 and 64, the same bytes) */
#define BK_FN_INLINE inline __attribute__((always_inline))
#define BK_CONST __constant
#define BK_GLOBAL __global
#define bk_sqrt sqrt
#define bk_exp exp
#define bk_pow pow
#define bk_fabs fabs
#define bk_floor floor
#define bk_cos cos
#define bk_sin sin
#define bk_fmin fmin
#define bk_fmax fmax
/* four floats as one value (a pixel's premultiplied rgb + alpha): one SIMD
 * add per pixel instead of four scalar ones; element-wise, so it rounds as
 * the scalar code would */
typedef float4 bk_float4;
#define bk_f4(a, b, c, d) ((float4)((a), (b), (c), (d)))
#define bk_ld4(p) vload4(0, (p))
#define bk_st4(v, p) vstore4((v), 0, (p))
#define bk_e4(v, k) ((k) == 0 ? (v).s0 : (k) == 1 ? (v).s1 : (k) == 2 ? (v).s2 : (v).s3)
/* an int kept in a float buffer, bit for bit */
#define bk_float_as_int(x) as_int(x)
#define bk_int_as_float(i) as_float(i)
/* two pixels' four floats as one value (bk_stamp_add): where the target has
 * 8-wide SIMD one add for two pixels; element-wise like bk_float4 */
typedef float8 bk_float8;
#define bk_f8(lo, hi) ((float8)((lo), (hi)))
#define bk_ld8(p) vload8(0, (p))
#define bk_st8(v, p) vstore8((v), 0, (p))
/* (v[i] x 4, v[j] x 4) */
#define bk_pair8(v, i, j) ((float8)((float4)(bk_e4(v, i)), (float4)(bk_e4(v, j))))
/* (a x 4, b x 4) */
#define bk_two8(a, b) ((float8)((float4)(a), (float4)(b)))
#else
#include <cmath>
#include <cstring>
#define BK_FN static inline
/* a small function on an inner loop that GCC's size heuristics would leave
 * out of line (bk_span_add: a call per span cost the coarse levels) */
#define BK_FN_INLINE static inline __attribute__((always_inline))
#define BK_CONST
#define BK_GLOBAL
#define bk_sqrt std::sqrt
#define bk_exp std::exp
#define bk_pow std::pow
#define bk_fabs std::fabs
#define bk_floor std::floor
#define bk_cos std::cos
#define bk_sin std::sin
#define bk_fmin std::fmin
#define bk_fmax std::fmax
typedef float bk_float4 __attribute__((vector_size(16)));
static inline bk_float4 bk_f4(float a, float b, float c, float d) { bk_float4 v = {a, b, c, d}; return v; }
static inline bk_float4 bk_ld4(const float* p) { bk_float4 v; std::memcpy(&v, p, sizeof v); return v; }
static inline void bk_st4(bk_float4 v, float* p) { std::memcpy(p, &v, sizeof v); }
#define bk_e4(v, k) ((v)[k])
static inline int bk_float_as_int(float x) { int i; std::memcpy(&i, &x, sizeof i); return i; }
static inline float bk_int_as_float(int i) { float x; std::memcpy(&x, &i, sizeof x); return x; }
/* (macros, not functions: a function returning 32 bytes of vector would
 * have an ABI that depends on the target) */
typedef float bk_float8 __attribute__((vector_size(32)));
typedef float bk_float8_u __attribute__((vector_size(32), aligned(4), may_alias)); /* unaligned access */
#define bk_f8(lo, hi) __builtin_shufflevector((lo), (hi), 0, 1, 2, 3, 4, 5, 6, 7)
#define bk_ld8(p) (*(const bk_float8_u*)(p))
#define bk_st8(v, p) (*(bk_float8_u*)(p) = (v))
#define bk_pair8(v, i, j) __builtin_shufflevector((v), (v), i, i, i, i, j, j, j, j)
#define bk_two8(a, b) (bk_float8){(a), (a), (a), (a), (b), (b), (b), (b)}
#endif

#define BK_PI 3.14159265358979323846f

/* ---- profile families (model.md section 2) ---- */
#define BK_PROFILE_FLAT 0
#define BK_PROFILE_GAUSSIAN 1   /* a = sigma (in rho units)                 */
#define BK_PROFILE_RAMP_UP 2    /* a = strength t: p = 1 - t + t*rho        */
#define BK_PROFILE_RAMP_DOWN 3  /* a = strength t: p = 1 - t*rho            */
#define BK_PROFILE_DONUT 4      /* a = inner radius, b = edge softness       */
#define BK_PROFILE_RIM 5        /* a = rim strength, b = rim width           */
#define BK_PROFILE_TABLE 6      /* n knots, equally spaced on [0, 1]        */
#define BK_TABLE_MAX 64

/* ---- one profile record inside the lens block ---- */
#define BK_P_FAMILY 0
#define BK_P_A 1
#define BK_P_B 2
#define BK_P_NTAB 3
#define BK_P_NORM 4  /* 1 / (M1 * Theta): density scale for unit radius, s = 1 */
#define BK_P_TAB 8
#define BK_P_SIZE (BK_P_TAB + BK_TABLE_MAX)

/* ---- the lens block ---- */
#define BK_MAX_BLADES 16
#define BK_L_BLADES 0      /* 0 = circle                                   */
#define BK_L_CURV 1        /* 0 = straight blades, 1 = circle              */
#define BK_L_COSPIN 2      /* cos(pi / n)                                  */
#define BK_L_CATK 3        /* cat's eye k                                  */
#define BK_L_CATG 4        /* cat's eye gamma                              */
#define BK_L_HALFDIAG 5    /* h: half the image diagonal, pixels           */
#define BK_L_CX 6          /* optical centre x in image pixel coordinates  */
#define BK_L_CY 7          /* optical centre y in image pixel coordinates  */
#define BK_L_NORMALS 8     /* 2 * BK_MAX_BLADES blade normals (camera)     */
#define BK_L_FAR (BK_L_NORMALS + 2 * BK_MAX_BLADES)
#define BK_L_NEAR (BK_L_FAR + BK_P_SIZE)
/* the span path (bokeh_splat.h): the aperture outline as a convex polygon in
 * camera coordinates on the unit aperture, and each profile as nested flat
 * rings (radius, amplitude) whose staircase keeps each ring's energy */
#define BK_MAX_OUTLINE 96
#define BK_MAX_RINGS 24
#define BK_L_NOUT (BK_L_NEAR + BK_P_SIZE)
#define BK_L_OUT (BK_L_NOUT + 1)
#define BK_R_COUNT 0
#define BK_R_RHO 1
#define BK_R_AMP (1 + BK_MAX_RINGS)
#define BK_R_SIZE (1 + 2 * BK_MAX_RINGS)
/* ring tables per radius class: rings no narrower than about 1.5 px, so a
 * small sprite takes few rings ("model no more than the sprite shows") */
#define BK_RING_CLASSES 4
#define BK_L_RFAR (BK_L_OUT + 2 * BK_MAX_OUTLINE)
#define BK_L_RNEAR (BK_L_RFAR + BK_RING_CLASSES * BK_R_SIZE)
/* per ring class, the stride through the outline's vertices that small
 * sprites take (a sub-polygon through the blade corners whose deviation from
 * the outline stays below 0.05 px at the class's largest radius) */
#define BK_L_OSTRIDE (BK_L_RNEAR + BK_RING_CLASSES * BK_R_SIZE)
/* per ring class, the area of the (sub-)polygon that class walks, unit
 * aperture (pi for a circle): the span path's normalisation */
#define BK_L_OAREA (BK_L_OSTRIDE + BK_RING_CLASSES)
#define BK_L_SIZE (BK_L_OAREA + BK_RING_CLASSES)
/* class c holds at most bk_ring_class_max(c) rings, for |R| < bk_ring_class_top(c) */
#define BK_RING_CLASS_OF(aR) ((aR) < 6.0f ? 0 : ((aR) < 12.0f ? 1 : ((aR) < 24.0f ? 2 : 3)))

/* Signed CoC diameter on the sensor in mm (model.md section 1).
 * f focal length, A aperture diameter, S focus distance, z depth, all mm.
 * z = +inf gives the finite limit A f / (S - f). */
BK_FN float bk_coc_mm(float f, float A, float S, float z) {
  if (z > 3.0e38f) return A * f / (S - f);
  return A * f * (z - S) / (z * (S - f));
}

/* Radial profile p(rho), unnormalised, rho >= 0 (0 outside [0, 1]). */
BK_FN float bk_profile_eval(BK_CONST const float* P, float rho) {
  if (rho > 1.0f) return 0.0f;
  int fam = (int)P[BK_P_FAMILY];
  float a = P[BK_P_A], b = P[BK_P_B];
  if (fam == BK_PROFILE_FLAT) return 1.0f;
  if (fam == BK_PROFILE_GAUSSIAN) return bk_exp(-0.5f * rho * rho / (a * a));
  if (fam == BK_PROFILE_RAMP_UP) return 1.0f - a + a * rho;
  if (fam == BK_PROFILE_RAMP_DOWN) return 1.0f - a * rho;
  if (fam == BK_PROFILE_DONUT) {
    /* zero inside a, one outside a + b, linear in between */
    if (b <= 0.0f) return rho >= a ? 1.0f : 0.0f;
    float t = (rho - a) / b;
    return t <= 0.0f ? 0.0f : (t >= 1.0f ? 1.0f : t);
  }
  if (fam == BK_PROFILE_RIM) {
    /* flat base with a linear rise of height a over the outer width b */
    float t = (rho - (1.0f - b)) / b;
    return 1.0f + a * (t <= 0.0f ? 0.0f : t);
  }
  /* tabulated, piecewise linear */
  {
    int n = (int)P[BK_P_NTAB];
    float x = rho * (float)(n - 1);
    int i = (int)bk_floor(x);
    if (i >= n - 1) return P[BK_P_TAB + n - 1];
    float t = x - (float)i;
    return P[BK_P_TAB + i] * (1.0f - t) + P[BK_P_TAB + i + 1] * t;
  }
}

/* Squeeze factor s(q) = 1 - k q^gamma (model.md section 4).  Inside the frame
 * q <= 1 and s >= 1 - k > 0; overscan pixels (q > 1) continue the curve but
 * never below BK_MIN_SQUEEZE, so a sprite never flattens or turns inside out. */
#define BK_MIN_SQUEEZE 0.05f
BK_FN float bk_squeeze(BK_CONST const float* L, float q) {
  float k = L[BK_L_CATK];
  if (k <= 0.0f || q <= 0.0f) return 1.0f;
  float s = 1.0f - k * bk_pow(q, L[BK_L_CATG]);
  return s > BK_MIN_SQUEEZE ? s : BK_MIN_SQUEEZE;
}

/* Aperture-relative radius rho of a unit-aperture lens point (ux, uy),
 * camera coordinates: |u| / r_edge(theta).  r_edge blends the n-gon whose
 * vertices lie on the unit circle toward that circle by the curvature. */
BK_FN float bk_aperture_rho(BK_CONST const float* L, float ux, float uy) {
  float r = bk_sqrt(ux * ux + uy * uy);
  int n = (int)L[BK_L_BLADES];
  if (n < 3 || r == 0.0f) return r;
  float m = -1.0e30f;
  for (int k = 0; k < n; ++k) {
    float d = ux * L[BK_L_NORMALS + 2 * k] + uy * L[BK_L_NORMALS + 2 * k + 1];
    m = d > m ? d : m;
  }
  /* polygon edge along this ray: r_poly = r * cos(pi/n) / m */
  float c = L[BK_L_CURV];
  float r_edge_over_r = (1.0f - c) * L[BK_L_COSPIN] / m + c / r;
  return 1.0f / r_edge_over_r;
}

/* Radial unit vector and squeeze for a particle at image pixel (px, py)
 * (pixel centre = integer + 0.5).  Writes camera-coordinate direction. */
BK_FN float bk_film_squeeze(BK_CONST const float* L, float px, float py,
                            float* ex, float* ey) {
  float x = px - L[BK_L_CX];
  float y = -(py - L[BK_L_CY]);
  float r = bk_sqrt(x * x + y * y);
  if (r == 0.0f) {
    *ex = 1.0f;
    *ey = 0.0f;
    return 1.0f;
  }
  *ex = x / r;
  *ey = y / r;
  return bk_squeeze(L, r / L[BK_L_HALFDIAG]);
}

/* Map a camera-coordinate sprite offset (dx, dy) in pixels to the unit
 * aperture: undo the squeeze along (ex, ey), divide by the signed radius
 * (negative radius = near = point mirror). */
BK_FN void bk_offset_to_lens(float dx, float dy, float R, float s, float ex,
                             float ey, float* ux, float* uy) {
  float dr = dx * ex + dy * ey;
  float k = (1.0f / s - 1.0f) * dr;
  *ux = (dx + k * ex) / R;
  *uy = (dy + k * ey) / R;
}

/* Continuous sprite density at a camera offset (dx, dy) pixels, for a sprite
 * of signed radius R (pixels, |R| > 0) and squeeze s along (ex, ey).
 * Integrates to 1 over the plane. */
BK_FN float bk_sprite_density(BK_CONST const float* L, float dx, float dy,
                              float R, float s, float ex, float ey) {
  float ux, uy;
  bk_offset_to_lens(dx, dy, R, s, ex, ey, &ux, &uy);
  float rho = bk_aperture_rho(L, ux, uy);
  BK_CONST const float* P = L + (R > 0.0f ? BK_L_FAR : BK_L_NEAR);
  return bk_profile_eval(P, rho) * P[BK_P_NORM] / (R * R * s);
}

/* Sub-samples per axis used for small sprites: below this radius a pixel's
 * weight is the mean over a grid inside it, so tiny sprites vary smoothly. */
#define BK_SS_RADIUS 2.0f
#define BK_SS_N 4

/* Unnormalised weight of the pixel at camera offset (dx, dy) from the sprite
 * centre: the profile at the pixel centre times an antialiased edge coverage
 * (a box filter across the aperture outline, measured along the ray from the
 * centre).  The renderer divides by the sum of these weights over the
 * footprint, so every sprite carries exactly its pixel's energy. */
BK_FN float bk_pixel_weight1(BK_CONST const float* L, BK_CONST const float* P,
                             float dx, float dy, float R, float s, float ex,
                             float ey, float pix) {
  float d = bk_sqrt(dx * dx + dy * dy);
  if (d == 0.0f) return bk_profile_eval(P, 0.0f);
  float ux, uy;
  bk_offset_to_lens(dx, dy, R, s, ex, ey, &ux, &uy);
  float rho = bk_aperture_rho(L, ux, uy);
  /* signed distance (pixels) from this point to the outline along the ray */
  float e = d * (1.0f - rho) / rho / pix;
  float cov = e + 0.5f;
  cov = cov < 0.0f ? 0.0f : (cov > 1.0f ? 1.0f : cov);
  if (cov == 0.0f) return 0.0f;
  return bk_profile_eval(P, rho < 1.0f ? rho : 1.0f) * cov;
}

BK_FN float bk_pixel_weight(BK_CONST const float* L, float dx, float dy,
                            float R, float s, float ex, float ey) {
  BK_CONST const float* P = L + (R > 0.0f ? BK_L_FAR : BK_L_NEAR);
  float aR = bk_fabs(R);
  /* beyond the outline's reach (the aperture lies inside the circle of radius
   * |R|, the edge ramp adds half a pixel, a sub-sample sits up to 0.53 px off) */
  float d2 = dx * dx + dy * dy, lim = aR + 1.1f;
  if (d2 > lim * lim) return 0.0f;
  if (aR >= BK_SS_RADIUS) return bk_pixel_weight1(L, P, dx, dy, R, s, ex, ey, 1.0f);
  /* a sprite inside its own pixel: the box-filtered sprite is that pixel */
  if (aR <= 0.5f) return (dx == 0.0f && dy == 0.0f) ? 1.0f : 0.0f;
  float acc = 0.0f;
  const float h = 1.0f / (float)BK_SS_N;
  for (int j = 0; j < BK_SS_N; ++j)
    for (int i = 0; i < BK_SS_N; ++i)
      acc += bk_pixel_weight1(L, P, dx + ((float)i + 0.5f) * h - 0.5f,
                              dy + ((float)j + 0.5f) * h - 0.5f, R, s, ex, ey, h);
  return acc * (h * h);
}

/* Half-size in pixels of a sprite's square footprint. */
BK_FN int bk_footprint(float R) { return (int)(bk_fabs(R) + 1.5f); }

#endif /* BOKEH_MATH_H */
