// The splat renderer: point lights against the analytic sprite, energy,
// near/far mirroring, CPU against OpenCL, determinism, occlusion halo.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "cl/cl.h"
#include "kernels/bokeh_splat.h"
#include "test_util.h"

using namespace bokeh;

namespace {

struct Case {
  float R;       // signed radius, px
  int x, y;      // light pixel
};

// Expected image of a unit point light: the continuous sprite density
// averaged over each pixel (8x8 sub-samples).
std::vector<double> analytic_sprite(const Lens& lens, int w, int h, int lx, int ly, float R) {
  auto L = lens.block(w, h);
  float ex, ey;
  float s = bk_film_squeeze(L.data(), lx + 0.5f, ly + 0.5f, &ex, &ey);
  std::vector<double> E((size_t)w * h, 0.0);
  int r = (int)std::ceil(std::fabs(R)) + 2;
  for (int y = std::max(0, ly - r); y <= std::min(h - 1, ly + r); ++y)
    for (int x = std::max(0, lx - r); x <= std::min(w - 1, lx + r); ++x) {
      double acc = 0;
      for (int j = 0; j < 8; ++j)
        for (int i = 0; i < 8; ++i) {
          float dx = (x - lx) + (i + 0.5f) / 8 - 0.5f, dy = (y - ly) + (j + 0.5f) / 8 - 0.5f;
          acc += bk_sprite_density(L.data(), dx, -dy, R, s, ex, ey);
        }
      E[(size_t)y * w + x] = acc / 64;
    }
  return E;
}

bt::Frame light_frame(int w, int h, const Camera& cam, int lx, int ly, float R, float energy) {
  // an empty, transparent background in focus: it covers every pixel but
  // occludes nothing, so the light is isolated whichever side of focus it is
  bt::Frame f(w, h, (float)cam.focus, 0, 0, 0, 0);
  f.set(lx, ly, energy, 0.5f * energy, 0.25f * energy, (float)bt::depth_for_radius(cam, R, w));
  return f;
}

double sum_channel(const std::vector<float>& img, int c) {
  double s = 0;
  for (size_t i = c; i < img.size(); i += 4) s += img[i];
  return s;
}

Lens test_lens(const Profile& far, const Profile& near, int blades, float k) {
  Lens l;
  l.far = far;
  l.near = near;
  l.blades = blades;
  l.rotation_deg = 10;
  l.curvature = 0.2f;
  l.cat_k = k;
  l.cat_gamma = 2;
  return l;
}

}  // namespace

// An isolated point light renders as profile x diaphragm x squeeze, on both
// sprite paths.  The exact path box-filters the outline with a linear edge
// ramp, the span path integrates each row (sub-row below 8 px) exactly in y
// and puts it in one span at the outline's mean x, so pixels cut by the
// outline differ from the exact pixel integral; that error lives in a
// one-pixel rim whose share of the energy shrinks like 1/R.  The span path
// also steps the profile in rings of at most 2% of its peak.  Tolerance on
// the relative L1 error: 0.06 + 0.5 / R (span path measured 0.011-0.069,
// printed per case).
// Energy is kept by construction to float rounding: 1e-3 is asked, 1e-5 seen.
TEST(PointLight, MatchesAnalyticSpriteAndKeepsEnergy) {
  const int w = 160, h = 120;
  Camera cam = bt::artist_camera();
  cam.max_radius = 64;
  std::vector<Lens> lenses = {
      test_lens(Profile::gaussian(0.5f), Profile::rim(1.5f, 0.2f), 7, 0.4f),
      test_lens(Profile::ramp_up(0.8f), Profile::ramp_down(0.7f), 0, 0.0f),
      test_lens(Profile::flat(), Profile::donut(0.4f, 0.1f), 5, 0.5f),
      test_lens(Profile::tabulated({0.5f, 1.0f, 0.7f, 1.4f}), Profile::flat(), 6, 0.3f),
  };
  std::vector<Case> cases = {{1.6f, 80, 60}, {6.0f, 80, 60},   {-6.0f, 80, 60}, {20.0f, 50, 40},
                             {-20.0f, 120, 90}, {14.0f, 30, 25}, {-3.0f, 135, 20}};
  for (bool exact : {false, true})
  for (size_t li = 0; li < lenses.size(); ++li)
    for (const Case& c : cases) {
      bt::Frame f = light_frame(w, h, cam, c.x, c.y, c.R, 100.0f);
      RenderStats st;
      RenderOptions o;
      o.path = RenderOptions::Path::Cpu;
      o.exact = exact;
      auto img = render_frame(f.input(), cam, lenses[li], o, &st);
      auto E = analytic_sprite(lenses[li], w, h, c.x, c.y, c.R);
      double l1 = 0, tot = 0;
      for (size_t p = 0; p < E.size(); ++p) {
        l1 += std::fabs(img[4 * p] - 100.0 * E[p]);
        tot += 100.0 * E[p];
      }
      double rel = l1 / tot, tol = 0.06 + 0.5 / std::fabs(c.R);
      std::printf("[sprite] %s lens %zu R %5.1f: relative L1 %.4f (tolerance %.4f)\n", exact ? "exact" : "span ", li,
                  c.R, rel, tol);
      EXPECT_LT(rel, tol) << (exact ? "exact" : "span") << " path, lens " << li << " R " << c.R << " at " << c.x
                          << "," << c.y;
      EXPECT_NEAR(sum_channel(img, 0), 100.0, 0.1) << "energy, lens " << li << " R " << c.R;
      EXPECT_NEAR(sum_channel(img, 1), 50.0, 0.05);
      EXPECT_EQ(st.layers, 2);  // the light and the background
    }
}

