// bokeh compare: the metrics on synthetic images, the subprocess runner, and
// the harness end to end on a tiny scene (docs/compare.md).
#include <gtest/gtest.h>
#include <OpenImageIO/deepdata.h>
#include <OpenImageIO/imageio.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>
#include <tuple>

#include "compare/harness.h"
#include "compare/metrics.h"
#include "compare/process.h"
#include "core/error.h"
#include "image/pass.h"
#include "test_util.h"

using namespace bokeh::compare;

namespace {

Image constant(int w, int h, float r, float g, float b) {
  Image im(w, h);
  for (size_t i = 0; i < im.pixels(); ++i) {
    im.rgb[i * 3] = r;
    im.rgb[i * 3 + 1] = g;
    im.rgb[i * 3 + 2] = b;
  }
  return im;
}

// A smooth, textured image in [0, 1.5] (some values above white).
Image pattern(int w, int h) {
  Image im(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c)
        im.at(x, y)[c] = 0.75f + 0.75f * std::sin(0.3f * x + 0.2f * y + c) * std::cos(0.17f * y - 0.1f * x);
  return im;
}

bokeh::Camera test_camera() {
  bokeh::Camera c;
  c.focal_mm = 50;
  c.fstop = 2;
  c.focus = 2;
  c.sensor_width_mm = 36;
  c.unit_mm = 1000;
  c.max_radius = 256;
  return c;
}

}  // namespace

// ---- metrics --------------------------------------------------------------------

TEST(CompareMetrics, IdenticalImagesHaveZeroErrorInfinitePsnrAndSsimOne) {
  Image a = pattern(40, 30);
  EXPECT_EQ(rmse(a, a), 0.0);
  EXPECT_TRUE(std::isinf(psnr(rmse(a, a), 1.0)));
  EXPECT_GT(psnr(rmse(a, a), 1.0), 0);
  EXPECT_NEAR(ssim_tonemapped(a, a), 1.0, 1e-12);
  Context ctx = make_context(a, std::vector<uint8_t>(a.pixels(), 0), {});
  Metrics m = compute_metrics(ctx, a);
  EXPECT_EQ(m.rmse_lin, 0.0);
  EXPECT_EQ(m.rmse_tm, 0.0);
  EXPECT_TRUE(std::isinf(m.psnr_lin));
  EXPECT_TRUE(std::isinf(m.psnr_tm));
  EXPECT_NEAR(m.ssim_tm, 1.0, 1e-12);
  // an empty band: NaN, not 0 (nothing was measured)
  EXPECT_TRUE(std::isnan(m.band_rmse_lin));
  EXPECT_EQ(m.else_rmse_lin, 0.0);
  EXPECT_TRUE(std::isnan(psnr(kNaN, 1.0)));
}

TEST(CompareMetrics, KnownRmseAndPsnr) {
  Image a = constant(10, 10, 0.2f, 0.5f, 0.5f), b = constant(10, 10, 0.5f, 0.5f, 0.5f);
  // one channel of three off by 0.3: sqrt(0.09 / 3)
  EXPECT_NEAR(rmse(a, b), std::sqrt(0.09 / 3), 1e-7);
  EXPECT_NEAR(psnr(0.1, 1.0), 20.0, 1e-12);
  EXPECT_NEAR(psnr(0.01, 10.0), 60.0, 1e-12);
  // a mask picks the pixels
  Image c = a;
  c.at(3, 4)[1] = 1.5f;  // one pixel off by 1 in G
  std::vector<uint8_t> mask(c.pixels(), 0);
  mask[4 * 10 + 3] = 1;
  EXPECT_NEAR(rmse(a, c, &mask), std::sqrt(1.0 / 3), 1e-7);
  EXPECT_NEAR(rmse(a, c), std::sqrt(1.0 / 300), 1e-7);
  // the linear PSNR's peak is the reference's largest sample
  Context ctx = make_context(c, mask, {});
  EXPECT_NEAR(ctx.peak, 1.5, 1e-7);
}

TEST(CompareMetrics, ToneMapClipsAndIsSrgb) {
  EXPECT_EQ(srgb_encode(0.f), 0.f);
  EXPECT_EQ(srgb_encode(-1.f), 0.f);
  EXPECT_EQ(srgb_encode(std::nanf("")), 0.f);
  EXPECT_NEAR(srgb_encode(1.f), 1.f, 1e-6);
  EXPECT_NEAR(srgb_encode(40.f), 1.f, 1e-6);
  EXPECT_NEAR(srgb_encode(0.5f), 0.735357f, 1e-5);
  EXPECT_NEAR(srgb_encode(0.002f), 0.02584f, 1e-6);
  for (float x : {0.001f, 0.01f, 0.2f, 0.7f, 1.f}) EXPECT_NEAR(srgb_decode(srgb_encode(x)), x, 1e-5f * (1 + x));
  // an HDR error the tone map hides: 10 vs 20 both clip to white
  Image a = constant(4, 4, 10, 10, 10), b = constant(4, 4, 20, 20, 20);
  EXPECT_EQ(rmse(tonemap(a), tonemap(b)), 0.0);
  EXPECT_NEAR(rmse(a, b), 10.0, 1e-9);
}

