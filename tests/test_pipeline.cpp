// The compositing pipeline (docs/pipeline.md): frame patterns and lists, the
// prefetching loop, sequences with a corrupt and a missing frame and a resumed
// rerun, AOV layers that still add up after defocus, data layers untouched,
// overscan, half / compression / metadata, the camera from the header, and
// chunked (farm) runs against one local run.
#include <gtest/gtest.h>
#include <dirent.h>
#include <sys/stat.h>

#include <OpenImageIO/imageio.h>
#include <Imath/half.h>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <map>
#include <mutex>

#include "core/error.h"
#include "image/pass.h"
#include "pipeline/aov.h"
#include "pipeline/file_camera.h"
#include "pipeline/sequence.h"
#include "test_util.h"

using namespace bokeh;
using namespace bokeh::pipeline;

namespace {

std::string dir(const std::string& name) {
  std::string d = bt::temp_dir() + "/" + name;
  mkdir(d.c_str(), 0755);
  return d;
}

// ---- EXR files with windows, parts, half channels and attributes ----

struct Part {
  std::string name;
  std::vector<std::string> chans;
  std::vector<std::vector<float>> data;  // each w * h, planar
  std::vector<bool> half;                // empty = all float
  std::map<std::string, std::string> strings = {};  // this part's own attributes
};

struct Layout {
  int w = 0, h = 0, x = 0, y = 0;      // data window
  int fw = 0, fh = 0, fx = 0, fy = 0;  // display window (0 = the data window)
  std::string compression = "zip";
  int tile = 0;  // tile size; 0 = scanline
  std::map<std::string, std::string> strings;
  std::map<std::string, float> floats;
  std::map<std::string, std::vector<float>> matrices;  // 16 floats
};

void write_exr(const std::string& path, const Layout& L, const std::vector<Part>& parts) {
  std::vector<OIIO::ImageSpec> specs;
  for (auto& p : parts) {
    OIIO::ImageSpec s(L.w, L.h, (int)p.chans.size(), OIIO::TypeDesc::FLOAT);
    s.x = L.x; s.y = L.y;
    s.full_width = L.fw ? L.fw : L.w; s.full_height = L.fh ? L.fh : L.h;
    s.full_x = L.fw ? L.fx : L.x; s.full_y = L.fh ? L.fy : L.y;
    s.channelnames = p.chans;
    s.alpha_channel = -1;
    s.z_channel = -1;
    if (!p.half.empty()) {
      s.channelformats.clear();
      for (bool hf : p.half) s.channelformats.push_back(hf ? OIIO::TypeDesc::HALF : OIIO::TypeDesc::FLOAT);
    }
    if (parts.size() > 1) s.attribute("name", p.name);
    if (L.tile) { s.tile_width = L.tile; s.tile_height = L.tile; }
    for (auto& kv : p.strings) s.attribute(kv.first, kv.second);
    s.attribute("compression", L.compression);
    for (auto& kv : L.strings) s.attribute(kv.first, kv.second);
    for (auto& kv : L.floats) s.attribute(kv.first, kv.second);
    for (auto& kv : L.matrices) s.attribute(kv.first, OIIO::TypeMatrix44, kv.second.data());
    specs.push_back(s);
  }
  auto out = OIIO::ImageOutput::create(path);
  ASSERT_TRUE(out);
  ASSERT_TRUE(specs.size() == 1 ? out->open(path, specs[0]) : out->open(path, (int)specs.size(), specs.data()))
      << out->geterror();
  for (size_t p = 0; p < parts.size(); ++p) {
    if (p > 0) {
      ASSERT_TRUE(out->open(path, specs[p], OIIO::ImageOutput::AppendSubimage)) << out->geterror();
    }
    size_t nc = parts[p].chans.size(), n = (size_t)L.w * L.h;
    std::vector<float> buf(n * nc);
    for (size_t i = 0; i < n; ++i)
      for (size_t c = 0; c < nc; ++c) buf[i * nc + c] = parts[p].data[c][i];
    ASSERT_TRUE(out->write_image(OIIO::TypeDesc::FLOAT, buf.data())) << out->geterror();
  }
  ASSERT_TRUE(out->close());
}

struct Exr {
  std::vector<OIIO::ImageSpec> parts;
  std::map<std::string, std::vector<float>> ch;
  std::map<std::string, bool> half;
  std::map<std::string, int> part_of;
  const std::vector<float>& operator[](const std::string& n) const {
    auto it = ch.find(n);
    if (it == ch.end()) throw std::runtime_error("no channel " + n);
    return it->second;
  }
};

Exr read_exr(const std::string& path) {
  Exr e;
  auto in = OIIO::ImageInput::open(path);
  if (!in) throw std::runtime_error(path + ": " + OIIO::geterror());
  for (int s = 0; in->seek_subimage(s, 0); ++s) {
    OIIO::ImageSpec sp = in->spec();
    e.parts.push_back(sp);
    std::vector<float> buf((size_t)sp.width * sp.height * sp.nchannels);
    if (!in->read_image(s, 0, 0, sp.nchannels, OIIO::TypeDesc::FLOAT, buf.data()))
      throw std::runtime_error(path + ": " + in->geterror());
    for (int c = 0; c < sp.nchannels; ++c) {
      auto& v = e.ch[sp.channelnames[c]];
      v.resize((size_t)sp.width * sp.height);
      for (size_t i = 0; i < v.size(); ++i) v[i] = buf[i * sp.nchannels + c];
      e.half[sp.channelnames[c]] = sp.channelformat(c) == OIIO::TypeDesc::HALF;
      e.part_of[sp.channelnames[c]] = s;
    }
  }
  return e;
}

bool bit_identical(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

struct FileStamp {
  std::string bytes;
  long long mtime_ns = -1;
  bool exists = false;
};
FileStamp stamp(const std::string& p) {
  FileStamp s;
  struct stat sb;
  if (stat(p.c_str(), &sb) != 0) return s;
  s.exists = true;
  s.mtime_ns = (long long)sb.st_mtim.tv_sec * 1000000000LL + sb.st_mtim.tv_nsec;
  s.bytes = bt::read_file(p);
  return s;
}

int count_temporaries(const std::string& d) {
  int n = 0;
  if (DIR* dd = opendir(d.c_str())) {
    while (dirent* e = readdir(dd)) n += std::string(e->d_name).find(".tmp") != std::string::npos;
    closedir(dd);
  }
  return n;
}

// artist mode: R = 16 (1/2 - 1/z) px: z = 4 -> +4 px, z = 1 -> -8 px, z = 2 in focus
const char* kArtist = " --focus-depth 2 --max-radius 8 --cpu --threads 2";

// A small shot frame: a background with a ramp, a bright square that moves
// with the frame number, at a nearer depth.
void write_shot_frame(const std::string& path, int frame, int W = 40, int H = 30) {
  std::vector<float> r(W * H), g(W * H), b(W * H), a(W * H, 1.f), z(W * H);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      int i = y * W + x;
      r[i] = 0.1f + 0.01f * x;
      g[i] = 0.2f + 0.005f * y;
      b[i] = 0.3f;
      z[i] = 4.f;
      int sx = 8 + (frame % 10) * 2;
      if (x >= sx && x < sx + 8 && y >= 10 && y < 18) { r[i] = 5.f; g[i] = 4.f; b[i] = 2.f; z[i] = 1.f; }
    }
  Layout L;
  L.w = W; L.h = H;
  write_exr(path, L, {{"", {"R", "G", "B", "A", "Z"}, {r, g, b, a, z}, {}}});
}

}  // namespace

