#include "image/pass.h"

#include <sys/stat.h>
#include <unistd.h>

#include <OpenImageIO/deepdata.h>
#include <OpenImageIO/imageio.h>
#include <algorithm>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <limits>
#include <sstream>

#include "core/error.h"

namespace bokeh {
namespace OIIOn = OIIO;

DepthMode parse_depth_mode(const std::string& s) {
  if (s == "z") return DepthMode::Z;
  if (s == "distance") return DepthMode::Distance;
  if (s == "inverse") return DepthMode::Inverse;
  throw Error("--depth-mode = \"" + s + "\": must be z, distance or inverse");
}
const char* depth_mode_name(DepthMode m) {
  return m == DepthMode::Z ? "z" : m == DepthMode::Distance ? "distance" : "inverse";
}

RenderPass::RenderPass(RenderPass&& o) noexcept { *this = std::move(o); }
RenderPass& RenderPass::operator=(RenderPass&& o) noexcept {
  if (this == &o) return *this;
  delete static_cast<OIIO::ParamValueList*>(metadata);
  path = std::move(o.path);
  width = o.width; height = o.height; x0 = o.x0; y0 = o.y0;
  full_width = o.full_width; full_height = o.full_height; full_x = o.full_x; full_y = o.full_y;
  rgba = std::move(o.rgba);
  has_alpha = o.has_alpha;
  for (int i = 0; i < 4; ++i) color_names[i] = std::move(o.color_names[i]);
  for (int i = 0; i < 4; ++i) color_half[i] = o.color_half[i];
  color_part = o.color_part;
  depth_part = o.depth_part;
  parts = std::move(o.parts);
  compression = std::move(o.compression);
  depth = std::move(o.depth);
  depth_name = std::move(o.depth_name);
  depth_source = std::move(o.depth_source);
  extra = std::move(o.extra);
  other_window = std::move(o.other_window);
  attributes = std::move(o.attributes);
  deep = o.deep;
  deep_offset = std::move(o.deep_offset);
  deep_rgba = std::move(o.deep_rgba);
  deep_z = std::move(o.deep_z);
  deep_has_zback = o.deep_has_zback;
  metadata = o.metadata;
  o.metadata = nullptr;
  return *this;
}
RenderPass::~RenderPass() { delete static_cast<OIIO::ParamValueList*>(metadata); }

bool file_exists(const std::string& path) { return access(path.c_str(), F_OK) == 0; }

namespace {

struct ChanRef {
  int part;
  int index;  // channel index within the part
  std::string name;
  bool half;
};

struct FileIndex {
  std::vector<OIIO::ImageSpec> parts;
  std::vector<ChanRef> chans;
};

std::unique_ptr<OIIO::ImageInput> open_input(const std::string& path) {
  if (!file_exists(path)) throw Error(path + ": file not found");
  auto in = OIIO::ImageInput::open(path);
  if (!in) {
    std::string e = OIIO::geterror();
    throw Error(path + ": cannot read image" + (e.empty() ? "" : ": " + e));
  }
  return in;
}

FileIndex index_file(OIIO::ImageInput& in) {
  FileIndex fi;
  for (int s = 0; in.seek_subimage(s, 0); ++s) {
    const OIIO::ImageSpec& sp = in.spec();
    fi.parts.push_back(sp);
    for (int c = 0; c < sp.nchannels; ++c)
      fi.chans.push_back({s, c, sp.channelnames[c], sp.channelformat(c) == OIIO::TypeDesc::HALF});
  }
  return fi;
}

std::string channel_list(const FileIndex& fi) {
  std::string s;
  for (auto& c : fi.chans) s += (s.empty() ? "" : ", ") + c.name;
  return s.empty() ? "(none)" : s;
}

const ChanRef* find(const FileIndex& fi, const std::string& name) {
  for (auto& c : fi.chans)
    if (c.name == name) return &c;
  return nullptr;
}

bool ends_with(const std::string& s, const std::string& suf) {
  return s.size() >= suf.size() && s.compare(s.size() - suf.size(), suf.size(), suf) == 0;
}
std::string lower(std::string s) {
  for (auto& ch : s) ch = (char)std::tolower((unsigned char)ch);
  return s;
}

// Colour layer prefix ("" for bare R,G,B). Preference: explicit, bare RGB,
// a layer named like the beauty (Combined, beauty, rgba), then the first layer
// with all of R, G, B.
std::string find_color_prefix(const FileIndex& fi, const std::string& explicit_layer,
                              const std::string& path) {
  auto has_rgb = [&](const std::string& pre) {
    return find(fi, pre + "R") && find(fi, pre + "G") && find(fi, pre + "B");
  };
  if (!explicit_layer.empty()) {
    std::string pre = explicit_layer + ".";
    if (!has_rgb(pre))
      throw Error(path + ": --layer " + explicit_layer + ": no channels " + pre + "{R,G,B} (found: " +
                  channel_list(fi) + ")");
    return pre;
  }
  if (has_rgb("")) return "";
  std::vector<std::string> cands;
  for (auto& c : fi.chans)
    if (ends_with(c.name, ".R")) {
      std::string pre = c.name.substr(0, c.name.size() - 1);
      if (has_rgb(pre) && std::find(cands.begin(), cands.end(), pre) == cands.end()) cands.push_back(pre);
    }
  if (cands.empty())
    throw Error(path + ": no colour channels (R, G, B or <layer>.R/G/B) (found: " + channel_list(fi) + ")");
  for (const char* pref : {"combined.", "beauty.", "rgba."})
    for (auto& c : cands)
      if (ends_with(lower(c), pref)) return c;
  if (cands.size() > 1) log_warn(path + ": several colour layers; using \"" + cands[0] + "\" (choose with --layer)");
  return cands[0];
}

const ChanRef* find_depth(const FileIndex& fi, const std::string& explicit_name, const std::string& color_prefix,
                          const std::string& path) {
  if (!explicit_name.empty()) {
    const ChanRef* c = find(fi, explicit_name);
    if (!c)
      throw Error(path + ": --depth-channel " + explicit_name + ": no such channel (found: " + channel_list(fi) +
                  ")");
    return c;
  }
  for (const char* n : {"Z", "depth.Z", "Depth.Z", "depth", "Depth", "Z.Z", "depth.V"})
    if (auto c = find(fi, n)) return c;
  // <layer>.Depth.Z: prefer the colour layer's view layer (Blender: "ViewLayer.")
  std::string view = color_prefix;
  size_t dot = view.find('.');
  view = dot == std::string::npos ? "" : view.substr(0, dot + 1);
  if (!view.empty())
    if (auto c = find(fi, view + "Depth.Z")) return c;
  for (auto& c : fi.chans)
    if (ends_with(c.name, ".Depth.Z") || ends_with(c.name, ".depth.Z")) return &c;
  for (auto& c : fi.chans)
    if (ends_with(c.name, ".Z")) return &c;
  return nullptr;
}

std::vector<float> read_part(OIIO::ImageInput& in, const FileIndex& fi, int part, const std::string& path) {
  const OIIO::ImageSpec& sp = fi.parts[part];
  std::vector<float> buf((size_t)sp.width * sp.height * sp.nchannels);
  if (!in.read_image(part, 0, 0, sp.nchannels, OIIO::TypeDesc::FLOAT, buf.data()))
    throw Error(path + ": part " + std::to_string(part) + ": read failed: " + in.geterror());
  return buf;
}

void check_same_window(const OIIO::ImageSpec& a, const OIIO::ImageSpec& b, const std::string& what,
                       const std::string& path) {
  if (a.width != b.width || a.height != b.height || a.x != b.x || a.y != b.y) {
    std::ostringstream o;
    o << path << ": " << what << ": colour is " << a.width << "x" << a.height << "+" << a.x << "+" << a.y
      << " but depth is " << b.width << "x" << b.height << "+" << b.x << "+" << b.y
      << ": colour and depth must have the same data window";
    throw Error(o.str());
  }
}

// The parts as the pass records them (for the output), and the colour
// part's compression, metadata and attributes.
void set_parts_and_metadata(RenderPass& rp, const OIIO::ImageSpec* parts, size_t nparts,
                            const OIIO::ImageSpec& colour) {
  for (size_t k = 0; k < nparts; ++k) {
    const OIIO::ImageSpec& sp = parts[k];
    PartInfo pi;
    pi.name = sp.get_string_attribute("name", "");
    pi.width = sp.width; pi.height = sp.height; pi.x0 = sp.x; pi.y0 = sp.y;
    pi.tile_width = sp.tile_width; pi.tile_height = sp.tile_height;
    pi.metadata = std::shared_ptr<void>(new OIIO::ParamValueList(sp.extra_attribs),
                                        [](void* p) { delete static_cast<OIIO::ParamValueList*>(p); });
    rp.parts.push_back(std::move(pi));
  }
  rp.compression = colour.get_string_attribute("compression", "");
  rp.metadata = new OIIO::ParamValueList(colour.extra_attribs);
  for (const auto& pv : colour.extra_attribs) rp.attributes[pv.name().string()] = pv.get_string(1 << 20);
}

// The pass's data and display windows from its colour part, and which colour
// channels it has (names, half or float).
void set_window_and_colour(RenderPass& rp, const OIIO::ImageSpec& sp, const ChanRef* const cr[4],
                           const std::string& path) {
  rp.width = sp.width;
  rp.height = sp.height;
  rp.x0 = sp.x;
  rp.y0 = sp.y;
  rp.full_width = sp.full_width;
  rp.full_height = sp.full_height;
  rp.full_x = sp.full_x;
  rp.full_y = sp.full_y;
  if (rp.width <= 0 || rp.height <= 0) throw Error(path + ": empty image");
  rp.has_alpha = cr[3] != nullptr;
  for (int i = 0; i < 4; ++i) rp.color_names[i] = cr[i] ? cr[i]->name : "";
  for (int i = 0; i < 4; ++i) rp.color_half[i] = cr[i] && cr[i]->half;
}

// Deep input: the first deep part.  Colour and depth are found as in a flat
// pass (R,G,B(,A) or <layer>.R..., Z, depth.Z, ...), in that part; ZBack (or
// <depth>Back) is read when present and orders samples of equal Z.  Other
// channels are not passed through (a warning names them).
RenderPass read_deep(OIIO::ImageInput& in, const FileIndex& all, int part, const std::string& path,
                     const ReadOptions& opt) {
  FileIndex fi;
  fi.parts = all.parts;
  for (auto& c : all.chans)
    if (c.part == part) fi.chans.push_back(c);
  const OIIO::ImageSpec& sp = fi.parts[part];
  if (!opt.depth_file.empty())
    throw Error(path + ": deep image: its samples carry their own depth; --depth-file " + opt.depth_file +
                " cannot be used with deep input");
  std::string pre;
  try {
    pre = find_color_prefix(fi, opt.layer, path);
  } catch (const Error& e) {
    throw Error(std::string("deep image: ") + e.what());
  }
  const ChanRef* cr[4] = {find(fi, pre + "R"), find(fi, pre + "G"), find(fi, pre + "B"), find(fi, pre + "A")};
  const ChanRef* dz = find_depth(fi, opt.depth_channel, pre, path);
  if (!dz)
    throw Error(path + ": deep image (part " + std::to_string(part) +
                ") has no depth channel: every deep sample needs Z (tried Z, depth.Z, <layer>.Depth.Z; found: " +
                channel_list(fi) + "); name it with --depth-channel");
  const ChanRef* zb = find(fi, dz->name + "Back");
  if (!zb && dz->name == "Z") zb = find(fi, "ZBack");
  RenderPass rp;
  rp.path = path;
  rp.deep = true;
  rp.deep_has_zback = zb != nullptr;
  set_window_and_colour(rp, sp, cr, path);  // the output is flat float (half where the deep file stored half)
  rp.color_part = 0;
  rp.depth_part = 0;
  set_parts_and_metadata(rp, &sp, 1, sp);
  rp.depth_name = dz->name;
  rp.depth_half = dz->half;
  rp.depth_source = path;
  std::string skipped;
  for (auto& c : fi.chans) {
    bool used = &c == dz || &c == zb;
    for (int k = 0; k < 4; ++k) used |= cr[k] == &c;
    if (!used) skipped += (skipped.empty() ? "" : ", ") + c.name;
  }
  if (!skipped.empty() && opt.keep_extra)
    log_warn(path + ": deep image: channels " + skipped + " are not passed through (deep input gives R, G, B, A and Z)");
  if (all.parts.size() > 1) log_warn(path + ": deep image: only part " + std::to_string(part) + " is read");

  OIIO::DeepData dd;
  if (!in.read_native_deep_image(part, 0, dd))
    throw Error(path + ": part " + std::to_string(part) + ": deep read failed: " + in.geterror());
  const size_t npix = (size_t)rp.width * rp.height;
  if ((size_t)dd.pixels() != npix)
    throw Error(path + ": deep image: " + std::to_string(dd.pixels()) + " pixels of samples for a " +
                std::to_string(rp.width) + "x" + std::to_string(rp.height) + " data window");
  rp.deep_offset.assign(npix + 1, 0);
  size_t total = 0;
  for (size_t p = 0; p < npix; ++p) {
    rp.deep_offset[p] = (uint32_t)total;
    total += (size_t)dd.samples((int64_t)p);
    if (total > 0xffffffffu) throw Error(path + ": deep image: more than 2^32 samples");
  }
  rp.deep_offset[npix] = (uint32_t)total;
  rp.deep_rgba.assign(4 * total, 1.f);
  rp.deep_z.assign(total, 0.f);
  rp.rgba.assign(4 * npix, 0.f);
  rp.depth.assign(npix, std::numeric_limits<float>::infinity());
  std::vector<int> order;
  std::vector<float> zs, zbs;
  for (size_t p = 0; p < npix; ++p) {
    const int ns = dd.samples((int64_t)p);
    order.resize(ns);
    zs.resize(ns);
    zbs.resize(ns);
    for (int s = 0; s < ns; ++s) {
      order[s] = s;
      zs[s] = dd.deep_value((int64_t)p, dz->index, s);
      zbs[s] = zb ? dd.deep_value((int64_t)p, zb->index, s) : zs[s];
    }
    // front to back; NaN depth last (it becomes "at infinity" later)
    auto key = [](float z) { return std::isnan(z) ? std::numeric_limits<float>::infinity() : z; };
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
      float za = key(zs[a]), zb2 = key(zs[b]);
      if (za != zb2) return za < zb2;
      return key(zbs[a]) < key(zbs[b]);
    });
    float acc[4] = {0, 0, 0, 0};
    for (int k = 0; k < ns; ++k) {
      const int s = order[k];
      const size_t q = rp.deep_offset[p] + k;
      for (int c = 0; c < 4; ++c)
        if (cr[c]) rp.deep_rgba[4 * q + c] = dd.deep_value((int64_t)p, cr[c]->index, s);
      rp.deep_z[q] = zs[s];
      // flattened: front-to-back over
      const float t = 1.f - acc[3];
      for (int c = 0; c < 4; ++c) acc[c] += t * rp.deep_rgba[4 * q + c];
    }
    for (int c = 0; c < 4; ++c) rp.rgba[4 * p + c] = acc[c];
    if (ns > 0) rp.depth[p] = rp.deep_z[rp.deep_offset[p]];
  }
  return rp;
}

}  // namespace

