// The fast path: levels of detail (docs/renderer.md) against the
// full-resolution span path and the exact per-pixel path, on the golden
// point-light cases and a textured scene; both paths; run to run.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>

#include "kernels/bokeh_splat.h"
#include "test_util.h"

using namespace bokeh;

namespace {

std::vector<float> render_opt(const bt::Frame& f, const Camera& cam, const Lens& lens, float detail, bool exact,
                              bool opencl, RenderStats* st = nullptr) {
  RenderOptions o;
  o.detail = detail;
  o.exact = exact;
  o.path = opencl ? RenderOptions::Path::OpenCL : RenderOptions::Path::Cpu;
  return render_frame(f.input(), cam, lens, o, st);
}

bt::Frame light(int w, int h, const Camera& cam, int lx, int ly, float R, float e) {
  bt::Frame f(w, h, (float)cam.focus, 0, 0, 0, 0);
  f.set(lx, ly, e, 0.5f * e, 0.25f * e, (float)bt::depth_for_radius(cam, R, w));
  return f;
}

bt::Frame textured(int w, int h, const Camera& cam) {
  bt::Frame f(w, h, 1.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      bool ch = ((x / 8) + (y / 8)) % 2;
      // a ground plane from near focus to far behind it, a near block in front
      float z = (float)(1.0 / (0.5 - 0.45 * y / h));
      float r = ch ? 0.8f : 0.1f, g = ch ? 0.5f : 0.2f, b = (float)x / w;
      if (x > w / 5 && x < w / 3 && y > h / 3 && y < 2 * h / 3) { z = 0.9f; r = 0.9f; g = 0.1f; b = 0.1f; }
      f.set(x, y, r, g, b, z);
    }
  for (int k = 0; k < 8; ++k) f.set(20 + 27 * k, 15 + 14 * k, 60.0f, 45.0f, 25.0f, (float)(1.0 / (0.5 - 0.05 * k)));
  return f;
}

double channel_sum(const std::vector<float>& img, int c) {
  double s = 0;
  for (size_t i = c; i < img.size(); i += 4) s += img[i];
  return s;
}

}  // namespace

// An isolated point light in a layer drawn at a coarse level is a highlight:
// it keeps full resolution and its sharp outline, so it renders as on the
// full-resolution path (to float rounding).
TEST(LevelsOfDetail, IsolatedLightKeepsFullResolution) {
  Camera cam = bt::artist_camera();
  cam.max_radius = 80;
  Lens l = preset("vintage");
  for (float R : {40.f, -30.f}) {
    bt::Frame f = light(200, 160, cam, 100, 70, R, 100.f);
    RenderStats st;
    auto fast = render_opt(f, cam, l, 8.f, false, false, &st);
    auto full = render_opt(f, cam, l, 0.f, false, false);
    int v = *std::max_element(st.layer_level.begin(), st.layer_level.end());
    EXPECT_GE(v, 1) << "R " << R << ": the light's layer should be coarse";
    EXPECT_EQ(st.lod_highlights, 1) << "R " << R;
    double l1 = 0;
    for (size_t i = 0; i < fast.size(); ++i) l1 += std::fabs(fast[i] - full[i]);
    EXPECT_LT(l1 / 100.0, 1e-5) << "R " << R;
  }
}

// Lights a few pixels wide (6 x 6 px, off the level's block grid) on a dim
// background at the same depth, drawn at a coarse level (detail 4: R = 12 at
// level 1, R = 20 at level 2): a light in the frame and one cut by its top
// edge keep full resolution (the edge pixels the padding repeats would make a
// light on the border look as long as the padding), so the frame renders as
// at full resolution where the lights are (relative L1 over the lights'
// energy within 2e-3), while the background merges.
TEST(LevelsOfDetail, SmallLightsAndBorderLightsKeepFullResolution) {
  Camera cam = bt::artist_camera();
  cam.max_radius = 80;
  Lens l = preset("vintage");
  for (float R : {12.f, 20.f}) {
    bt::Frame f(160, 120, (float)cam.focus, 0, 0, 0, 0);
    const float z = (float)bt::depth_for_radius(cam, R, f.w);
    for (int y = 0; y < f.h; ++y)
      for (int x = 0; x < f.w; ++x) f.set(x, y, 0.01f, 0.01f, 0.01f, z);
    const int lights[2][2] = {{61, 45}, {117, 0}};
    for (auto& q : lights)
      for (int j = 0; j < 6; ++j)
        for (int i = 0; i < 6; ++i) f.set(q[0] + i, q[1] + j, 300.f, 280.f, 250.f, z);
    RenderStats st;
    auto fast = render_opt(f, cam, l, 4.f, false, false, &st);
    auto full = render_opt(f, cam, l, 0.f, false, false);
    ASSERT_GT(st.lod_particles, 0) << "R " << R << ": the background should merge";
    EXPECT_GE(st.lod_highlights, 72) << "R " << R << ": every pixel of both lights is a highlight";
    EXPECT_LT(st.lod_highlights, 72 + 6 * 40) << "R " << R << ": the background is no highlight";
    double l1 = 0;
    for (size_t i = 0; i < fast.size(); i += 4) l1 += std::fabs(fast[i] - full[i]);
    const double E = 2 * 36 * 300.0;
    std::printf("R %4.1f: highlights %ld, relative L1 vs full resolution %.5f\n", R, st.lod_highlights, l1 / E);
    EXPECT_LT(l1 / E, 2e-3) << "R " << R;
  }
}