// ---- patterns and frame lists ----

TEST(Pattern, HashPrintfAndAtFormsAgree) {
  for (const char* p : {"/a/shot.####.exr", "/a/shot.%04d.exr", "/a/shot.@@@@.exr"}) {
    FramePattern fp = parse_pattern(p);
    EXPECT_TRUE(fp.is_sequence) << p;
    EXPECT_EQ(fp.format(1001), "/a/shot.1001.exr") << p;
    EXPECT_EQ(fp.format(7), "/a/shot.0007.exr") << p;
    EXPECT_EQ(fp.format(123456), "/a/shot.123456.exr") << p;  // wider than the padding: in full
  }
  EXPECT_EQ(parse_pattern("s.%d.exr").format(42), "s.42.exr");
  EXPECT_EQ(parse_pattern("s.#.exr").format(5), "s.5.exr");
  EXPECT_EQ(parse_pattern("s.###.exr").format(-3), "s.-003.exr");
  EXPECT_FALSE(parse_pattern("/dir#1/plain.exr").is_sequence);  // fields only in the file name
  EXPECT_EQ(parse_pattern("plain.exr").format(3), "plain.exr");
  EXPECT_THROW(parse_pattern("a.##.b.##.exr"), UsageError);
  EXPECT_THROW(parse_pattern("a.%4d.exr"), UsageError);
  EXPECT_THROW(parse_pattern("a.%s.exr"), UsageError);
}

TEST(Frames, RangesStepsAndLists) {
  EXPECT_EQ(parse_frames("1001-1005"), (std::vector<int>{1001, 1002, 1003, 1004, 1005}));
  EXPECT_EQ(parse_frames("1001-1010x3"), (std::vector<int>{1001, 1004, 1007, 1010}));
  EXPECT_EQ(parse_frames("1001,1005,1010-1012"), (std::vector<int>{1001, 1005, 1010, 1011, 1012}));
  EXPECT_EQ(parse_frames("5,3,5,4"), (std::vector<int>{5, 3, 4}));  // order kept, duplicates dropped
  EXPECT_EQ(parse_frames("-2-1"), (std::vector<int>{-2, -1, 0, 1}));
  EXPECT_EQ(frames_to_string({1001, 1002, 1003, 1005, 1007, 1008}), "1001-1003,1005,1007-1008");
  EXPECT_THROW(parse_frames("1005-1001"), UsageError);
  EXPECT_THROW(parse_frames("1001-1005x0"), UsageError);
  EXPECT_THROW(parse_frames("1001,,1002"), UsageError);
  EXPECT_THROW(parse_frames("abc"), UsageError);
  EXPECT_THROW(parse_frames("1001x2"), UsageError);
}

// The next frame's read starts while this frame computes, and never runs more
// than one frame ahead (synchronisation only: no timing).
TEST(Prefetch, NextReadOverlapsComputeAndStaysOneAhead) {
  const size_t n = 5;
  std::mutex m;
  std::condition_variable cv;
  std::vector<bool> load_started(n, false);
  size_t processed = 0;
  std::vector<std::string> order;
  bool overlap_ok = true, ahead_ok = true;
  prefetch_loop<int>(
      n,
      [&](size_t i) {
        std::lock_guard<std::mutex> lk(m);
        if (i >= 2 && processed < i - 1) ahead_ok = false;  // load(i) before process(i-2) finished
        load_started[i] = true;
        cv.notify_all();
        if (i == 2) throw Error("frame 2 is corrupt");
        return (int)i * 10;
      },
      [&](size_t i, int&& v) {
        std::unique_lock<std::mutex> lk(m);
        EXPECT_EQ(v, (int)i * 10);
        // wait (a deadlock guard of 20 s, not a timing) for the next read to begin
        if (i + 1 < n && !cv.wait_for(lk, std::chrono::seconds(20), [&] { return load_started[i + 1]; }))
          overlap_ok = false;
        order.push_back("p" + std::to_string(i));
        ++processed;
      },
      [&](size_t i, const std::string& e) {
        std::lock_guard<std::mutex> lk(m);
        order.push_back("e" + std::to_string(i) + ":" + e);
        ++processed;
      });
  EXPECT_TRUE(overlap_ok);
  EXPECT_TRUE(ahead_ok);
  EXPECT_EQ(order, (std::vector<std::string>{"p0", "p1", "e2:frame 2 is corrupt", "p3", "p4"}));
}

// ---- sequences on the command line ----

