// Render passes: channel discovery (Blender 3 one-part, Blender 5 two-part,
// Nuke names, tiled), depth conventions, and the CLI's handling of bad input.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <OpenImageIO/deepdata.h>
#include <OpenImageIO/imageio.h>
#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/error.h"
#include "image/pass.h"
#include "splat/deep.h"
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
  expect_fails("render " + p + kCam + " --detail 1", "--detail must be 0 (off) or >= 2 px", 2);
  expect_fails("render " + p + kCam + " --layer-plan depth", "--layer-plan must be edges or radius, not depth", 2);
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
    if (i % 4 < 3) {
      EXPECT_NEAR(o.rgba[i], 0.5f, 0.01f) << "pixel " << i / 4;  // no black square
    }
  }
}

// ---- deep input (docs/renderer.md, "Deep input") ----

namespace {

struct DeepSample {
  float r, g, b, a, z;
};
using DeepPixels = std::vector<std::vector<DeepSample>>;  // w * h pixels, samples in any order

// Writes a deep EXR (deep scanline, or deep tiled 16 x 16) through OIIO;
// `names` are the channels, taken from r, g, b, a, z in that order.
void write_deep(const std::string& p, int w, int h, const DeepPixels& px, bool tiled,
                const std::vector<std::string>& names = {"R", "G", "B", "A", "Z"}) {
  OIIO::ImageSpec spec(w, h, (int)names.size(), OIIO::TypeDesc::FLOAT);
  spec.channelnames = names;
  spec.deep = true;
  spec.alpha_channel = -1;
  spec.z_channel = -1;
  for (size_t c = 0; c < names.size(); ++c) {
    if (names[c] == "A") spec.alpha_channel = (int)c;
    if (names[c] == "Z") spec.z_channel = (int)c;
  }
  if (tiled) { spec.tile_width = 16; spec.tile_height = 16; }
  OIIO::DeepData dd;
  dd.init(spec);
  for (int i = 0; i < w * h; ++i) dd.set_samples(i, (int)px[i].size());
  for (int i = 0; i < w * h; ++i)
    for (size_t s = 0; s < px[i].size(); ++s) {
      const float v[5] = {px[i][s].r, px[i][s].g, px[i][s].b, px[i][s].a, px[i][s].z};
      for (size_t c = 0; c < names.size(); ++c) dd.set_deep_value(i, (int)c, (int)s, v[c]);
    }
  auto out = OIIO::ImageOutput::create(p);
  ASSERT_TRUE(out);
  ASSERT_TRUE(out->open(p, spec)) << out->geterror();
  ASSERT_TRUE(out->write_deep_image(dd)) << out->geterror();
  ASSERT_TRUE(out->close());
}

// Reads a deep pass and renders it as `bokeh render` does (planar z, the split).
std::vector<float> render_deep_file(const std::string& p, const Camera& cam, const RenderOptions& o,
                                    RenderStats* st = nullptr, DeepPlanes* planes = nullptr) {
  RenderPass rp = read_pass(p, {});
  EXPECT_TRUE(rp.deep);
  convert_depth(rp.deep_z, rp.width, rp.height, rp.x0, rp.y0, rp.full_width, rp.full_height, rp.full_x, rp.full_y,
                DepthMode::Z, 0, &rp.deep_offset);
  DeepPlanes D = split_deep(rp.deep_offset, rp.deep_rgba, rp.deep_z, rp.width, rp.height, cam, rp.full_width);
  FrameInput fi;
  fi.rgba = D.front_rgba.data();
  fi.z = D.front_z.data();
  fi.behind_rgba = D.behind_rgba.data();
  fi.behind_z = D.behind_z.data();
  fi.width = fi.full_width = rp.width;
  fi.height = fi.full_height = rp.height;
  auto img = render_frame(fi, cam, Lens(), o, st);
  if (planes) *planes = std::move(D);
  return img;
}

}  // namespace