TEST(PointLight, EnergyKeptAtEveryRadiusAndFamily) {
  const int w = 200, h = 200;
  Camera cam = bt::artist_camera();
  cam.max_radius = 128;
  std::vector<Profile> fams = {Profile::flat(),         Profile::gaussian(0.3f),  Profile::ramp_up(1.0f),
                               Profile::ramp_down(1.0f), Profile::donut(0.5f),     Profile::rim(3.0f, 0.1f),
                               Profile::tabulated({0.0f, 0.2f, 1.0f, 0.3f})};
  for (const Profile& p : fams)
    for (float R : {0.3f, 0.8f, 2.5f, 5.0f, 11.9f, 12.1f, 31.9f, -47.9f, 48.1f, 80.0f}) {
      Lens l = test_lens(p, p, 7, 0.3f);
      bt::Frame f = light_frame(w, h, cam, 100, 100, R, 1.0f);
      auto img = bt::render(f, cam, l, false);
      EXPECT_NEAR(sum_channel(img, 0), 1.0, 1e-3) << family_name(p.family) << " R " << R;
    }
}

// A near sprite is the point mirror of the far sprite of the same size: with
// an odd blade count the two differ, and mirrored they agree to float rounding.
TEST(PointLight, NearIsPointMirrorOfFar) {
  const int w = 81, h = 81, c = 40;
  Camera cam = bt::artist_camera();
  Lens l = test_lens(Profile::ramp_up(0.7f), Profile::ramp_up(0.7f), 5, 0.0f);
  l.rotation_deg = 90;
  for (float R : {4.0f, 15.0f}) {
    auto far = bt::render(light_frame(w, h, cam, c, c, R, 1.0f), cam, l, false);
    auto near = bt::render(light_frame(w, h, cam, c, c, -R, 1.0f), cam, l, false);
    double asym = 0, diff = 0, peak = 0;
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        float a = far[4 * (y * w + x)], m = near[4 * ((2 * c - y) * w + (2 * c - x))];
        float unmirrored = near[4 * (y * w + x)];
        diff = std::max(diff, (double)std::fabs(a - m));
        asym = std::max(asym, (double)std::fabs(a - unmirrored));
        peak = std::max(peak, (double)a);
      }
    // float rounding: the mirrored polygon is walked from the other end, and the
    // row sums cancel in another order (measured 1.5e-4 of the peak)
    EXPECT_LT(diff, 5e-4 * peak) << "R " << R << " peak " << peak;
    EXPECT_GT(asym, 0.2 * peak) << "a pentagon is not point-symmetric, R " << R;
  }
}

namespace {
// A textured pass: checker colours, a depth ramp across the frame with a
// foreground block and a few HDR highlights.
bt::Frame textured(int w, int h, const Camera& cam) {
  bt::Frame f(w, h, 1.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      bool ch = ((x / 8) + (y / 8)) % 2;
      float z = (float)(0.8 + 6.0 * x / w);
      float r = ch ? 0.8f : 0.1f, g = ch ? 0.5f : 0.2f, b = (float)y / h;
      if (x > w / 3 && x < w / 2 && y > h / 4 && y < h / 2) { z = 1.0f; r = 0.9f; g = 0.1f; b = 0.1f; }
      f.set(x, y, r, g, b, z);
    }
  for (int k = 0; k < 6; ++k) f.set(15 + 29 * k, 20 + 13 * k, 50.0f, 40.0f, 20.0f, (float)(0.9 + k));
  return f;
}
}  // namespace

// Both paths evaluate the same shared header with contraction off, so they
// agree to float rounding: |a - b| <= 1e-5 |a| + 2e-6 peak.  The absolute part
// is the row prefix sums: spans add +v and -v into a difference row, and the
// leftover of that cancellation is a few ulps of the brightest sprite
// (measured: 3e-7 of the peak).
TEST(CpuVsOpenCL, SameImageWithinTolerance) {
  Camera cam = bt::artist_camera();
  cam.max_radius = 40;
  Lens l = test_lens(Profile::gaussian(0.5f), Profile::rim(1.5f, 0.2f), 7, 0.4f);
  std::vector<bt::Frame> frames = {light_frame(160, 120, cam, 50, 40, 20.0f, 100.0f),
                                   light_frame(160, 120, cam, 120, 90, -9.0f, 100.0f),
                                   light_frame(160, 120, cam, 80, 60, 1.2f, 100.0f), textured(192, 128, cam)};
  for (size_t i = 0; i < frames.size(); ++i) {
    auto a = bt::render(frames[i], cam, l, false);
    auto b = bt::render(frames[i], cam, l, true);
    ASSERT_EQ(a.size(), b.size());
    double peak = 0, worst = 0;
    for (float v : a) peak = std::max(peak, (double)std::fabs(v));
    size_t bad = 0;
    for (size_t k = 0; k < a.size(); ++k) {
      double d = std::fabs(a[k] - b[k]), lim = 1e-5 * std::fabs(a[k]) + 2e-6 * peak;
      worst = std::max(worst, d / peak);
      if (d > lim) ++bad;
    }
    EXPECT_EQ(bad, 0u) << "frame " << i << " worst difference / peak " << worst;
    // and the exact (pixel by pixel) path agrees across the paths too
    if (i == 0) {
      RenderOptions o;
      o.exact = true;
      o.path = RenderOptions::Path::Cpu;
      auto ea = render_frame(frames[i].input(), cam, l, o);
      o.path = RenderOptions::Path::OpenCL;
      auto eb = render_frame(frames[i].input(), cam, l, o);
      size_t ebad = 0;
      for (size_t k = 0; k < ea.size(); ++k)
        if (std::fabs(ea[k] - eb[k]) > 1e-5 * std::fabs(ea[k]) + 2e-6 * peak) ++ebad;
      EXPECT_EQ(ebad, 0u) << "exact path";
    }
  }
}

