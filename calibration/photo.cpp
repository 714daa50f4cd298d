// Reading a photo: OpenImageIO, linearisation, dark frame, region of interest.
#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <cerrno>
#include <unistd.h>

#include "core/error.h"
#include "fit.h"

namespace bokeh::fit {

TransferSpec parse_transfer(const std::string& s) {
  TransferSpec t;
  if (s == "srgb" || s == "sRGB") t.kind = Transfer::Srgb;
  else if (s == "linear") t.kind = Transfer::Linear;
  else if (s == "auto" || s.empty()) t.kind = Transfer::Auto;
  else if (s.rfind("gamma:", 0) == 0) {
    t.kind = Transfer::Gamma;
    char* end = nullptr;
    t.gamma = std::strtod(s.c_str() + 6, &end);
    if (*end || !(t.gamma > 0.1 && t.gamma < 10))
      throw UsageError("--transfer = " + s + ": gamma must be a number in (0.1, 10)");
  } else {
    throw UsageError("--transfer = " + s + ": must be srgb, linear or gamma:G");
  }
  return t;
}

Roi parse_roi(const std::string& s) {
  Roi r;
  if (s.empty()) return r;
  if (std::sscanf(s.c_str(), "%d,%d,%d,%d", &r.x, &r.y, &r.w, &r.h) != 4 || r.x < 0 || r.y < 0 || r.w <= 0 ||
      r.h <= 0)
    throw UsageError("--roi = " + s + ": must be X,Y,W,H with X, Y >= 0 and W, H > 0");
  return r;
}

static float srgb_to_linear(float c) {
  return c <= 0.04045f ? c / 12.92f : std::pow((c + 0.055f) / 1.055f, 2.4f);
}

namespace {
struct Raw {
  int w = 0, h = 0, nch = 0;
  bool integer = true;
  double maxcode = 255;
  std::vector<float> px;  // w * h * nch, as stored, integer files scaled to [0, 1]
  std::string colorspace;
};

Raw read_raw(const std::string& path) {
  auto in = OIIO::ImageInput::open(path);
  if (!in) throw Error(path + ": cannot read (" + OIIO::geterror() + ")");
  const OIIO::ImageSpec& spec = in->spec();
  Raw r;
  r.w = spec.width;
  r.h = spec.height;
  r.nch = spec.nchannels;
  OIIO::TypeDesc fmt = spec.format;
  r.integer = !(fmt.basetype == OIIO::TypeDesc::FLOAT || fmt.basetype == OIIO::TypeDesc::HALF ||
                fmt.basetype == OIIO::TypeDesc::DOUBLE);
  int bits = spec.get_int_attribute("oiio:BitsPerSample", (int)fmt.size() * 8);
  r.maxcode = std::pow(2.0, bits) - 1.0;
  r.colorspace = spec.get_string_attribute("oiio:ColorSpace");
  r.px.resize((size_t)r.w * r.h * r.nch);
  if (!in->read_image(0, 0, 0, r.nch, OIIO::TypeDesc::FLOAT, r.px.data()))
    throw Error(path + ": cannot read pixels (" + in->geterror() + ")");
  in->close();
  return r;
}

int colour_channels(int nch) { return nch >= 3 ? 3 : 1; }
}  // namespace

Photo load_photo(const std::string& path, const TransferSpec& t, const std::string& dark_path, const Roi& roi) {
  Raw r = read_raw(path);
  Photo ph;
  ph.path = path;
  ph.full_w = r.w;
  ph.full_h = r.h;
  ph.integer = r.integer;
  Transfer kind = t.kind;
  double gamma = t.gamma;
  std::string why = "given";
  if (kind == Transfer::Auto) {
    std::string cs = r.colorspace;
    std::string lc = cs;
    std::transform(lc.begin(), lc.end(), lc.begin(), ::tolower);
    if (!lc.empty() && (lc == "linear" || lc.find("lin") == 0 || lc == "scene_linear")) {
      kind = Transfer::Linear;
      why = "metadata oiio:ColorSpace = " + cs;
    } else if (lc == "srgb" || lc.find("srgb") != std::string::npos) {
      kind = Transfer::Srgb;
      why = "metadata oiio:ColorSpace = " + cs;
    } else if (lc.rfind("gamma", 0) == 0 && std::atof(lc.c_str() + 5) > 0.1) {
      kind = Transfer::Gamma;
      gamma = std::atof(lc.c_str() + 5);
      why = "metadata oiio:ColorSpace = " + cs;
    } else {
      kind = r.integer ? Transfer::Srgb : Transfer::Linear;
      why = r.integer ? "default for 8/16-bit files" : "default for float files";
    }
  }
  ph.transfer_used = (kind == Transfer::Srgb ? std::string("srgb")
                      : kind == Transfer::Linear ? std::string("linear")
                                                 : "gamma:" + std::to_string(gamma)) +
                     " (" + why + ")";
  if (!r.integer && kind != Transfer::Linear && t.kind == Transfer::Auto) kind = Transfer::Linear;
  auto lin = [&](float c) -> float {
    if (kind == Transfer::Srgb) return srgb_to_linear(std::max(0.f, c));
    if (kind == Transfer::Gamma) return (float)std::pow(std::max(0.f, c), gamma);
    return c;
  };
  int x0 = 0, y0 = 0, w = r.w, h = r.h;
  if (roi.w > 0) {
    if (roi.x + roi.w > r.w || roi.y + roi.h > r.h)
      throw UsageError("--roi " + std::to_string(roi.x) + "," + std::to_string(roi.y) + "," +
                       std::to_string(roi.w) + "," + std::to_string(roi.h) + " lies outside " + path + " (" +
                       std::to_string(r.w) + "x" + std::to_string(r.h) + ")");
    x0 = roi.x, y0 = roi.y, w = roi.w, h = roi.h;
  }
  ph.x0 = x0, ph.y0 = y0, ph.w = w, ph.h = h;
  ph.v.assign((size_t)w * h, 0.f);
  ph.sat.assign((size_t)w * h, 0);
  const int nc = colour_channels(r.nch);
  const float sat_level = r.integer ? (float)((r.maxcode - 0.5) / r.maxcode) : INFINITY;
  ph.clip = r.integer ? lin(1.f) : INFINITY;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const float* p = &r.px[((size_t)(y + y0) * r.w + (x + x0)) * r.nch];
      double s = 0;
      bool sat = false;
      for (int c = 0; c < nc; ++c) {
        s += lin(p[c]);
        sat |= p[c] >= sat_level;
      }
      ph.v[(size_t)y * w + x] = (float)(s / nc);
      ph.sat[(size_t)y * w + x] = sat;
    }
  if (!dark_path.empty()) {
    Raw d = read_raw(dark_path);
    if (d.w != r.w || d.h != r.h)
      throw Error(dark_path + ": dark frame is " + std::to_string(d.w) + "x" + std::to_string(d.h) + ", the photo " +
                  path + " is " + std::to_string(r.w) + "x" + std::to_string(r.h));
    const int dc = colour_channels(d.nch);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        const float* p = &d.px[((size_t)(y + y0) * d.w + (x + x0)) * d.nch];
        double s = 0;
        for (int c = 0; c < dc; ++c) s += lin(p[c]);
        ph.v[(size_t)y * w + x] -= (float)(s / dc);
      }
  }
  return ph;
}

void write_atomic(const std::string& path, const std::string& text) {
  std::string tmp = path + ".tmp" + std::to_string((long)::getpid());
  FILE* f = std::fopen(tmp.c_str(), "wb");
  if (!f) throw Error(path + ": cannot write (" + std::string(std::strerror(errno)) + ")");
  bool ok = std::fwrite(text.data(), 1, text.size(), f) == text.size();
  ok &= std::fclose(f) == 0;
  if (!ok || std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw Error(path + ": cannot write");
  }
}

}  // namespace bokeh::fit