// A uniform frame at one depth stays uniform at every level, up to its
// border: the padding repeats the edge pixels as far as the coarse levels'
// read-back reaches, not only as far as a full-resolution sprite does.  The
// frame sizes end inside a block (overhang on the far side) or on one.  Every
// pixel within 1e-4 of its input (measured 4.5e-6 at most; with the padding
// at the sprite's footprint only, the border was up to 1.1% dark at R = 40
// and 2.3% at R = 130).
TEST(LevelsOfDetail, UniformFrameStaysUniformAtItsBorder) {
  Camera cam = bt::artist_camera();
  cam.max_radius = 300;
  Lens l = preset("ideal");
  const float c[4] = {0.2f, 0.7f, 0.3f, 1.f};
  for (int sz : {0, 1})
    for (float R : {9.f, 17.f, 40.f, 64.f, 130.f, -50.f}) {
      const int w = sz ? 256 : 177, h = sz ? 128 : 161;
      bt::Frame f(w, h, (float)bt::depth_for_radius(cam, R, w), c[0], c[1], c[2], c[3]);
      RenderStats st;
      auto img = render_opt(f, cam, l, 4.f, false, false, &st);
      ASSERT_GT(st.lod_particles, 0) << "R " << R << ": the frame should be drawn at a coarse level";
      double worst = 0;
      int wx = -1, wy = -1;
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
          for (int k = 0; k < 4; ++k) {
            double e = std::fabs(img[4 * ((size_t)y * w + x) + k] - c[k]);
            if (e > worst) { worst = e; wx = x; wy = y; }
          }
      std::printf("%dx%d R %6.1f: largest error %.2e at (%d, %d)\n", w, h, R, worst, wx, wy);
      EXPECT_LT(worst, 1e-4) << w << "x" << h << " R " << R << " at (" << wx << ", " << wy << ")";
    }
}

// A bright patch (24 x 24 px: too large to be a highlight, it reaches into
// the ring of blocks next to its centre) drawn at a coarse level keeps its
// energy (1e-3) and centroid (0.05 px), and differs from the full-resolution
// render by the coarse level's softer outline: relative L1 within 0.35 * 2^v / R (measured
// 0.0059, 0.0099, 0.0049, 0.0046 for R = 24, 40, 60, -30 at --detail 8; at the
// 4, where R = 40 and 60 make the patch a highlight, 0.0198 and 0.0245
// for R = 24 and -30; 0.0198 and 0.0150 before BK_COARSE_RING_CLASS_OF, when a
// coarse sprite took its own radius's ring class; at the default 3, R = 24 and
// -20 at level 2; there R = -30 is drawn at level 3, where the patch fits the
// 5 x 5 blocks of 8 px at a highlight's centre and is one, by design).
TEST(LevelsOfDetail, BrightPatchKeepsEnergyCentroidAndShape) {
  Camera cam = bt::artist_camera();
  cam.max_radius = 80;
  Lens l = preset("vintage");
  struct C { float R; int x, y; float detail; };
  for (C c : {C{24.f, 70, 60, 8.f}, C{40.f, 100, 70, 8.f}, C{60.f, 90, 80, 8.f}, C{-30.f, 120, 60, 8.f},
              C{24.f, 70, 60, 4.f}, C{-30.f, 120, 60, 4.f}, C{24.f, 70, 60, RenderOptions{}.detail},
              C{-20.f, 120, 60, RenderOptions{}.detail}}) {
    bt::Frame f(220, 180, (float)cam.focus, 0, 0, 0, 0);
    float z = (float)bt::depth_for_radius(cam, c.R, f.w);
    for (int j = 0; j < 24; ++j)
      for (int i = 0; i < 24; ++i) f.set(c.x + i, c.y + j, 2.f, 1.f, 0.5f, z);
    const double E = 24 * 24 * 2.0;
    RenderStats st;
    auto fast = render_opt(f, cam, l, c.detail, false, false, &st);
    auto full = render_opt(f, cam, l, 0.f, false, false);
    ASSERT_GT(st.lod_particles, 0) << "R " << c.R << ": no coarse level used";
    EXPECT_EQ(st.lod_highlights, 0) << "R " << c.R << ": the patch is no highlight";
    int v = *std::max_element(st.layer_level.begin(), st.layer_level.end());
    double e = channel_sum(fast, 0);
    EXPECT_NEAR(e, E, 1e-3 * E) << "R " << c.R;
    double mx[2] = {0, 0}, my[2] = {0, 0}, l1 = 0;
    for (int y = 0; y < f.h; ++y)
      for (int x = 0; x < f.w; ++x) {
        size_t i = 4 * ((size_t)y * f.w + x);
        mx[0] += fast[i] * (x + 0.5); my[0] += fast[i] * (y + 0.5);
        mx[1] += full[i] * (x + 0.5); my[1] += full[i] * (y + 0.5);
        l1 += std::fabs(fast[i] - full[i]);
      }
    double ef = channel_sum(full, 0);
    double cx = mx[0] / e - mx[1] / ef, cy = my[0] / e - my[1] / ef;
    EXPECT_LT(std::hypot(cx, cy), 0.05) << "R " << c.R << " centroid shift";
    double rel = l1 / E, lim = 0.35 * (1 << v) / std::fabs(c.R);
    std::printf("R %5.1f detail %g level %d: relative L1 vs full resolution %.4f (limit %.4f)\n", c.R, c.detail, v,
                rel, lim);
    EXPECT_LT(rel, lim) << "R " << c.R;
  }
}

