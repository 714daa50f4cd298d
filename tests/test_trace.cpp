// The ray tracer against analytic answers: isolated lights give the lens
// density (every profile family, blades, squeeze, near and far), the error
// falls as spp^-1/2 (faster when stratified), the near/far weighting is
// unbiased across the focus plane, renders are deterministic, scenes are
// validated, the pinhole pass feeds `bokeh render`, and the splat renderer
// matches the reference on sample scene 1.
//
// Every Monte Carlo bound here is computed from the render's own per-pixel
// sample variance (TraceOptions::variance), never guessed.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "image/camera_attrs.h"
#include "image/pass.h"
#include "kernels/bokeh_math.h"
#include "splat/render.h"
#include "test_util.h"
#include "core/error.h"
#include "trace/lens_sampler.h"
#include "trace/sampling.h"
#include "trace/tracer.h"

using namespace bokeh;
using namespace bokeh::trace;
using nlohmann::json;

namespace {

// A 100 mm f/1.4 lens on an 8 mm-wide sensor focused at 2 m: big sprites on
// small images (R = 11.3 px * (z - S) / z at 64 px wide).
json test_camera(int w, int h, double fstop = 1.4) {
  return {{"resolution", {w, h}}, {"focal_length_mm", 100}, {"sensor_width_mm", 8}, {"f_stop", fstop},
          {"focus_distance", 2.0}, {"position", {0, 0, 0}}, {"look_at", {0, 0, -1}}, {"up", {0, 1, 0}},
          {"units", "m"}};
}

// A fronto-parallel emissive disc whose pinhole image is centred on image
// position (px, py) with radius r_img pixels.  For such a disc the set of
// (film point x, lens point u') whose ray hits it is exactly
// |x - x_c - R u'| < r_img (R the signed sprite radius), so its image is the
// sprite density integrated over a disc: an exact analytic answer.
struct Light {
  double px, py, z, r_img, Le;
};

json disc_json(const TraceCamera& cam, const Light& l) {
  double X = (l.px - 0.5 * cam.width) / cam.fx * l.z, Y = -(l.py - 0.5 * cam.height) / cam.fx * l.z;
  Vec3 c = cam.o + cam.right * X + cam.up * Y + cam.fwd * l.z;
  Vec3 n = -cam.fwd;
  return {{"type", "disc"},
          {"center", {c.x, c.y, c.z}},
          {"normal", {n.x, n.y, n.z}},
          {"radius", l.r_img * l.z / cam.fx},
          {"material", {{"emission", {l.Le, l.Le, l.Le}}}}};
}

Scene make_scene(const json& camera, const Lens& lens, const std::vector<Light>& lights,
                 std::vector<json> extra = {}) {
  json j;
  j["camera"] = camera;
  j["lens"] = json::parse(lens_to_json(lens));
  // the camera is needed to place the lights: parse once without them
  j["primitives"] = json::array();
  Scene s0 = scene_from_json_text(j.dump(), "test", "");
  TraceCamera cam(s0.camera);
  for (auto& l : lights) j["primitives"].push_back(disc_json(cam, l));
  for (auto& e : extra) j["primitives"].push_back(e);
  return scene_from_json_text(j.dump(), "test", "");
}

// Analytic image (one channel) of the disc lights: per pixel, the mean over a
// 6x6 sub-pixel grid of the sprite density (bk_sprite_density, squeeze taken
// at that film point as the tracer does) integrated over the light's image
// disc (6 equal-area rings x 16 angles).  Against a 12x12 / 10 x 32 grid this
// differs by < 1% of the peak (measured for the donut, rim, blade and cat's
// eye cases), far below the Monte Carlo error it is tested against (10-15%
// per bright pixel at 1024 spp).
std::vector<double> analytic(const Scene& s, const std::vector<Light>& lights, int sub = 6, int rings = 6,
                             int angles = 16) {
  TraceCamera cam(s.camera);
  Camera rc = cam.camera();
  const int w = cam.width, h = cam.height;
  std::vector<float> L = s.lens.block(w, h);
  std::vector<double> E((size_t)w * h, 0.0);
  for (const Light& l : lights) {
    const float R = (float)rc.radius_px(l.z, w);
    const int reach = (int)std::ceil(std::fabs(R) + l.r_img) + 2;
    const double wq = M_PI * l.r_img * l.r_img / (rings * angles) / (sub * sub);
    for (int y = std::max(0, (int)l.py - reach); y <= std::min(h - 1, (int)l.py + reach); ++y)
      for (int x = std::max(0, (int)l.px - reach); x <= std::min(w - 1, (int)l.px + reach); ++x) {
        double acc = 0;
        for (int b = 0; b < sub; ++b)
          for (int a = 0; a < sub; ++a) {
            const double fxi = x + (a + 0.5) / sub, fyi = y + (b + 0.5) / sub;
            float ex, ey;
            const float sq = bk_film_squeeze(L.data(), (float)fxi, (float)fyi, &ex, &ey);
            const double ox = fxi - l.px, oy = -(fyi - l.py);  // camera coords, y up
            for (int k = 0; k < rings; ++k) {
              const double rr = l.r_img * std::sqrt((k + 0.5) / rings);
              for (int m = 0; m < angles; ++m) {
                const double t = 2 * M_PI * (m + 0.5 * (1 + (k & 1))) / angles;
                acc += bk_sprite_density(L.data(), (float)(ox - rr * std::cos(t)), (float)(oy - rr * std::sin(t)), R,
                                         sq, ex, ey);
              }
            }
          }
        E[(size_t)y * w + x] += l.Le * acc * wq;
      }
  }
  return E;
}

// Goodness of fit of a reference render (channel 0) to an analytic image.
// "Bright" pixels (E >= bright * max E, so each has tens of hits and a usable
// sample variance) enter a chi-square of per-pixel z-scores; the dim rest
// (sprite rims, where hits are few) and the whole image are tested as sums,
// whose variance is the sum of the per-pixel variances.
struct Fit {
  double chi2 = 0;
  int n = 0;
  double z_rest = 0, z_total = 0, max_z = 0;
  double energy = 0, energy_expected = 0;
  double chi2_limit() const { return n + 5.0 * std::sqrt(2.0 * n); }  // about 5 sigma above the mean n
  bool ok() const { return chi2 < chi2_limit() && std::fabs(z_rest) < 5 && std::fabs(z_total) < 5; }
};

Fit fit(const ReferenceImage& ref, const std::vector<double>& E, double bright = 0.4) {
  Fit f;
  double emax = 0;
  for (double e : E) emax = std::max(emax, e);
  double rd = 0, rv = 0, td = 0, tv = 0;
  for (size_t p = 0; p < E.size(); ++p) {
    double m = ref.rgba[4 * p], v = ref.var[4 * p], e = E[p];
    if (e >= bright * emax) {
      double z = v > 0 ? (m - e) / std::sqrt(v) : (m == e ? 0 : 1e9);
      f.chi2 += z * z;
      f.max_z = std::max(f.max_z, std::fabs(z));
      ++f.n;
    } else {
      rd += m - e;
      rv += v;
    }
    td += m - e;
    tv += v;
    f.energy += m;
    f.energy_expected += e;
  }
  f.z_rest = rv > 0 ? rd / std::sqrt(rv) : (rd == 0 ? 0 : 1e9);
  f.z_total = tv > 0 ? td / std::sqrt(tv) : (td == 0 ? 0 : 1e9);
  return f;
}

std::string describe(const Fit& f) {
  char b[256];
  std::snprintf(b, sizeof b, "chi2 %.1f over %d bright pixels (limit %.1f), max |z| %.2f, z(rest) %.2f, z(total) %.2f, "
                "energy %.4g vs %.4g",
                f.chi2, f.n, f.chi2_limit(), f.max_z, f.z_rest, f.z_total, f.energy, f.energy_expected);
  return b;
}

TraceOptions opts(int spp, bool stratified = false, uint64_t seed = 1) {
  TraceOptions o;
  o.spp = spp;
  o.stratified = stratified;
  o.seed = seed;
  o.variance = true;
  o.progress = false;
  return o;
}

Lens make_lens(Profile far, Profile near, int blades = 0, float rot = 0, float curv = 0, float k = 0, float g = 2) {
  Lens l;
  l.far = far;
  l.near = near;
  l.blades = blades;
  l.rotation_deg = rot;
  l.curvature = curv;
  l.cat_k = k;
  l.cat_gamma = g;
  l.validate("test lens");
  return l;
}

double rmse(const ReferenceImage& ref, const std::vector<double>& E) {
  double s = 0;
  for (size_t p = 0; p < E.size(); ++p) s += (ref.rgba[4 * p] - E[p]) * (ref.rgba[4 * p] - E[p]);
  return std::sqrt(s / E.size());
}

}  // namespace