TEST(Sequence, CorruptFrameNamedAndSkipExistingTouchesNothing) {
  std::string d = dir("seq");
  for (int f = 1001; f <= 1005; ++f) write_shot_frame(d + "/in." + std::to_string(f) + ".exr", f);
  bt::write_file(d + "/in.1003.exr", "not an EXR: a truncated copy from a failed transfer");
  auto r = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/out.####.exr --frames 1001-1005" + kArtist);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("frame 1003: FAILED: " + d + "/in.1003.exr: cannot read image"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("5 frames: 4 done, 0 skipped, 1 failed (1003), 0 missing"), std::string::npos) << r.output;
  std::map<int, FileStamp> before;
  for (int f = 1001; f <= 1005; ++f) {
    before[f] = stamp(d + "/out." + std::to_string(f) + ".exr");
    EXPECT_EQ(before[f].exists, f != 1003) << f;
  }
  // frames differ (the square moves) and each is a real render
  EXPECT_NE(before[1001].bytes, before[1002].bytes);
  // no temporaries left behind
  EXPECT_EQ(count_temporaries(d), 0);
  // resume: the done frames are left alone; a frame past the end is missing, by name
  auto r2 = bt::run_bokeh("render " + d + "/in.%04d.exr -o " + d + "/out.%04d.exr --frames 1001-1006 --skip-existing" +
                          kArtist);
  EXPECT_EQ(r2.status, 1) << r2.output;
  EXPECT_NE(r2.output.find("6 frames: 0 done, 4 skipped, 1 failed (1003), 1 missing (1006)"), std::string::npos)
      << r2.output;
  EXPECT_NE(r2.output.find(d + "/in.1006.exr: file not found"), std::string::npos) << r2.output;
  for (int f = 1001; f <= 1005; ++f) {
    FileStamp s = stamp(d + "/out." + std::to_string(f) + ".exr");
    EXPECT_EQ(s.exists, before[f].exists) << f;
    EXPECT_EQ(s.mtime_ns, before[f].mtime_ns) << "frame " << f << " was rewritten";
    EXPECT_EQ(s.bytes, before[f].bytes) << f;
  }
  // the frame, repaired, renders on the next resume; a re-rendered frame is bit-identical
  write_shot_frame(d + "/in.1003.exr", 1003);
  std::remove((d + "/out.1002.exr").c_str());
  auto r3 = bt::run_bokeh("render " + d + "/in.@@@@.exr -o " + d + "/out.@@@@.exr --skip-existing" + kArtist);
  EXPECT_EQ(r3.status, 0) << r3.output;  // frames from disk: 1001-1005
  EXPECT_NE(r3.output.find("5 frames: 2 done, 3 skipped, 0 failed, 0 missing"), std::string::npos) << r3.output;
  EXPECT_EQ(stamp(d + "/out.1002.exr").bytes, before[1002].bytes) << "a re-rendered frame differs";
  EXPECT_TRUE(stamp(d + "/out.1003.exr").exists);
  // the per-frame output equals a single-frame render of the same file (same bytes, bar bokeh:frame)
  auto r4 = bt::run_bokeh("render " + d + "/in.1004.exr -o " + d + "/single.exr" + kArtist);
  ASSERT_EQ(r4.status, 0) << r4.output;
  Exr a = read_exr(d + "/single.exr"), b = read_exr(d + "/out.1004.exr");
  for (auto& kv : a.ch) EXPECT_TRUE(bit_identical(kv.second, b[kv.first])) << kv.first;
  EXPECT_EQ(b.parts[0].get_string_attribute("bokeh:frame"), "1004");
}

TEST(Sequence, UsageErrors) {
  std::string d = dir("seq_usage");
  write_shot_frame(d + "/in.0001.exr", 1);
  auto r = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/out.exr --frames 1" + kArtist);
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("a sequence needs an output pattern"), std::string::npos) << r.output;
  r = bt::run_bokeh("render " + d + "/in.0001.exr -o " + d + "/o.exr --frames 1-3" + kArtist);
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("has no frame field"), std::string::npos) << r.output;
  r = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/o.####.exr --frames 1-3x" + kArtist);
  EXPECT_EQ(r.status, 2) << r.output;
  r = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/o.####.exr --frames 1-4 --chunk-size 2 --chunk-index 2" + kArtist);
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("--chunk-index 2: must be in 0..1"), std::string::npos) << r.output;
  // --quiet still names the frames that failed or were missing
  r = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/o.####.exr --frames 1-2 -q" + kArtist);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("frame 2: MISSING: " + d + "/in.0002.exr: file not found"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("frame 1: done"), std::string::npos) << r.output;
}

// ---- AOV layers ----

TEST(Aov, ClassificationRuleAndOverrides) {
  AovRules none;
  auto kind = [&](const std::string& n, bool rgb = true) { return classify_layer(n, rgb, none, nullptr); };
  for (const char* c : {"diffuse", "specular", "emission", "ViewLayer.DiffDir", "ViewLayer.GlossInd", "ViewLayer.Emit",
                        "diffuse_direct", "specular_indirect", "transmission", "volume", "sss", "coat",
                        "ViewLayer.Combined", "beauty", "RGBA", "lighting", "GI", "VRayReflection", "C_light_key"})
    EXPECT_EQ(kind(c), LayerKind::Colour) << c;
  for (const char* c : {"depth", "Z", "N", "P", "normal", "position", "uv", "motionvector", "ViewLayer.Vector",
                        "ViewLayer.Normal", "crypto_object00", "CryptoMaterial01", "ViewLayer.IndexOB", "objectId",
                        "id", "material_id", "ViewLayer.AO", "ViewLayer.DiffCol", "albedo", "ViewLayer.Shadow",
                        "multimatte1", "VRayDiffuseFilter", "mask_sky", "Pref"})
    EXPECT_EQ(kind(c), LayerKind::Data) << c;
  EXPECT_EQ(kind("diffuse", false), LayerKind::Data);  // no R, G, B: data whatever the name
  EXPECT_EQ(kind("mystery"), LayerKind::Data);         // unclassifiable: passed through
  AovRules o;
  o.colour = {"mystery"};
  o.data = {"specular"};
  EXPECT_EQ(classify_layer("mystery", true, o, nullptr), LayerKind::Colour);
  EXPECT_EQ(classify_layer("specular", true, o, nullptr), LayerKind::Data);
  EXPECT_THROW(classify_layer("mystery", false, o, nullptr), UsageError);
}