// ClRuntime::buffer_over (docs/renderer.md, "The two paths"): on a device
// that shares the host's memory (PoCL on the CPU), an aligned host block is
// used in place (mapping it gives back the host pointer, and a kernel reads
// what the host wrote); a misaligned one, or any on a device that does not
// share memory, is copied, with the same contents.
TEST(CpuVsOpenCL, UnifiedDeviceReadsAlignedHostMemoryInPlace) {
  std::string why;
  auto rt = shared_cl_runtime("", &why);
  ASSERT_TRUE(rt) << why;
  const size_t align = rt->in_place_alignment();
  alignas(4096) static float host[4096];
  for (int i = 0; i < 4096; ++i) host[i] = 1.f + 0.5f * (float)i;
  auto flags = [](cl_mem m) {
    cl_mem_flags f = 0;
    clGetMemObjectInfo(m, CL_MEM_FLAGS, sizeof f, &f, nullptr);
    return f;
  };
  auto first = [&](cl_mem m) {  // the buffer's first float, read by the device
    float v = -1.f;
    BK_CL(clEnqueueReadBuffer(rt->queue(), m, CL_TRUE, 0, sizeof v, &v, 0, nullptr, nullptr));
    return v;
  };
  ClBuffer a(rt->buffer_over(CL_MEM_READ_ONLY, 2048 * sizeof(float), host));
  ClBuffer b(rt->buffer_over(CL_MEM_READ_ONLY, 2048 * sizeof(float), host + 1));  // 4 bytes off
  EXPECT_TRUE(flags(b.get()) & CL_MEM_COPY_HOST_PTR);
  EXPECT_EQ(first(b.get()), 1.5f);
  if (align == 0) {  // not a unified device: every block is copied
    EXPECT_TRUE(flags(a.get()) & CL_MEM_COPY_HOST_PTR) << rt->device_name();
    return;
  }
  ASSERT_EQ(4096 % align, 0u) << "the device asks for more alignment than the test's block has";
  EXPECT_TRUE(flags(a.get()) & CL_MEM_USE_HOST_PTR) << rt->device_name();
  cl_int e = 0;
  void* m = clEnqueueMapBuffer(rt->queue(), a.get(), CL_TRUE, CL_MAP_READ, 0, 2048 * sizeof(float), 0, nullptr,
                               nullptr, &e);
  BK_CL(e);
  EXPECT_EQ(m, (void*)host) << "the device made a copy: " << rt->device_name();
  BK_CL(clEnqueueUnmapMemObject(rt->queue(), a.get(), m, 0, nullptr, nullptr));
  BK_CL(clFinish(rt->queue()));
  EXPECT_EQ(first(a.get()), 1.0f);
}

TEST(Determinism, RepeatedRendersAreBitIdentical) {
  Camera cam = bt::artist_camera();
  cam.max_radius = 30;
  Lens l = preset("vintage");
  bt::Frame f = textured(128, 96, cam);
  for (bool cl : {false, true}) {
    auto a = bt::render(f, cam, l, cl);
    auto b = bt::render(f, cam, l, cl);
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << (cl ? "opencl" : "cpu");
  }
}

// A sharp foreground square over a bright blurred background: the halo of
// background light over the foreground, measured 2..6 px inside its edge.
TEST(Occlusion, BlurredBackgroundDoesNotBleedOverSharpForeground) {
  const int w = 160, h = 160;
  Camera cam = bt::artist_camera();
  float zbg = (float)bt::depth_for_radius(cam, 12.0, w);
  bt::Frame f(w, h, zbg, 4.0f, 4.0f, 4.0f);
  for (int y = 50; y < 110; ++y)
    for (int x = 50; x < 110; ++x) f.set(x, y, 0.1f, 0.1f, 0.1f, 2.0f);
  auto halo = [&](const std::vector<float>& img) {
    double s = 0;
    int n = 0;
    for (int y = 52; y < 108; ++y)
      for (int x = 52; x < 108; ++x) {
        int d = std::min(std::min(x - 50, 109 - x), std::min(y - 50, 109 - y));
        if (d < 2 || d > 6) continue;
        s += img[4 * (y * w + x)] - 0.1;
        ++n;
      }
    return s / n;
  };
  RenderStats st;
  double layered = halo(bt::render(f, cam, Lens(), false, 16, &st));
  double single = halo(bt::render(f, cam, Lens(), false, 1));
  std::printf("halo over the sharp foreground (2..6 px inside): layered %.3g, single layer %.3g (bg 4.0)\n",
              layered, single);
  EXPECT_EQ(st.layers, 2);
  EXPECT_GT(single, 0.3);            // the plain sum bleeds: a real halo
  EXPECT_LT(std::fabs(layered), 1e-4);  // layered: none left 2 px inside
}

