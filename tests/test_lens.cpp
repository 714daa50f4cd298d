// The lens model: CoC, profile normalisation, diaphragm, cat's eye, JSON.
#include <gtest/gtest.h>

#include <cmath>

#include "core/error.h"
#include "lens/lens.h"
#include "test_util.h"

using namespace bokeh;

TEST(Coc, HandComputedValues) {
  // f = 50 mm, N = 2 -> A = 25 mm, S = 2000 mm.  c = A f (z - S) / (z (S - f)).
  const float f = 50, A = 25, S = 2000;
  EXPECT_NEAR(bk_coc_mm(f, A, S, 4000), 25.0 * 50 * 2000 / (4000.0 * 1950), 1e-6);  // 0.320513 mm
  EXPECT_NEAR(bk_coc_mm(f, A, S, 4000), 0.3205128, 1e-6);
  EXPECT_NEAR(bk_coc_mm(f, A, S, 1000), -0.6410256, 1e-6);  // in front: negative
  EXPECT_EQ(bk_coc_mm(f, A, S, 2000), 0.0f);                 // exactly in focus: a point
  EXPECT_NEAR(bk_coc_mm(f, A, S, INFINITY), 1250.0 / 1950, 1e-6);  // the finite limit A f / (S - f)
}

TEST(Coc, CameraRadiusInPixels) {
  Camera c = bt::camera(2.0, 2.0);
  // R = c w / W / 2: 0.3205128 mm * 1920 / 36 / 2 = 8.547 px
  EXPECT_NEAR(c.radius_px(4.0, 1920), 8.547009, 1e-4);
  EXPECT_NEAR(c.radius_px(INFINITY, 1920), 0.6410256 * 1920 / 72, 1e-4);
  EXPECT_EQ(c.radius_px(2.0, 1920), 0.0);
  EXPECT_NEAR(c.radius_px(1.0, 1920), -17.094017, 1e-4);
  // the same scene in centimetres
  Camera cm = c;
  cm.unit_mm = 10;
  cm.focus = 200;
  EXPECT_NEAR(cm.radius_px(400, 1920), 8.547009, 1e-4);
  // clamped to the maximum radius
  c.max_radius = 10;
  EXPECT_EQ(c.radius_px(0.2, 1920), -10.0);
  // artist mode: R = k (1/S - 1/z)
  Camera a;
  a.mode = Camera::Mode::Artist;
  a.focus = 2;
  a.artist_scale = 40;
  EXPECT_NEAR(a.radius_px(INFINITY, 100), 20, 1e-9);
  EXPECT_NEAR(a.radius_px(4, 100), 10, 1e-9);
  EXPECT_NEAR(a.radius_px(1, 100), -20, 1e-9);
  // the artist scale that reproduces the physical camera (model.md section 1)
  Camera p = bt::camera(2.0, 2.0);
  double A = 25, f = 50, S = 2000, w = 1920, W = 36;
  a.artist_scale = A * f * S * w / (2 * W * (S - f)) / 1000.0;  // px * m
  EXPECT_NEAR(a.radius_px(4.0, 1920), p.radius_px(4.0, 1920), 1e-6);
  EXPECT_NEAR(a.radius_px(0.7, 1920), p.radius_px(0.7, 1920), 1e-6);
}

TEST(Coc, InvalidCameraNamesTheField) {
  Camera c = bt::camera();
  c.fstop = 0;
  try {
    c.validate();
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("f_stop = 0: must be > 0"), std::string::npos) << e.what();
  }
  c = bt::camera();
  c.focus = 0.01;  // inside the focal length
  EXPECT_THROW(c.validate(), Error);
}

namespace {

std::vector<Profile> all_profiles() {
  return {Profile::flat(),          Profile::gaussian(0.4f), Profile::ramp_up(1.0f),
          Profile::ramp_down(0.8f), Profile::donut(0.45f),    Profile::donut(0.3f, 0.1f),
          Profile::rim(2.0f, 0.15f), Profile::tabulated({1.0f, 1.2f, 0.4f, 2.0f, 0.1f})};
}

// Integral of the continuous sprite density over the plane, by a midpoint grid
// (independent of the polar normalisation the library uses).
double integrate_sprite(const std::vector<float>& L, float R, float s, float ex, float ey, int n) {
  double span = 1.05 * std::fabs(R), h = 2 * span / n, acc = 0;
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i)
      acc += bk_sprite_density(L.data(), (float)(-span + (i + 0.5) * h), (float)(-span + (j + 0.5) * h), R, s,
                               ex, ey);
  return acc * h * h;
}

}  // namespace

TEST(Profile, EveryFamilyIntegratesToOne) {
  // For every family, several blade counts, curvatures and squezes, near and
  // far: the density integrates to 1 within 1e-4.  A 1600^2 midpoint grid has
  // a boundary error of a few 1e-6 here.
  int checked = 0;
  for (const Profile& p : all_profiles())
    for (int blades : {0, 5, 6, 9})
      for (float curv : {0.0f, 0.5f})
        for (float s : {1.0f, 0.55f}) {
          if (blades == 0 && curv > 0) continue;
          Lens l;
          l.far = l.near = p;
          l.blades = blades;
          l.curvature = curv;
          l.rotation_deg = 17;
          auto L = l.block(64, 64);
          float ex = std::cos(0.7f), ey = std::sin(0.7f);
          for (float R : {1.0f, -1.0f}) {
            double I = integrate_sprite(L, R, s, ex, ey, 1600);
            EXPECT_NEAR(I, 1.0, 1e-4) << family_name(p.family) << " blades " << blades << " curvature " << curv
                                      << " s " << s << " R " << R;
            ++checked;
          }
        }
  EXPECT_EQ(checked, 8 * 7 * 2 * 2);
}