namespace {
const int AW = 64, AH = 48;
float frac(float v) { return v - std::floor(v); }
}  // namespace

// diffuse + specular + emission == beauty before defocus, and after it within
// 2e-6 of the frame's peak (float rounding of the difference-row prefix sums);
// the depth and ID layers come out bit-identical, in their own parts.  The
// near surface (R = -8 px) is drawn at a coarse level at the default detail
// (4): each layer merges and keeps highlights by the beauty's weights.
TEST(Aov, PassesAddUpAfterDefocusAndDataIsBitIdentical) {
  const int n = AW * AH;
  std::vector<float> dr(n), dg(n), db(n), sr(n), sg(n), sb(n), er(n), eg(n), eb(n), br(n), bg(n), bb(n), ba(n), z(n),
      c0(n), c1(n), c2(n), c3(n), oid(n), nx(n), ny(n), nz(n);
  for (int y = 0; y < AH; ++y)
    for (int x = 0; x < AW; ++x) {
      int i = y * AW + x;
      bool fg = x >= 20 && x < 36 && y >= 14 && y < 30, mid = x >= 44 && y < 20;
      z[i] = fg ? 1.f : mid ? 2.f : 4.f;  // near (-8 px), in focus, far (+4 px)
      // an antialiased depth edge: a column at a depth between the surfaces (-2 px)
      if (x == 36 && y >= 14 && y < 30) z[i] = 1.6f;
      dr[i] = 0.2f + 0.01f * x; dg[i] = 0.3f + 0.005f * y; db[i] = fg ? 0.8f : 0.1f;
      sr[i] = ((x / 4 + y / 4) % 2) ? 0.6f : 0.05f;
      if (x == 36 && y >= 14 && y < 30) { dr[i] = 0.2f; db[i] = 0.8f; sr[i] = 2.f; }  // looks like both sides sg[i] = 0.5f * sr[i]; sb[i] = 0.25f * sr[i];
      er[i] = (x == 10 && y == 10) || (x == 50 && y == 36) ? 40.f : 0.f; eg[i] = 0.5f * er[i]; eb[i] = 0.f;
      ba[i] = fg && x < 24 ? 0.6f : 1.f;  // a soft foreground edge
      for (float* c : {&dr[i], &dg[i], &db[i], &sr[i], &sg[i], &sb[i], &er[i], &eg[i], &eb[i]}) *c *= ba[i];
      br[i] = dr[i] + sr[i] + er[i]; bg[i] = dg[i] + sg[i] + eg[i]; bb[i] = db[i] + sb[i] + eb[i];
      float id = fg ? 7.f : mid ? 3.f : 1.f;
      c0[i] = id; c1[i] = 1.f; c2[i] = frac(0.37f * id); c3[i] = 0.f;  // cryptomatte-like: id, coverage
      oid[i] = id;
      nx[i] = frac(0.013f * x); ny[i] = frac(0.021f * y); nz[i] = 1.f;
    }
  // before defocus: the passes add up exactly
  for (int i = 0; i < n; ++i) ASSERT_EQ(dr[i] + sr[i] + er[i], br[i]);
  std::string d = dir("aov"), in = d + "/aov.exr", out = d + "/aov_dof.exr";
  Layout AL;
  AL.w = AW; AL.h = AH;
  AL.tile = 16;  // tiled in, tiled out
  write_exr(in, AL,
            {{"rgba", {"R", "G", "B", "A"}, {br, bg, bb, ba}, {}},
             {"light", {"diffuse.R", "diffuse.G", "diffuse.B", "specular.R", "specular.G", "specular.B", "emission.R",
                        "emission.G", "emission.B"}, {dr, dg, db, sr, sg, sb, er, eg, eb}, {}},
             {"data", {"depth.Z", "crypto00.R", "crypto00.G", "crypto00.B", "crypto00.A", "objectId", "N.X", "N.Y", "N.Z"},
              {z, c0, c1, c2, c3, oid, nx, ny, nz}, {}, {{"cryptomatte/abc1234/name", "crypto00"}}}});
  auto r = bt::run_bokeh("render " + in + " -o " + out + kArtist + " -v");
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("layer diffuse: colour"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("layer crypto00: data"), std::string::npos) << r.output;
  Exr o = read_exr(out);
  ASSERT_EQ(o.parts.size(), 3u);  // the input's parts, by name
  EXPECT_EQ(o.parts[1].get_string_attribute("name"), "light");
  EXPECT_EQ(o.part_of["specular.G"], 1);
  EXPECT_EQ(o.part_of["crypto00.R"], 2);
  EXPECT_EQ(o.parts[2].get_string_attribute("cryptomatte/abc1234/name"), "crypto00");  // each part's own header
  EXPECT_EQ(o.parts[0].get_string_attribute("cryptomatte/abc1234/name"), "");
  EXPECT_EQ(o.parts[1].tile_width, 16);
  float peak = 0, changed = 0, worst = 0;
  for (int i = 0; i < n; ++i) {
    peak = std::max(peak, o["R"][i]);
    changed = std::max(changed, std::fabs(o["R"][i] - br[i]));
    for (const char* c : {"R", "G", "B"}) {
      std::string s(c);
      float sum = o["diffuse." + s][i] + o["specular." + s][i] + o["emission." + s][i];
      worst = std::max(worst, std::fabs(sum - o[s][i]));
    }
  }
  EXPECT_GT(changed, 1.0f) << "the beauty was not defocused";
  EXPECT_LE(worst, 2e-6f * peak) << "passes no longer add up: worst " << worst << " of peak " << peak;
  std::printf("[ measured  ] |diffuse + specular + emission - beauty| <= %.3g (peak %.3g, ratio %.2g)\n", worst, peak,
              worst / peak);
  // data: bit-identical, in their stored type
  EXPECT_TRUE(bit_identical(o["depth.Z"], z));
  EXPECT_TRUE(bit_identical(o["objectId"], oid));
  EXPECT_TRUE(bit_identical(o["crypto00.R"], c0));
  EXPECT_TRUE(bit_identical(o["crypto00.B"], c2));
  EXPECT_TRUE(bit_identical(o["N.Y"], ny));
  EXPECT_EQ(o.parts[0].get_string_attribute("bokeh:aov_colour"), "diffuse,emission,specular");  // EXR channel order
  // --aov-independent: the beauty keeps the renderer's colour-driven depth-edge
  // snapping (where the renderer has it), each layer gets its own: measured, not asserted
  {
    auto ri = bt::run_bokeh("render " + in + " -o " + out + kArtist + " --aov-independent");
    ASSERT_EQ(ri.status, 0) << ri.output;
    Exr oi = read_exr(out);
    float w2 = 0;
    for (int i = 0; i < n; ++i)
      for (const char* c : {"R", "G", "B"}) {
        std::string s(c);
        w2 = std::max(w2, std::fabs(oi["diffuse." + s][i] + oi["specular." + s][i] + oi["emission." + s][i] - oi[s][i]));
      }
    std::printf("[ measured  ] --aov-independent: |sum - beauty| <= %.3g (%.2g of peak)\n", w2, w2 / peak);
  }
  // --data-layers: specular passes through untouched; --drop-data: data layers left out
  auto r2 = bt::run_bokeh("render " + in + " -o " + out + kArtist + " --data-layers specular");
  ASSERT_EQ(r2.status, 0) << r2.output;
  Exr o2 = read_exr(out);
  EXPECT_TRUE(bit_identical(o2["specular.R"], sr));
  EXPECT_FALSE(bit_identical(o2["diffuse.R"], dr));
  auto r3 = bt::run_bokeh("render " + in + " -o " + out + kArtist + " --drop-data");
  ASSERT_EQ(r3.status, 0) << r3.output;
  Exr o3 = read_exr(out);
  EXPECT_EQ(o3.ch.count("crypto00.R"), 0u);
  EXPECT_EQ(o3.ch.count("objectId"), 0u);
  EXPECT_EQ(o3.ch.count("specular.R"), 1u);
  EXPECT_EQ(o3.ch.count("depth.Z"), 1u);  // depth stays
}