// A textured scene (a receding plane from in focus to R = 40, a near block,
// HDR lights): the fast path (at detail 8, 4 and the default, 3) against the
// exact per-pixel path, against the full-resolution span path, and the span
// path against the exact one.  Relative RMS measured when 3 became the default
// (2026-12-21): fast vs span 0.0016, 0.0045 and 0.0080 (bounds 0.004,
// 0.006, 0.01); fast vs exact 0.0049, 0.0065 and 0.0094 against the span
// path's own 0.0046 (bounds that + 0.002, + 0.003, + 0.005: the default's
// bounds are the ones the test had for 4, kept, not widened for 3).  The coarser
// default softens more (its coarse sprites are 3-6 level px, not 4-8); the
// harness's errors against the ray-traced references do not see it (README,
// "Speed against accuracy").
TEST(LevelsOfDetail, TexturedSceneCloseToExactPath) {
  Camera cam = bt::artist_camera(2.0, 100.0);
  cam.max_radius = 60;
  Lens l = preset("vintage");
  bt::Frame f = textured(192, 144, cam);
  auto full = render_opt(f, cam, l, 0.f, false, false);
  auto exact = render_opt(f, cam, l, 0.f, true, false);
  auto rms = [&](const std::vector<float>& a, const std::vector<float>& b) {
    double s = 0, m = 0;
    for (size_t i = 0; i < a.size(); ++i) {
      if (i % 4 == 3) continue;
      s += (a[i] - b[i]) * (a[i] - b[i]);
      m += b[i];
    }
    return std::sqrt(s / (a.size() * 0.75)) / (m / (a.size() * 0.75));
  };
  struct B { float detail; double ff, fe; };  // the bounds, fast vs span and fast vs exact - span vs exact
  for (B b : {B{8.f, 0.004, 0.002}, B{4.f, 0.006, 0.003}, B{RenderOptions{}.detail, 0.01, 0.005}}) {
    RenderStats st;
    auto fast = render_opt(f, cam, l, b.detail, false, false, &st);
    ASSERT_GT(st.lod_particles, 0);
    double fe = rms(fast, exact), se = rms(full, exact), ff = rms(fast, full);
    std::printf("detail %g: relative RMS: fast vs exact %.4f, span vs exact %.4f, fast vs span %.4f\n", b.detail, fe,
                se, ff);
    EXPECT_LT(ff, b.ff) << "detail " << b.detail;
    EXPECT_LT(fe, se + b.fe) << "detail " << b.detail;
  }
}

// A data window off the display window's centre (a crop; the optical centre
// is the display's) takes the particle geometry without mirror images, and
// grid 0's coarse particles have their squeeze left out until one is needed
// (a highlight that stays: render.cpp, grid0_geometry).  Its render matches
// the whole frame's away from the crop's own edges (there the crop repeats
// its edge pixels, the whole frame has its real neighbours); the lights keep
// full resolution, so their sprites need the squeeze of their position.  A
// strong cat's eye makes the squeeze matter.  Measured (CPU): relative RMS
// 0.0016 over the crop's interior; with the staying highlights left
// unsqueezed 0.043, with the optical centre taken at the data window's
// centre 0.020.
TEST(LevelsOfDetail, OffCentreDataWindowMatchesTheWholeFrame) {
  Camera cam = bt::artist_camera(2.0, 30.0);
  cam.max_radius = 20;
  Lens l = preset("vintage");
  l.cat_k = 0.8f;
  const int W = 192, H = 144, X0 = 16, Y0 = 8, M = 32;
  bt::Frame f = textured(W, H, cam);
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  RenderStats sw, sc;
  const auto whole = render_frame(f.input(), cam, l, o, &sw);
  // the crop: [X0, W) x [Y0, H) as a data window inside the W x H display
  const int cw = W - X0, ch = H - Y0;
  bt::Frame c(cw, ch, 1.0f);
  for (int y = 0; y < ch; ++y)
    for (int x = 0; x < cw; ++x) {
      const size_t s = (size_t)(y + Y0) * W + x + X0;
      c.set(x, y, f.rgba[4 * s], f.rgba[4 * s + 1], f.rgba[4 * s + 2], f.z[s], f.rgba[4 * s + 3]);
    }
  FrameInput in = c.input();
  in.offset_x = X0;
  in.offset_y = Y0;
  in.full_width = W;
  in.full_height = H;
  const auto crop = render_frame(in, cam, l, o, &sc);
  ASSERT_GT(sc.lod_particles, 0);
  ASSERT_GT(sc.lod_highlights, 0) << "the lights should stay at full resolution";
  double s2 = 0, m = 0;
  long n = 0;
  for (int y = M; y < ch; ++y)
    for (int x = M; x < cw; ++x)
      for (int k = 0; k < 3; ++k) {
        const double a = crop[4 * ((size_t)y * cw + x) + k], b = whole[4 * ((size_t)(y + Y0) * W + x + X0) + k];
        s2 += (a - b) * (a - b);
        m += b;
        ++n;
      }
  const double rel = std::sqrt(s2 / n) / (m / n);
  std::printf("off-centre crop against the whole frame: relative RMS %.5f over %ld values\n", rel, n);
  EXPECT_LT(rel, 0.003);
}

