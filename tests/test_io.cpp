// Render passes: channel discovery (Blender 3 one-part, Blender 5 two-part,
// Nuke names, tiled), depth conventions, and the CLI's handling of bad input.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <OpenImageIO/imageio.h>
#include <cmath>

#include "core/error.h"
#include "image/pass.h"
#include "test_util.h"

using namespace bokeh;

namespace {

const int W = 48, H = 32;

std::vector<float> plane(float base, float step) {
  std::vector<float> v(W * H);
  for (int i = 0; i < W * H; ++i) v[i] = base + step * i;
  return v;
}

std::string path(const std::string& name) { return bt::temp_dir() + "/" + name; }

// A simple pass: R, G, B, A and Z.
std::string simple_pass(const std::string& name, float z = 3.0f) {
  std::string p = path(name);
  bt::write_exr(p, W, H, {"R", "G", "B", "A", "Z"},
                {plane(0.1f, 0.001f), plane(0.2f, 0), plane(0.3f, 0), plane(1, 0), plane(z, 0)});
  return p;
}

}  // namespace

TEST(Discovery, Blender3OnePart) {
  std::string p = path("blender3.exr");
  bt::write_exr(p, W, H,
                {"ViewLayer.Combined.R", "ViewLayer.Combined.G", "ViewLayer.Combined.B", "ViewLayer.Combined.A",
                 "ViewLayer.Depth.Z", "ViewLayer.Normal.X"},
                {plane(1, 0.01f), plane(2, 0), plane(3, 0), plane(1, 0), plane(5, 0.5f), plane(0, 0)});
  RenderPass rp = read_pass(p, {});
  EXPECT_EQ(rp.color_names[0], "ViewLayer.Combined.R");
  EXPECT_EQ(rp.depth_name, "ViewLayer.Depth.Z");
  EXPECT_TRUE(rp.has_alpha);
  EXPECT_FLOAT_EQ(rp.rgba[4 * 7], 1.07f);
  EXPECT_FLOAT_EQ(rp.depth[9], 9.5f);
  ASSERT_EQ(rp.extra.size(), 1u);
  EXPECT_EQ(rp.extra[0].name, "ViewLayer.Normal.X");
}

TEST(Discovery, Blender5TwoParts) {
  std::string p = path("blender5.exr");
  bt::write_exr(p, W, H,
                {"ViewLayer.Combined.R", "ViewLayer.Combined.G", "ViewLayer.Combined.B", "ViewLayer.Combined.A",
                 "ViewLayer.Depth.Z"},
                {plane(1, 0.01f), plane(2, 0), plane(3, 0), plane(0.5f, 0), plane(5, 0.5f)}, {0, 0, 0, 0, 1},
                {"ViewLayer.Combined", "ViewLayer.Depth"});
  auto in = OIIO::ImageInput::open(p);
  ASSERT_TRUE(in);
  EXPECT_TRUE(in->seek_subimage(1, 0));  // really two parts
  in.reset();
  RenderPass rp = read_pass(p, {});
  EXPECT_EQ(rp.depth_name, "ViewLayer.Depth.Z");
  EXPECT_FLOAT_EQ(rp.rgba[4 * 7], 1.07f);
  EXPECT_FLOAT_EQ(rp.rgba[4 * 7 + 3], 0.5f);
  EXPECT_FLOAT_EQ(rp.depth[9], 9.5f);
}

TEST(Discovery, NukeNamesTiledAndExplicitChannel) {
  std::string p = path("nuke_tiled.exr");
  bt::write_exr(p, W, H, {"R", "G", "B", "depth.Z", "other.Z"},
                {plane(1, 0), plane(2, 0), plane(3, 0), plane(4, 0.25f), plane(7, 0)}, {}, {}, true);
  RenderPass rp = read_pass(p, {});
  EXPECT_EQ(rp.depth_name, "depth.Z");
  EXPECT_FALSE(rp.has_alpha);
  EXPECT_FLOAT_EQ(rp.rgba[3], 1.0f);  // no alpha: opaque
  EXPECT_FLOAT_EQ(rp.depth[4], 5.0f);
  ReadOptions o;
  o.depth_channel = "other.Z";
  EXPECT_FLOAT_EQ(read_pass(p, o).depth[4], 7.0f);
}

TEST(Discovery, SeparateDepthFile) {
  std::string c = path("colour_only.exr"), d = path("depth_only.exr");
  bt::write_exr(c, W, H, {"R", "G", "B"}, {plane(1, 0), plane(2, 0), plane(3, 0)});
  bt::write_exr(d, W, H, {"Y"}, {plane(6, 0)});  // a one-channel depth image
  ReadOptions o;
  o.depth_file = d;
  RenderPass rp = read_pass(c, o);
  EXPECT_FLOAT_EQ(rp.depth[10], 6.0f);
  EXPECT_EQ(rp.depth_source, d);
}