// ---- windows ----

namespace {
// A world larger than any window: texture and depths repeat every 8 px, so
// every window holds every depth (the same layer plan).
void world(int gx, int gy, float* rgb, float* zz) {
  int ux = ((gx % 8) + 8) % 8, uy = ((gy % 8) + 8) % 8;
  rgb[0] = 0.2f + 0.1f * ux + ((gx * 7 + gy * 3) % 5 == 0 ? 3.f : 0.f);
  rgb[1] = 0.3f + 0.05f * uy;
  rgb[2] = 0.1f + 0.02f * ((gx + 1000) % 13);
  *zz = (ux < 4) == (uy < 4) ? 4.f : 1.5f;  // +4 px and -10.7*... : R = 16 (1/2 - 1/z)
}
void write_window(const std::string& path, int x0, int y0, int w, int h, int fw, int fh) {
  std::vector<std::vector<float>> c(5, std::vector<float>((size_t)w * h));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float rgb[3], zz;
      world(x0 + x, y0 + y, rgb, &zz);
      size_t i = (size_t)y * w + x;
      c[0][i] = rgb[0]; c[1][i] = rgb[1]; c[2][i] = rgb[2]; c[3][i] = 1.f; c[4][i] = zz;
    }
  Layout L;
  L.w = w; L.h = h; L.x = x0; L.y = y0; L.fw = fw; L.fh = fh;
  write_exr(path, L, {{"", {"R", "G", "B", "A", "Z"}, c, {}}});
}
}  // namespace

// The guide's particles prepared once (GuideCache) give every guided colour
// layer the same pixels as preparing them per layer: the beauty's render fills
// the cache, each layer's render takes it; another guide refills it.
TEST(Aov, GuideCacheRendersTheSameLayers) {
  const int w = 160, h = 96;
  Camera cam = bt::artist_camera();
  cam.max_radius = 64;
  const float zf = (float)bt::depth_for_radius(cam, 24, w), zn = (float)bt::depth_for_radius(cam, -10, w);
  const float zl = (float)bt::depth_for_radius(cam, 40, w), zm = (float)bt::depth_for_radius(cam, -5, w);
  bt::Frame beauty(w, h, zf, 0.2f, 0.25f, 0.3f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float t = ((x / 5 + y / 3) % 2) ? 0.7f : 0.1f;  // texture, so the merging has choices to make
      if (x >= 50 && x < 90 && y >= 20 && y < 70) beauty.set(x, y, t, 0.5f * t, 0.2f, zn);
      else if (x == 90 && y >= 20 && y < 70) beauty.set(x, y, 0.4f, 0.3f, 0.25f, zm);  // a ghost at the edge
      else beauty.set(x, y, 0.2f + 0.3f * t, 0.25f, 0.3f, zf);
    }
  beauty.set(20, 15, 60.f, 40.f, 20.f, zl);  // lights: highlights keep full resolution
  beauty.set(130, 80, 30.f, 30.f, 90.f, zl);
  std::vector<float> layer(beauty.rgba.size()), other(beauty.rgba.size());
  for (size_t i = 0; i < layer.size(); i += 4) {
    for (int k = 0; k < 3; ++k) layer[i + k] = 0.5f * beauty.rgba[i + (k + 1) % 3];
    layer[i + 3] = beauty.rgba[i + 3];
  }
  for (size_t i = 0; i < other.size(); ++i) other[i] = (i % 4 == 3) ? beauty.rgba[i] : 0.8f * beauty.rgba[i];
  Lens lens = preset("heptagon");
  RenderOptions o;
  o.path = RenderOptions::Path::Cpu;
  FrameInput bi = beauty.input(), li = bi;
  li.rgba = layer.data();
  li.guide = beauty.rgba.data();
  RenderStats st;
  const auto plain = render_frame(li, cam, lens, o, &st);
  ASSERT_GT(st.lod_particles, 0) << "no coarse level: the test would not see the merging";
  GuideCache cache;
  const auto b_cached = render_frame(bi, cam, lens, o, nullptr, &cache);
  EXPECT_EQ(b_cached, render_frame(bi, cam, lens, o));  // the beauty itself is unchanged
  EXPECT_FALSE(cache.col.empty());
  const auto cached = render_frame(li, cam, lens, o, nullptr, &cache);
  EXPECT_EQ(cache.reused, 1);
  EXPECT_EQ(cached, plain) << "the cached guide changed the layer";
  // another guide: not taken from the cache, which it refills
  FrameInput oi = li;
  oi.guide = other.data();
  const auto other_plain = render_frame(oi, cam, lens, o);
  const auto other_cached = render_frame(oi, cam, lens, o, nullptr, &cache);
  EXPECT_EQ(cache.reused, 1);
  EXPECT_EQ(other_cached, other_plain);
  EXPECT_NE(other_plain, plain);  // the guide matters here
  EXPECT_EQ(render_frame(oi, cam, lens, o, nullptr, &cache), other_plain);
  EXPECT_EQ(cache.reused, 2);
}