TEST(Profile, DiaphragmOutline) {
  // A hexagon with a vertex on +x: rho = 1 at the vertex (1, 0) and at the
  // edge midpoint (cos 30, 0) rotated by 30 degrees.
  Lens l;
  l.blades = 6;
  auto L = l.block(10, 10);
  EXPECT_NEAR(bk_aperture_rho(L.data(), 1.0f, 0.0f), 1.0, 1e-6);
  float a = (float)(M_PI / 6), m = (float)std::cos(M_PI / 6);
  EXPECT_NEAR(bk_aperture_rho(L.data(), m * std::cos(a), m * std::sin(a)), 1.0, 1e-6);
  // curvature 1 is the circumscribed circle
  l.curvature = 1;
  L = l.block(10, 10);
  EXPECT_NEAR(bk_aperture_rho(L.data(), std::cos(a), std::sin(a)), 1.0, 1e-6);
  EXPECT_NEAR(l.theta_integral(), 2 * M_PI, 1e-6);
  l.curvature = 0;
  // the hexagon's area is 3 sqrt(3) / 2 = Theta / 2
  EXPECT_NEAR(l.theta_integral() / 2, 3 * std::sqrt(3.0) / 2, 1e-5);
}

TEST(CatsEye, SqueezeIsRadialWithSizeS) {
  Lens l;
  l.cat_k = 0.4f;
  l.cat_gamma = 2.0f;
  const int w = 200, h = 100;
  auto L = l.block(w, h);
  // a particle up and to the right of the centre
  float px = 170.5f, py = 20.5f;
  float ex, ey;
  float s = bk_film_squeeze(L.data(), px, py, &ex, &ey);
  double x = px - 100, y = -(py - 50), q = std::hypot(x, y) / (0.5 * std::hypot(w, h));
  EXPECT_NEAR(s, 1 - 0.4 * q * q, 1e-6);
  EXPECT_NEAR(ex, x / std::hypot(x, y), 1e-6);
  EXPECT_NEAR(ey, y / std::hypot(x, y), 1e-6);
  // the sprite reaches R s along the radial direction and R across it
  const float R = 10;
  auto dens = [&](double along, double across) {
    double dx = along * ex - across * ey, dy = along * ey + across * ex;
    return bk_sprite_density(L.data(), (float)dx, (float)dy, R, s, ex, ey);
  };
  EXPECT_GT(dens(0.99 * R * s, 0), 0);
  EXPECT_EQ(dens(1.01 * R * s, 0), 0);
  EXPECT_GT(dens(0, 0.99 * R), 0);
  EXPECT_EQ(dens(0, 1.01 * R), 0);
  // s(q) at the corner is 1 - k
  EXPECT_NEAR(bk_squeeze(L.data(), 1.0f), 0.6, 1e-6);
  EXPECT_EQ(bk_squeeze(L.data(), 0.0f), 1.0f);
}

TEST(LensJson, RoundTripAndPresets) {
  for (auto& name : preset_names()) {
    Lens a = preset(name);
    Lens b = lens_from_json_text(lens_to_json(a), "roundtrip");
    EXPECT_EQ(lens_to_json(a), lens_to_json(b)) << name;
  }
  Lens t = lens_from_json_text(R"({"preset":"vintage","blades":9,"near":{"profile":"gaussian","sigma":0.3}})", "x");
  EXPECT_EQ(t.blades, 9);
  EXPECT_EQ(t.near.family, ProfileFamily::Gaussian);
  EXPECT_EQ(t.far.family, ProfileFamily::RampDown);  // from the preset
}

TEST(LensJson, BadValuesNameFieldAndRule) {
  auto msg = [](const std::string& j) {
    try {
      lens_from_json_text(j, "lens.json");
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(msg(R"({"far":{"profile":"gaussian","sigma":-1}})").find("lens.json.far.sigma = -1: must be > 0.02"),
            std::string::npos);
  EXPECT_NE(msg(R"({"blades":2})").find("blades = 2: must be 0 (circle) or 3..16"), std::string::npos);
  EXPECT_NE(msg(R"({"cats_eye":{"k":1.5}})").find("cats_eye.k = 1.5: must be in [0, 1)"), std::string::npos);
  EXPECT_NE(msg(R"({"profile":"banana"})").find("unknown profile"), std::string::npos);
  EXPECT_NE(msg(R"({"bladez":5})").find("bladez: unknown field"), std::string::npos);
  EXPECT_NE(msg("{not json").find("not valid JSON"), std::string::npos);
  EXPECT_NE(msg(R"({"profile":{"profile":"table","values":[0,0,0]}})").find("must not all be zero"),
            std::string::npos);
}