std::string describe_channels(const std::string& path) {
  auto in = open_input(path);
  FileIndex fi = index_file(*in);
  std::ostringstream o;
  for (size_t p = 0; p < fi.parts.size(); ++p) {
    const auto& sp = fi.parts[p];
    o << "part " << p << " (" << sp.get_string_attribute("name", "unnamed") << ", " << sp.width << "x"
      << sp.height << "):";
    for (auto& c : fi.chans)
      if (c.part == (int)p) o << " " << c.name;
    o << "\n";
  }
  return o.str();
}

RenderPass read_pass(const std::string& path, const ReadOptions& opt) {
  auto in = open_input(path);
  FileIndex fi = index_file(*in);
  for (size_t s = 0; s < fi.parts.size(); ++s)
    if (fi.parts[s].deep) return read_deep(*in, fi, (int)s, path, opt);
  RenderPass rp;
  rp.path = path;
  std::string pre = find_color_prefix(fi, opt.layer, path);
  const ChanRef* cr[4] = {find(fi, pre + "R"), find(fi, pre + "G"), find(fi, pre + "B"), find(fi, pre + "A")};
  const OIIO::ImageSpec& csp = fi.parts[cr[0]->part];
  for (int i = 1; i < 3; ++i)
    if (cr[i]->part != cr[0]->part) check_same_window(csp, fi.parts[cr[i]->part], cr[i]->name, path);
  if (cr[3] && cr[3]->part != cr[0]->part) check_same_window(csp, fi.parts[cr[3]->part], cr[3]->name, path);
  set_window_and_colour(rp, csp, cr, path);
  rp.color_part = cr[0]->part;
  set_parts_and_metadata(rp, fi.parts.data(), fi.parts.size(), csp);

  // depth: explicit file, or this file
  const size_t npix = (size_t)rp.width * rp.height;
  std::unique_ptr<OIIO::ImageInput> din;
  FileIndex dfi;
  const ChanRef* dref = nullptr;
  if (!opt.depth_file.empty()) {
    din = open_input(opt.depth_file);
    dfi = index_file(*din);
    dref = find_depth(dfi, opt.depth_channel, "", opt.depth_file);
    if (!dref) {
      if (dfi.chans.size() == 1) dref = &dfi.chans[0];  // a one-channel depth image
      else
        throw Error(opt.depth_file + ": no depth channel (tried Z, depth.Z, <layer>.Depth.Z; found: " +
                    channel_list(dfi) + "); name one with --depth-channel");
    }
    check_same_window(csp, dfi.parts[dref->part], "depth file", opt.depth_file);
    rp.depth_source = opt.depth_file;
  } else {
    dref = find_depth(fi, opt.depth_channel, pre, path);
    if (!dref)
      throw Error(path + ": no depth channel (tried Z, depth.Z, <layer>.Depth.Z; found: " + channel_list(fi) +
                  "); name one with --depth-channel, or give --depth-file");
    check_same_window(csp, fi.parts[dref->part], "depth channel " + dref->name, path);
    rp.depth_source = path;
  }
  rp.depth_name = dref->name;
  rp.depth_half = dref->half;
  rp.depth_part = din ? rp.color_part : dref->part;

  // read every part we need once
  std::map<int, std::vector<float>> cache;
  auto part_data = [&](int part) -> const std::vector<float>& {
    auto it = cache.find(part);
    if (it == cache.end()) it = cache.emplace(part, read_part(*in, fi, part, path)).first;
    return it->second;
  };
  rp.rgba.assign(npix * 4, 1.f);
  for (int c = 0; c < 4; ++c) {
    if (!cr[c]) continue;
    const auto& buf = part_data(cr[c]->part);
    int nch = fi.parts[cr[c]->part].nchannels;
    for (size_t i = 0; i < npix; ++i) rp.rgba[i * 4 + c] = buf[i * nch + cr[c]->index];
  }
  rp.depth.resize(npix);
  {
    const std::vector<float>* dbuf;
    std::vector<float> own;
    int nch, index = dref->index;
    if (din && dfi.parts[dref->part].deep) {
      // a deep depth file (a reference measured against a deep input): its front samples' Z
      ReadOptions dro;
      dro.depth_channel = opt.depth_channel;
      dro.keep_extra = false;
      own = read_deep(*din, dfi, dref->part, opt.depth_file, dro).depth;
      dbuf = &own;
      nch = 1;
      index = 0;
    } else if (din) {
      own = read_part(*din, dfi, dref->part, opt.depth_file);
      dbuf = &own;
      nch = dfi.parts[dref->part].nchannels;
    } else {
      dbuf = &part_data(dref->part);
      nch = fi.parts[dref->part].nchannels;
    }
    for (size_t i = 0; i < npix; ++i) rp.depth[i] = (*dbuf)[i * nch + index];
  }
  if (opt.keep_extra) {
    for (auto& c : fi.chans) {
      bool used = (!din && &c == dref);
      for (int k = 0; k < 4; ++k) used |= (cr[k] == &c);
      if (used) continue;
      const auto& sp = fi.parts[c.part];
      if (sp.width != rp.width || sp.height != rp.height || sp.x != rp.x0 || sp.y != rp.y0) {
        const auto& buf = part_data(c.part);
        Channel ch;
        ch.name = c.name;
        ch.half = c.half;
        ch.part = c.part;
        ch.has_window = true;
        ch.win_x = sp.x; ch.win_y = sp.y; ch.win_w = sp.width; ch.win_h = sp.height;
        size_t n = (size_t)sp.width * sp.height;
        ch.data.resize(n);
        for (size_t i = 0; i < n; ++i) ch.data[i] = buf[i * sp.nchannels + c.index];
        rp.other_window.push_back(std::move(ch));
        continue;
      }
      const auto& buf = part_data(c.part);
      Channel ch;
      ch.name = c.name;
      ch.half = c.half;
      ch.part = c.part;
      ch.data.resize(npix);
      for (size_t i = 0; i < npix; ++i) ch.data[i] = buf[i * sp.nchannels + c.index];
      rp.extra.push_back(std::move(ch));
    }
  }
  return rp;
}

