// bokeh fit (docs/fit.md): recovery from synthetic photos made by the tracer,
// degraded like a real photo (photon and read noise, ~5% saturated pixels,
// 8-bit sRGB, JPEG q85, a poor starting guess); model selection; the round
// trip through `bokeh render`; the failure messages.
#include <gtest/gtest.h>

#include <OpenImageIO/imageio.h>

#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <map>
#include <memory>
#include <random>
#include <sstream>

#include "core/error.h"
#include "fit.h"
#include "image/pass.h"
#include "test_util.h"
#include "trace/scene.h"
#include "trace/tracer.h"

using namespace bokeh;

namespace {

const int kW = 240, kH = 160;

// A scene of point lights on black at depth z (behind the 2 m focus), on a
// cols x rows grid; f = 100 mm at f/1.4 gives R = 10.4 px at 12 m.
std::string scene_json(const std::string& lens_json, int cols, int rows, double z = 12.0) {
  const double f = 100, S = 2.0, sw = 36.0;
  const double v = f * S * 1000 / (S * 1000 - f), fx = v * kW / sw;
  const double rl = 1.46;  // the light's pinhole image radius, px (as samples/scenes/make_scenes.py)
  std::ostringstream o;
  o.precision(9);
  o << "{\"camera\": {\"resolution\": [" << kW << "," << kH << "], \"focal_length_mm\": " << f
    << ", \"sensor_width_mm\": " << sw << ", \"f_stop\": 1.4, \"focus_distance\": " << S
    << ", \"look_at\": [0, 0, -1]}, \"lens\": " << lens_json << ", \"background\": [0, 0, 0], \"primitives\": [";
  bool first = true;
  for (int j = 0; j < rows; ++j)
    for (int i = 0; i < cols; ++i) {
      double px = std::floor(kW * (i + 0.5) / cols) + 0.5, py = std::floor(kH * (j + 0.5) / rows) + 0.5;
      double x = (px - kW / 2.0) / fx * z, y = -(py - kH / 2.0) / fx * z;
      o << (first ? "" : ",") << "{\"type\": \"sphere\", \"center\": [" << x << "," << y << "," << -z
        << "], \"radius\": " << rl * z / fx << ", \"material\": {\"emission\": [300, 300, 300]}}";
      first = false;
    }
  o << "]}";
  return o.str();
}

struct Traced {
  std::string scene_path;
  std::vector<float> lum;  // linear luminance, kW * kH
};

// The tracer's lens-sampled reference (cached per scene for the test process).
const Traced& trace_scene(const std::string& key, const std::string& json) {
  static std::map<std::string, std::unique_ptr<Traced>> cache;
  auto it = cache.find(key);
  if (it != cache.end()) return *it->second;
  auto t = std::make_unique<Traced>();
  t->scene_path = bt::temp_dir() + "/" + key + ".json";
  bt::write_file(t->scene_path, json);
  trace::Scene sc = trace::scene_from_json_text(json, t->scene_path, bt::temp_dir());
  trace::TraceOptions opt;
  opt.spp = 768;
  opt.stratified = true;
  opt.seed = 7;
  opt.threads = 2;
  opt.progress = false;
  trace::ReferenceImage ref = trace::render_reference(sc, opt);
  t->lum.resize((size_t)kW * kH);
  for (size_t i = 0; i < t->lum.size(); ++i)
    t->lum[i] = (ref.rgba[i * 4] + ref.rgba[i * 4 + 1] + ref.rgba[i * 4 + 2]) / 3.f;
  return *(cache[key] = std::move(t));
}

float srgb_encode(float c) {
  c = std::min(1.f, std::max(0.f, c));
  return c <= 0.0031308f ? 12.92f * c : 1.055f * std::pow(c, 1.f / 2.4f) - 0.055f;
}

// Degrades a linear image like a photograph and writes it as a JPEG (q85):
// exposure so that `sat_share` of the disc pixels clip, photon noise for a
// full well of 4000 e- at the clip level, read noise 3 e-, 8-bit sRGB.
std::string degrade(const std::vector<float>& lum, const std::string& name, unsigned seed, double sat_share = 0.05,
                    const char* compression = "jpeg:85") {
  std::vector<float> disc;
  float mx = 0;
  for (float v : lum) mx = std::max(mx, v);
  for (float v : lum)
    if (v > 0.1f * mx) disc.push_back(v);
  std::sort(disc.begin(), disc.end());
  const float clip = disc[(size_t)((1.0 - sat_share) * (disc.size() - 1))];
  std::mt19937 rng(seed);
  std::normal_distribution<double> N(0, 1);
  const double well = 4000, read = 3;
  std::vector<unsigned char> px((size_t)kW * kH * 3);
  for (size_t i = 0; i < lum.size(); ++i) {
    double e = lum[i] / clip * well + 20;  // + a small pedestal (background light)
    e += std::sqrt(std::max(0.0, e)) * N(rng) + read * N(rng);
    float v = srgb_encode((float)(e / well));
    unsigned char q = (unsigned char)std::lround(v * 255);
    px[i * 3] = px[i * 3 + 1] = px[i * 3 + 2] = q;
  }
  std::string path = bt::temp_dir() + "/" + name + (std::string(compression).rfind("jpeg", 0) == 0 ? ".jpg" : ".png");
  auto out = OIIO::ImageOutput::create(path);
  OIIO::ImageSpec spec(kW, kH, 3, OIIO::TypeDesc::UINT8);
  spec.attribute("Compression", compression);
  EXPECT_TRUE(out && out->open(path, spec) && out->write_image(OIIO::TypeDesc::UINT8, px.data()) && out->close());
  return path;
}

struct FitRun {
  std::vector<fit::Photo> photos;
  fit::Detection det;
  fit::FitResult res;
};

FitRun run_fit(const std::string& path, fit::FitOptions opt) {
  FitRun r;
  r.photos.push_back(fit::load_photo(path, fit::TransferSpec{}, "", fit::Roi{}));
  r.det = fit::detect_discs(r.photos, fit::DetectOptions{});
  r.res = fit::fit_lens(r.photos, r.det, opt);
  return r;
}

// RMS difference of two normalised radial profiles (mean over the unit disc = 1)
double profile_l2(const Profile& a, const Profile& b) {
  auto pa = fit::normalised_profile(a, 32), pb = fit::normalised_profile(b, 32);
  double s = 0;
  for (int i = 0; i < 32; ++i) s += (pa[i] - pb[i]) * (pa[i] - pb[i]);
  return std::sqrt(s / 32);
}

double true_radius() {
  Camera cam;
  cam.focal_mm = 100, cam.fstop = 1.4, cam.focus = 2.0, cam.sensor_width_mm = 36, cam.unit_mm = 1000;
  return cam.radius_px(12.0, kW);
}

const char* kLensA =
    "{\"blades\": 6, \"rotation_deg\": 10, \"curvature\": 0.1, \"far\": {\"profile\": \"ramp_down\", \"strength\": "
    "0.6}, \"cats_eye\": {\"k\": 0.4, \"gamma\": 2}}";

}  // namespace