// The display window is 64x48; the overscan input adds 12 px on every side
// (the largest sprite reaches 8 px).  Its display region matches a render of a
// much larger window; the same input cropped to the display window does not.
TEST(Overscan, EdgeMatchesLargerWindowAndBeatsCroppedInput) {
  const int FW = 64, FH = 48, OS = 12, BIG = 40;
  std::string d = dir("overscan");
  write_window(d + "/os.exr", -OS, -OS, FW + 2 * OS, FH + 2 * OS, FW, FH);
  write_window(d + "/big.exr", -BIG, -BIG, FW + 2 * BIG, FH + 2 * BIG, FW, FH);
  write_window(d + "/crop.exr", 0, 0, FW, FH, FW, FH);
  for (const char* n : {"os", "big", "crop"}) {
    auto r = bt::run_bokeh(std::string("render ") + d + "/" + n + ".exr -o " + d + "/" + n + "_dof.exr" + kArtist);
    ASSERT_EQ(r.status, 0) << r.output;
  }
  auto r = bt::run_bokeh("render " + d + "/os.exr -o " + d + "/os_cropped_dof.exr --crop-to-display" + kArtist);
  ASSERT_EQ(r.status, 0) << r.output;
  Exr os = read_exr(d + "/os_dof.exr"), big = read_exr(d + "/big_dof.exr"), crop = read_exr(d + "/crop_dof.exr"),
      osc = read_exr(d + "/os_cropped_dof.exr");
  // windows kept: data window with the overscan, display window as given
  EXPECT_EQ(os.parts[0].x, -OS);
  EXPECT_EQ(os.parts[0].width, FW + 2 * OS);
  EXPECT_EQ(os.parts[0].full_width, FW);
  EXPECT_EQ(os.parts[0].full_x, 0);
  EXPECT_EQ(osc.parts[0].x, 0);
  EXPECT_EQ(osc.parts[0].width, FW);
  EXPECT_EQ(osc.parts[0].height, FH);
  auto at = [](const Exr& e, const char* c, int x, int y) {
    const auto& s = e.parts[0];
    return e[c][(size_t)(y - s.y) * s.width + (x - s.x)];
  };
  double err_os = 0, err_crop = 0, peak = 0, err_osc = 0;
  for (int y = 0; y < FH; ++y)
    for (int x = 0; x < FW; ++x) {
      bool edge = x < 8 || y < 8 || x >= FW - 8 || y >= FH - 8;
      for (const char* c : {"R", "G", "B"}) {
        double ref = at(big, c, x, y);
        peak = std::max(peak, ref);
        err_osc = std::max(err_osc, (double)std::fabs(at(osc, c, x, y) - at(os, c, x, y)));
        if (!edge) continue;
        err_os = std::max(err_os, std::fabs(at(os, c, x, y) - ref));
        err_crop = std::max(err_crop, std::fabs(at(crop, c, x, y) - ref));
      }
    }
  std::printf("[ measured  ] edge band (8 px): overscan max |error| %.3g, cropped input %.3g (peak %.3g)\n", err_os,
              err_crop, peak);
  EXPECT_LE(err_os, 1e-5 * peak);
  EXPECT_GT(err_crop, 0.05 * peak);
  EXPECT_GT(err_crop, 1000 * err_os);
  EXPECT_EQ(err_osc, 0.0);  // --crop-to-display is the display region of the same render
}