// Reading: samples sorted front to back, the flat pass is their "over"
// composite, the front sample's Z is the depth; deep scanline and deep tiled.
TEST(DeepInput, ReadsSortsAndFlattens) {
  for (bool tiled : {false, true}) {
    const int w = 20, h = 18;
    DeepPixels px(w * h);
    for (int i = 0; i < w * h; ++i) px[i] = {{0.1f, 0.2f, 0.3f, 1.0f, 9.0f}};
    // pixel 5: given back to front; a half-transparent red in front of an opaque blue
    px[5] = {{0.0f, 0.0f, 0.8f, 1.0f, 6.0f}, {0.4f, 0.0f, 0.0f, 0.5f, 2.0f}};
    px[7] = {};  // no sample: transparent, at infinity
    std::string p = path(tiled ? "deep_tiled.exr" : "deep_scan.exr");
    write_deep(p, w, h, px, tiled);
    RenderPass rp = read_pass(p, {});
    ASSERT_TRUE(rp.deep);
    EXPECT_EQ(rp.depth_name, "Z");
    EXPECT_EQ(rp.deep_offset.back(), (uint32_t)(w * h));  // 1 + 2 + 0 + the rest
    const uint32_t b = rp.deep_offset[5];
    ASSERT_EQ(rp.deep_offset[6] - b, 2u);
    EXPECT_FLOAT_EQ(rp.deep_z[b], 2.0f);  // front first
    EXPECT_FLOAT_EQ(rp.deep_rgba[4 * b], 0.4f);
    EXPECT_FLOAT_EQ(rp.deep_z[b + 1], 6.0f);
    // flattened: 0.4 red over (1 - 0.5) x 0.8 blue, alpha 1
    EXPECT_FLOAT_EQ(rp.rgba[4 * 5 + 0], 0.4f);
    EXPECT_FLOAT_EQ(rp.rgba[4 * 5 + 2], 0.4f);
    EXPECT_FLOAT_EQ(rp.rgba[4 * 5 + 3], 1.0f);
    EXPECT_FLOAT_EQ(rp.depth[5], 2.0f);
    EXPECT_EQ(rp.deep_offset[8] - rp.deep_offset[7], 0u);
    EXPECT_FLOAT_EQ(rp.rgba[4 * 7 + 3], 0.0f);
    EXPECT_TRUE(std::isinf(rp.depth[7]));
    EXPECT_FLOAT_EQ(rp.rgba[4 * 9 + 1], 0.2f);
    // every sample's depth converts as its pixel's would (distance to the eye -> planar z here)
    std::vector<float> flat(rp.deep_z.size());
    for (int i = 0; i < w * h; ++i)
      for (uint32_t k = rp.deep_offset[i]; k < rp.deep_offset[i + 1]; ++k) {
        std::vector<float> one(w * h, 1.f);
        one[i] = rp.deep_z[k];
        convert_depth(one, w, h, 0, 0, w, h, 0, 0, DepthMode::Distance, 30.0);
        flat[k] = one[i];
      }
    convert_depth(rp.deep_z, w, h, 0, 0, w, h, 0, 0, DepthMode::Distance, 30.0, &rp.deep_offset);
    for (size_t k = 0; k < flat.size(); ++k) ASSERT_EQ(rp.deep_z[k], flat[k]) << k;
    EXPECT_LT(rp.deep_z[b], 2.0f);  // off-centre: planar z below the distance
  }
}