DepthStats convert_depth(std::vector<float>& depth, int width, int height, int x0, int y0, int full_width,
                         int full_height, int full_x, int full_y, DepthMode mode, double fx_px,
                         const std::vector<uint32_t>* deep_offset) {
  DepthStats st;
  if (mode == DepthMode::Distance && !(fx_px > 0))
    throw Error("--depth-mode distance: needs the focal length in pixels (give --focal-length and --sensor-width)");
  const float inf = std::numeric_limits<float>::infinity();
  double cx = full_x + 0.5 * full_width, cy = full_y + 0.5 * full_height;
  st.zmin = std::numeric_limits<double>::infinity();
  st.zmax = 0;
  for (int j = 0; j < height; ++j)
    for (int i = 0; i < width; ++i)
    for (size_t p = (size_t)j * width + i, k = deep_offset ? (*deep_offset)[p] : p,
                e = deep_offset ? (*deep_offset)[p + 1] : p + 1; k < e; ++k) {
      float& v = depth[k];
      float z;
      if (mode == DepthMode::Inverse) {
        if (std::isnan(v) || v < 0.f) { z = inf; ++st.invalid; }
        else z = v == 0.f ? inf : 1.f / v;
      } else {
        if (std::isnan(v) || v <= 0.f) { z = inf; ++st.invalid; }
        else if (mode == DepthMode::Distance && std::isfinite(v)) {
          double dx = (x0 + i + 0.5 - cx) / fx_px, dy = (y0 + j + 0.5 - cy) / fx_px;
          z = (float)(v / std::sqrt(1.0 + dx * dx + dy * dy));
        } else z = v;
      }
      if (std::isinf(z)) ++st.infinite;
      else { st.zmin = std::min(st.zmin, (double)z); st.zmax = std::max(st.zmax, (double)z); }
      v = z;
    }
  st.infinite -= st.invalid;
  if (st.zmax == 0) st.zmin = 0;
  return st;
}