TEST(Layers, CountFollowsDepthClusters) {
  std::vector<unsigned char> valid(1000, 1);
  std::vector<float> R(1000);
  for (int i = 0; i < 1000; ++i) R[i] = i < 500 ? 0.0f : 12.0f;  // two depths
  EXPECT_EQ(plan_layers(R, valid, 16).count(), 2);
  for (int i = 0; i < 1000; ++i) R[i] = (i % 3 == 0) ? -20.0f : (i % 3 == 1 ? 0.2f : 30.0f);
  EXPECT_EQ(plan_layers(R, valid, 16).count(), 3);
  for (int i = 0; i < 1000; ++i) R[i] = -40.0f + 100.0f * i / 1000;  // a continuous ramp
  LayerPlan ramp = plan_layers(R, valid, 16);
  EXPECT_GT(ramp.count(), 6);
  EXPECT_LE(ramp.count(), 16);
  for (int i = 1; i < 1000; ++i) EXPECT_LE(ramp.layer_of(R[i - 1]), ramp.layer_of(R[i]));  // front to back
  EXPECT_EQ(plan_layers(R, valid, 1).count(), 1);
  // layer_of: the first layer whose upper bound is above R (the last one
  // for R above them all, infinite or NaN), bounds and their neighbours included
  std::vector<float> probe = {-INFINITY, -1e9f, 1e9f, INFINITY, NAN};
  for (float u : ramp.upper)
    if (std::isfinite(u)) probe.insert(probe.end(), {u, std::nextafter(u, -INFINITY), std::nextafter(u, INFINITY)});
  for (int i = 0; i < 1000; ++i) probe.push_back(R[i]);
  for (float r : probe) {
    int scan = ramp.count() - 1;
    for (int l = 0; l + 1 < ramp.count(); ++l)
      if (r < ramp.upper[l]) { scan = l; break; }
    EXPECT_EQ(ramp.layer_of(r), scan) << "R = " << r;
  }
  // layers_of, a row at a time: the same layers (odd lengths too, for the
  // vectorised loop's remainder), and for a single layer all 0
  for (size_t len : {probe.size(), (size_t)37, (size_t)16, (size_t)7, (size_t)1}) {
    std::vector<unsigned char> rows(len, 99);
    ramp.layers_of(probe.data(), len, rows.data());
    for (size_t i = 0; i < len; ++i) EXPECT_EQ((int)rows[i], ramp.layer_of(probe[i])) << "R = " << probe[i];
  }
  LayerPlan one = plan_layers(R, valid, 1);
  std::vector<unsigned char> ones(probe.size(), 99);
  one.layers_of(probe.data(), probe.size(), ones.data());
  for (size_t i = 0; i < probe.size(); ++i) EXPECT_EQ((int)ones[i], 0) << "R = " << probe[i];
}

// A blurred foreground square over a sharp background: inside the square's
// silhouette near its edge, the background it hid in the pinhole image must
// show through the foreground's blur.  Without the fill the background layer
// is empty there and the edge goes darker than either surface (a dark ring).
TEST(Occlusion, HiddenBackgroundShowsThroughBlurredForegroundEdge) {
  const int w = 160, h = 160;
  Camera cam = bt::artist_camera();
  float zfg = (float)bt::depth_for_radius(cam, -10.0, w);
  bt::Frame f(w, h, (float)cam.focus, 1.0f, 1.0f, 1.0f);  // sharp white background
  for (int y = 50; y < 110; ++y)
    for (int x = 50; x < 110; ++x) f.set(x, y, 0.2f, 0.2f, 0.2f, zfg);
  auto row_min = [&](bool fill) {
    RenderOptions o;
    o.path = RenderOptions::Path::Cpu;
    o.fill_hidden = fill;
    RenderStats st;
    auto img = render_frame(f.input(), cam, Lens(), o, &st);
    double m = 1e9;
    for (int x = 30; x < 130; ++x) m = std::min(m, (double)img[4 * (80 * w + x)]);
    return std::make_pair(m, st.hidden);
  };
  auto filled = row_min(true), bare = row_min(false);
  std::printf("darkest pixel across the edge: filled %.3f (%ld hidden particles), unfilled %.3f (fg 0.2, bg 1)\n",
              filled.first, filled.second, bare.first);
  EXPECT_GT(filled.second, 0);
  EXPECT_GT(filled.first, 0.2 - 0.01);  // never darker than the foreground itself
  EXPECT_LT(bare.first, 0.15);          // the artefact the fill removes
}

// Antialiased depth edges.  (1) An averaged depth puts an edge pixel between
// the two surfaces: a ghost at a depth where nothing is, here a layer of its
// own.  (2) A one-sample depth gives the rim pixels of a bright in-focus light
// the background's depth, so they bloom into a halo.  Both are snapped to the
// surface their colour belongs to.
TEST(DepthEdges, GhostDepthsAreSnappedToASurface) {
  const int w = 96, h = 64;
  Camera cam = bt::artist_camera();
  float zf = (float)bt::depth_for_radius(cam, -8.0, w), zb = (float)bt::depth_for_radius(cam, 12.0, w);
  bt::Frame f(w, h, zb, 0.2f, 0.3f, 0.9f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < 48; ++x) f.set(x, y, 0.9f, 0.5f, 0.1f, zf);
  // the edge column: colour mostly the foreground's, depth the average of the two
  float zmix = (float)bt::depth_for_radius(cam, 2.0, w);
  for (int y = 0; y < h; ++y) f.set(48, y, 0.8f, 0.48f, 0.18f, zmix);
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  RenderStats on, off;
  render_frame(f.input(), cam, Lens(), o, &on);
  o.snap_edges = false;
  render_frame(f.input(), cam, Lens(), o, &off);
  EXPECT_EQ(off.layers, 3);  // the ghost makes a layer of its own
  EXPECT_EQ(on.layers, 2);
  EXPECT_EQ(on.snapped, h);  // every edge pixel moved, nothing else
}

