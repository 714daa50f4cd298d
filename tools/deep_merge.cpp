// bokeh_deep_merge FRONT.exr BACK.exr OUT.exr
//
// A deep EXR from two flat pinhole passes of the same camera (what `bokeh
// trace --pinhole` writes): FRONT holds the foreground alone (RGBA with its
// coverage as alpha, Z), BACK everything behind it.  Each pixel gets the
// front sample where FRONT's alpha > 0 (at FRONT's Z, or the nearest finite Z
// within 3 px where the centre ray missed the foreground) and BACK's sample.
// The bokeh:* header attributes of FRONT (camera, lens) are copied.  Used for
// the deep-input measurements in docs/renderer.md ("Deep input").
#include <OpenImageIO/deepdata.h>
#include <OpenImageIO/imageio.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

using namespace OIIO;

static bool read(const char* p, ImageSpec& sp, std::vector<float>& px) {
  auto in = ImageInput::open(p);
  if (!in) return false;
  sp = in->spec();
  px.resize((size_t)sp.width * sp.height * sp.nchannels);
  return in->read_image(0, 0, 0, sp.nchannels, TypeDesc::FLOAT, px.data());
}

int main(int argc, char** argv) {
  ImageSpec fs, bs;
  std::vector<float> f, b;
  if (argc != 4) {
    std::fprintf(stderr, "usage: bokeh_deep_merge FRONT.exr BACK.exr OUT.exr\n");
    return 2;
  }
  if (!read(argv[1], fs, f) || !read(argv[2], bs, b)) {
    std::fprintf(stderr, "bokeh_deep_merge: ERROR: cannot read %s or %s: %s\n", argv[1], argv[2], geterror().c_str());
    return 1;
  }
  const int w = fs.width, h = fs.height, fc = fs.nchannels, bc = bs.nchannels;
  const int fa = fs.channelindex("A"), fz = fs.channelindex("Z"), bz = bs.channelindex("Z");
  if (bs.width != w || bs.height != h || fc < 4 || bc < 3 || fa < 0 || fz < 0 || bz < 0) {
    std::fprintf(stderr, "bokeh_deep_merge: ERROR: both passes need the same size, R, G, B, Z, and FRONT an A\n");
    return 1;
  }
  const int ba = bs.channelindex("A");
  ImageSpec spec(w, h, 5, TypeDesc::FLOAT);
  spec.channelnames = {"R", "G", "B", "A", "Z"};
  spec.alpha_channel = 3;
  spec.z_channel = 4;
  spec.deep = true;
  for (auto& pv : fs.extra_attribs)
    if (pv.name().string().rfind("bokeh:", 0) == 0) spec.attribute(pv.name().string(), pv.get_string(1 << 20));
  auto front_z = [&](int x, int y) {
    for (int r = 0; r <= 3; ++r)
      for (int dy = -r; dy <= r; ++dy)
        for (int dx = -r; dx <= r; ++dx) {
          int qx = x + dx, qy = y + dy;
          if (qx < 0 || qy < 0 || qx >= w || qy >= h) continue;
          float z = f[((size_t)qy * w + qx) * fc + fz];
          if (std::isfinite(z) && z > 0) return z;
        }
    return INFINITY;
  };
  DeepData dd;
  dd.init(spec);
  long two = 0;
  for (int i = 0; i < w * h; ++i) {
    bool front = f[(size_t)i * fc + fa] > 0;
    dd.set_samples(i, front ? 2 : 1);
    two += front;
  }
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const int i = y * w + x;
      int s = 0;
      if (f[(size_t)i * fc + fa] > 0) {
        for (int c = 0; c < 3; ++c) dd.set_deep_value(i, c, s, f[(size_t)i * fc + c]);
        dd.set_deep_value(i, 3, s, f[(size_t)i * fc + fa]);
        dd.set_deep_value(i, 4, s++, front_z(x, y));
      }
      for (int c = 0; c < 3; ++c) dd.set_deep_value(i, c, s, b[(size_t)i * bc + c]);
      dd.set_deep_value(i, 3, s, ba >= 0 ? b[(size_t)i * bc + ba] : 1.f);
      dd.set_deep_value(i, 4, s, b[(size_t)i * bc + bz]);
    }
  auto out = ImageOutput::create(argv[3]);
  if (!out || !out->open(argv[3], spec) || !out->write_deep_image(dd) || !out->close()) {
    std::fprintf(stderr, "bokeh_deep_merge: ERROR: %s: %s\n", argv[3], out ? out->geterror().c_str() : geterror().c_str());
    return 1;
  }
  std::printf("%s: %dx%d, %ld pixels with two samples\n", argv[3], w, h, two);
  return 0;
}