namespace {

// The temporary being written, for the signal handler (a farm's SIGTERM on a
// time limit, Ctrl-C): it is removed before the process dies.
char g_tmp[4096];
volatile sig_atomic_t g_tmp_set = 0;

void on_fatal_signal(int sig) {
  if (g_tmp_set) unlink(g_tmp);
  std::signal(sig, SIG_DFL);
  std::raise(sig);
}

struct TempGuard {
  explicit TempGuard(const std::string& t) {
    if (t.size() < sizeof g_tmp) {
      std::memcpy(g_tmp, t.c_str(), t.size() + 1);
      g_tmp_set = 1;
    }
  }
  ~TempGuard() { g_tmp_set = 0; }
};

std::string temp_path_for(const std::string& path) {
  // same directory (so the rename is atomic), same extension (so OIIO picks the format)
  size_t slash = path.find_last_of('/');
  std::string dir = slash == std::string::npos ? "" : path.substr(0, slash + 1);
  std::string base = slash == std::string::npos ? path : path.substr(slash + 1);
  size_t dot = base.find_last_of('.');
  std::string ext = dot == std::string::npos ? "" : base.substr(dot);
  return dir + "." + base + ".tmp" + std::to_string(getpid()) + ext;
}

void commit(const std::string& tmp, const std::string& path) {
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw Error(path + ": cannot move the finished file into place");
  }
}