TEST(DepthModes, ConversionsAndSpecialValues) {
  std::vector<float> z = {2.0f, INFINITY, 0.0f, -1.0f, NAN, 4.0f};
  DepthStats st = convert_depth(z, 6, 1, 0, 0, 6, 1, 0, 0, DepthMode::Z, 0);
  EXPECT_EQ(z[0], 2.0f);
  EXPECT_TRUE(std::isinf(z[1]));
  EXPECT_TRUE(std::isinf(z[2]) && std::isinf(z[3]) && std::isinf(z[4]));  // invalid: at infinity
  EXPECT_EQ(st.invalid, 3);
  EXPECT_EQ(st.infinite, 1);
  std::vector<float> inv = {0.5f, 0.0f, 0.25f};
  convert_depth(inv, 3, 1, 0, 0, 3, 1, 0, 0, DepthMode::Inverse, 0);
  EXPECT_FLOAT_EQ(inv[0], 2.0f);
  EXPECT_TRUE(std::isinf(inv[1]));  // 1/z = 0 is far
  EXPECT_FLOAT_EQ(inv[2], 4.0f);
  // distance to the eye -> planar z: the pixel at x offset 100 px with fx = 100 px
  std::vector<float> d = {(float)std::sqrt(2.0)};
  convert_depth(d, 1, 1, 150, 50, 101, 101, 0, 0, DepthMode::Distance, 100.0);
  // pixel centre 150.5 - 50.5 = 100 px right of the centre, 0 px down -> z = d / sqrt(2)
  EXPECT_NEAR(d[0], 1.0, 1e-6);
  EXPECT_THROW(convert_depth(d, 1, 1, 0, 0, 1, 1, 0, 0, DepthMode::Distance, 0), Error);
}

// ---- the CLI on bad input: message, exit status, nothing clobbered ----

namespace {

struct Clobber {
  std::string out;
  std::string before;
  explicit Clobber(const std::string& name) : out(path(name)) {
    before = "existing output: must survive a failed run\n";
    bt::write_file(out, before);
  }
  void expect_untouched() const { EXPECT_EQ(bt::read_file(out), before) << out << " was modified"; }
};

const char* kCam = " --focal-length 50 --f-stop 2 --focus-distance 3";

void expect_fails(const std::string& args, const std::string& msg, int status = 1, const std::string& env = "") {
  Clobber c("clobber.exr");
  auto r = bt::run_bokeh(args + " -o " + c.out, env);
  EXPECT_EQ(r.status, status) << args << "\n" << r.output;
  EXPECT_NE(r.output.find(msg), std::string::npos) << "expected \"" << msg << "\" in:\n" << r.output;
  c.expect_untouched();
}

}  // namespace

TEST(BadInput, MissingFile) { expect_fails("render /nonexistent/x.exr" + std::string(kCam), "/nonexistent/x.exr: file not found"); }

TEST(BadInput, UnreadableFile) {
  std::string p = path("garbage.exr");
  bt::write_file(p, "this is not an EXR file at all");
  expect_fails("render " + p + kCam, p + ": cannot read image");
}

TEST(BadInput, NoDepthChannelListsChannels) {
  std::string p = path("nodepth.exr");
  bt::write_exr(p, W, H, {"R", "G", "B", "A"}, {plane(1, 0), plane(1, 0), plane(1, 0), plane(1, 0)});
  expect_fails("render " + p + kCam, "no depth channel (tried Z, depth.Z, <layer>.Depth.Z; found: R, G, B, A)");
}

TEST(BadInput, ColourAndDepthOfDifferentSizes) {
  std::string c = path("c48.exr"), d = path("d40.exr");
  bt::write_exr(c, W, H, {"R", "G", "B"}, {plane(1, 0), plane(2, 0), plane(3, 0)});
  std::vector<float> small(40 * 30, 2.0f);
  bt::write_exr(d, 40, 30, {"Z"}, {small});
  expect_fails("render " + c + " --depth-file " + d + kCam, "colour and depth must have the same data window");
}

TEST(BadInput, InvalidLensAndCamera) {
  std::string p = simple_pass("ok.exr");
  std::string lens = path("bad_lens.json");
  bt::write_file(lens, R"({"far":{"profile":"gaussian","sigma":-1}})");
  expect_fails("render " + p + kCam + " --lens " + lens, "far.sigma = -1: must be > 0.02");
  expect_fails("render " + p + " --focal-length 50 --f-stop 0 --focus-distance 3", "camera.f_stop = 0: must be > 0");
  expect_fails("render " + p + " --focal-length 50 --f-stop 2 --focus-distance 0.01",
               "camera.focus_distance = 0.01: must be finite and beyond the focal length");
  expect_fails("render " + p + " --focal-length 50 --f-stop 2", "missing --focus-distance", 2);
  expect_fails("render " + p + kCam + " --blades 2", "blades = 2: must be 0 (circle) or 3..16");
  expect_fails("render " + p + kCam + " --bogus", "unknown option --bogus", 2);
  expect_fails("render " + p + kCam + " --units furlong", "--units = \"furlong\": must be m, cm or mm");
}