// The split rule: samples within about one layer of the front one (here R
// -10 and -9.5: within max(1.5, 10 / 3) px) are one surface; the next
// surface behind (R 0) takes everything behind it (R 5 too), composited
// "over" with its own colour, at the depth of its first sample.  The two
// planes add up to the samples: front group + rear group.
TEST(DeepInput, SplitKeepsEachSurfacesOwnColour) {
  Camera cam = bt::artist_camera();
  const int w = 4, h = 1;
  auto zr = [&](double R) { return (float)bt::depth_for_radius(cam, R, w); };
  std::vector<uint32_t> off = {0, 4, 5, 5, 6};
  std::vector<float> rgba = {0.2f, 0, 0, 0.5f,   0.1f, 0, 0, 0.5f,   0, 0.6f, 0, 0.6f,   0, 0, 0.3f, 1.0f,
                             0.5f, 0.5f, 0.5f, 1.0f,
                             NAN, 0, 0, 1.0f};
  std::vector<float> z = {zr(-10), zr(-9.5), zr(0), zr(5), zr(3), zr(2)};
  DeepPlanes D = split_deep(off, rgba, z, w, h, cam, w);
  // front: 0.2 + 0.5 x 0.1 red, alpha 0.75, at R = -10
  EXPECT_FLOAT_EQ(D.front_rgba[0], 0.25f);
  EXPECT_FLOAT_EQ(D.front_rgba[3], 0.75f);
  EXPECT_FLOAT_EQ(D.front_z[0], z[0]);
  // behind: 0.6 green over (1 - 0.6) x 0.3 blue, alpha 1, undimmed by the front, at R = 0
  EXPECT_FLOAT_EQ(D.behind_rgba[1], 0.6f);
  EXPECT_FLOAT_EQ(D.behind_rgba[2], 0.4f * 0.3f);
  EXPECT_FLOAT_EQ(D.behind_rgba[3], 1.0f);
  EXPECT_FLOAT_EQ(D.behind_z[0], z[2]);
  // one sample: the sample itself, nothing behind
  EXPECT_FLOAT_EQ(D.front_rgba[4], 0.5f);
  EXPECT_EQ(D.behind_rgba[7], 0.0f);
  EXPECT_TRUE(std::isinf(D.front_z[2]));  // empty pixel
  EXPECT_EQ(D.front_rgba[4 * 3 + 3], 0.0f);  // a NaN sample is left out
  EXPECT_EQ(D.pixels_behind, 1);
  EXPECT_EQ(D.merged_front, 1);
  EXPECT_EQ(D.dropped, 1);
  EXPECT_EQ(D.empty, 2);  // pixel 2, and pixel 3 whose only sample is NaN
  EXPECT_TRUE(std::isinf(D.front_z[3]));
}

// A foreground square blurred by 10 px in front of a sharp checker: two
// samples per pixel inside the square (given back to front).  Behind the
// blurred edge the real checker must show: the layered composite is
// a fg + (1 - a) bg with a the foreground's own coverage (rendered alone), so
// (out - a fg) / (1 - a) recovers the background pixel by pixel.  The flat
// pass with the fill shows a neighbourhood mean there instead.
TEST(DeepInput, RealBackgroundShowsBehindBlurredForegroundEdge) {
  const int w = 120, h = 80;
  Camera cam = bt::artist_camera();
  const float zfg = (float)bt::depth_for_radius(cam, -10.0, w), zbg = (float)cam.focus;
  const float fg[3] = {0.2f, 0.8f, 0.2f};
  auto inside = [](int x, int y) { return x >= 40 && x < 80 && y >= 20 && y < 60; };
  auto bgc = [](int x, int y, int k) {
    bool ch = ((x / 3) + (y / 3)) % 2;
    const float a[3] = {0.9f, 0.1f, 0.1f}, b[3] = {0.1f, 0.1f, 0.9f};
    return ch ? a[k] : b[k];
  };
  DeepPixels px(w * h);
  bt::Frame flat(w, h, zbg), fgonly(w, h, zbg, 0, 0, 0, 0);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      DeepSample bs{bgc(x, y, 0), bgc(x, y, 1), bgc(x, y, 2), 1.0f, zbg};
      px[y * w + x].push_back(bs);
      flat.set(x, y, bs.r, bs.g, bs.b, zbg);
      if (inside(x, y)) {
        px[y * w + x].push_back({fg[0], fg[1], fg[2], 1.0f, zfg});
        flat.set(x, y, fg[0], fg[1], fg[2], zfg);
        fgonly.set(x, y, fg[0], fg[1], fg[2], zfg);
      }
    }
  std::string p = path("deep_edge.exr");
  write_deep(p, w, h, px, false);
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  RenderStats st;
  DeepPlanes D;
  auto deep = render_deep_file(p, cam, o, &st, &D);
  EXPECT_EQ(D.pixels_behind, 40 * 40);
  EXPECT_EQ(st.behind, 40 * 40);
  EXPECT_EQ(st.hidden, 0);  // no fill
  EXPECT_EQ(st.layers, 2);
  auto filled = render_frame(flat.input(), cam, Lens(), o);  // the flat pass, fill on
  RenderOptions bare = o;
  bare.fill_hidden = false;
  bare.snap_edges = false;
  auto cover = render_frame(fgonly.input(), cam, Lens(), bare);  // alpha: the foreground's coverage
  double worst = 0, worst_bg = 0, fill_err = 0;
  int n = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      size_t i = (size_t)y * w + x;
      float a = cover[4 * i + 3];
      for (int k = 0; k < 3; ++k) {
        double expect = a * fg[k] + (1 - a) * bgc(x, y, k);
        worst = std::max(worst, std::fabs(deep[4 * i + k] - expect));
      }
      if (inside(x, y) && a < 0.7f) {  // behind the blurred edge, where the background shows
        ++n;
        for (int k = 0; k < 3; ++k) {
          double bg = (deep[4 * i + k] - a * fg[k]) / (1 - a);
          worst_bg = std::max(worst_bg, std::fabs(bg - bgc(x, y, k)));
          fill_err += std::fabs((filled[4 * i + k] - a * fg[k]) / (1 - a) - bgc(x, y, k)) / 3;
        }
      }
    }
  fill_err /= std::max(n, 1);
  std::printf("deep edge: %d pixels behind the blurred edge; worst |out - (a fg + (1-a) bg)| %.2g, recovered "
              "background worst error %.2g; flat pass with the fill: mean error %.3f\n",
              n, worst, worst_bg, fill_err);
  // the OpenCL path renders the second grid the same way (CpuVsOpenCL's tolerance)
  RenderOptions ocl = o;
  ocl.path = RenderOptions::Path::OpenCL;
  auto deep_cl = render_deep_file(p, cam, ocl);
  size_t bad = 0;
  for (size_t k = 0; k < deep.size(); ++k)
    if (std::fabs(deep[k] - deep_cl[k]) > 1e-5 * std::fabs(deep[k]) + 2e-6) ++bad;
  EXPECT_EQ(bad, 0u) << "cpu vs opencl";
  // one layer (--layers 1): the surface behind is composited into its front
  // particle, so the deep pass renders as its flat pass does (not front + rear)
  RenderOptions one = bare;
  one.max_layers = 1;
  RenderOptions one_deep = o;
  one_deep.max_layers = 1;
  RenderStats st1;
  auto d1 = render_deep_file(p, cam, one_deep, &st1), f1 = render_frame(flat.input(), cam, Lens(), one);
  double worst1 = 0;
  for (size_t k = 0; k < d1.size(); ++k) worst1 = std::max(worst1, (double)std::fabs(d1[k] - f1[k]));
  EXPECT_LE(worst1, 1e-6);
  EXPECT_EQ(st1.behind, 0);
  EXPECT_GT(n, 200);
  // measured: composite 1.8e-7, recovered background 3.8e-7, the fill 0.267
  EXPECT_LT(worst, 1e-4);     // the layered composite of the real samples, to float rounding
  EXPECT_LT(worst_bg, 2e-3);  // the checker itself behind the edge
  EXPECT_GT(fill_err, 0.1);   // the fill's mean colour is not the checker
}