// Closes a write into `tmp`: on failure removes it and throws with the
// writer's message, else moves it onto `path`.
void finish_write(std::unique_ptr<OIIO::ImageOutput>& out, bool ok, const std::string& tmp, const std::string& path) {
  if (!ok) {
    std::string e = out->geterror();
    out.reset();
    std::remove(tmp.c_str());
    throw Error(path + ": write failed: " + e);
  }
  out.reset();
  commit(tmp, path);
}

}  // namespace

namespace {

// `part`: the source part whose header (attributes, tiling) this output part
// follows (-1: the colour part's).
OIIO::ImageSpec part_spec(int width, int height, const std::vector<const Channel*>& channels, const WriteOptions& opt,
                          int part) {
  const int nch = (int)channels.size();
  // each channel in its own format: Channel::half (the caller decides)
  bool any_half = false, all_half = true;
  for (auto* c : channels) { any_half |= c->half || opt.half; all_half &= c->half || opt.half; }
  OIIO::ImageSpec spec(width, height, nch, all_half ? OIIO::TypeDesc::HALF : OIIO::TypeDesc::FLOAT);
  spec.channelnames.clear();
  for (auto* c : channels) spec.channelnames.push_back(c->name);
  if (any_half && !all_half)
    for (auto* c : channels) spec.channelformats.push_back(c->half || opt.half ? OIIO::TypeDesc::HALF : OIIO::TypeDesc::FLOAT);
  spec.alpha_channel = -1;
  spec.z_channel = -1;
  for (int i = 0; i < nch; ++i) {
    if (channels[i]->name == "A") spec.alpha_channel = i;
    if (channels[i]->name == "Z") spec.z_channel = i;
  }
  if (opt.source) {
    const RenderPass& s = *opt.source;
    spec.x = s.x0; spec.y = s.y0;
    spec.full_x = s.full_x; spec.full_y = s.full_y;
    spec.full_width = s.full_width; spec.full_height = s.full_height;
    const PartInfo* pi = nullptr;
    if (part < 0) part = s.color_part;
    if (part >= 0 && part < (int)s.parts.size()) pi = &s.parts[part];
    // tiling as in the input part (when the output has the part's size)
    if (pi && pi->tile_width > 0 && pi->tile_height > 0) {
      spec.tile_width = pi->tile_width;
      spec.tile_height = pi->tile_height;
      spec.tile_depth = 1;
    }
    const OIIO::ParamValueList* md = pi && pi->metadata ? static_cast<const OIIO::ParamValueList*>(pi->metadata.get())
                                                        : static_cast<const OIIO::ParamValueList*>(s.metadata);
    if (md)
      for (const auto& pv : *md) {
        std::string n = pv.name().string();
        if (n == "compression" || n == "name" || n == "type" || n == "version" || n == "view" ||
            n.rfind("oiio:", 0) == 0 || n.rfind("openexr:", 0) == 0 || n.rfind("bokeh:", 0) == 0)
          continue;
        spec.attribute(n, pv.type(), pv.data());
      }
    // OIIO stamps "now" into a file without a DateTime: take the input file's
    // time instead, so that re-rendering a frame gives the same bytes
    if (!spec.find_attribute("DateTime") && !s.path.empty()) {
      struct stat sb;
      if (stat(s.path.c_str(), &sb) == 0) {
        char b[32];
        std::time_t t = sb.st_mtime;
        std::strftime(b, sizeof b, "%Y:%m:%d %H:%M:%S", std::gmtime(&t));
        spec.attribute("DateTime", b);
      }
    }
  } else {
    spec.full_width = width; spec.full_height = height;
  }
  if (opt.set_origin) { spec.x = opt.x0; spec.y = opt.y0; }
  spec.attribute("compression", opt.compression);
  for (auto& kv : opt.attributes) spec.attribute(kv.first, kv.second);
  return spec;
}

}  // namespace