TEST(Fit, TransferAndRoiParsing) {
  EXPECT_EQ(fit::parse_transfer("srgb").kind, fit::Transfer::Srgb);
  EXPECT_EQ(fit::parse_transfer("linear").kind, fit::Transfer::Linear);
  EXPECT_NEAR(fit::parse_transfer("gamma:1.8").gamma, 1.8, 1e-12);
  EXPECT_THROW(fit::parse_transfer("gamma:x"), UsageError);
  EXPECT_THROW(fit::parse_transfer("log"), UsageError);
  fit::Roi r = fit::parse_roi("1,2,30,40");
  EXPECT_EQ(r.x + r.y + r.w + r.h, 73);
  EXPECT_THROW(fit::parse_roi("1,2,0,4"), UsageError);
}

// Blades, radius, cat's eye and profile from a degraded photo of a 6-blade,
// centre-bright lens with a cat's eye, started 30% off in radius.
TEST(Fit, RecoversBladesRadiusCatsEyeProfile) {
  const Traced& t = trace_scene("lensA", scene_json(kLensA, 4, 3));
  std::string photo = degrade(t.lum, "lensA", 11);
  fit::FitOptions opt;
  opt.perturb = 0.3;
  opt.verbose = std::getenv("BOKEH_FIT_VERBOSE") != nullptr;
  FitRun r = run_fit(photo, opt);
  ASSERT_EQ(r.det.discs.size(), 12u);
  const Lens& l = r.res.lens;
  EXPECT_EQ(l.blades, 6);  // exactly
  // rotation modulo 60 degrees: 1.5 degrees is ~0.27 px at the vertex of a 10 px disc
  double drot = std::fmod(std::fabs(l.rotation_deg - 10.0), 60.0);
  EXPECT_LT(std::min(drot, 60 - drot), 1.5);
  EXPECT_EQ(r.res.field_model, "cats_eye");
  // k: the corner discs (q ~ 0.8) are squeezed by k q^2 ~ 0.26; 0.05 in k is
  // 0.3 px on the short axis of a 10 px disc, about the edge's noise here
  EXPECT_NEAR(l.cat_k, 0.4, 0.05);
  double R = true_radius(), err = 0;
  for (auto& d : r.res.discs) err = std::max(err, std::fabs(d.radius - R));
  // the light itself has a 1.46 px pinhole radius, the edge is JPEG'd 8-bit:
  // every disc's radius within 0.35 px (3% of R)
  EXPECT_LT(err, 0.35) << "true R " << R;
  Profile truth = Profile::ramp_down(0.6f);
  double l2 = profile_l2(l.far, truth);
  // the normalised profile spans 0.55..1.6; 0.08 rms is 5% of that range
  EXPECT_LT(l2, 0.08) << "chose " << family_name(l.far.family);
  std::printf("[fit] blades %d rot %.2f k %.4f gamma %.3f, max |R - %.3f| = %.3f px, profile L2 %.4f (%s)\n",
              l.blades, l.rotation_deg, l.cat_k, l.cat_gamma, R, err, l2, family_name(l.far.family));
  // the diagnostic plot and the lens file
  std::string plot = bt::temp_dir() + "/lensA_diag.png", lens = bt::temp_dir() + "/lensA_fit.json";
  fit::write_plot(plot, r.photos, r.det, r.res);
  fit::write_atomic(lens, fit::result_json(r.res, r.photos, r.det));
  Lens back = load_lens(lens);  // the reader ignores "fit"
  EXPECT_EQ(back.blades, 6);
  // round trip: the pinhole pass of the same scene rendered by `bokeh render`
  // with the fitted lens against the tracer's linear reference
  std::string pass = bt::temp_dir() + "/lensA_pass.exr", dof = bt::temp_dir() + "/lensA_dof.exr";
  auto tr = bt::run_bokeh("trace " + t.scene_path + " --pinhole " + pass + " --threads 2 -q");
  ASSERT_EQ(tr.status, 0) << tr.output;
  auto rr = bt::run_bokeh("render " + pass + " -o " + dof + " --lens " + lens + " -q");
  ASSERT_EQ(rr.status, 0) << rr.output;
  RenderPass out = read_pass(dof, ReadOptions{"", "", "", false});
  double num = 0, den = 0;
  float mx = 0;
  for (float v : t.lum) mx = std::max(mx, v);
  for (size_t i = 0; i < t.lum.size(); ++i) {
    if (t.lum[i] < 0.05f * mx && out.rgba[i * 4] < 0.05f * mx) continue;
    double o = (out.rgba[i * 4] + out.rgba[i * 4 + 1] + out.rgba[i * 4 + 2]) / 3.0;
    num += (o - t.lum[i]) * (o - t.lum[i]);
    den += (double)t.lum[i] * t.lum[i];
  }
  double rel = std::sqrt(num / den);
  std::printf("[fit] round trip: relative RMS error of the re-rendered lights %.4f\n", rel);
  // the reference itself carries the tracer's sampling noise (768 spp on a
  // 1.46 px light: ~12% per pixel); 0.2 leaves room for that and the fit
  EXPECT_LT(rel, 0.20);
}