TEST(CompareMetrics, SsimOfConstantImagesIsTheLuminanceTerm) {
  // sigma = 0: SSIM = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1)
  std::vector<float> a(32 * 24, 0.5f), b(32 * 24, 0.6f);
  double C1 = 1e-4;
  EXPECT_NEAR(ssim(a, b, 32, 24), (2 * 0.5 * 0.6 + C1) / (0.25 + 0.36 + C1), 1e-7);  // (the blur's rounding)
  // symmetric, below 1 for a distorted copy, lower for a worse one
  Image p = pattern(48, 40), q = p, r = p;
  for (size_t i = 0; i < p.rgb.size(); ++i) {
    float n = 0.05f * std::sin(17.f * i);
    q.rgb[i] += n;
    r.rgb[i] += 4 * n;
  }
  double s1 = ssim_tonemapped(p, q), s2 = ssim_tonemapped(q, p), s3 = ssim_tonemapped(p, r);
  EXPECT_NEAR(s1, s2, 1e-12);
  EXPECT_LT(s1, 0.999);
  EXPECT_LT(s3, s1);
}

TEST(CompareMetrics, EdgeBandFollowsSpriteRadiusJumps) {
  const int w = 40, h = 20;
  bokeh::Camera cam = test_camera();
  // left half at 1 m, right half at 4 m: one vertical edge between x = 19 and 20; as a crop of
  // a 400 px wide frame the sprite radii are -3.6 and +1.8 px
  std::vector<float> z((size_t)w * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) z[(size_t)y * w + x] = x < 20 ? 1.f : 4.f;
  BandOptions bo;
  bo.band_px = 3;
  std::vector<uint8_t> edges;
  const int full_width = 400;
  ASSERT_GT(std::fabs(cam.radius_px(1.0, full_width) - cam.radius_px(4.0, full_width)), 5.0);
  auto band = edge_band(z, w, h, &cam, full_width, bo, &edges);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      bool is_edge = x == 19 || x == 20;
      EXPECT_EQ(edges[(size_t)y * w + x] != 0, is_edge) << x << "," << y;
      bool in_band = x >= 19 - 3 && x <= 20 + 3;
      EXPECT_EQ(band[(size_t)y * w + x] != 0, in_band) << x << "," << y;
    }
  // a gentle ramp (sprite radius changes by far less than 1 px per pixel): no band
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) z[(size_t)y * w + x] = 2.0f + 0.001f * x;
  band = edge_band(z, w, h, &cam, full_width, bo);
  for (auto b : band) EXPECT_EQ(b, 0);
  // without a camera the relative depth jump decides; infinity next to finite depth is an edge
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) z[(size_t)y * w + x] = x < 10 ? INFINITY : 3.f;
  band = edge_band(z, w, h, nullptr, w, bo, &edges);
  EXPECT_TRUE(edges[9] && edges[10] && !edges[8] && !edges[11]);
}