void write_exr_atomic(const std::string& path, int width, int height, const std::vector<Channel>& channels,
                      const WriteOptions& opt) {
  for (auto& c : channels)
    if (c.data.size() != (c.has_window ? (size_t)c.win_w * c.win_h : (size_t)width * height))
      throw Error(path + ": internal: channel " + c.name + " has the wrong size");
  // group the channels into parts (one part unless asked for several)
  std::vector<int> part_ids;
  if (opt.multipart)
    for (auto& c : channels)
      if (std::find(part_ids.begin(), part_ids.end(), c.part) == part_ids.end()) part_ids.push_back(c.part);
  if (part_ids.size() <= 1) part_ids.assign(1, -1);
  std::sort(part_ids.begin(), part_ids.end());
  std::vector<std::vector<const Channel*>> groups(part_ids.size());
  for (auto& c : channels) {
    size_t g = 0;
    if (part_ids.size() > 1) g = std::find(part_ids.begin(), part_ids.end(), c.part) - part_ids.begin();
    groups[g].push_back(&c);
  }
  // a part is either all in the common data window or all in one window of its own
  for (auto& grp : groups)
    for (auto* c : grp)
      if (c->has_window != grp[0]->has_window ||
          (c->has_window && (c->win_x != grp[0]->win_x || c->win_y != grp[0]->win_y || c->win_w != grp[0]->win_w ||
                             c->win_h != grp[0]->win_h)))
        throw Error(path + ": channel " + c->name + ": channels of one part must share a data window (write several parts)");
  std::vector<OIIO::ImageSpec> specs;
  std::vector<std::string> used_names;
  for (size_t g = 0; g < groups.size(); ++g) {
    const Channel* c0 = groups[g][0];
    specs.push_back(part_spec(c0->has_window ? c0->win_w : width, c0->has_window ? c0->win_h : height, groups[g], opt,
                              part_ids.size() > 1 ? part_ids[g] : -1));
    if (c0->has_window) { specs.back().x = c0->win_x; specs.back().y = c0->win_y; }
    if (part_ids.size() > 1) {
      int id = part_ids[g];
      std::string nm;
      if (id >= 0 && id < (int)opt.part_names.size()) nm = opt.part_names[id];
      else if (opt.source && id >= 0 && id < (int)opt.source->parts.size()) nm = opt.source->parts[id].name;
      // part names must be unique and present in a multi-part file
      if (nm.empty() || std::find(used_names.begin(), used_names.end(), nm) != used_names.end())
        nm = "part" + std::to_string(g);
      used_names.push_back(nm);
      specs.back().attribute("name", nm);
    }
  }
  std::string tmp = temp_path_for(path);
  TempGuard guard(tmp);
  auto out = OIIO::ImageOutput::create(tmp);
  if (!out) throw Error(path + ": cannot create an EXR writer: " + OIIO::geterror());
  bool ok = specs.size() == 1 ? out->open(tmp, specs[0]) : out->open(tmp, (int)specs.size(), specs.data());
  if (ok && specs.size() > 1 && !out->supports("multiimage")) ok = false;
  for (size_t g = 0; ok && g < groups.size(); ++g) {
    if (g > 0) ok = out->open(tmp, specs[g], OIIO::ImageOutput::AppendSubimage);
    if (!ok) break;
    const int nch = (int)groups[g].size();
    const size_t n = (size_t)specs[g].width * specs[g].height;
    std::vector<float> buf(n * nch);
    for (int c = 0; c < nch; ++c) {
      const auto& d = groups[g][c]->data;
      for (size_t i = 0; i < n; ++i) buf[i * nch + c] = d[i];
    }
    ok = out->write_image(OIIO::TypeDesc::FLOAT, buf.data());
  }
  ok = ok && out->close();
  finish_write(out, ok, tmp, path);
}