// ---- (a) an isolated light is the analytic lens density ----

struct DensityCase {
  const char* name;
  Lens lens;
  double px, py, z;  // light image centre (image px) and depth (m): z < 2 near, z > 2 far
};

class TraceDensity : public ::testing::TestWithParam<int> {};

static std::vector<DensityCase> density_cases() {
  // 64x64 images: R = 11.3 px (z - 2) / z, e.g. -7.5 px at 1.2 m, +5.6 px at 4 m
  return {
      {"flat far", make_lens(Profile::flat(), Profile::flat()), 30.3, 33.6, 4.0},
      {"flat near", make_lens(Profile::flat(), Profile::flat()), 32.5, 31.2, 1.2},
      {"gaussian far", make_lens(Profile::gaussian(0.35f), Profile::flat()), 31, 33, 5.0},
      {"ramp_up near", make_lens(Profile::flat(), Profile::ramp_up(0.8f)), 33, 30, 1.25},
      {"ramp_down far", make_lens(Profile::ramp_down(0.9f), Profile::flat()), 32, 32, 6.0},
      {"donut far", make_lens(Profile::donut(0.5f, 0.05f), Profile::flat()), 32.2, 31.7, 8.0},
      {"rim near", make_lens(Profile::flat(), Profile::rim(2.f, 0.15f)), 31.5, 32.5, 1.2},
      {"table far", make_lens(Profile::tabulated({1.f, 0.2f, 0.9f, 0.3f, 1.f}), Profile::flat()), 32, 32, 5.0},
      {"5 blades far", make_lens(Profile::flat(), Profile::flat(), 5, 17, 0.2f), 32, 32, 6.0},
      {"5 blades near", make_lens(Profile::flat(), Profile::flat(), 5, 17, 0.2f), 32, 32, 1.2},
      {"hexagon ramp near", make_lens(Profile::flat(), Profile::ramp_down(0.7f), 6, 0, 0), 32, 32, 1.25},
      {"cat's eye far corner", make_lens(Profile::flat(), Profile::flat(), 0, 0, 0, 0.7f, 1.5f), 12, 13, 5.0},
      {"cat's eye near corner, 7 blades", make_lens(Profile::flat(), Profile::rim(1.f, 0.3f), 7, 0, 0.1f, 0.6f, 1.2f),
       52, 14, 1.2},
  };
}