// A steep smooth surface is no depth edge: a checker floor whose radius
// grows by 1.25 px per row (its 3x3 windows spread by 2.5 px, more than the
// 1.5 px that makes an edge; the checker's colour steps look like mixes)
// keeps every pixel where it is, and renders as without the edge analysis.
// Before the slope was taken into account, 4734 of its 6144 pixels were split
// or moved (the image up to 0.062 off), as a third of the traced receding
// floor's were (scene 02 at 64 px: tone-mapped RMSE 0.099 against 0.077
// without the analysis).  A ghost column between a near block and the same
// floor is still snapped, and nothing else (2740 pixels before).
TEST(DepthEdges, SteepSmoothSurfaceIsNoEdge) {
  const int w = 96, h = 64;
  Camera cam = bt::artist_camera();
  cam.max_radius = 200;
  auto floor_rgb = [](int x, int y, float* c) {
    bool ch = ((x / 5) + (y / 3)) % 2;
    c[0] = ch ? 0.9f : 0.1f;
    c[1] = ch ? 0.6f : 0.2f;
    c[2] = ch ? 0.2f : 0.7f;
  };
  auto floor_R = [](int y) { return 2.0 + 1.25 * y; };
  bt::Frame f(w, h, 1.f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float c[3];
      floor_rgb(x, y, c);
      f.set(x, y, c[0], c[1], c[2], (float)bt::depth_for_radius(cam, floor_R(y), w));
    }
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  o.detail = 0.f;
  RenderStats on, off;
  auto a = render_frame(f.input(), cam, Lens(), o, &on);
  o.snap_edges = false;
  auto b = render_frame(f.input(), cam, Lens(), o, &off);
  EXPECT_EQ(on.snapped, 0);
  double d = 0;
  for (size_t i = 0; i < a.size(); ++i) d = std::max(d, (double)std::fabs(a[i] - b[i]));
  EXPECT_EQ(d, 0.0);
  // a near block on the left, a ghost column (depth between, colour mostly the block's) at x = 40
  const float block[3] = {0.9f, 0.5f, 0.1f};
  const float zf = (float)bt::depth_for_radius(cam, -12.0, w);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < 40; ++x) f.set(x, y, block[0], block[1], block[2], zf);
    float fl[3];
    floor_rgb(41, y, fl);  // the floor beside it
    f.set(40, y, 0.75f * block[0] + 0.25f * fl[0], 0.75f * block[1] + 0.25f * fl[1], 0.75f * block[2] + 0.25f * fl[2],
          (float)bt::depth_for_radius(cam, 0.5 * (-12.0 + floor_R(y)), w));
  }
  o.snap_edges = true;
  render_frame(f.input(), cam, Lens(), o, &on);
  std::printf("ghost column on a steep floor: %ld pixels snapped (of %d in the column)\n", on.snapped, h);
  EXPECT_GE(on.snapped, h - 4);  // the column, perhaps bar its ends
  EXPECT_LE(on.snapped, h + 4);  // and next to nothing else
}

// A lens symmetric about the vertical axis (round with cat's eye about the
// frame's centre; a hexagon with a vertex up) renders a mirrored frame as the mirrored render, at full resolution and
// at the default levels of detail (the frame's width a multiple of the
// blocks): a checker with depth varying steeply in both directions (radii
// -60 to +48 px, up to 1.1 px per pixel), within 1e-4 (measured 1e-5).
// The edge analysis once broke it by 0.5 (its 3x3 test split that smooth
// surface, choosing among tied neighbours in scan order).
TEST(Symmetry, MirroredFrameGivesMirroredRender) {
  const int w = 192, h = 96;
  Camera cam = bt::artist_camera();
  cam.max_radius = 100;
  bt::Frame f(w, h, 1.f), m(w, h, 1.f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double u = x / (w - 1.0), v = y / (h - 1.0);
      double R = (1 - u) * (1 - v) * -60.0 + u * (1 - v) * 24.0 + (1 - u) * v * 48.0 + u * v * -10.0;
      bool ch = ((x / 13) + (y / 11)) % 2;
      float r = ch ? 0.9f : 0.1f, g = ch ? 0.6f : 0.2f, b = ch ? 0.2f : 0.5f;
      float z = (float)bt::depth_for_radius(cam, R, w);
      f.set(x, y, r, g, b, z);
      m.set(w - 1 - x, y, r, g, b, z);
    }
  for (const char* name : {"cats-eye", "hexagon"})
    for (float detail : {0.f, 4.f}) {
      RenderOptions o;
      o.path = RenderOptions::Path::Cpu;
      o.detail = detail;
      Lens l = preset(name);
      auto a = render_frame(f.input(), cam, l, o);
      auto b = render_frame(m.input(), cam, l, o);
      double d = 0;
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
          for (int k = 0; k < 4; ++k)
            d = std::max(d, (double)std::fabs(a[4 * ((size_t)y * w + x) + k] - b[4 * ((size_t)y * w + w - 1 - x) + k]));
      std::printf("%s, detail %.0f: mirrored render off the mirror image by %.2e\n", name, detail, d);
      EXPECT_LT(d, 1e-4) << name << " detail " << detail;
    }
}