// Levels follow each sprite's own radius, not its layer's range: one layer
// (`--layers 1`) holding a receding plane from R = 4 to R = 40 px has a
// full-resolution part and coarse parts at levels 1 and 2, summed before the
// composite.  Against the full-resolution span path: the same energy (1e-3)
// and relative L1 within 0.01 (measured 0.0017 on both paths); CPU = OpenCL
// within test_splat's tolerance.
TEST(LevelsOfDetail, LayerSpanningLevelsSumsItsParts) {
  Camera cam = bt::artist_camera(2.0, 100.0);
  cam.max_radius = 60;
  Lens l = preset("vintage");
  const int w = 192, h = 160;
  bt::Frame f(w, h, 1.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      bool ch = ((x / 6) + (y / 6)) % 2;
      double R = 4.0 + 36.0 * y / (h - 1);
      f.set(x, y, ch ? 0.9f : 0.1f, 0.4f, (float)x / w, (float)bt::depth_for_radius(cam, R, w));
    }
  RenderOptions o;
  o.max_layers = 1;
  RenderStats st, stc;
  o.path = RenderOptions::Path::Cpu;
  o.detail = 8.f;
  auto fast = render_frame(f.input(), cam, l, o, &st);
  o.path = RenderOptions::Path::OpenCL;
  auto fast_cl = render_frame(f.input(), cam, l, o, &stc);
  o.path = RenderOptions::Path::Cpu;
  o.detail = 0.f;
  auto full = render_frame(f.input(), cam, l, o);
  ASSERT_EQ(st.layers, 1);
  EXPECT_EQ(st.layer_level[0], 2) << "the layer's coarsest part";
  EXPECT_GT(st.lod_particles, 0);
  for (int pass = 0; pass < 2; ++pass) {
    const auto& a = pass ? fast_cl : fast;
    double ea = 0, ef = 0, l1 = 0;
    for (size_t i = 0; i < a.size(); i += 4) {
      ea += a[i];
      ef += full[i];
      l1 += std::fabs(a[i] - full[i]);
    }
    std::printf("%s: energy %.6f of full resolution, relative L1 %.4f\n", pass ? "opencl" : "cpu", ea / ef, l1 / ef);
    EXPECT_NEAR(ea / ef, 1.0, 1e-3);
    EXPECT_LT(l1 / ef, 0.01);
  }
  double peak = 0;
  for (float v : fast) peak = std::max(peak, (double)std::fabs(v));
  size_t bad = 0;
  for (size_t k = 0; k < fast.size(); ++k)
    if (std::fabs(fast[k] - fast_cl[k]) > 1e-5 * std::fabs(fast[k]) + 2e-6 * peak) ++bad;
  EXPECT_EQ(bad, 0u);
}

// Both paths draw the coarse levels with the same shared code: the same
// image within the CPU/OpenCL tolerance of test_splat (1e-5 |a| + 2e-6 peak),
// and each is the same run to run.
TEST(LevelsOfDetail, CpuAndOpenCLAgreeAndRepeat) {
  Camera cam = bt::artist_camera(2.0, 100.0);
  cam.max_radius = 60;
  Lens l = preset("vintage");
  bt::Frame f = textured(192, 144, cam);
  for (float detail : {8.f, RenderOptions{}.detail}) {
    RenderStats st;
    auto a = render_opt(f, cam, l, detail, false, false, &st);
    auto b = render_opt(f, cam, l, detail, false, true);
    ASSERT_GT(st.lod_particles, 0);
    double peak = 0;
    for (float v : a) peak = std::max(peak, (double)std::fabs(v));
    size_t bad = 0;
    double worst = 0;
    for (size_t k = 0; k < a.size(); ++k) {
      double d = std::fabs(a[k] - b[k]);
      worst = std::max(worst, d / peak);
      if (d > 1e-5 * std::fabs(a[k]) + 2e-6 * peak) ++bad;
    }
    EXPECT_EQ(bad, 0u) << "detail " << detail << ": worst difference / peak " << worst;
    auto a2 = render_opt(f, cam, l, detail, false, false);
    auto b2 = render_opt(f, cam, l, detail, false, true);
    EXPECT_EQ(0, std::memcmp(a.data(), a2.data(), a.size() * sizeof(float))) << "cpu, detail " << detail;
    EXPECT_EQ(0, std::memcmp(b.data(), b2.data(), b.size() * sizeof(float))) << "opencl, detail " << detail;
  }
}

// The sum of the weights one span-path sprite emits (centre at a fractional
// column, oy rows below its row), over its analytic area, minus 1.
static double span_sum_error(const std::vector<float>& L, float R, float s, float ex, float ey, float oy) {
  int h = bk_footprint(R);
  int W = 4 * h + 8, rstride = 4 * (W + 1);
  std::vector<float> D((size_t)(2 * h + 1) * rstride, 0.f);
  float c[4] = {1, 1, 1, 1};
  bk_span_sprite(L.data(), R, s, ex, ey, -h, h, D.data(), rstride, W, W / 2 + 0.3f, oy, c, 0, -1, 4);
  double tot = 0;
  for (int r = 0; r <= 2 * h; ++r) {
    double a = 0;
    for (int x = 0; x < W; ++x) tot += (a += D[(size_t)r * rstride + 4 * x]);
  }
  return std::fabs(tot / bk_span_area(L.data(), R, s, -1) - 1);
}