// A part with a data window of its own (a cropped matte) passes through in its
// part, window and bits; --crop-to-display cuts it to the display window.
TEST(Windows, PartWithItsOwnDataWindowPassesThrough) {
  std::string d = dir("ownwindow"), in = d + "/in.exr", out = d + "/out.exr";
  const int W = 48, H = 32, MW = 20, MH = 12;
  std::vector<float> r(W * H, 0.5f), g(W * H, 0.25f), b(W * H, 0.125f), a(W * H, 1.f), z(W * H, 4.f);
  std::vector<float> m(MW * MH);
  for (int i = 0; i < MW * MH; ++i) m[i] = frac(0.173f * i);
  write_exr(in, [&] { Layout L; L.w = W; L.h = H; return L; }(), {{"rgba", {"R", "G", "B", "A", "Z"}, {r, g, b, a, z}, {}}});
  // append a second part with a 20x12 window at (40, -4): partly outside the display window
  {
    auto inp = OIIO::ImageInput::open(in);
    ASSERT_TRUE(inp);
    OIIO::ImageSpec s0 = inp->spec();
    std::vector<float> buf((size_t)W * H * 5);
    ASSERT_TRUE(inp->read_image(0, 0, 0, 5, OIIO::TypeDesc::FLOAT, buf.data()));
    inp.reset();
    OIIO::ImageSpec s1(MW, MH, 1, OIIO::TypeDesc::FLOAT);
    s1.x = 40; s1.y = -4;
    s1.full_width = W; s1.full_height = H;
    s1.channelnames = {"matte.V"};
    s0.attribute("name", "rgba");
    s1.attribute("name", "matte");
    OIIO::ImageSpec specs[2] = {s0, s1};
    auto o = OIIO::ImageOutput::create(in);
    ASSERT_TRUE(o->open(in, 2, specs));
    ASSERT_TRUE(o->write_image(OIIO::TypeDesc::FLOAT, buf.data()));
    ASSERT_TRUE(o->open(in, s1, OIIO::ImageOutput::AppendSubimage));
    ASSERT_TRUE(o->write_image(OIIO::TypeDesc::FLOAT, m.data()));
    ASSERT_TRUE(o->close());
  }
  auto res = bt::run_bokeh("render " + in + " -o " + out + kArtist);
  ASSERT_EQ(res.status, 0) << res.output;
  Exr e = read_exr(out);
  ASSERT_EQ(e.parts.size(), 2u);
  EXPECT_EQ(e.parts[1].get_string_attribute("name"), "matte");
  EXPECT_EQ(e.parts[1].x, 40);
  EXPECT_EQ(e.parts[1].y, -4);
  EXPECT_EQ(e.parts[1].width, MW);
  EXPECT_TRUE(bit_identical(e["matte.V"], m));
  res = bt::run_bokeh("render " + in + " -o " + out + kArtist + " --crop-to-display");
  ASSERT_EQ(res.status, 0) << res.output;
  Exr c = read_exr(out);
  ASSERT_EQ(c.parts.size(), 2u);
  EXPECT_EQ(c.parts[1].x, 40);
  EXPECT_EQ(c.parts[1].y, 0);
  EXPECT_EQ(c.parts[1].width, 8);
  EXPECT_EQ(c.parts[1].height, 8);
  EXPECT_EQ(c["matte.V"][0], m[4 * MW]);  // (40, 0) is row 4 of the matte
}

// ---- fidelity: half, compression, metadata ----

TEST(Fidelity, HalfCompressionAndMetadataCarriedOver) {
  std::string d = dir("fidelity"), in = d + "/h.exr", out = d + "/h_dof.exr";
  const int W = 32, H = 24;
  std::vector<float> r(W * H), g(W * H, 0.5f), b(W * H, 0.25f), a(W * H, 1.f), z(W * H, 4.f), dif(W * H, 0.125f);
  for (int i = 0; i < W * H; ++i) r[i] = (float)half(0.1f + 0.003f * i);
  Layout L;
  L.w = W; L.h = H;
  L.compression = "piz";
  L.strings["studio:shot"] = "sq010_sh0040";
  L.floats["exposure"] = 1.5f;
  L.matrices["worldToCamera"] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  write_exr(in, L, {{"", {"R", "G", "B", "A", "Z", "diffuse.R", "diffuse.G", "diffuse.B"},
                     {r, g, b, a, z, dif, dif, dif}, {true, true, true, true, false, true, true, true}}});
  auto res = bt::run_bokeh("render " + in + " -o " + out + kArtist);
  ASSERT_EQ(res.status, 0) << res.output;
  Exr o = read_exr(out);
  const auto& sp = o.parts[0];
  EXPECT_TRUE(o.half["R"] && o.half["A"] && o.half["diffuse.G"]);  // half in, half out
  EXPECT_FALSE(o.half["Z"]);                                       // depth keeps float
  EXPECT_EQ(sp.get_string_attribute("compression"), "piz");
  EXPECT_EQ(sp.get_string_attribute("studio:shot"), "sq010_sh0040");
  EXPECT_FLOAT_EQ(sp.get_float_attribute("exposure"), 1.5f);
  EXPECT_NE(sp.find_attribute("worldToCamera"), nullptr);
  EXPECT_FALSE(sp.get_string_attribute("bokeh:lens").empty());
  EXPECT_EQ(sp.get_string_attribute("bokeh:version"), "0.1.0");
  EXPECT_NEAR(o["G"][W * 12 + 16], 0.5f, 1e-3);  // flat stays flat (in half)
  // flags win: float colour, zip
  res = bt::run_bokeh("render " + in + " -o " + out + kArtist + " --float --compression zip");
  ASSERT_EQ(res.status, 0) << res.output;
  Exr o2 = read_exr(out);
  EXPECT_FALSE(o2.half["R"]);
  EXPECT_EQ(o2.parts[0].get_string_attribute("compression"), "zip");
}

// ---- camera from the header ----