// The true profile family in seeded trials (different noise and starting
// guesses per trial), chosen per stage as the fewest parameters within the
// BIC margin (10) of the lowest BIC.  Measured with BOKEH_FIT_SEEDS=3 (3
// trials per case; BOKEH_FIT_CASE=key runs one case), the true family in:
//   flat circle 3 of 3, flat 7 blades 3 of 3, rim (5 blades) 3 of 3,
//   gaussian 0 of 3 (an 8-knot table wins by dBIC 108-124 over the gaussian;
//   docs/fit.md, known limits).
// Before the light's own disc was in the forward model and the margin rule
// was there: flat circle 0 of 3, flat 7 blades 3 of 3, gaussian 0 of 3, rim
// 0 of 3 (tables).  The default run (2 + 1 + 1 + 1 trials) asserts the
// measured share for flat and rim; the gaussian's chosen profile must stay
// near the truth.
TEST(Fit, PicksTrueFamilyInSeededTrials) {
  struct Case {
    const char* key;
    const char* lens;
    Profile truth;
    int seeds;
    std::vector<int> blades;
    int expect_blades;
    int min_right;  // of `seeds` trials, the true family at least this often
  } cases[] = {{"flat", "{\"far\": \"flat\"}", Profile::flat(), 2, {0, 7}, 0, 2},
               {"flat7", "{\"blades\": 7, \"rotation_deg\": 20, \"far\": \"flat\"}", Profile::flat(), 1, {0, 7}, 7, 1},
               {"gauss", "{\"far\": {\"profile\": \"gaussian\", \"sigma\": 0.45}}", Profile::gaussian(0.45f), 1, {0}, 0,
                0},
               {"rim", "{\"blades\": 5, \"far\": {\"profile\": \"rim\", \"strength\": 1.5, \"width\": 0.25}}",
                Profile::rim(1.5f, 0.25f), 1, {0, 5}, 5, 1}};
  const char* env_seeds = std::getenv("BOKEH_FIT_SEEDS");  // more trials for measurement
  const char* env_only = std::getenv("BOKEH_FIT_CASE");
  int all_right = 0, all_total = 0;
  for (auto& c : cases) {
    if (env_only && std::string(env_only) != c.key) continue;
    const Traced& t = trace_scene(c.key, scene_json(c.lens, 3, 2));
    const int nseeds = env_seeds ? std::atoi(env_seeds) : c.seeds;
    int right = 0;
    for (int seed = 1; seed <= nseeds; ++seed) {
      std::string photo = degrade(t.lum, std::string(c.key) + std::to_string(seed), 100 + seed);
      fit::FitOptions opt;
      opt.blade_candidates = c.blades;
      opt.perturb = 0.2;
      opt.seed = seed;
      opt.verbose = std::getenv("BOKEH_FIT_VERBOSE") != nullptr;
      FitRun r = run_fit(photo, opt);
      const Profile& got = r.res.lens.far;
      bool ok = got.family == c.truth.family;
      right += ok;
      double l2 = profile_l2(got, c.truth);
      std::printf("[fit] %s seed %d: chose %s, blades %d, L2 to truth %.4f, light radius %.3f px\n", c.key, seed,
                  family_name(got.family), r.res.lens.blades, l2, r.res.discs.empty() ? 0.0 : r.res.discs[0].light);
      std::printf("[fit]   profile dBIC:");
      for (auto& cd : r.res.candidates)
        if (cd.stage == "profile")
          std::printf(" %s%s %.1f (k %d)", cd.chosen ? "*" : "", cd.name.c_str(), cd.delta_bic, cd.params);
      std::printf("\n");
      // the normalised gaussian and rim span about 0.3..2.3: 0.35 rms is the
      // bound measured here for a table standing in for the family
      EXPECT_LT(l2, 0.35) << c.key << " seed " << seed;
      EXPECT_EQ(r.res.lens.blades, c.expect_blades) << c.key << " seed " << seed;
    }
    std::printf("[fit] %s: the true family in %d of %d trials\n", c.key, right, nseeds);
    if (!env_seeds) {
      EXPECT_GE(right, c.min_right) << c.key;
    }
    all_right += right, all_total += nseeds;
  }
  std::printf("[fit] true family: %d of %d trials\n", all_right, all_total);
}