TEST(CompareMetrics, HighlightMomentsOfAUniformDisc) {
  const int w = 64, h = 64;
  const double R = 10;
  Image disc(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      if (std::hypot(x + 0.5 - 30.0, y + 0.5 - 34.0) <= R)
        for (int c = 0; c < 3; ++c) disc.at(x, y)[c] = 2.f;
  Highlight hl;
  hl.x = 30;
  hl.y = 34;
  hl.window = 14;
  hl.background = 0;
  Moments m = measure(disc, hl);
  EXPECT_NEAR(m.cx, 30.0, 1e-6);
  EXPECT_NEAR(m.cy, 34.0, 1e-6);
  EXPECT_NEAR(m.radius, R / std::sqrt(2.0), 0.05);  // second-moment radius of a disc
  EXPECT_NEAR(m.energy, 2.0 * M_PI * R * R, 2.0 * 2 * M_PI * R);  // within a pixel ring
  // a background level is subtracted
  Image lifted = disc;
  for (auto& v : lifted.rgb) v += 0.25f;
  std::vector<Highlight> v = {hl};  // the ring just outside the disc sees 0.25
  set_backgrounds(v, lifted);
  EXPECT_NEAR(v[0].background, 0.25, 1e-6);
  Moments m2 = measure(lifted, v[0]);
  EXPECT_NEAR(m2.energy, m.energy, 1e-3);
  EXPECT_NEAR(m2.radius, m.radius, 1e-6);
}

TEST(CompareMetrics, HighlightsAreFoundInThePinholeAndMeasuredAgainstTheReference) {
  const int w = 80, h = 40;
  Image pin(w, h, 0.1f);
  std::vector<float> z((size_t)w * h, 5.f);
  auto blob = [&](int cx, int cy, float v) {
    for (int y = cy - 1; y <= cy + 1; ++y)
      for (int x = cx - 1; x <= cx + 1; ++x)
        for (int c = 0; c < 3; ++c) pin.at(x, y)[c] = v;
  };
  blob(15, 20, 100);
  blob(60, 20, 50);
  blob(66, 22, 50);  // close to the previous one: neither is isolated
  bokeh::Camera cam = test_camera();
  auto hl = find_highlights(pin, z, &cam, w, HighlightOptions());
  ASSERT_EQ(hl.size(), 3u);
  EXPECT_NEAR(hl[0].x, 15.5, 1e-9);  // brightest first
  EXPECT_NEAR(hl[0].y, 20.5, 1e-9);
  EXPECT_TRUE(hl[0].isolated);
  EXPECT_FALSE(hl[1].isolated);
  EXPECT_FALSE(hl[2].isolated);
  EXPECT_NEAR(hl[0].radius_px, std::fabs(cam.radius_px(5.0, w)), 1e-9);
  // an output equal to the reference has no highlight error; a shifted one has
  Image ref = pin;
  Context ctx = make_context(ref, std::vector<uint8_t>(ref.pixels(), 0), hl);
  Metrics same = compute_metrics(ctx, ref);
  EXPECT_EQ(same.hl_count, 1);
  EXPECT_EQ(same.hl_energy_err, 0.0);
  EXPECT_EQ(same.hl_centroid_err, 0.0);
  EXPECT_EQ(same.hl_radius_err, 0.0);
  Image moved(w, h, 0.1f);
  for (int y = 19; y <= 21; ++y)
    for (int x = 15; x <= 17; ++x)
      for (int c = 0; c < 3; ++c) moved.at(x, y)[c] = 100;
  Metrics m = compute_metrics(ctx, moved);
  EXPECT_NEAR(m.hl_centroid_err, 1.0, 1e-6);
  EXPECT_NEAR(m.hl_energy_err, 0.0, 1e-6);
}

TEST(CompareMetrics, WorstWindowsFindTheErrorFirstAndDoNotOverlap) {
  const int w = 60, h = 40;
  std::vector<float> e((size_t)w * h, 0.f);
  for (int y = 30; y < 34; ++y)
    for (int x = 40; x < 44; ++x) e[(size_t)y * w + x] = 1.f;
  e[5 * w + 5] = 0.5f;
  auto wins = worst_windows(e, w, h, 12, 3);
  ASSERT_EQ(wins.size(), 2u);  // a third window would see no error
  EXPECT_TRUE(wins[0].x <= 40 && wins[0].x + 12 >= 44 && wins[0].y <= 30 && wins[0].y + 12 >= 34);
  EXPECT_NEAR(wins[0].sum, 16.0, 1e-9);
  // centred on its error
  EXPECT_NEAR(wins[0].x + 6, 42, 1);
  EXPECT_NEAR(wins[0].y + 6, 32, 1);
  EXPECT_NEAR(wins[1].sum, 0.5, 1e-9);
}

// ---- methods, templates, processes ------------------------------------------------------

TEST(CompareMethods, ParseSplitAndExpand) {
  MethodSpec m = parse_method("layers1=--layers 1", false);
  EXPECT_EQ(m.name, "layers1");
  EXPECT_EQ(m.args, "--layers 1");
  EXPECT_FALSE(m.external);
  EXPECT_EQ(parse_method("asis=", false).args, "");
  EXPECT_THROW(parse_method("no equals sign", false), bokeh::UsageError);
  EXPECT_THROW(parse_method("bad/name=--cpu", false), bokeh::UsageError);
  EXPECT_THROW(parse_method("x=-o out.exr", false), bokeh::UsageError);
  EXPECT_THROW(parse_method("x=tool {input}", true), bokeh::UsageError);             // no {output}
  EXPECT_THROW(parse_method("x=tool {input} {output} {fstop}", true), bokeh::UsageError);  // unknown
  MethodSpec e = parse_method("ext=tool --f {f_stop} {input} {output}", true);
  EXPECT_TRUE(e.external);
  std::map<std::string, std::string> v = {{"input", "/a b/in.exr"}, {"output", "/o/out.exr"}, {"f_stop", "2.8"}};
  EXPECT_EQ(expand_template(e.args, v), "tool --f 2.8 '/a b/in.exr' /o/out.exr");
  EXPECT_EQ(expand_template("x {{literal}} {input}", v), "x {literal} '/a b/in.exr'");
  EXPECT_THROW(expand_template("tool {focal_length} {input}", v), bokeh::Error);
  EXPECT_EQ(split_words("a 'b c' \"d \\\" e\" f\\ g"), (std::vector<std::string>{"a", "b c", "d \" e", "f g"}));
  EXPECT_EQ(shell_quote("it's"), "'it'\\''s'");
}

TEST(CompareProcess, ExitCodesSignalsAndTimeoutsAreTold) {
  std::string log = bt::temp_dir() + "/proc.log";
  auto ok = run_process({"/bin/sh", "-c", "echo hello"}, 10, log);
  EXPECT_EQ(ok.status, ProcessResult::Status::Ok);
  EXPECT_GT(ok.maxrss_kib, 0);
  EXPECT_NE(bt::read_file(log).find("hello"), std::string::npos);
  auto fail = run_process({"/bin/sh", "-c", "exit 3"}, 10, log);
  EXPECT_EQ(fail.status, ProcessResult::Status::Failed);
  EXPECT_EQ(fail.exit_code, 3);
  auto crash = run_process({"/bin/sh", "-c", "kill -SEGV $$"}, 10, log);
  EXPECT_EQ(crash.status, ProcessResult::Status::Crashed);
  EXPECT_EQ(crash.signal, 11);
  // the whole process group goes: the shell's child sleep must not keep us waiting
  auto slow = run_process({"/bin/sh", "-c", "sleep 30; echo late"}, 0.3, log);
  EXPECT_EQ(slow.status, ProcessResult::Status::Timeout);
  auto missing = run_process({"/no/such/program"}, 10, log);
  EXPECT_EQ(missing.status, ProcessResult::Status::Failed);
  EXPECT_EQ(missing.exit_code, 127);
}

// Children run through the spawn helper report their own peak memory, not a
// copy of a big parent's; replies reach the right thread.
TEST(CompareProcess, SpawnHelperReportsTheChildsOwnMemoryAndAnswersEachThread) {
  std::string exe = BOKEH_EXE, helper = exe.substr(0, exe.find_last_of('/') + 1) + "bokeh-spawn";
  ASSERT_EQ(access(helper.c_str(), X_OK), 0) << helper;
  std::vector<char> big((size_t)400 << 20);
  for (size_t i = 0; i < big.size(); i += 4096) big[i] = (char)i;  // 400 MiB resident here
  ASSERT_TRUE(start_spawn_server(helper));
  std::string log = bt::temp_dir() + "/spawn.log";
  auto small = run_process({"/bin/sh", "-c", "exit 0"}, 10, log);
  EXPECT_EQ(small.status, ProcessResult::Status::Ok);
  EXPECT_GT(small.maxrss_kib, 0);
  EXPECT_LT(small.maxrss_kib, 20 * 1024) << "a shell that exits at once";
  std::vector<ProcessResult> res(6);
  std::vector<std::thread> th;
  for (int k = 0; k < 6; ++k)
    th.emplace_back([&, k] {
      res[k] = run_process({"/bin/sh", "-c", "sleep 0.0" + std::to_string(k) + "; exit " + std::to_string(k)}, 10, log);
    });
  for (auto& t : th) t.join();
  for (int k = 0; k < 6; ++k) {
    EXPECT_EQ(res[k].exit_code, k);
    EXPECT_EQ(res[k].status, k ? ProcessResult::Status::Failed : ProcessResult::Status::Ok);
  }
  auto slow = run_process({"/bin/sh", "-c", "sleep 30"}, 0.3, log);
  EXPECT_EQ(slow.status, ProcessResult::Status::Timeout);
  EXPECT_EQ(big[4096], (char)4096);
}

// ---- the harness end to end ----------------------------------------------------------------

namespace {

// A 96 x 64 scene (docs/scene-format.md): a checker wall with four lights
// at 8 m and 3 m (one near the frame's left edge), a sharp card at the focus
// (1.5 m), a blurred disc in front of the card's right edge at 1 m.
std::string tiny_scene() {
  const int W = 96, H = 64;
  const double f = 100, N = 1.4, S = 1.5, sw = 36;
  const double v = f * S * 1000 / (S * 1000 - f), fx = v * W / sw;
  auto wp = [&](double px, double py, double z) {
    return nlohmann::json::array({(px - W / 2.0) / fx * z, -(py - H / 2.0) / fx * z, -z});
  };
  auto light = [&](int ix, int iy, double z, nlohmann::json rgb) {
    return nlohmann::json{{"type", "sphere"}, {"center", wp(ix + 0.5, iy + 0.5, z)}, {"radius", 1.46 * z / fx},
                          {"material", {{"emission", rgb}}}};
  };
  nlohmann::json s;
  s["camera"] = {{"resolution", {W, H}}, {"focal_length_mm", f}, {"sensor_width_mm", sw}, {"f_stop", N},
                 {"focus_distance", S}, {"look_at", {0, 0, -1}}};
  s["lens"] = {{"blades", 6}, {"rotation_deg", 15}, {"curvature", 0.2}};
  s["primitives"] = {
      {{"type", "rectangle"}, {"center", {0, 0, -8.2}}, {"u", {4, 0, 0}}, {"v", {0, 3, 0}},
       {"material", {{"color", {{"checker", {{"a", {0.5, 0.45, 0.4}}, {"b", {0.08, 0.1, 0.12}}, {"scale", 0.25}}}}}}}},
      {{"type", "rectangle"}, {"center", wp(44, 34, 1.5)}, {"u", {30 / fx * 1.5, 0, 0}}, {"v", {0, 24 / fx * 1.5, 0}},
       {"material", {{"color", {{"checker", {{"a", {0.9, 0.8, 0.3}}, {"b", {0.1, 0.2, 0.6}}, {"scale", 0.012}}}}}}}},
      {{"type", "disc"}, {"center", wp(64, 40, 1.0)}, {"normal", {0, 0, 1}}, {"radius", 6 / fx},
       {"material", {{"color", {0.2, 0.7, 0.3}}}}},
      light(14, 12, 8, {300, 250, 200}),
      light(80, 52, 8, {200, 220, 300}),
      light(6, 50, 8, {250, 250, 250}),
      light(78, 12, 3, {300, 200, 120})};
  std::string path = bt::temp_dir() + "/tiny.json";
  bt::write_file(path, s.dump(1));
  return path;
}

nlohmann::json read_json(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f);
}

bool have_matplotlib() { return std::system("/usr/bin/python3 -c 'import matplotlib' >/dev/null 2>&1") == 0; }

int csv_lines(const std::string& path) {
  std::ifstream f(path);
  std::string l;
  int n = 0;
  while (std::getline(f, l)) ++n;
  return n;
}

}  // namespace