TEST_P(TraceDensity, PointLightIsTheLensDensity) {
  const DensityCase c = density_cases()[GetParam()];
  SCOPED_TRACE(c.name);
  std::vector<Light> lights = {{c.px, c.py, c.z, 2.0, 100.0}};
  Scene s = make_scene(test_camera(64, 64), c.lens, lights);
  std::vector<double> E = analytic(s, lights);
  // Without squeeze the analytic image carries the light's energy,
  // Le * pi r_img^2 (quadrature and lens norms: 0.5%).  With the cat's eye the
  // tracer squeezes by each film point's s(q), not the sprite centre's, and a
  // sprite whose s varies across it does not keep its energy exactly: here it
  // loses 1-2% (docs/tracer.md), which the analytic image reproduces.
  double esum = 0;
  for (double e : E) esum += e;
  const double e0 = 100.0 * M_PI * 4.0;
  const double etol = c.lens.cat_k == 0.f ? 0.005 : 0.03;
  EXPECT_NEAR(esum, e0, etol * e0) << c.name;
  ReferenceImage ref = render_reference(s, opts(1024));
  Fit f = fit(ref, E);
  std::printf("  %-34s %s\n", c.name, describe(f).c_str());
  EXPECT_TRUE(f.ok()) << c.name << ": " << describe(f);
  EXPECT_GT(f.n, 20) << "too few bright pixels to test";
}

INSTANTIATE_TEST_SUITE_P(Lenses, TraceDensity, ::testing::Range(0, (int)density_cases().size()));

// The test above has the power to see a wrong orientation: the same render
// against the point mirror of the expected sprite (5 blades are not centrally
// symmetric; the two pentagons differ in ~15% of their area) fails it.
TEST(Trace, DensityTestSeesAMirroredAperture) {
  Lens lens = make_lens(Profile::flat(), Profile::flat(), 5, 17, 0.2f);
  std::vector<Light> lights = {{32, 32, 1.2, 2.0, 100.0}};
  Scene s = make_scene(test_camera(64, 64), lens, lights);
  ReferenceImage ref = render_reference(s, opts(1024));
  std::vector<double> E = analytic(s, lights);
  // mirror: the expected image rotated by 180 degrees about the light's centre
  std::vector<double> M(E.size(), 0.0);
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) M[(size_t)(63 - y) * 64 + (63 - x)] = E[(size_t)y * 64 + x];
  Fit good = fit(ref, E), bad = fit(ref, M);
  EXPECT_TRUE(good.ok()) << describe(good);
  EXPECT_FALSE(bad.ok()) << describe(bad);
  EXPECT_GT(bad.chi2, 1.5 * bad.chi2_limit()) << describe(bad);
}

// ---- (b) convergence ----