// Detection: the rejection rules and the failure messages.
TEST(Fit, RejectionsAndFailures) {
  // a synthetic float photo: one good disc, two overlapping, one at the
  // border, one saturated
  const int w = 200, h = 120;
  std::vector<float> img((size_t)w * h * 3, 0.01f);
  auto disc = [&](double cx, double cy, double R, float v) {
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        if (std::hypot(x + 0.5 - cx, y + 0.5 - cy) < R)
          for (int c = 0; c < 3; ++c) img[((size_t)y * w + x) * 3 + c] = std::max(img[((size_t)y * w + x) * 3 + c], v);
  };
  disc(40, 40, 10, 0.5f);
  disc(100, 40, 10, 0.5f);
  disc(113, 44, 10, 0.5f);
  disc(5, 100, 10, 0.5f);
  disc(160, 80, 10, 1.0f);
  std::string path = bt::temp_dir() + "/reject.png";
  {
    std::vector<unsigned char> q(img.size());
    for (size_t i = 0; i < q.size(); ++i) q[i] = (unsigned char)std::lround(255 * srgb_encode(img[i]));
    auto out = OIIO::ImageOutput::create(path);
    OIIO::ImageSpec spec(w, h, 3, OIIO::TypeDesc::UINT8);
    ASSERT_TRUE(out->open(path, spec) && out->write_image(OIIO::TypeDesc::UINT8, q.data()) && out->close());
  }
  std::vector<fit::Photo> ph{fit::load_photo(path, fit::TransferSpec{}, "", fit::Roi{})};
  fit::Detection det = fit::detect_discs(ph, fit::DetectOptions{});
  ASSERT_EQ(det.discs.size(), 1u);
  EXPECT_NEAR(det.discs[0].cx, 40, 0.5);
  int overlap = 0, border = 0, sat = 0;
  for (auto& r : det.rejected) {
    overlap += r.reason.find("overlaps") != std::string::npos;
    border += r.reason.find("border") != std::string::npos;
    sat += r.reason.find("too saturated") != std::string::npos;
  }
  EXPECT_EQ(overlap, 1);
  EXPECT_EQ(border, 1);
  EXPECT_EQ(sat, 1);
  // the CLI prints the reasons
  std::string lens = bt::temp_dir() + "/reject_lens.json";
  auto r = bt::run_bokeh("fit " + path + " -o " + lens + " --blades 0 --knots 4");
  EXPECT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("too saturated"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("touches the border"), std::string::npos) << r.output;
  // failures: nothing found, all saturated; never a lens file
  std::string dark = bt::temp_dir() + "/black.png", satp = bt::temp_dir() + "/allsat.png";
  {
    std::vector<unsigned char> q((size_t)w * h * 3, 3);
    auto out = OIIO::ImageOutput::create(dark);
    ASSERT_TRUE(out->open(dark, OIIO::ImageSpec(w, h, 3, OIIO::TypeDesc::UINT8)) &&
                out->write_image(OIIO::TypeDesc::UINT8, q.data()) && out->close());
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        if (std::hypot(x + 0.5 - 100, y + 0.5 - 60) < 15) q[((size_t)y * w + x) * 3] = q[((size_t)y * w + x) * 3 + 1] = q[((size_t)y * w + x) * 3 + 2] = 255;
    auto o2 = OIIO::ImageOutput::create(satp);
    ASSERT_TRUE(o2->open(satp, OIIO::ImageSpec(w, h, 3, OIIO::TypeDesc::UINT8)) &&
                o2->write_image(OIIO::TypeDesc::UINT8, q.data()) && o2->close());
  }
  std::string none = bt::temp_dir() + "/none.json";
  auto r1 = bt::run_bokeh("fit " + dark + " -o " + none);
  EXPECT_EQ(r1.status, 1);
  EXPECT_NE(r1.output.find("no discs found"), std::string::npos) << r1.output;
  auto r2 = bt::run_bokeh("fit " + satp + " -o " + none);
  EXPECT_EQ(r2.status, 1);
  EXPECT_NE(r2.output.find("too saturated to fit"), std::string::npos) << r2.output;
  EXPECT_FALSE(file_exists(none));
  auto r3 = bt::run_bokeh("fit " + dark);
  EXPECT_EQ(r3.status, 2);
  EXPECT_NE(r3.output.find("-o LENS.json"), std::string::npos) << r3.output;
}