// The renderer as is against a deliberately degraded copy (focus at 1.0 m
// instead of 1.5 m): the table has one row per scene x method, both ok, and
// the degraded one is worse on every metric, by a clear margin.
TEST(CompareCli, TinySceneDegradedMethodScoresWorseOnEveryMetric) {
  const std::string scene = tiny_scene(), out = bt::temp_dir() + "/cmp", cache = bt::temp_dir() + "/cache";
  const std::string cmd = "compare " + scene + " --out " + out + " --cache " + cache +
                          " --spp 256 --pinhole-aa 16 --repeat 1 --method asis= --method wrongfocus='--focus-distance 1.0'";
  auto r = bt::run_bokeh(cmd);
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("traced in"), std::string::npos) << r.output;

  // results.csv: a header and one row per scene x method
  EXPECT_EQ(csv_lines(out + "/results.csv"), 3);
  auto j = read_json(out + "/results.json");
  ASSERT_EQ(j["rows"].size(), 2u);
  std::map<std::string, nlohmann::json> row;
  for (auto& x : j["rows"]) {
    EXPECT_EQ(x["scene"], "tiny");
    EXPECT_EQ(x["status"], "ok") << x["message"];
    row[x["method"].get<std::string>()] = x;
  }
  ASSERT_TRUE(row.count("asis") && row.count("wrongfocus"));
  const auto& a = row["asis"];
  const auto& b = row["wrongfocus"];
  // the harness measures something sensible for the renderer as is
  EXPECT_LT(a["rmse_tm"].get<double>(), 0.06);
  EXPECT_GT(a["ssim_tm"].get<double>(), 0.9);
  EXPECT_LT(a["hl_energy_err"].get<double>(), 0.02);
  EXPECT_GE(a["hl_count"].get<int>(), 3);
  EXPECT_EQ(a["hl_count"], b["hl_count"]);
  // errors: at least 1.5x; PSNR: at least 3 dB lower; SSIM: at least 0.05 lower
  for (const char* k : {"rmse_tm", "rmse_lin", "band_rmse_tm", "else_rmse_tm", "band_rmse_lin", "else_rmse_lin",
                        "hl_energy_err", "hl_centroid_err_px", "hl_radius_err"}) {
    ASSERT_TRUE(a[k].is_number() && b[k].is_number()) << k;
    EXPECT_GT(b[k].get<double>(), 1.5 * a[k].get<double>()) << k << ": " << a[k] << " vs " << b[k];
  }
  for (const char* k : {"psnr_tm", "psnr_lin"}) EXPECT_LT(b[k].get<double>(), a[k].get<double>() - 3.0) << k;
  EXPECT_LT(b["ssim_tm"].get<double>(), a["ssim_tm"].get<double>() - 0.05);
  // times and memory are recorded (not compared: timings belong to the report)
  for (auto* x : {&a, &b}) {
    EXPECT_TRUE((*x)["time_ms"].is_number());
    EXPECT_GT((*x)["peak_rss_mib"].get<double>(), 0);
  }
  // the report: one HTML with the images inside, error maps and crops on disk
  std::string html = bt::read_file(out + "/report.html");
  EXPECT_NE(html.find("data:image/png;base64,"), std::string::npos);
  EXPECT_NE(html.find("wrongfocus"), std::string::npos);
  struct stat st;
  EXPECT_EQ(stat((out + "/images/tiny/wrongfocus_err_tm.png").c_str(), &st), 0);
  EXPECT_EQ(stat((out + "/images/tiny/wrongfocus_crop1.png").c_str(), &st), 0);
  if (have_matplotlib()) {
    EXPECT_EQ(stat((out + "/charts/chart_overall.png").c_str(), &st), 0) << r.output;
    EXPECT_EQ(stat((out + "/charts/chart_tiny.png").c_str(), &st), 0);
  }

  // a rerun takes the traces from the cache and gets the same numbers
  auto r2 = bt::run_bokeh(cmd + " --no-plots");
  ASSERT_EQ(r2.status, 0) << r2.output;
  EXPECT_NE(r2.output.find("cached"), std::string::npos) << r2.output;
  EXPECT_EQ(r2.output.find("traced in"), std::string::npos) << r2.output;
  auto j2 = read_json(out + "/results.json");
  for (auto& x : j2["rows"])
    EXPECT_DOUBLE_EQ(x["rmse_lin"].get<double>(), row[x["method"].get<std::string>()]["rmse_lin"].get<double>());
}