TEST(Trace, ErrorFallsAsOneOverRootSppAndFasterWhenStratified) {
  // four lights, near and far, on a 64x48 image; RMSE against the analytic image
  Lens lens = make_lens(Profile::flat(), Profile::flat(), 6, 0, 0.3f);
  std::vector<Light> lights = {{14, 14, 1.3, 2.0, 50}, {46, 14, 5, 2.0, 50}, {16, 34, 3, 2.0, 50}, {48, 34, 1.5, 2.0, 50}};
  Scene s = make_scene(test_camera(64, 48), lens, lights);
  std::vector<double> E = analytic(s, lights);
  std::vector<int> spp = {4, 8, 16, 32, 64, 128, 256};
  std::vector<double> lx, ly_ind, ly_str;
  std::printf("  spp   RMSE independent   RMSE stratified   ratio\n");
  for (int n : spp) {
    // mean square error over three seeds, so each point is an average over ~3000 pixels
    double mi = 0, ms = 0;
    for (uint64_t seed = 1; seed <= 3; ++seed) {
      double a = rmse(render_reference(s, opts(n, false, seed)), E);
      double b = rmse(render_reference(s, opts(n, true, seed)), E);
      mi += a * a / 3;
      ms += b * b / 3;
    }
    lx.push_back(std::log((double)n));
    ly_ind.push_back(0.5 * std::log(mi));
    ly_str.push_back(0.5 * std::log(ms));
    std::printf("  %4d  %16.5f  %16.5f  %6.3f\n", n, std::sqrt(mi), std::sqrt(ms), std::sqrt(ms / mi));
  }
  auto slope = [&](const std::vector<double>& y) {
    double mx = 0, my = 0;
    for (size_t i = 0; i < lx.size(); ++i) mx += lx[i] / lx.size(), my += y[i] / lx.size();
    double sxy = 0, sxx = 0;
    for (size_t i = 0; i < lx.size(); ++i) sxy += (lx[i] - mx) * (y[i] - my), sxx += (lx[i] - mx) * (lx[i] - mx);
    return sxy / sxx;
  };
  double si = slope(ly_ind), ss = slope(ly_str);
  std::printf("  slope: independent %.3f, stratified %.3f\n", si, ss);
  // Independent samples: MSE = variance / spp exactly, so the slope is -1/2;
  // the fit's own scatter (each MSE from ~9000 pixel errors, heavy-tailed at
  // 4 spp where most pixels see no hit) is a few hundredths.
  EXPECT_NEAR(si, -0.5, 0.1);
  // Stratified: lower error at every spp from 16 on, by a clear margin at 256.
  for (size_t i = 2; i < spp.size(); ++i) EXPECT_LT(ly_str[i], ly_ind[i]) << "spp " << spp[i];
  EXPECT_LT(std::exp(ly_str.back() - ly_ind.back()), 0.8) << "stratified gains less than 20% RMSE at 256 spp";
  EXPECT_LT(ss, si - 0.05) << "stratified error does not fall faster";
}

// ---- (c) the near/far weighting is unbiased across the focus plane ----

TEST(Trace, NearAndFarLightsWithDifferentProfilesMatchTheAnalyticSum) {
  // very different near and far profiles on an asymmetric aperture: the
  // weight p_near/g or p_far/g, chosen by the hit's depth, must give each
  // sprite its own profile and its full energy
  Lens lens = make_lens(Profile::ramp_down(0.9f), Profile::donut(0.55f, 0.05f), 5, 40, 0);
  std::vector<Light> lights = {{18, 24, 1.25, 2.0, 100}, {46, 24, 5.0, 2.0, 100}};
  Scene s = make_scene(test_camera(64, 48), lens, lights);
  std::vector<double> E = analytic(s, lights);
  ReferenceImage ref = render_reference(s, opts(1024, false, 7));
  Fit f = fit(ref, E);
  EXPECT_TRUE(f.ok()) << describe(f);
  // the same with stratified samples (the sample variance then overestimates
  // the error, so this is a weaker check of bias; the total must still hold)
  ReferenceImage rs = render_reference(s, opts(1024, true, 7));
  Fit fs = fit(rs, E);
  EXPECT_TRUE(fs.ok()) << describe(fs);
}

TEST(Trace, TiltedEmissivePlaneThroughFocusStaysUniform) {
  // An emitting plane tilted through the focus plane fills every ray of every
  // pixel: whatever profile the hit depth selects, its weights must average to
  // one, so every pixel converges to the radiance Le = 2 (near pixels: donut
  // over the mixture, far pixels: a narrow gaussian over it).
  Lens lens = make_lens(Profile::gaussian(0.3f), Profile::donut(0.6f, 0.0f));
  json plane = {{"type", "plane"},
                {"point", {0, 0, -2.0}},
                {"normal", {0, 0.6, 0.8}},
                {"material", {{"emission", {2, 2, 2}}}}};
  Scene s = make_scene(test_camera(32, 32, 1.0), lens, {}, {plane});
  ReferenceImage ref = render_reference(s, opts(256, false, 3));
  std::vector<double> E(32 * 32, 2.0);
  // all pixels are "bright": one chi-square over the whole image
  Fit f = fit(ref, E, 0.0);
  EXPECT_TRUE(f.ok()) << describe(f);
  // both sides of the focus plane are in the frame
  TraceCamera cam(s.camera);
  int near = 0, far = 0;
  PinholeImage pin = render_pinhole(s, opts(1));
  for (float z : pin.z) (z < cam.focus ? near : far)++;
  EXPECT_GT(near, 100);
  EXPECT_GT(far, 100);
}

// ---- (d) determinism ----

TEST(Trace, SameSeedSameImageWhateverTheThreads) {
  Lens lens = make_lens(Profile::ramp_down(0.5f), Profile::rim(1.f, 0.2f), 6, 10, 0.2f, 0.4f);
  std::vector<Light> lights = {{20, 20, 1.3, 2.0, 100}, {40, 30, 5.0, 2.0, 100}};
  Scene s = make_scene(test_camera(64, 48), lens, lights);
  for (bool strat : {false, true}) {
    TraceOptions a = opts(16, strat, 42), b = a, c = a;
    a.threads = 1;
    b.threads = 2;
    c.seed = 43;
    ReferenceImage ra = render_reference(s, a), rb = render_reference(s, b), rc = render_reference(s, c);
    EXPECT_EQ(ra.rgba, rb.rgba) << (strat ? "stratified" : "independent");
    EXPECT_EQ(ra.var, rb.var);
    EXPECT_NE(ra.rgba, rc.rgba) << "a different seed must give different noise";
  }
  PinholeImage pa = render_pinhole(s, opts(1, false, 5)), pb = render_pinhole(s, opts(1, false, 5));
  EXPECT_EQ(pa.rgba, pb.rgba);
  EXPECT_EQ(pa.z, pb.z);
}