// A large round sprite's bands are integrated directly (bk_ellipse_band, from
// a half-height of BK_ELLIPSE_DIRECT_Y): differencing the antiderivative
// there would put a band's mean half-width off by up to 2.3e-3 px at
// Y = 128, 7.2e-3 px at 256 and 0.15 px at 700 (worst over band offsets,
// against double precision).  Measured with the direct form: 2.7e-5,
// 5.6e-5 and 1.6e-4 px; bound 1e-4 px per 256 px of half-height.  A whole
// sprite of R = 300 still sums to its analytic area (bound 3e-6).
TEST(SpanPath, LargeEllipseBandsKeepTheirDigits) {
  auto Fd = [](double Y, double y) {
    double r = Y * Y - y * y;
    return 0.5 * (y * std::sqrt(r > 0 ? r : 0) + Y * Y * std::asin(std::fmax(-1.0, std::fmin(1.0, y / Y))));
  };
  for (float Y : {128.f, 256.f, 700.f}) {
    ASSERT_GE(Y, BK_ELLIPSE_DIRECT_Y);
    double worst = 0, worst_diff = 0;
    for (float off : {0.f, 0.13f, 0.37f, 0.5f, 0.71f})
      for (int b = 0; b < (int)(2 * Y) + 1; ++b) {
        float y1 = std::fmin(Y, Y - off - (float)b), y0 = std::fmax(-Y, y1 - 1.f);
        if (!(y1 > y0)) continue;
        float s0 = bk_ellipse_s(Y, y0), s1 = bk_ellipse_s(Y, y1);
        double h = (double)y1 - y0, ref = (Fd(Y, y1) - Fd(Y, y0)) / h;
        float direct = bk_ellipse_band(1.f, Y, 1.f / (Y * Y), y0, y1, s0, s1) / (y1 - y0);
        float diff = (bk_sqrt_int(1.f, Y, y1) - bk_sqrt_int(1.f, Y, y0)) / (y1 - y0);
        worst = std::max(worst, std::fabs(direct - ref));
        worst_diff = std::max(worst_diff, std::fabs(diff - ref));
      }
    std::printf("Y %.0f: worst half-width error %.2e px direct, %.2e px differenced\n", Y, worst, worst_diff);
    EXPECT_LT(worst, 1e-4 * Y / 256.f) << "Y " << Y;
  }
  Lens lens = preset("ideal");
  auto L = lens.block(1920, 1080);
  for (float oy : {0.f, 0.3f}) {
    double e = span_sum_error(L, 300.f, 0.8f, 0.6f, 0.8f, oy);
    std::printf("R 300, oy %.1f: |sum / area - 1| %.2e\n", oy, e);
    EXPECT_LT(e, 3e-6);
  }
}

// The span path's normalisation is analytic (bk_span_area): every pixel row
// carries exactly its share of the ring staircase's area, so the emitted
// weights must sum to that area for every radius, squeeze, direction and
// outline (ellipse, straight and curved blades, near and far).  Measured worst
// relative difference 1.2e-6 (before the ends of the ellipse's rows were
// integrated without rounding y / Y, 2.2e-4); bound 3e-6.
TEST(SpanPath, WeightsSumToTheAnalyticAreaAtEveryRadius) {
  for (const char* name : {"ideal", "vintage", "hexagon", "soap-bubble"}) {
    Lens lens = preset(name);
    auto L = lens.block(1920, 1080);
    double worst = 0;
    float worst_R = 0;
    for (int t = 0; t < 3000; ++t) {
      float R = (t % 2 ? -1.f : 1.f) * (0.55f + 0.0237f * t);
      float s = t % 3 == 0 ? 1.f : 0.55f + 0.4f * ((t * 7) % 10) / 10.f;
      float ang = 0.37f * t, ex = std::cos(ang), ey = std::sin(ang);
      float oy = ((t * 13) % 17) / 17.f - 0.5f;
      double e = span_sum_error(L, R, s, ex, ey, oy);
      if (e > worst) { worst = e; worst_R = R; }
    }
    std::printf("%s: worst |sum / area - 1| %.2e at R %.2f\n", name, worst, worst_R);
    EXPECT_LT(worst, 3e-6) << name << " at R " << worst_R;
  }
}

// Row prefix sums are plain float: a bright light adds +v and -v into a
// difference row, and what its cancellation leaves runs on to the row's end.
// On a 1920 px row, lights of 2e4 over a 1e-3 background blurred by 60 px,
// the residual right of the lights measured 5e-7 (full resolution) and
// 2.4e-7 (levels of detail): 1/2000 of the background.  Bound 5e-6.
TEST(Precision, RowSumsLeaveNoStreakRightOfBrightLights) {
  Camera cam = bt::artist_camera(2.0, 1000.0);
  cam.max_radius = 80;
  const int w = 1920, h = 48;
  float z = (float)bt::depth_for_radius(cam, 60.0, w);
  bt::Frame f(w, h, z, 1e-3f, 1e-3f, 1e-3f);
  for (int k = 0; k < 8; ++k) f.set(100 + 37 * k, 24, 2e4f, 2e4f, 2e4f, z);
  for (float detail : {0.f, 8.f, RenderOptions{}.detail}) {
    RenderOptions o;
    o.path = RenderOptions::Path::Cpu;
    o.detail = detail;
    auto out = render_frame(f.input(), cam, preset("ideal"), o);
    double worst = 0;
    for (int x = 1000; x < 1800; ++x) worst = std::max(worst, std::fabs(out[4 * ((size_t)24 * w + x)] - 1e-3));
    std::printf("detail %g: residual right of the lights %.2e\n", detail, worst);
    EXPECT_LT(worst, 5e-6) << "detail " << detail;
  }
}