TEST(DepthEdges, RimPixelsOfASharpLightJoinTheLight) {
  const int w = 64, h = 64;
  Camera cam = bt::artist_camera();
  float zbg = (float)bt::depth_for_radius(cam, 10.0, w);
  float zl = (float)cam.focus;  // the light is in focus
  bt::Frame truth(w, h, zbg, 0.01f, 0.01f, 0.01f), oneSample(w, h, zbg, 0.01f, 0.01f, 0.01f);
  // a light covering its pixel and, partly, the eight around it
  for (int dy = -1; dy <= 1; ++dy)
    for (int dx = -1; dx <= 1; ++dx) {
      float c = (dx == 0 && dy == 0) ? 400.0f : (dx == 0 || dy == 0 ? 120.0f : 40.0f);
      truth.set(32 + dx, 32 + dy, c, c, c, zl);                                             // depth of the light
      oneSample.set(32 + dx, 32 + dy, c, c, c, (dx == 0 && dy == 0) ? zl : zbg);            // rim: the background's
    }
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  auto ref = render_frame(truth.input(), cam, Lens(), o);
  auto snapped = render_frame(oneSample.input(), cam, Lens(), o);
  o.snap_edges = false;
  auto bare = render_frame(oneSample.input(), cam, Lens(), o);
  auto err = [&](const std::vector<float>& a) {
    double e = 0;
    for (size_t i = 0; i < a.size(); i += 4) e += std::fabs(a[i] - ref[i]);
    return e;
  };
  std::printf("rim of a sharp light: L1 error vs the true depths %.2f snapped, %.2f without (light energy 1200)\n",
              err(snapped), err(bare));
  EXPECT_LT(err(snapped), 0.05 * err(bare));
  EXPECT_GT(err(bare), 100.0);  // the halo it removes: rim energy spread by the background's 10 px
}

// Soft layer edges (docs/renderer.md, "Soft layer edges").  A receding
// textured ground: the signed radius runs linearly with the image row (1/z
// is linear in y on a plane) from +36 px at the top through focus to -18 px
// at the bottom, so the layer rule cuts it into 13 layers.  Nothing occludes
// anything, so the plain sum (one layer) is the right image; the error
// against it near the layer boundaries is the seam.
namespace {
struct SeamError {
  double band = 0, elsewhere = 0, bias = 0;  // RMSE in the band / elsewhere, mean signed error in the band
  int layers = 0;
  long soft = 0;
  std::vector<float> img;
};
bt::Frame receding_plane(const Camera& cam, int w, int h) {
  bt::Frame f(w, h, 1.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      // a checker that grows toward the camera, plus finer stripes in blue
      double sc = 3.0 + 9.0 * y / h;
      bool ch = ((int)std::floor(x / sc) + (int)std::floor(y / sc)) % 2;
      float r = ch ? 0.85f : 0.1f, g = ch ? 0.7f : 0.15f, b = 0.2f + 0.6f * ((x / 5) % 2);
      f.set(x, y, r, g, b, (float)bt::depth_for_radius(cam, 36.0 - 54.0 * (y + 0.5) / h, w));
    }
  return f;
}
// its size and camera (blur up to 64 px)
constexpr int kPlaneW = 240, kPlaneH = 200;
Camera plane_camera() {
  Camera cam = bt::artist_camera();
  cam.max_radius = 64;
  return cam;
}
// (the radius rule's plan, every boundary: the default edge-driven plan
// makes the plane one layer, Layers.EdgePlanLeavesAContinuousSurfaceWhole)
SeamError seam_error(bool soft, bool opencl = false) {
  const int w = kPlaneW, h = kPlaneH;
  const Camera cam = plane_camera();
  bt::Frame f = receding_plane(cam, w, h);
  RenderOptions o;
  o.path = opencl ? RenderOptions::Path::OpenCL : RenderOptions::Path::Cpu;
  o.soft_layers = soft;
  o.edge_layers = false;
  RenderStats st;
  SeamError e;
  e.img = render_frame(f.input(), cam, Lens(), o, &st);
  o.max_layers = 1;
  o.path = RenderOptions::Path::Cpu;
  auto ref = render_frame(f.input(), cam, Lens(), o);
  // the seam band: rows within a boundary's blur (|b| + 2 px) of its row
  std::vector<unsigned char> band(h, 0);
  for (int l = 0; l + 1 < (int)st.layer_upper.size(); ++l) {
    double b = st.layer_upper[l], yb = (36.0 - b) / 54.0 * h - 0.5;
    for (int y = 0; y < h; ++y)
      if (std::fabs(y - yb) <= std::fabs(b) + 2.0) band[y] = 1;
  }
  double eb = 0, ee = 0, sb = 0;
  long nb = 0, ne = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int k = 0; k < 3; ++k) {
        double d = e.img[4 * (y * w + x) + k] - ref[4 * (y * w + x) + k];
        if (band[y]) { eb += d * d; sb += d; ++nb; }
        else { ee += d * d; ++ne; }
      }
  e.band = std::sqrt(eb / std::max(1L, nb));
  e.elsewhere = std::sqrt(ee / std::max(1L, ne));
  e.bias = sb / std::max(1L, nb);
  e.layers = st.layers;
  e.soft = st.soft;
  return e;
}
}  // namespace