TEST(BadInput, OpenClUnavailable) {
  std::string p = simple_pass("ok2.exr");
  const std::string no_cl = "OCL_ICD_VENDORS=/nonexistent OPENCL_VENDOR_PATH=/nonexistent";
  // demanded: a clear failure, nothing written
  expect_fails("render " + p + kCam + " --opencl", "OpenCL was demanded but is unavailable", 1, no_cl);
  // not demanded: a logged fallback to the CPU path, and a result
  std::string out = path("fallback.exr");
  auto r = bt::run_bokeh("render " + p + kCam + " -o " + out, no_cl);
  EXPECT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("WARNING: OpenCL unavailable, falling back to the CPU path"), std::string::npos) << r.output;
  struct stat sb;
  EXPECT_EQ(stat(out.c_str(), &sb), 0);
}

TEST(Cli, WritesPassThroughPreviewAndHeader) {
  std::string p = path("blender_cli.exr");
  bt::write_exr(p, W, H,
                {"ViewLayer.Combined.R", "ViewLayer.Combined.G", "ViewLayer.Combined.B", "ViewLayer.Combined.A",
                 "ViewLayer.Depth.Z", "ViewLayer.IndexOB.X"},
                {plane(1, 0), plane(2, 0), plane(3, 0), plane(1, 0), plane(5, 0.01f), plane(7, 0)}, {0, 0, 0, 0, 1, 1},
                {"ViewLayer.Combined", "ViewLayer.Data"});
  std::string out = path("cli_out.exr"), png = path("cli_out.png");
  auto r = bt::run_bokeh("render " + p + kCam + " --cpu --half --preset vintage -o " + out + " --preview " + png);
  ASSERT_EQ(r.status, 0) << r.output;
  RenderPass o = read_pass(out, {});
  EXPECT_EQ(o.color_names[0], "ViewLayer.Combined.R");
  {
    auto in = OIIO::ImageInput::open(out);
    EXPECT_EQ(in->spec().channelformat(0), OIIO::TypeDesc::HALF);  // --half: colour in half
  }
  EXPECT_FLOAT_EQ(o.depth[W * 3 + 4], 5.0f + 0.01f * (W * 3 + 4));  // depth passes through unblurred
  bool found_id = false;
  for (auto& e : o.extra)
    if (e.name == "ViewLayer.IndexOB.X") {
      found_id = true;
      EXPECT_EQ(e.data[17], 7.0f);
      EXPECT_FALSE(e.half);  // data channels keep their stored type under --half
    }
  EXPECT_TRUE(found_id);
  EXPECT_NE(o.attributes.count("bokeh:lens"), 0u);
  EXPECT_NE(o.attributes["bokeh:lens"].find("ramp_down"), std::string::npos);
  // flat colour stays flat (a uniform field defocuses to itself)
  EXPECT_NEAR(o.rgba[4 * (W * 16 + 24) + 1], 2.0f, 2e-3);
  struct stat sb;
  EXPECT_EQ(stat(png.c_str(), &sb), 0);
  // --drop-channels: only RGBA
  auto r2 = bt::run_bokeh("render " + p + kCam + " --cpu --drop-channels -o " + out);
  ASSERT_EQ(r2.status, 0) << r2.output;
  auto in = OIIO::ImageInput::open(out);
  EXPECT_EQ(in->spec().nchannels, 4);
}

// NaN and Inf colour: counted, not spread, and filled by the neighbours.
TEST(Cli, NanColourIsReportedAndNotSpread) {
  std::vector<float> r = plane(0.5f, 0), g = plane(0.5f, 0), b = plane(0.5f, 0), z = plane(6, 0);
  r[W * 16 + 20] = NAN;
  g[W * 10 + 30] = INFINITY;
  std::string p = path("nan.exr"), out = path("nan_out.exr");
  bt::write_exr(p, W, H, {"R", "G", "B", "Z"}, {r, g, b, z});
  auto res = bt::run_bokeh("render " + p + kCam + " --cpu -o " + out);
  ASSERT_EQ(res.status, 0) << res.output;
  EXPECT_NE(res.output.find("2 pixels with NaN or Inf colour"), std::string::npos) << res.output;
  RenderPass o = read_pass(out, {});
  for (size_t i = 0; i < o.rgba.size(); ++i) {
    ASSERT_TRUE(std::isfinite(o.rgba[i])) << i;
    if (i % 4 < 3) EXPECT_NEAR(o.rgba[i], 0.5f, 0.01f) << "pixel " << i / 4;  // no black square
  }
}