namespace {

// One sprite drawn two ways into difference rows (W columns, the sprite's
// centre at column cx): band by band (bk_span_sprite, the reference) and from
// stamps (bk_stamp_sprite, cache `tag` / `slots`); returns the relative L1 of
// their pixels and the stamped sprite's energy.
struct StampCase { double l1, energy; };
StampCase stamp_vs_bands(const std::vector<float>& L, float R, float s, float ex, float ey, int W, int cx,
                         std::vector<int>& tag, std::vector<float>& slots, std::vector<float>* stamped = nullptr) {
  const int h = bk_footprint(R), rs = 4 * (W + 1), rows = 2 * h + 1;
  std::vector<float> A((size_t)rows * rs, 0.f), B((size_t)rows * rs, 0.f);
  float c[4] = {1.f / bk_span_area(L.data(), R, s, -1), 0, 0, 0}, one[4] = {1, 0, 0, 0};
  bk_span_sprite(L.data(), R, s, ex, ey, -h, h, A.data(), rs, W, (float)cx, 0.f, c, 0, -1, 4);
  int last[BK_STAMP_LAST];
  bk_stamp_last_init(last);
  bk_stamp_sprite(L.data(), R, s, ex, ey, -h, h, B.data(), rs, W, cx, one, tag.data(), slots.data(), last);
  double d = 0, a = 0, e = 0;
  for (int r = 0; r < rows; ++r) {
    double pa = 0, pb = 0;
    for (int x = 0; x < W; ++x) {
      pa += A[(size_t)r * rs + 4 * x];
      pb += B[(size_t)r * rs + 4 * x];
      d += std::fabs(pa - pb);
      a += std::fabs(pa);
      e += pb;
    }
  }
  if (stamped) *stamped = B;
  return {d / a, e};
}

}  // namespace

// Stamps (docs/renderer.md, "Stamps") against the band-by-band span path they
// are made from, per sprite: 0.5-8 px, near and far, squeezed in every
// direction, three lenses (a tabulated profile with 7 curved blades and a
// cat's eye, straight hexagon blades, a round aperture), the radii on and
// next to the band path's class boundaries (3, 6, 8 px), and sprites cut by
// the frame's left and right edges.  Measured worst relative L1
// 0.0042-0.0087, mean 0.0009-0.0010; bound 0.012 worst, 0.002 mean (with
// the nearest squeeze node of a 1/200 grid instead of the interpolation,
// 0.0075-0.0091 and 0.0026-0.0027; with the nearer radius node instead of
// the blend, 0.071-0.075 worst).  Energy:
// the stamped sprite's weights sum to 1 where it lies inside the frame
// (measured 2.4e-6; bound 1e-5).
TEST(Stamps, MatchTheBandPathPerSprite) {
  const std::string table = std::string(BOKEH_SOURCE_DIR) + "/samples/lenses/table_7blade.json";
  for (const std::string& name : {table, std::string("hexagon"), std::string("ideal")}) {
    Lens lens = name == table ? load_lens(name) : preset(name);
    auto L = lens.block(1920, 1080);
    std::vector<int> tag(BK_STAMP_SLOTS, -1);
    std::vector<float> slots((size_t)BK_STAMP_SLOTS * BK_STAMP_SLOT);
    double worst = 0, sum = 0, worst_e = 0;
    float worst_R = 0;
    int n = 0;
    const float edges[] = {2.999f, 3.0f, 5.97f, 5.999f, 6.0f, 7.96f, 7.999f, 0.5f, 0.501f, 1.99f, 2.0f};
    for (int t = 0; t < 1500; ++t) {
      float a = t < 11 ? edges[t] : 0.5f + 7.49f * (float)((t * 7919) % 1500) / 1500.f;
      float R = (t % 3 == 1 ? -1.f : 1.f) * a;
      float s = t % 4 == 0 ? 1.f : 0.65f + 0.35f * (float)((t * 31) % 97) / 97.f;
      float ang = 0.61f * t, ex = std::cos(ang), ey = std::sin(ang);
      if (s == 1.f) { ex = 1.f; ey = 0.f; }
      // a third of them cut by the frame's left or right edge
      const int W = 48, cx = t % 6 == 2 ? 2 : (t % 6 == 5 ? W - 3 : W / 2);
      StampCase c = stamp_vs_bands(L, R, s, ex, ey, W, cx, tag, slots);
      if (c.l1 > worst) { worst = c.l1; worst_R = R; }
      sum += c.l1;
      ++n;
      if (cx == W / 2) worst_e = std::max(worst_e, std::fabs(c.energy - 1));
    }
    std::printf("%s: stamps vs bands, relative L1 worst %.4f (R %.3f), mean %.4f; |energy - 1| %.1e\n",
                name == table ? "table_7blade" : name.c_str(), worst, worst_R, sum / n, worst_e);
    EXPECT_LT(worst, 0.012) << name << " at R " << worst_R;
    EXPECT_LT(sum / n, 0.002) << name;
    EXPECT_LT(worst_e, 1e-5) << name;
  }
}