// Measured (CPU, the radius rule's 13 layers): seam-band RMSE 0.01855 hard,
// 0.01414 soft (0.76x); mean signed error in the band (the seams are dark)
// -0.00425 hard, -0.00021 soft; elsewhere 0.00549 / 0.00542 (the fill's
// blurred colour, about the same both ways).
TEST(Layers, SoftEdgesRemoveSeamsOnARecedingPlane) {
  SeamError hard = seam_error(false), soft = seam_error(true);
  std::printf("receding plane, %d layers: seam band RMSE %.5f hard, %.5f soft (%ld shares; ratio %.3f); "
              "mean signed error in the band %.5f hard, %.5f soft; elsewhere %.5f hard, %.5f soft\n",
              hard.layers, hard.band, soft.band, soft.soft, soft.band / hard.band, hard.bias, soft.bias,
              hard.elsewhere, soft.elsewhere);
  EXPECT_EQ(hard.soft, 0);
  EXPECT_GT(soft.soft, 10000);
  EXPECT_LT(soft.band, 0.85 * hard.band);
  EXPECT_LT(std::fabs(soft.bias), 0.6 * std::fabs(hard.bias));
  EXPECT_LT(soft.elsewhere, 1.05 * hard.elsewhere);
  // a highlight in a zone is an object, not the continuing surface: it stays
  // in its own layer (one share fewer, nothing else changes)
  {
    const int w = kPlaneW, h = kPlaneH;
    const Camera cam = plane_camera();
    bt::Frame f = receding_plane(cam, w, h);
    RenderOptions o;
    o.path = RenderOptions::Path::Cpu;
    o.soft_layers = true;
    o.edge_layers = false;
    RenderStats a, b;
    render_frame(f.input(), cam, Lens(), o, &a);
    int yb = (int)std::lround((36.0 - 12.1) / 54.0 * h - 0.5);  // the boundary near R = 12.1 px
    f.set(120, yb, 50.0f, 40.0f, 30.0f, f.z[(size_t)yb * w + 120]);
    render_frame(f.input(), cam, Lens(), o, &b);
    EXPECT_EQ(b.soft, a.soft - 1);
  }
  // the share grid renders the same on the OpenCL path (CpuVsOpenCL's tolerance)
  SeamError cl = seam_error(true, true);
  double peak = 0;
  for (float v : soft.img) peak = std::max(peak, (double)std::fabs(v));
  size_t bad = 0;
  for (size_t k = 0; k < soft.img.size(); ++k)
    if (std::fabs(soft.img[k] - cl.img[k]) > 1e-5 * std::fabs(soft.img[k]) + 2e-6 * peak) ++bad;
  EXPECT_EQ(bad, 0u);
  // and is deterministic run to run
  SeamError again = seam_error(true);
  EXPECT_EQ(0, std::memcmp(again.img.data(), soft.img.data(), soft.img.size() * sizeof(float)));
}

// The edge-driven layer plan (the default; render.h, plan_layers): of the
// radius rule's boundaries only those a depth edge needs.  The receding plane
// above has no depth edge, so it is one layer: the plain sum, which the seam
// test takes as the right image, to the bit, where the rule's 13 layers leave
// dark seams.  A sharp square over a blurred background keeps its two layers.
TEST(Layers, EdgePlanLeavesAContinuousSurfaceWhole) {
  std::vector<unsigned char> valid(1000, 1);
  std::vector<float> R(1000);
  for (int i = 0; i < 1000; ++i) R[i] = -40.0f + 100.0f * i / 1000;  // a continuous ramp
  const int fine = plan_layers(R, valid, 16).count();
  EXPECT_GT(fine, 6);
  std::vector<float> none;
  EXPECT_EQ(plan_layers(R, valid, 16, 1, &none).count(), 1);
  // one edge between -20 and 30 px: one boundary, the two radii apart
  std::vector<float> one = {30.0f, -20.0f};
  LayerPlan p1 = plan_layers(R, valid, 16, 1, &one);
  ASSERT_EQ(p1.count(), 2);
  EXPECT_NE(p1.layer_of(-20.0f), p1.layer_of(30.0f));
  // the boundary is one of the rule's, the far end's: just in front of 30 px
  LayerPlan rule = plan_layers(R, valid, 64);  // (no neighbours merged)
  EXPECT_EQ(p1.upper[0], rule.upper[rule.layer_of(30.0f) - 1]);
  // edges (-20, 5) and (0.5, 30): one boundary cuts both where it can
  // (greedily at the far end of the nearer pair), one more where it cannot
  std::vector<float> two = {-20.0f, 5.0f, 0.5f, 30.0f};
  LayerPlan p2 = plan_layers(R, valid, 16, 1, &two);
  ASSERT_EQ(p2.count(), 2);
  EXPECT_NE(p2.layer_of(-20.0f), p2.layer_of(5.0f));
  EXPECT_NE(p2.layer_of(0.5f), p2.layer_of(30.0f));
  std::vector<float> apart = {-20.0f, -10.0f, 10.0f, 30.0f};
  LayerPlan p3 = plan_layers(R, valid, 16, 1, &apart);
  ASSERT_EQ(p3.count(), 3);
  EXPECT_EQ(p3.layer_of(-10.0f), p3.layer_of(10.0f));
  // radii in one layer of the rule cannot be parted: no boundary for them
  std::vector<float> inner = {40.0f, 42.0f};
  EXPECT_EQ(plan_layers(R, valid, 16, 1, &inner).count(), 1);
  // --layers 1 stays one layer whatever the edges
  EXPECT_EQ(plan_layers(R, valid, 1, 1, &apart).count(), 1);

  // the receding plane (the seam test's): one layer, the plain sum exactly
  const int w = kPlaneW, h = kPlaneH;
  const Camera cam = plane_camera();
  bt::Frame f = receding_plane(cam, w, h);
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  RenderStats st, rst;
  auto img = render_frame(f.input(), cam, Lens(), o, &st);
  o.edge_layers = false;
  auto ruled = render_frame(f.input(), cam, Lens(), o, &rst);
  o.max_layers = 1;
  auto sum = render_frame(f.input(), cam, Lens(), o);
  EXPECT_EQ(st.layers, 1);
  EXPECT_EQ(st.hidden, 0);
  EXPECT_GE(rst.layers, 10);
  ASSERT_EQ(img.size(), sum.size());
  EXPECT_EQ(0, std::memcmp(img.data(), sum.data(), img.size() * sizeof(float)));
  double e2 = 0;
  for (size_t k = 0; k < img.size(); ++k) e2 += (ruled[k] - sum[k]) * (double)(ruled[k] - sum[k]);
  std::printf("receding plane: %d layers (edge plan), %d (radius rule), the rule's RMS difference to the plain "
              "sum %.5f\n", st.layers, rst.layers, std::sqrt(e2 / img.size()));
  EXPECT_GT(std::sqrt(e2 / img.size()), 0.002);  // the seams (and fill) the edge plan leaves out

  // a depth step filtered over 24 px (R 0 -> 12 px at 0.5 px per px): no
  // full-resolution edge (every step is calm, under kEdgeGap / 2), but the
  // 4 x 4 block means show the step, so the two planes still get two layers
  bt::Frame step(120, 80, 1.0f);
  for (int y = 0; y < 80; ++y)
    for (int x = 0; x < 120; ++x) {
      const double r = std::clamp(0.5 * (x - 48.0), 0.0, 12.0);
      step.set(x, y, 0.5f, 0.5f, 0.5f, (float)bt::depth_for_radius(cam, r, 120));
    }
  RenderOptions so;
  so.path = RenderOptions::Path::Cpu;
  RenderStats sst;
  render_frame(step.input(), cam, Lens(), so, &sst);
  EXPECT_EQ(sst.snapped, 0);
  EXPECT_GE(sst.layers, 2);  // (measured: 3, a boundary for each bend of the step)
  int between = 0;  // boundaries that part the two planes
  for (float u : sst.layer_upper) between += u > 0.0f && u <= 12.0f;
  EXPECT_GE(between, 1);
}