// Methods that fail, crash, hang or write nothing are reported as such; the
// rest of the report is still produced, and the exit status is 0 unless --strict.
TEST(CompareCli, FailingMethodsAreReportedAndTheRestStillProduced) {
  const std::string dir = bt::temp_dir() + "/fail";
  mkdir(dir.c_str(), 0755);
  auto t = bt::run_bokeh("trace " + tiny_scene() + " --pinhole " + dir + "/pin.exr --reference " + dir +
                         "/ref.exr --spp 16 --quiet");
  ASSERT_EQ(t.status, 0) << t.output;
  const std::string base = "compare --input " + dir + "/pin.exr --reference " + dir + "/ref.exr --repeat 1 --no-plots";
  // (no matplotlib here: the charts fail, the tables and the HTML do not)
  auto r = bt::run_bokeh("compare --input " + dir + "/pin.exr --reference " + dir + "/ref.exr --repeat 1"
                         " --python /no/such/python --out " + dir + "/out --timeout 2 --method cpu=--cpu --method badflag=--no-such-flag"
                         " --external exits3='test -e {input} && exit 3; cp {input} {output}'"
                         " --external crashes='kill -SEGV $$; cp {input} {output}'"
                         " --external hangs='sleep 30; cp {input} {output}'"
                         " --external nooutput='true {input} {output}'"
                         " --external copy='cp {input} {output}'");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("charts not made"), std::string::npos) << r.output;
  auto j = read_json(dir + "/out/results.json");
  std::map<std::string, std::string> status;
  std::map<std::string, nlohmann::json> rows;
  for (auto& x : j["rows"]) {
    status[x["method"]] = x["status"];
    rows[x["method"]] = x;
  }
  EXPECT_EQ(status["cpu"], "ok");
  EXPECT_EQ(status["copy"], "ok");
  EXPECT_EQ(status["badflag"], "failed");
  EXPECT_NE(rows["badflag"]["message"].get<std::string>().find("exit 2"), std::string::npos);
  EXPECT_EQ(status["exits3"], "failed");
  EXPECT_NE(rows["exits3"]["message"].get<std::string>().find("exit 3"), std::string::npos);
  EXPECT_EQ(status["crashes"], "crashed");
  EXPECT_EQ(status["hangs"], "timeout");
  EXPECT_EQ(status["nooutput"], "no output");
  EXPECT_TRUE(rows["cpu"]["rmse_tm"].is_number());
  EXPECT_TRUE(rows["hangs"]["rmse_tm"].is_null());
  // the pinhole input itself (copy) is worse than the renderer
  EXPECT_GT(rows["copy"]["rmse_tm"].get<double>(), rows["cpu"]["rmse_tm"].get<double>());
  EXPECT_EQ(csv_lines(dir + "/out/results.csv"), 8);
  std::string html = bt::read_file(dir + "/out/report.html");
  EXPECT_NE(html.find("timeout"), std::string::npos);
  EXPECT_NE(html.find("charts not made"), std::string::npos);

  auto s = bt::run_bokeh(base + " --out " + dir + "/strict --no-defaults --strict --external nooutput='true {input} {output}'");
  EXPECT_EQ(s.status, 1) << s.output;
  EXPECT_EQ(csv_lines(dir + "/strict/results.csv"), 2);
  // bad command lines are usage errors (exit 2)
  EXPECT_EQ(bt::run_bokeh(base + " --out " + dir + "/x --method 'no-equals'").status, 2);
  EXPECT_EQ(bt::run_bokeh(base + " --out " + dir + "/x --external e='tool {input}'").status, 2);
  EXPECT_EQ(bt::run_bokeh("compare --input " + dir + "/pin.exr --out " + dir + "/x").status, 2);
}