// ---- the lens sampler on its own ----

TEST(LensSampler, DensityIsTheMixtureAndIntegratesToOne) {
  Lens lens = make_lens(Profile::ramp_up(0.7f), Profile::donut(0.4f, 0.1f), 7, 5, 0.3f);
  LensSampler ls(lens.block(64, 64));
  // the sampled density agrees with (p_far + p_near) / 2 to the table's resolution
  double sum_w_far = 0, sum_w_near = 0, max_rel = 0;
  const int n = 200000;
  trace::Pcg32 rng(9);
  for (int i = 0; i < n; ++i) {
    LensSample s = ls.sample(rng.uniform(), rng.uniform());
    ASSERT_GT(s.pdf, 0);
    ASSERT_LE(s.rho, 1.0f);
    double g = 0.5 * (ls.density(s, false) + ls.density(s, true));
    if (g > 1e-3) max_rel = std::max(max_rel, std::fabs(s.pdf / g - 1));
    sum_w_far += ls.density(s, false) / s.pdf;
    sum_w_near += ls.density(s, true) / s.pdf;
  }
  EXPECT_LT(max_rel, 0.05);  // bins of 1/1024 in rho: only the donut's soft edge bins differ by more than 1e-3
  // E[p_X / g] = 1 for each profile (Monte Carlo, weights bounded by 2: 5 sigma ~ 0.01)
  EXPECT_NEAR(sum_w_far / n, 1.0, 0.01);
  EXPECT_NEAR(sum_w_near / n, 1.0, 0.01);
}

// ---- stratified samples ----

TEST(Sampling, ScrambledSobolPrefixesAreNets) {
  // every power-of-two prefix: one point per 1/N interval in each dimension,
  // and dimensions 0-1 (the lens) a (0,m,2)-net: one point in every
  // elementary box of area 1/N
  for (uint64_t key : {1ull, 77ull, 123456789ull}) {
    Sobol4 sob(key);
    for (int m = 1; m <= 8; ++m) {
      const int N = 1 << m;
      std::vector<std::array<double, 4>> pts(N);
      for (int i = 0; i < N; ++i) sob.sample((uint32_t)i, pts[i].data());
      for (int d = 0; d < 4; ++d) {
        std::vector<int> c(N, 0);
        for (auto& p : pts) c[(int)(p[d] * N)]++;
        for (int k = 0; k < N; ++k) ASSERT_EQ(c[k], 1) << "key " << key << " m " << m << " dim " << d;
      }
      for (int a = 0; a <= m; ++a) {
        const int nx = 1 << a, ny = 1 << (m - a);
        std::vector<int> c(N, 0);
        for (auto& p : pts) c[(int)(p[0] * nx) * ny + (int)(p[1] * ny)]++;
        for (int k = 0; k < N; ++k) ASSERT_EQ(c[k], 1) << "key " << key << " m " << m << " box " << nx << "x" << ny;
      }
    }
  }
}

// ---- the pinhole pass ----

TEST(Trace, PinholeDepthIsPlanarFromThePixelCentre) {
  // a wall at 3 m facing the camera covering the left half of the frame
  json wall = {{"type", "rectangle"}, {"center", {-0.5, 0, -3}}, {"u", {1, 0, 0}}, {"v", {0, 1, 0}},
               {"material", {{"color", {{"checker", {{"a", {1, 1, 1}}, {"b", {0, 0, 0}}, {"scale", 0.01}}}}}}}};
  json ball = {{"type", "sphere"}, {"center", {0.02, 0.0, -1.0}}, {"radius", 0.005}, {"material", {{"emission", {9, 9, 9}}}}};
  Scene s = make_scene(test_camera(32, 32), Lens(), {}, {wall, ball});
  PinholeImage pin = render_pinhole(s, opts(1));
  TraceCamera cam(s.camera);
  // left half: planar depth 3 m exactly, even off the axis; alpha 1
  EXPECT_NEAR(pin.z[10 * 32 + 2], 3.0, 1e-5);
  EXPECT_NEAR(pin.z[30 * 32 + 15], 3.0, 1e-5);
  EXPECT_FLOAT_EQ(pin.rgba[4 * (10 * 32 + 2) + 3], 1.0f);
  // the checker averages to grey over a pixel (1 cm squares, a pixel is 4.3 mm at 3 m)
  // right half: nothing behind: +inf, alpha 0, background black
  EXPECT_TRUE(std::isinf(pin.z[3 * 32 + 30]));
  EXPECT_EQ(pin.rgba[4 * (3 * 32 + 30) + 3], 0.0f);
  // the sphere: depth of its front surface through the pixel centre
  double px, py;
  ASSERT_TRUE(cam.project({0.02, 0.0, -1.0}, &px, &py));
  int ix = (int)px, iy = (int)py;
  EXPECT_NEAR(pin.z[iy * 32 + ix], 1.0 - 0.005, 0.001);
  EXPECT_GT(pin.rgba[4 * (iy * 32 + ix)], 0.0f);
}