// One sample per pixel is a flat pass: the CLI renders it like the flat file
// with the fill and edge snapping off, to 1e-6; deep tiled here.
TEST(DeepInput, OneSamplePerPixelRendersLikeTheFlatPass) {
  const int w = 96, h = 64;
  std::vector<std::vector<float>> ch(5, std::vector<float>((size_t)w * h));
  DeepPixels px(w * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      size_t i = (size_t)y * w + x;
      bool c = ((x / 6) + (y / 6)) % 2;
      float z = (float)(0.8 + 6.0 * x / w), r = c ? 0.8f : 0.1f, g = c ? 0.5f : 0.2f, b = (float)y / h, a = 1;
      if (x > 30 && x < 50 && y > 15 && y < 35) { z = 1.0f; r = 0.9f; g = 0.1f; b = 0.1f; }
      if (x > 60 && x < 70 && y > 40 && y < 50) { z = 1.5f; r *= 0.5f; g *= 0.5f; b *= 0.5f; a = 0.5f; }
      if (x == 20 && y == 50) { r = g = b = 40.0f; z = 3.0f; }
      float v[5] = {r, g, b, a, z};
      for (int k = 0; k < 5; ++k) ch[k][i] = v[k];
      px[i] = {{r, g, b, a, z}};
    }
  std::string pf = path("one_flat.exr"), pd = path("one_deep.exr");
  bt::write_exr(pf, w, h, {"R", "G", "B", "A", "Z"}, ch);
  write_deep(pd, w, h, px, true);
  std::string of = path("one_flat_out.exr"), od = path("one_deep_out.exr"), ofill = path("one_fill_out.exr");
  const std::string cam_args = " --focus-depth 2 --blur-scale 1000 --max-radius 256 --cpu";
  auto rf = bt::run_bokeh("render " + pf + cam_args + " --no-fill --no-edge-snap -o " + of);
  ASSERT_EQ(rf.status, 0) << rf.output;
  auto rd = bt::run_bokeh("render " + pd + cam_args + " --runstats -o " + od);
  ASSERT_EQ(rd.status, 0) << rd.output;
  EXPECT_NE(rd.output.find("deep image: 6144 samples (up to 1 in a pixel), 0 pixels with a surface behind"),
            std::string::npos) << rd.output;
  EXPECT_NE(rd.output.find("the hidden-background fill and depth-edge snapping are off"), std::string::npos);
  auto rfill = bt::run_bokeh("render " + pf + cam_args + " -o " + ofill);
  ASSERT_EQ(rfill.status, 0) << rfill.output;
  RenderPass a = read_pass(of, {}), b = read_pass(od, {}), c = read_pass(ofill, {});
  ASSERT_EQ(a.rgba.size(), b.rgba.size());
  double worst = 0, fill_diff = 0;
  for (size_t i = 0; i < a.rgba.size(); ++i) {
    worst = std::max(worst, (double)std::fabs(a.rgba[i] - b.rgba[i]));
    fill_diff = std::max(fill_diff, (double)std::fabs(a.rgba[i] - c.rgba[i]));
  }
  std::printf("one sample per pixel: deep vs flat (no fill, no snap) largest difference %.3g; flat with the fill "
              "differs by up to %.3g\n", worst, fill_diff);
  EXPECT_LE(worst, 1e-6);
  EXPECT_GT(fill_diff, 1e-2);  // the fill would have changed this frame: the comparison means something
  for (size_t i = 0; i < a.depth.size(); ++i) ASSERT_EQ(a.depth[i], b.depth[i]) << i;  // Z passes through
}