// The stability sweep on the tiny scene at two levels per axis: the table has
// every axis x method, the reference-noise rows, and the zero levels of the
// depth axes reproduce one another exactly (the same input).
TEST(CompareCli, SweepWritesTheWhereMethodsFailTable) {
  const std::string out = bt::temp_dir() + "/sweep", cache = bt::temp_dir() + "/cache";
  auto r = bt::run_bokeh("compare " + tiny_scene() + " --out " + out + " --cache " + cache +
                         " --spp 64 --sweep-only --sweep-coc 2,8 --sweep-edge 0,4 --sweep-noise 0,0.3 --no-plots"
                         " --method asis= --method layers1='--layers 1'");
  ASSERT_EQ(r.status, 0) << r.output;
  auto j = read_json(out + "/results.json");
  EXPECT_EQ(j["rows"].size(), 12u);  // 6 variants x 2 methods; no rows at the scene's own settings
  EXPECT_EQ(csv_lines(out + "/results.csv"), 1);
  EXPECT_EQ(csv_lines(out + "/sweep.csv"), 13);
  std::map<std::string, double> v;
  for (auto& x : j["rows"]) {
    EXPECT_EQ(x["status"], "ok") << x["case"] << " " << x["message"];
    v[x["case"].get<std::string>() + "/" + x["method"].get<std::string>()] = x["rmse_tm"].get<double>();
  }
  EXPECT_DOUBLE_EQ(v["tiny__edge0/asis"], v["tiny__noise0/asis"]);
  EXPECT_DOUBLE_EQ(v["tiny__edge0/layers1"], v["tiny__noise0/layers1"]);
  // the f-number was chosen for the largest sprite radius asked for
  for (auto& c : j["cases"]) {
    if (c["axis"] == "coc") {
      EXPECT_NEAR(c["max_coc_px"].get<double>(), c["level"].get<double>(), 1e-6);
    }
  }
  int n_fail = 0, n_noise = 0;
  for (auto& f : j["where_methods_fail"]) {
    if (f["method"] == "(reference noise)") ++n_noise;
    else ++n_fail;
    EXPECT_EQ(f["levels"].size(), 2u);
  }
  EXPECT_EQ(n_fail, 3 * 2);
  EXPECT_EQ(n_noise, 3);
  EXPECT_EQ(csv_lines(out + "/where_methods_fail.csv"), 1 + 3 * 2 + 3);
  EXPECT_NE(bt::read_file(out + "/report.html").find("where methods fail"), std::string::npos);
}