// Near and far photos (labelled): two profiles, and the near discs are the
// aperture's point mirror (5 blades: a mirrored pentagon is a different
// outline, so one rotation fits both sides only if the mirror is right).
TEST(Fit, NearAndFarGiveTwoProfiles) {
  const char* lens = "{\"blades\": 5, \"rotation_deg\": 90, \"far\": \"flat\", \"near\": {\"profile\": \"rim\", "
                     "\"strength\": 1.5, \"width\": 0.25}}";
  // far at 12 m (R = +10.4 px), near at 1.091 m (R = -10.4 px)
  const Traced& tf = trace_scene("nf_far", scene_json(lens, 3, 2, 12.0));
  const Traced& tn = trace_scene("nf_near", scene_json(lens, 3, 2, 1.0909));
  std::vector<fit::Photo> ph;
  ph.push_back(fit::load_photo(degrade(tf.lum, "nf_far", 5), fit::TransferSpec{}, "", fit::Roi{}));
  ph.push_back(fit::load_photo(degrade(tn.lum, "nf_near", 6), fit::TransferSpec{}, "", fit::Roi{}));
  ph[1].sign = -1;
  fit::Detection det = fit::detect_discs(ph, fit::DetectOptions{});
  ASSERT_EQ(det.discs.size(), 12u);
  fit::FitOptions opt;
  opt.blade_candidates = {0, 5};
  opt.table_knots = {4};
  fit::FitResult r = fit::fit_lens(ph, det, opt);
  const Lens& l = r.lens;
  EXPECT_EQ(l.blades, 5);
  // rotation modulo 72 degrees within 2 degrees of 90 (= 18)
  double drot = std::fmod(std::fabs(l.rotation_deg - 90.0) + 720.0, 72.0);
  EXPECT_LT(std::min(drot, 72 - drot), 2.0);
  // the near (rim) profile is brighter at the rim than the far (flat) one:
  // normalised at rho = 0.9 the rim is 1.6 and flat 1.0; 0.3 apart at least
  auto pf = fit::normalised_profile(l.far, 20), pn = fit::normalised_profile(l.near, 20);
  std::printf("[fit] near/far: blades %d rot %.2f, far %s (rho 0.9: %.3f), near %s (rho 0.9: %.3f), L2 far %.4f near %.4f\n",
              l.blades, l.rotation_deg, family_name(l.far.family), pf[18], family_name(l.near.family), pn[18],
              profile_l2(l.far, Profile::flat()), profile_l2(l.near, Profile::rim(1.5f, 0.25f)));
  EXPECT_GT(pn[18] - pf[18], 0.3);
  for (auto& d : r.discs) EXPECT_NEAR(std::fabs(d.radius), true_radius(), 0.5) << (d.sign < 0 ? "near" : "far");
}