// A deep file as the depth of a flat image (bokeh compare reads a reference
// with the input's depth): the front samples' Z.
TEST(DeepInput, DeepFileServesAsADepthFile) {
  DeepPixels px(W * H, {{0.5f, 0.5f, 0.5f, 1.0f, 7.0f}});
  px[3] = {{0, 0, 0.8f, 1.0f, 6.0f}, {0.4f, 0, 0, 0.5f, 2.0f}};
  std::string d = path("deep_as_depth.exr"), c = path("flat_colour.exr");
  write_deep(d, W, H, px, false);
  bt::write_exr(c, W, H, {"R", "G", "B"}, {plane(1, 0), plane(2, 0), plane(3, 0)});
  ReadOptions o;
  o.depth_file = d;
  RenderPass rp = read_pass(c, o);
  EXPECT_FALSE(rp.deep);
  EXPECT_FLOAT_EQ(rp.depth[3], 2.0f);
  EXPECT_FLOAT_EQ(rp.depth[4], 7.0f);
  EXPECT_FLOAT_EQ(rp.rgba[4 * 3 + 1], 2.0f);
}

TEST(DeepInput, DepthFileAndInverseDepthAreRefused) {
  const int w = 8, h = 8;
  DeepPixels px(w * h, {{0.5f, 0.5f, 0.5f, 1.0f, 3.0f}});
  std::string p = path("deep_ok.exr"), d = simple_pass("deep_depthfile.exr");
  write_deep(p, w, h, px, false);
  expect_fails("render " + p + kCam + " --depth-file " + d,
               p + ": deep image: its samples carry their own depth; --depth-file " + d + " cannot be used");
  expect_fails("render " + p + kCam + " --depth-mode inverse",
               p + ": deep image: --depth-mode inverse is not supported");
}

TEST(DeepInput, DeepWithoutDepthNamesFileAndChannels) {
  const int w = 8, h = 8;
  DeepPixels px(w * h, {{0.5f, 0.5f, 0.5f, 1.0f, 0.0f}});
  std::string p = path("deep_noz.exr");
  write_deep(p, w, h, px, false, {"R", "G", "B", "A"});
  expect_fails("render " + p + kCam,
               p + ": deep image (part 0) has no depth channel: every deep sample needs Z (tried Z, depth.Z, "
                   "<layer>.Depth.Z; found: R, G, B, A)");
}