// ---- the splat renderer at a depth edge, against the ray-traced reference ----

namespace {

// Two planes (docs/renderer.md, "At depth edges, measured"): a board at 0.7 m,
// blurred by a sprite radius of 10.8 px, over the left half of a sharp checker
// wall in focus at 4 m; 160 x 100.  Either plane may be left out.
std::string two_plane_scene(const std::string& dir, const std::string& name, bool wall, bool board) {
  nlohmann::json s;
  s["camera"] = {{"resolution", {160, 100}}, {"focal_length_mm", 85}, {"sensor_width_mm", 36.0}, {"f_stop", 1.8},
                 {"focus_distance", 4.0}, {"look_at", {0, 0, -1}}, {"units", "m"}};
  s["lens"] = {{"preset", "ideal"}};
  s["primitives"] = nlohmann::json::array();
  if (wall)
    s["primitives"].push_back(
        {{"type", "rectangle"}, {"center", {0, 0, -4}}, {"u", {3, 0, 0}}, {"v", {0, 2, 0}},
         {"material", {{"color", {{"checker", {{"a", {0.85, 0.8, 0.7}}, {"b", {0.15, 0.2, 0.3}}, {"scale", 0.05}}}}}}}});
  if (board)
    s["primitives"].push_back(
        {{"type", "rectangle"}, {"center", {-0.1, 0, -0.7}}, {"u", {0.2, 0, 0}}, {"v", {0, 0.3, 0}},
         {"material", {{"color", {{"checker", {{"a", {0.9, 0.35, 0.1}}, {"b", {0.5, 0.15, 0.05}}, {"scale", 0.02}}}}}}}});
  std::string path = dir + "/" + name + ".json";
  bt::write_file(path, s.dump(1));
  return path;
}

// The traced scene, its edge band, and the error of any output in it.
struct TwoPlanes {
  std::string dir, pin, ref;
  bokeh::RenderPass pass;
  std::vector<uint8_t> band;
  Image R, R2;  // the reference (tone-mapped) and a second one of another seed
  TwoPlanes() : dir(bt::temp_dir() + "/two_planes") {
    EXPECT_EQ(std::system(("mkdir -p " + dir).c_str()), 0);
    const std::string scene = two_plane_scene(dir, "two_planes", true, true), ref2 = dir + "/ref2.exr";
    pin = dir + "/pin.exr";
    ref = dir + "/ref.exr";
    auto t = bt::run_bokeh("trace " + scene + " --pinhole " + pin + " --reference " + ref +
                           " --spp 32 --stratified --pinhole-aa 8 -q");
    EXPECT_EQ(t.status, 0) << t.output;
    auto t2 = bt::run_bokeh("trace " + scene + " --reference " + ref2 + " --spp 32 --stratified --seed 1 -q");
    EXPECT_EQ(t2.status, 0) << t2.output;
    pass = bokeh::read_pass(pin, {});
    bokeh::Camera cam;
    cam.focal_mm = 85;
    cam.fstop = 1.8;
    cam.focus = 4;
    cam.sensor_width_mm = 36;
    cam.unit_mm = 1000;
    cam.max_radius = 256;
    band = edge_band(pass.depth, pass.width, pass.height, &cam, pass.full_width, BandOptions{});
    R = image(ref);
    R2 = image(ref2);
  }
  Image image(const std::string& f) const {
    bokeh::ReadOptions with_depth;
    with_depth.depth_file = pin;  // a reference has no depth of its own to use
    bokeh::RenderPass q = bokeh::read_pass(f, with_depth);
    EXPECT_EQ(q.width, pass.width);
    return tonemap(from_rgba(q.rgba, q.width, q.height));
  }
  size_t band_pixels() const {
    size_t n = 0;
    for (uint8_t b : band) n += b;
    return n;
  }
  // renders `in` with `args`; the tone-mapped RMSE in the band (whole frame through `whole`)
  double band_error(const std::string& in, const std::string& name, const std::string& args,
                    double* whole = nullptr) const {
    const std::string out = dir + "/" + name + ".exr";
    auto r = bt::run_bokeh("render " + in + " -o " + out + " --cpu -q " + args);
    EXPECT_EQ(r.status, 0) << r.output;
    Image o = image(out);
    if (whole) *whole = rmse(o, R);
    return rmse(o, R, &band);
  }
};

}  // namespace