TEST(Trace, CameraGeometryMatchesTheRendererCoc) {
  // the tracer's blur (fx (A/2) (1/S - 1/z)) is the renderer's radius_px
  Scene s = make_scene(test_camera(64, 64), Lens(), {});
  TraceCamera cam(s.camera);
  Camera rc = cam.camera();
  for (double z : {0.5, 1.0, 1.9, 2.1, 4.0, 100.0}) {
    double R = cam.fx * cam.lens_radius * (1 / cam.focus - 1 / z);
    EXPECT_NEAR(R, rc.radius_px(z, 64), 1e-9 * std::max(1.0, std::fabs(R))) << z;
  }
}

// ---- scene validation ----

TEST(TraceScene, ErrorsNameFileFieldAndRule) {
  auto err = [](const std::string& text) {
    try {
      scene_from_json_text(text, "scene.json", "");
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const std::string cam = R"("camera": {"resolution": [32, 32], "focal_length_mm": 50, "f_stop": 2, "focus_distance": 2, "look_at": [0,0,-1]})";
  EXPECT_EQ(err(R"({"camera": {"resolution": [32, 32], "focal_length_mm": 50, "f_stop": 0, "focus_distance": 2, "look_at": [0,0,-1]}, "primitives": []})"),
            "scene.json: camera.f_stop = 0: must be > 0");
  EXPECT_NE(err("{" + cam + R"(, "primitives": [{"type": "sphere", "center": [0,0,-1], "radius": -1, "material": {"emission": [1,1,1]}}]})")
                .find("scene.json: primitives[0].radius = -1: must be > 0"),
            std::string::npos);
  EXPECT_NE(err("{" + cam + R"(, "primitives": [{"type": "cube", "material": {"emission": [1,1,1]}}]})").find("primitives[0].type = \"cube\": unknown primitive"),
            std::string::npos);
  EXPECT_NE(err("{" + cam + R"(, "primitives": [], "lens": {"blades": 2}})").find("blades"), std::string::npos);
  EXPECT_NE(err("{" + cam + R"(, "primitives": [], "colour": 1})").find("scene.json: colour: unknown field"), std::string::npos);
  EXPECT_NE(err("{" + cam + R"(, "primitives": [{"type": "plane", "point": [0,0,-1], "normal": [0,0,1], "material": "nope"}]})")
                .find("primitives[0].material = \"nope\": no such entry"),
            std::string::npos);
  EXPECT_NE(err(R"({"camera": {"resolution": [32, 32], "focal_length_mm": 50, "f_stop": 2, "focus_distance": 0.01, "look_at": [0,0,-1]}, "primitives": []})")
                .find("camera.focus_distance = 0.01: must be beyond the focal length"),
            std::string::npos);
  EXPECT_NE(err("{" + cam + R"(, "primitives": [{"type": "disc", "center": [0,0,-1], "normal": [0,0,1], "radius": 1, "material": {"color": {"image": {"file": "/nonexistent.png"}}}}]})")
                .find("/nonexistent.png"),
            std::string::npos);
}

// ---- textures and the sample scenes ----

TEST(TraceScene, TexturesEvaluate) {
  SurfacePoint sp;
  Texture c;
  c.kind = Texture::Kind::Checker;
  c.a = {1, 0, 0};
  c.b = {0, 0, 1};
  c.scale = 0.5;
  sp.mu = 0.25, sp.mv = 0.25;
  EXPECT_EQ(c.eval(sp).x, 1.0);
  sp.mu = 0.75;
  EXPECT_EQ(c.eval(sp).z, 1.0);
  sp.mu = -0.25;  // floor(-0.5) = -1: odd
  EXPECT_EQ(c.eval(sp).z, 1.0);
  Texture g;
  g.kind = Texture::Kind::Gradient;
  g.a = {0, 0, 0};
  g.b = {2, 4, 6};
  g.from = {0, 0, 0};
  g.to = {0, 2, 0};
  sp.p = {5, 1, 3};  // halfway along the axis, anywhere across it
  EXPECT_NEAR(g.eval(sp).y, 2.0, 1e-12);
  sp.p = {0, 9, 0};  // clamped
  EXPECT_NEAR(g.eval(sp).z, 6.0, 1e-12);
  // an image on a card facing the camera: the top-left quadrant of the test
  // card is sRGB (220, 60, 40), i.e. linear (0.716, 0.0452, 0.0213)
  json cam = {{"resolution", {64, 64}}, {"focal_length_mm", 50}, {"f_stop", 4}, {"focus_distance", 2.0},
              {"look_at", {0, 0, -1}}};
  json card = {{"type", "rectangle"}, {"center", {0, 0, -2}}, {"u", {1, 0, 0}}, {"v", {0, 1, 0}},
               {"material", {{"color", {{"image", {{"file", "textures/poster.png"}}}}}}}};
  json j = {{"camera", cam}, {"primitives", {card}}};
  Scene s = scene_from_json_text(j.dump(), "card.json", std::string(BOKEH_SOURCE_DIR) + "/samples/scenes");
  PinholeImage pin = render_pinhole(s, opts(1));
  TraceCamera tc(s.camera);
  double px, py;
  ASSERT_TRUE(tc.project({-0.375, 0.375, -2}, &px, &py));  // texel (8, 8) of 64 x 64, from the top left
  const float* c0 = &pin.rgba[4 * ((int)py * 64 + (int)px)];
  EXPECT_NEAR(c0[0], 0.716, 0.003);
  EXPECT_NEAR(c0[1], 0.0452, 0.001);
  EXPECT_NEAR(c0[2], 0.0213, 0.001);
}

TEST(TraceScene, SampleScenesLoadAndRender) {
  // every sample scene parses and gives a finite pinhole pass with some
  // geometry and a finite, non-negative 4-spp reference
  for (const char* n : {"01_point_lights", "02_receding_plane", "03_blurred_fg_over_sharp_bg",
                        "04_sharp_fg_over_blurred_bg", "05_fence_lights", "06_cats_eye_corners", "07_composition"}) {
    Scene s = load_scene(std::string(BOKEH_SOURCE_DIR) + "/samples/scenes/" + n + ".json");
    PinholeImage pin = render_pinhole(s, opts(1));
    long hits = 0;
    for (float z : pin.z) hits += std::isfinite(z) && z > 0;
    EXPECT_GT(hits, 0) << n;
    ReferenceImage ref = render_reference(s, opts(4));
    for (float v : ref.rgba) ASSERT_TRUE(std::isfinite(v) && v >= 0) << n;
  }
}

// ---- the command line: pinhole pass -> bokeh render with no camera flags ----

TEST(TraceCli, PinholePassCarriesTheCameraToRender) {
  std::string dir = bt::temp_dir();
  std::string scene = std::string(BOKEH_SOURCE_DIR) + "/samples/scenes/01_point_lights.json";
  auto r = bt::run_bokeh("trace " + scene + " --pinhole " + dir + "/pin.exr --reference " + dir +
                         "/ref.exr --spp 4 --threads 2 --seed 3");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("rays/s"), std::string::npos) << r.output;
  ReadOptions ro;
  RenderPass pass = read_pass(dir + "/pin.exr", ro);
  EXPECT_EQ(pass.depth_name, "Z");
  EXPECT_EQ(pass.attributes[attr::kDepthMode], "z");
  EXPECT_EQ(pass.attributes[attr::kUnits], "m");
  EXPECT_FALSE(pass.attributes[attr::kLens].empty());
  auto r2 = bt::run_bokeh("render " + dir + "/pin.exr -o " + dir + "/dof.exr --cpu");
  EXPECT_EQ(r2.status, 0) << r2.output;
  // bad input: named file, field and rule; nothing to do: a usage error
  bt::write_file(dir + "/bad.json", R"({"camera": {"resolution": [8, 8], "focal_length_mm": 50, "f_stop": 0, "focus_distance": 2, "look_at": [0,0,-1]}, "primitives": []})");
  auto r3 = bt::run_bokeh("trace " + dir + "/bad.json --pinhole " + dir + "/x.exr");
  EXPECT_EQ(r3.status, 1);
  EXPECT_NE(r3.output.find("bad.json: camera.f_stop = 0: must be > 0"), std::string::npos) << r3.output;
  auto r4 = bt::run_bokeh("trace " + scene);
  EXPECT_EQ(r4.status, 2) << r4.output;
}


// ---- the splat renderer against the reference on sample scene 1 ----

namespace {

struct LightStats {
  double energy = 0, radius = 0;
};

// Energy (R+G+B summed over a window around the light) and rms radius of a
// sprite: sqrt(2 * intensity-weighted mean square distance from its centroid)
// (= R for a flat disc of radius R; a pentagon, the light's own disc and the
// pixel box add a little, the same on both sides).
LightStats light_stats(const std::vector<float>& rgba, int w, int h, double cx, double cy, int half) {
  double s = 0, sx = 0, sy = 0, sxx = 0;
  for (int y = std::max(0, (int)cy - half); y <= std::min(h - 1, (int)cy + half); ++y)
    for (int x = std::max(0, (int)cx - half); x <= std::min(w - 1, (int)cx + half); ++x) {
      const float* p = &rgba[4 * ((size_t)y * w + x)];
      double v = p[0] + p[1] + p[2];
      s += v;
      sx += v * (x + 0.5);
      sy += v * (y + 0.5);
      sxx += v * ((x + 0.5) * (x + 0.5) + (y + 0.5) * (y + 0.5));
    }
  LightStats st;
  st.energy = s;
  double mx = sx / s, my = sy / s;
  st.radius = std::sqrt(std::max(0.0, 2 * (sxx / s - mx * mx - my * my)));
  return st;
}

double psnr(const std::vector<float>& a, const std::vector<float>& b, double peak, double* mse_out) {
  double m = 0;
  size_t n = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (i % 4 == 3) continue;
    m += (a[i] - b[i]) * (double)(a[i] - b[i]);
    ++n;
  }
  m /= n;
  if (mse_out) *mse_out = m;
  return 10 * std::log10(peak * peak / m);
}

}  // namespace