// The blend zones adapt to the layer plan: a quarter of the narrower of the
// two layers' widths at each boundary of a continuous ramp (so about b / 12
// on the far side, where a layer spans half its first radius), none where the
// depth jumps, none at the far edge of the in-focus layer; the front-layer
// fraction of a particle falls linearly from 1 to 0 across its zone.
TEST(Layers, BlendZonesFollowTheLayerPlan) {
  std::vector<unsigned char> valid(4000, 1);
  std::vector<float> R(4000);
  for (int i = 0; i < 4000; ++i) R[i] = -40.0f + 100.0f * i / 4000;  // a continuous ramp
  LayerPlan p = plan_layers(R, valid, 16);
  ASSERT_EQ((int)p.zone.size(), p.count() - 1);
  int soft = 0;
  for (int k = 0; k + 1 < p.count(); ++k) {
    float b = p.upper[k];
    if (k == p.layer_of(0.0f)) {  // (here the in-focus layer merged with [1, 3) px)
      EXPECT_EQ(p.zone[k], 0.f) << "in-focus layer's far edge at " << b;
      continue;
    }
    if (k == 0 || k + 2 >= p.count()) continue;  // the end layers' widths are their planned spans
    float wl = b - p.upper[k - 1], wr = p.upper[k + 1] - b;
    EXPECT_NEAR(p.zone[k], 0.25f * std::min(wl, wr), 0.1f) << "boundary " << b;
    if (b > 8.f) {
      EXPECT_NEAR(p.zone[k] / b, 1.0f / 12, 0.01f) << "boundary " << b;
    }
    ++soft;
    // the front-layer fraction across the zone: 1 -> 0, continuous at its ends
    float z = p.zone[k], wf;
    EXPECT_EQ(p.zone_of(b - 1.01f * z, p.layer_of(b - 1.01f * z), &wf), -1);
    EXPECT_EQ(p.zone_of(b - 0.5f * z, k, &wf), k);
    EXPECT_NEAR(wf, 0.75f, 1e-4f);
    EXPECT_EQ(p.zone_of(b + 0.5f * z, k + 1, &wf), k);
    EXPECT_NEAR(wf, 0.25f, 1e-4f);
  }
  EXPECT_GE(soft, 6);
  // two depths: a jump, no zone
  for (int i = 0; i < 4000; ++i) R[i] = i < 2000 ? 3.0f : 12.0f;
  LayerPlan jump = plan_layers(R, valid, 16);
  ASSERT_EQ(jump.count(), 2);
  EXPECT_EQ(jump.zone[0], 0.f);
  // a sharp object in focus over a ramp behind it that starts at 1 px
  for (int i = 0; i < 4000; ++i) R[i] = i < 1000 ? 0.0f : 1.0f + 20.0f * (i - 1000) / 3000;
  LayerPlan focus = plan_layers(R, valid, 16);
  EXPECT_EQ(focus.zone[0], 0.f);
  EXPECT_GT(focus.zone[1], 0.f);
}