// A stamp depends only on its nodes, not on which particle made it or what
// the cache held: a sprite drawn into a cold cache and again after 3 x
// BK_STAMP_SLOTS other sprites have filled and evicted its slots is
// bit-identical.
// bk_stamp_sprite takes a radius bin's class (ring count, outline points,
// sub-rows) from its lower node instead of its middle: that holds because the
// classes change only at nodes.  Every bin a stamped sprite can take, near
// and far radii alike (the class depends on |R| only).
TEST(Stamps, ClassesChangeOnlyAtNodes) {
  int bins = 0, starts = 0;
  for (int n = 0; bk_stamp_node(n) < BK_STAMP_RMAX; ++n) {
    const float lo = bk_stamp_node(n), hi = bk_stamp_node(n + 1);
    ASSERT_LT(lo, hi) << "node " << n;
    const float mid = 0.5f * (lo + hi);
    EXPECT_EQ(bk_stamp_class(lo), bk_stamp_class(mid)) << "bin " << n << ": [" << lo << ", " << hi << ")";
    // and nothing changes class strictly inside the bin: sample it finely
    for (int k = 1; k < 64; ++k) {
      const float r = lo + (hi - lo) * (float)k / 64.f;
      EXPECT_EQ(bk_stamp_class(r), bk_stamp_class(lo)) << "bin " << n << " at " << r;
    }
    starts += bk_stamp_class(hi) != bk_stamp_class(lo);
    ++bins;
  }
  EXPECT_EQ(bins, 224);   // 128 fine bins below 2 px, 96 from 2 to 8 px
  EXPECT_EQ(starts, 3);   // classes start at 3, 6 and 8 px
}

TEST(Stamps, ResultDoesNotDependOnTheCache) {
  Lens lens = preset("cats-eye");
  auto L = lens.block(1920, 1080);
  std::vector<int> cold(BK_STAMP_SLOTS, -1), warm(BK_STAMP_SLOTS, -1);
  std::vector<float> s1((size_t)BK_STAMP_SLOTS * BK_STAMP_SLOT), s2 = s1;
  for (int t = 0; t < 3 * BK_STAMP_SLOTS; ++t) {
    float R = (t % 2 ? -1.f : 1.f) * (0.5f + 7.4f * (float)((t * 37) % 1000) / 1000.f);
    float px = (float)((t * 131) % 1920), py = (float)((t * 71) % 1080), ex, ey;
    float s = bk_film_squeeze(L.data(), px, py, &ex, &ey);
    stamp_vs_bands(L, R, s, ex, ey, 40, 20, warm, s2);
  }
  for (float R : {-7.3f, -2.2f, 0.77f, 3.3f, 5.99f}) {
    float ex, ey, s = bk_film_squeeze(L.data(), 1700.f, 120.f, &ex, &ey);
    std::vector<float> a, b;
    std::fill(cold.begin(), cold.end(), -1);
    stamp_vs_bands(L, R, s, ex, ey, 40, 20, cold, s1, &a);
    stamp_vs_bands(L, R, s, ex, ey, 40, 20, warm, s2, &b);
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << "R " << R;
  }
}

// Whole frames with stamps against `--no-stamps`: the textured scene (a
// receding plane through focus, a near block, HDR lights) through the cat's
// eye lens at full resolution and at the default detail, and point lights of
// 0.6-7.5 px near the frame's corners.  Measured relative RMS below 0.0001
// (textured) and 0.0001-0.0032 (lights; 0.0002 and 0.0010-0.0069 with the
// nearest squeeze node), energy within 1e-5; bounds 0.002, 0.01 and 1e-4.  Both paths agree with stamps as they do
// without (LevelsOfDetail.CpuAndOpenCLAgreeAndRepeat, CpuVsOpenCL).
TEST(Stamps, FramesMatchTheBandPath) {
  Camera cam = bt::artist_camera(2.0, 100.0);
  cam.max_radius = 60;
  Lens l = preset("cats-eye");
  auto run = [&](const bt::Frame& f, float detail, bool stamps) {
    RenderOptions o;
    o.detail = detail;
    o.stamps = stamps;
    o.path = RenderOptions::Path::Cpu;
    return render_frame(f.input(), cam, l, o, nullptr);
  };
  auto rel_rms = [](const std::vector<float>& a, const std::vector<float>& b) {
    double s = 0, m = 0;
    for (size_t i = 0; i < a.size(); ++i) {
      if (i % 4 == 3) continue;
      s += (a[i] - b[i]) * (a[i] - b[i]);
      m += b[i] * b[i];
    }
    return std::sqrt(s / m);
  };
  bt::Frame tex = textured(192, 144, cam);
  for (float detail : {0.f, RenderOptions{}.detail}) {
    auto a = run(tex, detail, true), b = run(tex, detail, false);
    double e = rel_rms(a, b);
    std::printf("textured, detail %g: stamps vs bands relative RMS %.4f\n", detail, e);
    EXPECT_LT(e, 0.002) << "detail " << detail;
    EXPECT_NEAR(channel_sum(a, 0) / channel_sum(b, 0), 1.0, 1e-4);
  }
  for (float R : {0.6f, 1.3f, -2.4f, 3.7f, -5.5f, 7.5f}) {
    bt::Frame f(160, 120, (float)cam.focus, 0, 0, 0, 0);
    const int xy[4][2] = {{12, 10}, {150, 14}, {9, 111}, {146, 108}};
    for (auto& p : xy) f.set(p[0], p[1], 40.f, 20.f, 10.f, (float)bt::depth_for_radius(cam, R, f.w));
    auto a = run(f, 0.f, true), b = run(f, 0.f, false);
    double e = rel_rms(a, b);
    std::printf("lights at R %g: stamps vs bands relative RMS %.4f\n", R, e);
    EXPECT_LT(e, 0.01) << "R " << R;
    EXPECT_NEAR(channel_sum(a, 0) / channel_sum(b, 0), 1.0, 1e-4) << "R " << R;
  }
}