TEST(TraceVsSplat, Scene1RenderMatchesTheReference) {
  Scene s = load_scene(std::string(BOKEH_SOURCE_DIR) + "/samples/scenes/01_point_lights.json");
  TraceCamera cam(s.camera);
  const int w = cam.width, h = cam.height;
  // pinhole pass: 16 x 16 jittered samples per pixel, so the lights' pinhole
  // energy is exact to ~0.1% (4 x 4 leaves ~2% coverage noise on a 1.46 px light)
  TraceOptions po = opts(1);
  po.pinhole_aa = 16;
  PinholeImage pin = render_pinhole(s, po);
  // reference: two stratified renders; their difference measures its noise
  ReferenceImage r1 = render_reference(s, opts(256, true, 11)), r2 = render_reference(s, opts(256, true, 12));
  std::vector<float> ref(r1.rgba.size());
  for (size_t i = 0; i < ref.size(); ++i) ref[i] = 0.5f * (r1.rgba[i] + r2.rgba[i]);
  // the renderer, CPU path, camera and lens as `bokeh render` takes them from the pass header
  FrameInput fi;
  fi.rgba = pin.rgba.data();
  fi.z = pin.z.data();
  fi.width = fi.full_width = w;
  fi.height = fi.full_height = h;
  RenderOptions ro;
  ro.path = RenderOptions::Path::Cpu;
  std::vector<float> out = render_frame(fi, cam.camera(), s.lens, ro);
  write_preview(bt::temp_dir() + "/scene1_render.png", w, h, out, -3);
  write_preview(bt::temp_dir() + "/scene1_reference.png", w, h, ref, -3);

  // PSNR on linear HDR values, peak = the reference's brightest channel value.
  // The reference's own noise sets the ceiling: the MSE of the mean of two
  // renders is a quarter of the MSE between them.
  double peak = 0;
  for (size_t i = 0; i < ref.size(); ++i)
    if (i % 4 != 3) peak = std::max(peak, (double)ref[i]);
  double mse_12, mse;
  psnr(r1.rgba, r2.rgba, peak, &mse_12);
  const double mse_noise = mse_12 / 4;
  double p = psnr(out, ref, peak, &mse);
  double p_noise = 10 * std::log10(peak * peak / mse_noise);
  std::printf("  PSNR render vs reference %.2f dB (reference noise alone: %.2f dB), MSE %.3g, noise MSE %.3g\n", p,
              p_noise, mse, mse_noise);

  // per light: energy and radius
  Camera rc = cam.camera();
  int k = 0;
  for (const Primitive& pr : s.prims) {
    double px, py;
    ASSERT_TRUE(cam.project(pr.c, &px, &py));
    double z = cam.depth(pr.c);
    double R = rc.radius_px(z, w);
    int half = (int)std::ceil(std::fabs(R)) + 4;
    LightStats a = light_stats(out, w, h, px, py, half), b = light_stats(ref, w, h, px, py, half),
               c = light_stats(pin.rgba, w, h, px, py, half);
    std::printf("  light %d: z %5.2f m, R %+5.2f px: energy pinhole %.4g render %.4g reference %.4g (%+.2f%%), "
                "rms radius render %.3f reference %.3f px (%+.2f%%)\n",
                k, z, R, c.energy, a.energy, b.energy, 100 * (a.energy / b.energy - 1), a.radius, b.radius,
                100 * (a.radius / b.radius - 1));
    // Energy: the renderer conserves each pixel's energy exactly, the
    // reference carries ~1% Monte Carlo noise on a light (a sum over ~8000
    // hits at 256 spp x 2) plus the sphere's silhouette seen from across the
    // aperture (1e-4): 3% leaves room for the noise, not for a lost rim or a
    // wrong normalisation (a flat 5-gon vs a disc norm is 24%).
    EXPECT_NEAR(a.energy / b.energy, 1.0, 0.03) << "light " << k;
    // Radius: the render has one more pixel-box filter than the reference
    // (its sprite weights are sampled per output pixel), worth up to ~0.1 px
    // on the rms radius of the small sprites; 5% or 0.15 px, whichever is
    // larger.  Skipped in focus, where both are the light's own 1.46 px disc.
    if (std::fabs(R) > 1) {
      EXPECT_NEAR(a.radius, b.radius, std::max(0.05 * b.radius, 0.15)) << "light " << k;
    }
    ++k;
  }
  // PSNR: within 1.5 dB of what the reference's noise alone allows, i.e. the
  // render's systematic error is at most ~1.4x the noise MSE. The noise is what
  // limits the comparison: sprites whose rims the two methods antialias
  // differently (box filter in the reference, radial edge coverage in the
  // renderer) add a little on top.
  EXPECT_GT(p, p_noise - 1.5);
}