TEST(CameraFromFile, VRayAndOpenExrAttributesAndFlagsWin) {
  const int W = 96, H = 64;
  std::string d = dir("camfile");
  std::vector<float> r(W * H, 0.1f), g(W * H, 0.1f), b(W * H, 0.1f), z(W * H, 6.f);
  r[W * 32 + 48] = g[W * 32 + 48] = b[W * 32 + 48] = 500.f;  // a point light far behind focus
  auto write = [&](const std::string& p, const Layout& L) { write_exr(p, L, {{"", {"R", "G", "B", "Z"}, {r, g, b, z}, {}}}); };
  Layout plain;
  plain.w = W; plain.h = H;
  write(d + "/plain.exr", plain);
  Layout vray = plain;
  vray.floats = {{"cameraFocalLength", 50.f}, {"cameraFNumber", 1.4f}, {"cameraTargetDistance", 1.f}, {"cameraAperture", 24.f}};
  write(d + "/vray.exr", vray);
  Layout exr = plain;  // OpenEXR standard focus (m) and aperture (f-stops), fov from worldToNDC
  exr.floats = {{"focus", 1.f}, {"aperture", 1.4f}, {"cameraFocalLength", 50.f}};
  // NDC x = 0.5 + (f / W) x / -z (camera looking down -z), f / W = 50 / 24
  float k = 50.f / 24.f;
  exr.matrices["worldToNDC"] = {k, 0, 0, 0, 0, k * W / H, 0, 0, -0.5f, -0.5f, 0, -1, 0, 0, 1, 0};
  write(d + "/std.exr", exr);
  Layout fov = plain;  // V-Ray without a focal length: field of view and film width
  fov.floats = {{"cameraFov", (float)(2 * std::atan(24.0 / 100.0) * 180 / M_PI)}, {"cameraFNumber", 1.4f},
                {"cameraTargetDistance", 1.f}, {"cameraAperture", 24.f}};
  write(d + "/fov.exr", fov);
  const std::string flags = " --focal-length 50 --f-stop 1.4 --focus-distance 1 --sensor-width 24 --cpu";
  auto run = [&](const std::string& in, const std::string& extra) {
    auto res = bt::run_bokeh("render " + d + "/" + in + " -o " + d + "/o_" + in + extra + " --cpu");
    EXPECT_EQ(res.status, 0) << res.output;
    return res.output;
  };
  run("plain.exr", flags);
  std::string log_v = run("vray.exr", "");
  std::string log_s = run("std.exr", "");
  std::string log_f = run("fov.exr", "");
  EXPECT_NE(log_f.find("= (f / W) x sensor width"), std::string::npos) << log_f;
  EXPECT_NE(log_v.find("focal length 50 mm from cameraFocalLength"), std::string::npos) << log_v;
  EXPECT_NE(log_v.find("f-stop 1.4 from cameraFNumber"), std::string::npos) << log_v;
  EXPECT_NE(log_s.find("focus distance 1 m from focus"), std::string::npos) << log_s;
  EXPECT_NE(log_s.find("from worldToNDC"), std::string::npos) << log_s;
  Exr ref = read_exr(d + "/o_plain.exr");
  for (const char* f : {"o_vray.exr", "o_std.exr", "o_fov.exr"}) {
    Exr o = read_exr(d + "/" + f);
    // worldToNDC is stored in float: the sensor width it gives is 24 mm to 1e-7
    EXPECT_LE(std::fabs(o["R"][W * 32 + 48] - ref["R"][W * 32 + 48]), 1e-4f * ref["R"][W * 32 + 48]) << f;
    double diff = 0;
    for (int i = 0; i < W * H; ++i) diff = std::max(diff, (double)std::fabs(o["R"][i] - ref["R"][i]));
    // float attributes: a field of view in float degrees moves the focal length by ~1e-7
    // relative, and the sprite edges with it (the 500x light spreads over ~30 px: ~16 each)
    EXPECT_LE(diff, 1e-3) << f;
  }
  EXPECT_LT(ref["R"][W * 32 + 48], 100.f);  // really defocused
  // explicit flags win over the header
  run("vray.exr", " --f-stop 8");
  Exr o8 = read_exr(d + "/o_vray.exr");
  EXPECT_GT(o8["R"][W * 32 + 48], 2 * ref["R"][W * 32 + 48]);  // f/8: a smaller sprite, a brighter centre
}

TEST(CameraFromFile, WorldToNdcFocalOverWidth) {
  // a camera moved and turned: the ratio survives worldToCamera
  double k = 50.0 / 36.0;
  double c2n[16] = {k, 0, 0, 0, 0, k * 1.5, 0, 0, -0.5, -0.5, 0, -1, 0, 0, 1, 0};
  double w2c[16] = {0, 0, 1, 0, 0, 1, 0, 0, -1, 0, 0, 0, 3, -2, 5, 1};  // rotation about y, translation
  double c2w[16];
  // worldToNDC = inverse(worldToCamera)^-1 ... build as worldToCamera * cameraToNDC
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int m = 0; m < 4; ++m) s += w2c[i * 4 + m] * c2n[m * 4 + j];
      c2w[i * 4 + j] = s;
    }
  EXPECT_NEAR(focal_over_width_from_ndc(w2c, c2w), k, 1e-9);
  double ortho[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0.5, 0.5, 0, 1};
  double id[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  EXPECT_TRUE(std::isnan(focal_over_width_from_ndc(id, ortho)));
  double m[16];
  EXPECT_TRUE(parse_matrix("1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1", m));
  EXPECT_FALSE(parse_matrix("1, 2, 3", m));
}

// ---- farm chunks: the stand-in (the Slurm run is tests/farm/slurm_chunk_test.sh) ----

TEST(Farm, ChunkedRunMatchesOneLocalRun) {
  std::string d = dir("farm");
  mkdir((d + "/local").c_str(), 0755);
  mkdir((d + "/chunks").c_str(), 0755);
  for (int f = 1; f <= 5; ++f) write_shot_frame(d + "/in." + std::to_string(1000 + f) + ".exr", f);
  auto r = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/local/o.####.exr --frames 1001-1005" + kArtist);
  ASSERT_EQ(r.status, 0) << r.output;
  // three chunks of two frames, as a job array would run them (SLURM_ARRAY_TASK_ID = 0, 1, 2)
  for (int task = 0; task < 3; ++task) {
    auto c = bt::run_bokeh("render " + d + "/in.####.exr -o " + d + "/chunks/o.####.exr --frames 1001-1005 --chunk-size 2 --chunk-index " +
                               std::to_string(task) + kArtist,
                           "SLURM_ARRAY_TASK_ID=" + std::to_string(task));
    ASSERT_EQ(c.status, 0) << c.output;
    // the chunk's log is self-contained: header, frames, summary
    EXPECT_NE(c.output.find("command: "), std::string::npos) << c.output;
    EXPECT_NE(c.output.find("array task " + std::to_string(task)), std::string::npos) << c.output;
    EXPECT_NE(c.output.find("bokeh render: summary: " + std::string(task < 2 ? "2 frames: 2 done" : "1 frame: 1 done")),
              std::string::npos) << c.output;
  }
  for (int f = 1001; f <= 1005; ++f) {
    std::string a = bt::read_file(d + "/local/o." + std::to_string(f) + ".exr");
    std::string b = bt::read_file(d + "/chunks/o." + std::to_string(f) + ".exr");
    EXPECT_FALSE(a.empty());
    EXPECT_EQ(a, b) << "frame " << f << " differs between the chunked and the local run";
  }
}