// Traced by `bokeh trace` (8 x 8 pinhole samples, a 32-spp stratified
// reference), the pinhole pass rendered by the splat renderer: the edge-band
// error (tone-mapped RMSE in the 4 px band around the sprite-radius jump,
// src/compare/metrics.h) of the default settings must be well below that of
// the single-layer renderer (max_layers 1, fill off, edge snap off), which
// lets the board's blur spread over the wall as a plain sum and has nothing
// behind the board's blurred edge.
// Measured (2 vCPU test machine, 2026-12-12): default 0.0492, single layer
// 0.1479 (ratio 0.33); the reference's own noise (half the RMS difference of
// two seeds) 0.0086; whole frame 0.0155 vs 0.0399.  About 1 s, so no label.
TEST(EdgeBandReference, TwoPlanesLayeredBeatsSingleLayer) {
  TwoPlanes T;
  double w_lay = 0, w_one = 0;
  const double e_lay = T.band_error(T.pin, "layered", "", &w_lay);
  const double e_one = T.band_error(T.pin, "single", "--layers 1 --no-fill --no-edge-snap", &w_one);
  const double noise = 0.5 * rmse(T.R, T.R2, &T.band);
  std::printf("two planes, edge band (%zu px): tone-mapped RMSE default %.4f, single layer %.4f (ratio %.2f), "
              "reference noise %.4f; whole frame %.4f vs %.4f\n",
              T.band_pixels(), e_lay, e_one, e_lay / e_one, noise, w_lay, w_one);
  EXPECT_EQ(T.band_pixels(), 1000u);  // the band: 10 columns (the edge pair and 4 px either side) x 100 rows
  EXPECT_LT(noise, 0.02);             // the reference resolves the difference
  EXPECT_LT(e_lay, 0.07);             // measured 0.0492
  EXPECT_LT(e_lay, 0.5 * e_one);      // measured 0.33x
  EXPECT_GT(e_one, 0.10);             // measured 0.148: the failure the layers and the fill remove
}

// The same scene as a deep image: the board alone and the wall alone traced
// as pinhole passes, merged per pixel into a deep EXR (the board's sample,
// with its coverage as alpha, in front of the wall's), rendered from the file
// with `bokeh render`.  The wall behind the board's blurred edge is then the
// real wall, not the fill's neighbourhood mean: the edge-band error must drop
// below the flat pass's (with the fill).
// Measured (2026-12-12): deep 0.0144, flat with the fill 0.0492 (0.29x),
// whole frame 0.0090 vs 0.0155 (reference noise in the band 0.0086).  ~1.5 s.
TEST(EdgeBandReference, DeepTwoPlanesShowTheRealWallBehindTheEdge) {
  TwoPlanes T;
  const std::string fg = T.dir + "/board.exr", bg = T.dir + "/wall.exr", deep = T.dir + "/deep.exr";
  for (auto [pass, wall, board] : {std::make_tuple(fg, false, true), std::make_tuple(bg, true, false)}) {
    auto r = bt::run_bokeh("trace " + two_plane_scene(T.dir, wall ? "wall" : "board", wall, board) + " --pinhole " +
                           pass + " --pinhole-aa 8 -q");
    ASSERT_EQ(r.status, 0) << r.output;
  }
  bokeh::RenderPass F = bokeh::read_pass(fg, {}), B = bokeh::read_pass(bg, {});
  const int w = F.width, h = F.height;
  OIIO::ImageSpec spec(w, h, 5, OIIO::TypeDesc::FLOAT);
  spec.channelnames = {"R", "G", "B", "A", "Z"};
  spec.alpha_channel = 3;
  spec.z_channel = 4;
  spec.deep = true;
  for (auto& kv : T.pass.attributes)
    if (kv.first.rfind("bokeh:", 0) == 0) spec.attribute(kv.first, kv.second);  // the camera and lens
  OIIO::DeepData dd;
  dd.init(spec);
  long two = 0;
  for (int i = 0; i < w * h; ++i) {
    const bool front = F.rgba[4 * i + 3] > 0.f;
    dd.set_samples(i, front ? 2 : 1);
    two += front;
  }
  for (int i = 0; i < w * h; ++i) {
    int s = 0;
    if (F.rgba[4 * i + 3] > 0.f) {
      // the board's depth (one ray through the pixel centre: +inf where that ray missed it)
      const float z = std::isfinite(F.depth[i]) ? F.depth[i] : 0.7f;
      for (int c = 0; c < 4; ++c) dd.set_deep_value(i, c, s, F.rgba[4 * i + c]);
      dd.set_deep_value(i, 4, s++, z);
    }
    for (int c = 0; c < 4; ++c) dd.set_deep_value(i, c, s, B.rgba[4 * i + c]);
    dd.set_deep_value(i, 4, s, B.depth[i]);
  }
  {
    auto out = OIIO::ImageOutput::create(deep);
    ASSERT_TRUE(out && out->open(deep, spec)) << OIIO::geterror();
    ASSERT_TRUE(out->write_deep_image(dd)) << out->geterror();
    ASSERT_TRUE(out->close());
  }
  double w_deep = 0, w_flat = 0;
  const double e_deep = T.band_error(deep, "deep", "", &w_deep);
  const double e_flat = T.band_error(T.pin, "flat", "", &w_flat);
  std::printf("two planes as a deep image (%ld pixels with two samples): edge-band RMSE deep %.4f, flat with the "
              "fill %.4f (%.2fx); whole frame %.4f vs %.4f\n",
              two, e_deep, e_flat, e_deep / e_flat, w_deep, w_flat);
  EXPECT_EQ(two, 80L * h);          // the board covers the left half
  EXPECT_LT(e_deep, 0.025);         // measured 0.0144
  EXPECT_LT(e_deep, 0.5 * e_flat);  // measured 0.29x
}