void write_preview(const std::string& path, int width, int height, const std::vector<float>& rgba, float exposure) {
  std::vector<unsigned char> px((size_t)width * height * 3);
  float gain = std::pow(2.f, exposure);
  for (size_t i = 0; i < (size_t)width * height; ++i)
    for (int c = 0; c < 3; ++c) {
      float v = rgba[i * 4 + c] * gain;
      if (!(v > 0.f)) v = 0.f;  // NaN -> 0
      if (v > 1.f) v = 1.f;
      v = v <= 0.0031308f ? 12.92f * v : 1.055f * std::pow(v, 1.f / 2.4f) - 0.055f;
      px[i * 3 + c] = (unsigned char)std::lround(v * 255.f);
    }
  std::string tmp = temp_path_for(path);
  TempGuard guard(tmp);
  auto out = OIIO::ImageOutput::create(tmp);
  if (!out) throw Error(path + ": cannot create a writer for this extension: " + OIIO::geterror());
  OIIO::ImageSpec spec(width, height, 3, OIIO::TypeDesc::UINT8);
  bool ok = out->open(tmp, spec) && out->write_image(OIIO::TypeDesc::UINT8, px.data()) && out->close();
  finish_write(out, ok, tmp, path);
}

void remove_temporaries_on_signal() {
  for (int sig : {SIGTERM, SIGINT, SIGHUP}) std::signal(sig, on_fatal_signal);
}

}  // namespace bokeh