// A flat opaque field through the cat's-eye lens at constant radii of 3-7.5
// px, far and near (full-resolution sprites, from stamps by default).  The
// squeeze changes from pixel to pixel; a stamp that took the squeeze node
// nearest its particle's showed the node cells' edges as curves, where
// neighbours on either side took different stamps: 0.0030 from the band
// path here at 6 px, alpha down to 0.9948 at 1080p.  The stamps are now
// interpolated over the node lattice (docs/renderer.md, "Stamps"), which is
// continuous across the cells.  (The band path's own field is not exactly 1
// either where the sprites' shape changes from pixel to pixel, as a
// scatter's is.)  Measured here, largest |alpha - 1| inside: stamps
// 0.0007-0.0020, bands 0.0003-0.0013, the two 0.0005-0.0009 apart (at
// 1080p through the tabulated 7-blade lens, alpha 0.99979-0.99991 from
// stamps at these radii, 0.9947-0.9951 before).  Bound 0.0015 apart.
TEST(Stamps, FlatFieldStaysFlat) {
  Camera cam = bt::artist_camera(2.0, 100.0);
  cam.max_radius = 60;
  Lens l = preset("cats-eye");
  const int W = 320, H = 200;
  for (double R : {3.0, 6.0, 7.5, -5.0}) {
    bt::Frame f(W, H, (float)bt::depth_for_radius(cam, R, W), 0.5f, 0.5f, 0.5f, 1.f);
    auto run = [&](bool stamps) {
      RenderOptions o;
      o.stamps = stamps;
      o.path = RenderOptions::Path::Cpu;
      return render_frame(f.input(), cam, l, o, nullptr);
    };
    const auto a = run(true), b = run(false);
    double da = 0, db = 0, dab = 0;
    for (int y = 12; y < H - 12; ++y)
      for (int x = 12; x < W - 12; ++x) {
        const size_t i = 4 * ((size_t)y * W + x) + 3;
        da = std::max(da, std::fabs(a[i] - 1.0));
        db = std::max(db, std::fabs(b[i] - 1.0));
        dab = std::max(dab, std::fabs((double)a[i] - b[i]));
      }
    std::printf("flat field at R %g, largest |alpha - 1| inside: stamps %.5f, bands %.5f; apart %.5f\n", R, da, db,
                dab);
    EXPECT_LT(db, 0.002) << "R " << R;
    EXPECT_LT(dab, 0.0015) << "R " << R;
  }
}

// The C++ path's stripes built for AVX2 (render.cpp, stripe_avx2) against
// the baseline x86-64 build: the same element-wise operations, so the same
// bytes, on the textured scene through the cat's-eye lens (stamps, spans,
// coarse levels, highlights) and on the golden point lights at every level.
TEST(CpuPath, Avx2BuildMatchesBaseline) {
  if (!cpu_avx2_available()) GTEST_SKIP() << "no AVX2 build, or this processor has no AVX2: only the baseline runs";
  Camera cam = bt::artist_camera(2.0, 100.0);
  cam.max_radius = 60;
  Lens l = preset("cats-eye");
  auto run = [&](const bt::Frame& f, float detail, bool avx2, RenderStats* st) {
    RenderOptions o;
    o.detail = detail;
    o.cpu_avx2 = avx2;
    o.path = RenderOptions::Path::Cpu;
    return render_frame(f.input(), cam, l, o, st);
  };
  bt::Frame tex = textured(192, 144, cam);
  for (float detail : {0.f, RenderOptions{}.detail}) {
    RenderStats sa, sb;
    auto a = run(tex, detail, true, &sa), b = run(tex, detail, false, &sb);
    EXPECT_NE(sa.path.find("avx2"), std::string::npos) << sa.path;
    EXPECT_EQ(sb.path.find("avx2"), std::string::npos) << sb.path;
    ASSERT_EQ(a.size(), b.size());
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << "detail " << detail;
  }
  for (float R : {1.3f, -5.5f, 12.f, -30.f, 55.f}) {
    bt::Frame f = light(160, 120, cam, 70, 50, R, 50.f);
    auto a = run(f, RenderOptions{}.detail, true, nullptr), b = run(f, RenderOptions{}.detail, false, nullptr);
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << "R " << R;
  }
}
