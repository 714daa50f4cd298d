// `bokeh render`: an EXR render pass with depth in, the defocused pass out;
// or a frame sequence (shot.####.exr --frames 1001-1100), each frame read on
// a reader thread while the one before it renders (docs/pipeline.md).
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <dirent.h>
#include <set>
#include <sstream>

#include "cli/args.h"
#include "cli/commands.h"
#include "cli/lens_flags.h"
#include "core/error.h"
#include "core/version.h"
#include "image/camera_attrs.h"
#include "image/pass.h"
#include "pipeline/aov.h"
#include "pipeline/file_camera.h"
#include "pipeline/sequence.h"
#include "splat/deep.h"
#include "splat/render.h"

namespace bokeh {
namespace {

using namespace pipeline;

double unit_mm(const std::string& u) {
  if (u == "m") return 1000.0;
  if (u == "cm") return 10.0;
  if (u == "mm") return 1.0;
  throw Error("--units = \"" + u + "\": must be m, cm or mm");
}

std::string dir_of(const std::string& p) {
  size_t s = p.find_last_of('/');
  return s == std::string::npos ? "." : (s == 0 ? "/" : p.substr(0, s));
}

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// One frame's files.
struct Job {
  int frame = 0;
  bool in_sequence = false;
  std::string in, depth_file, out, preview;
};

// What the reader thread hands over.
struct Loaded {
  RenderPass pass;
  std::vector<float> raw_depth;  // depth as stored, for pass-through
};

// The settings of a run, parsed once; render() does one frame.
class FrameRenderer {
 public:
  explicit FrameRenderer(const Args& a) : args(a) {
    ro.depth_channel = args.get("--depth-channel");
    ro.layer = args.get("--layer");
    ro.keep_extra = !args.has("--drop-channels");
    from_file = !args.has("--no-camera-from-file");
    if (args.has("--cpu") && args.has("--opencl")) throw UsageError("--cpu and --opencl exclude each other");
    opt.path = args.has("--cpu") ? RenderOptions::Path::Cpu
                                 : args.has("--opencl") ? RenderOptions::Path::OpenCL : RenderOptions::Path::Auto;
    opt.device = args.get("--device");
    opt.threads = args.integer("--threads", 0);
    opt.max_layers = args.integer("--layers", 16);
    if (opt.max_layers < 1 || opt.max_layers > 16) throw UsageError("--layers must be in 1..16");
    const std::string plan = args.get("--layer-plan", "edges");
    if (plan != "edges" && plan != "radius") throw UsageError("--layer-plan must be edges or radius, not " + plan);
    opt.edge_layers = plan == "edges";
    opt.exact = args.has("--exact");
    opt.stamps = !args.has("--no-stamps");
    opt.fill_hidden = !args.has("--no-fill");
    opt.snap_edges = !args.has("--no-edge-snap");
    if (args.has("--soft-layers") && args.has("--hard-layers"))
      throw UsageError("--soft-layers and --hard-layers exclude each other");
    opt.soft_layers = args.has("--soft-layers");
    opt.span_radius = (float)args.number("--span-radius", 0.5);
    if (!(opt.span_radius >= 0.5f)) throw UsageError("--span-radius must be >= 0.5 px");
    opt.detail = (float)args.number("--detail", RenderOptions{}.detail);
    if (!(opt.detail == 0.f || opt.detail >= 2.f)) throw UsageError("--detail must be 0 (off) or >= 2 px");
    if (args.has("--half") && args.has("--float")) throw UsageError("--half and --float exclude each other");
    rules.colour = split_list(args.get("--colour-layers"));
    rules.data = split_list(args.get("--data-layers"));
    for (auto& c : rules.colour)
      for (auto& d : rules.data)
        if (c == d) throw UsageError("layer " + c + " is in both --colour-layers and --data-layers");
  }

  Loaded load(const Job& job) const {
    ReadOptions r = ro;
    r.depth_file = job.depth_file;
    Loaded L;
    L.pass = read_pass(job.in, r);
    if (L.pass.depth_source == job.in) L.raw_depth = L.pass.depth;
    return L;
  }

  // Renders and writes one frame; returns a one-line description.
  std::string render(const Job& job, Loaded&& L);

  // Starts building the OpenCL runtime the frames will use (unless --cpu).
  std::future<void> prewarm() const {
    return opt.path == RenderOptions::Path::Cpu ? std::future<void>() : prewarm_cl_runtime(opt.device);
  }

  RenderStats last_stats;
  int last_w = 0, last_h = 0;

 private:
  Camera resolve_camera(const RenderPass& pass, std::string* log) const;
  const Args& args;
  ReadOptions ro;
  RenderOptions opt;
  AovRules rules;
  bool from_file = true;
  std::string last_camera_log;
};

Camera FrameRenderer::resolve_camera(const RenderPass& pass, std::string* log) const {
  static const std::map<std::string, std::string> none;
  const auto& attrs = from_file ? pass.attributes : none;
  FileCamera fc = camera_from_attributes(attrs);
  std::vector<std::string> used;
  Camera cam;
  if (args.has("--focus-depth")) {
    cam.mode = Camera::Mode::Artist;
    cam.focus = args.number("--focus-depth", 0);
    cam.max_radius = args.number("--max-radius", 32);
    cam.artist_scale = args.number("--blur-scale", cam.max_radius * cam.focus);
  } else {
    auto pick = [&](const char* flag, double file_value, const char* what) {
      if (args.has(flag)) return args.number(flag, NAN);
      if (!std::isnan(file_value))
        for (auto& u : fc.used)
          if (u.rfind(what, 0) == 0) used.push_back(u);
      return file_value;
    };
    std::string u = args.get("--units", fc.units.empty() ? "m" : fc.units);
    cam.unit_mm = unit_mm(u);
    cam.focal_mm = pick("--focal-length", fc.focal_mm, "focal length ");
    // a field of view and a film width, but no focal length: f = (f / W) W
    if (std::isnan(cam.focal_mm) && !std::isnan(fc.focal_over_width)) {
      double w = args.has("--sensor-width") ? args.number("--sensor-width", NAN) : fc.sensor_width_mm;
      if (!std::isnan(w)) {
        cam.focal_mm = fc.focal_over_width * w;
        for (auto& s : fc.used)
          if (s.find("field of view") == 0 || s.find("focal length / film width") == 0) used.push_back(s);
        used.push_back("focal length " + std::to_string(cam.focal_mm) + " mm = (f / W) x sensor width");
      }
    }
    cam.fstop = pick("--f-stop", fc.fstop, "f-stop");
    double focus = fc.focus;
    if (!std::isnan(focus) && !std::isnan(fc.focus_unit_mm)) focus = focus * fc.focus_unit_mm / cam.unit_mm;
    cam.focus = pick("--focus-distance", focus, "focus distance");
    double sw = fc.sensor_width_mm;
    if (!args.has("--sensor-width") && std::isnan(sw) && !std::isnan(fc.focal_over_width) && !std::isnan(cam.focal_mm)) {
      sw = cam.focal_mm / fc.focal_over_width;
      for (auto& s : fc.used)
        if (s.find("field of view") == 0 || s.find("focal length / film width") == 0) used.push_back(s);
      used.push_back("sensor width " + std::to_string(sw) + " mm = focal length / (f / W)");
    }
    cam.sensor_width_mm = pick("--sensor-width", sw, "sensor width");
    if (std::isnan(cam.sensor_width_mm)) cam.sensor_width_mm = 36.0;
    cam.max_radius = args.number("--max-radius", 256);
    std::string missing;
    if (std::isnan(cam.focal_mm)) missing += " --focal-length";
    if (std::isnan(cam.fstop)) missing += " --f-stop";
    if (std::isnan(cam.focus)) missing += " --focus-distance";
    if (!missing.empty())
      throw UsageError("missing" + missing +
                       " (give the physical camera, or use artist mode: --focus-depth D --max-radius PX)");
  }
  cam.validate();
  if (log) {
    std::string s = "camera: " + cam.describe();
    if (!used.empty()) {
      s += "; from the file:";
      for (size_t i = 0; i < used.size(); ++i) s += (i ? ", " : " ") + used[i];
    }
    for (auto& n : fc.seen_not_used) s += "; seen, not used: " + n;
    *log = s;
  }
  return cam;
}

std::vector<float> crop(const std::vector<float>& v, int w, int nc, int cx, int cy, int cw, int ch) {
  std::vector<float> o((size_t)cw * ch * nc);
  for (int y = 0; y < ch; ++y)
    for (int x = 0; x < cw; ++x)
      for (int k = 0; k < nc; ++k) o[((size_t)y * cw + x) * nc + k] = v[((size_t)(y + cy) * w + x + cx) * nc + k];
  return o;
}

std::string FrameRenderer::render(const Job& job, Loaded&& L) {
  auto t0 = std::chrono::steady_clock::now();
  RenderPass& pass = L.pass;
  const std::string& in_path = job.in;
  log_verbose(in_path + ": " + std::to_string(pass.width) + "x" + std::to_string(pass.height) + " at " +
              std::to_string(pass.x0) + "," + std::to_string(pass.y0) + " in a " + std::to_string(pass.full_width) +
              "x" + std::to_string(pass.full_height) + " display window, colour " + pass.color_names[0] +
              ".., depth " + pass.depth_name + " from " + pass.depth_source);
  std::string camlog;
  Camera cam = resolve_camera(pass, &camlog);
  if (camlog != last_camera_log) log_info(camlog);
  else log_verbose(camlog);
  last_camera_log = camlog;

  auto file_attr = [&](const char* key) -> std::string {
    if (!from_file) return "";
    auto it = pass.attributes.find(key);
    return it == pass.attributes.end() ? "" : it->second;
  };
  std::string file_lens = file_attr(attr::kLens);
  Lens lens = lens_from_flags(args, file_lens.empty() ? nullptr : &file_lens, in_path);

  std::string dm = args.get("--depth-mode", file_attr(attr::kDepthMode).empty() ? "z" : file_attr(attr::kDepthMode));
  DepthMode mode = parse_depth_mode(dm);
  // distance -> planar z needs the focal length in pixels of the focused
  // camera: the sensor sits at the image distance v = f S / (S - f)
  double fx = 0;
  if (cam.mode == Camera::Mode::Physical) {
    double S = cam.focus * cam.unit_mm, v = cam.focal_mm * S / (S - cam.focal_mm);
    fx = v / cam.sensor_width_mm * pass.full_width;
  }
  if (pass.deep && mode == DepthMode::Inverse)
    throw Error(in_path + ": deep image: --depth-mode inverse is not supported (deep samples are ordered by Z, front to back)");
  // deep input: every sample's depth (the front one's is in `depth`, passed through as stored)
  DepthStats ds = convert_depth(pass.deep ? pass.deep_z : pass.depth, pass.width, pass.height, pass.x0, pass.y0,
                                pass.full_width, pass.full_height, pass.full_x, pass.full_y, mode, fx,
                                pass.deep ? &pass.deep_offset : nullptr);
  if (ds.invalid)
    log_warn(in_path + ": " + pass.depth_name + ": " + std::to_string(ds.invalid) +
             (pass.deep ? " deep samples" : " pixels") + " with NaN, zero or negative depth; treated as at infinity");

  log_verbose(cam.describe());
  FrameInput fi;
  fi.rgba = pass.rgba.data();
  fi.z = pass.depth.data();
  fi.width = pass.width;
  fi.height = pass.height;
  fi.offset_x = pass.x0 - pass.full_x;
  fi.offset_y = pass.y0 - pass.full_y;
  fi.full_width = pass.full_width;
  fi.full_height = pass.full_height;
  // deep input: the front surface and the one behind it (splat/deep.h)
  DeepPlanes deep;
  if (pass.deep) {
    deep = split_deep(pass.deep_offset, pass.deep_rgba, pass.deep_z, pass.width, pass.height, cam, pass.full_width);
    fi.rgba = deep.front_rgba.data();
    fi.z = deep.front_z.data();
    fi.behind_rgba = deep.behind_rgba.data();
    fi.behind_z = deep.behind_z.data();
    log_info(in_path + ": deep image: " + std::to_string(deep.samples) + " samples (up to " +
             std::to_string(deep.max_samples) + " in a pixel), " + std::to_string(deep.pixels_behind) +
             " pixels with a surface behind the front one; the hidden-background fill and depth-edge snapping are "
             "off (the samples are real)");
    if (deep.dropped)
      log_warn(in_path + ": deep image: " + std::to_string(deep.dropped) + " samples with NaN or Inf colour left out");
  }
  // colour layers to defocus?  Then the beauty guides every layer's render
  std::vector<AovLayer> layers;
  bool any_colour = false;
  if (ro.keep_extra) {
    layers = find_layers(pass, rules);
    for (auto& Ly : layers) any_colour |= Ly.kind == LayerKind::Colour;
  }
  RenderOptions fopt = opt;
  // the renderer's colour-dependent choices (depth-edge splits, fill caps) are
  // made on the beauty and applied linearly to every colour layer (the
  // beauty guides them), so the layers still add up to the beauty
  const bool guided = !args.has("--aov-independent");
  RenderStats st;
  // the beauty's particles guide every colour layer: prepared once, here
  GuideCache guide_cache;
  GuideCache* gc = guided && any_colour ? &guide_cache : nullptr;
  std::vector<float> out = render_frame(fi, cam, lens, fopt, &st, gc);
  if (st.invalid_color)
    log_warn(in_path + ": " + std::to_string(st.invalid_color) +
             " pixels with NaN or Inf colour; replaced by the mean of their valid neighbours before the blur");
  if (st.clamped)
    log_warn(in_path + ": " + std::to_string(st.clamped) + " pixels had a blur radius beyond --max-radius " +
             std::to_string((int)cam.max_radius) + " px and were clamped");

  const bool force_half = args.has("--half"), force_float = args.has("--float");
  auto out_half = [&](bool stored_half) { return force_half || (stored_half && !force_float); };
  const size_t npix = (size_t)pass.width * pass.height;

  // output: defocused colour under the input's names, then the depth and the other layers
  std::vector<Channel> chans(4);
  const char* def[4] = {"R", "G", "B", "A"};
  std::string pre = pass.color_names[0].substr(0, pass.color_names[0].size() - 1);
  for (int c = 0; c < 4; ++c) {
    chans[c].name = !pass.color_names[c].empty() ? pass.color_names[c] : pre + def[c];
    chans[c].half = out_half(pass.color_half[c] || (c == 3 && !pass.has_alpha && pass.color_half[0]));
    chans[c].part = pass.color_part;
    chans[c].data.resize(npix);
    for (size_t i = 0; i < npix; ++i) chans[c].data[i] = out[i * 4 + c];
  }
  std::string aov_colour, aov_data;
  if (ro.keep_extra) {
    if (!L.raw_depth.empty()) {
      Channel d;
      d.name = pass.depth_name;
      d.data = std::move(L.raw_depth);  // depth passes through as stored
      d.half = pass.depth_half;
      d.part = pass.depth_part;
      chans.push_back(std::move(d));
    }
    const bool drop_data = args.has("--drop-data");
    // colour layers: the layer's RGB with the beauty's alpha, the same depth,
    // camera and lens: the same particles, sprites and layer weights, so the
    // layers still add up to the beauty (docs/pipeline.md)
    std::vector<std::vector<float>> rendered(pass.extra.size());
    for (auto& Ly : layers) {
      std::string& list = Ly.kind == LayerKind::Colour ? aov_colour : aov_data;
      list += (list.empty() ? "" : ",") + Ly.name;
      log_verbose(in_path + ": layer " + Ly.name + ": " + (Ly.kind == LayerKind::Colour ? "colour" : "data") +
                  " (" + Ly.reason + ")" + (Ly.kind == LayerKind::Data && drop_data ? ", dropped" : ""));
      if (Ly.kind != LayerKind::Colour) continue;
      std::vector<float> rgba(npix * 4);
      const float* R = pass.extra[Ly.r].data.data();
      const float* G = pass.extra[Ly.g].data.data();
      const float* B = pass.extra[Ly.b].data.data();
      for (size_t i = 0; i < npix; ++i) {
        rgba[4 * i] = R[i];
        rgba[4 * i + 1] = G[i];
        rgba[4 * i + 2] = B[i];
        rgba[4 * i + 3] = pass.rgba[4 * i + 3];
      }
      FrameInput li = fi;
      li.rgba = rgba.data();
      if (guided) li.guide = pass.rgba.data();
      RenderStats lst;
      std::vector<float> lo = render_frame(li, cam, lens, fopt, &lst, gc);
      if (lst.invalid_color)
        log_warn(in_path + ": layer " + Ly.name + ": " + std::to_string(lst.invalid_color) +
                 " pixels with NaN or Inf colour (inpainted; the layers may no longer add up there)");
      int idx[4] = {Ly.r, Ly.g, Ly.b, Ly.a};
      for (int k = 0; k < 4; ++k) {
        if (idx[k] < 0) continue;
        auto& v = rendered[idx[k]];
        v.resize(npix);
        for (size_t i = 0; i < npix; ++i) v[i] = lo[4 * i + k];
      }
    }
    if (gc && gc->reused)
      log_verbose(in_path + ": the beauty's particles were prepared once and guided " + std::to_string(gc->reused) +
                  " colour layers");
    for (size_t e = 0; e < pass.extra.size(); ++e) {
      Channel& c = pass.extra[e];
      if (!rendered[e].empty()) {
        c.data = std::move(rendered[e]);
        c.half = out_half(c.half);
        chans.push_back(std::move(c));
      } else if (!drop_data) {
        chans.push_back(std::move(c));  // data: untouched, in its stored type
      }
    }
    // parts with a data window of their own: data, passed through in their parts
    if (!pass.other_window.empty() && !drop_data) {
      if (args.has("--single-part") || pass.parts.size() < 2)
        log_warn(in_path + ": " + std::to_string(pass.other_window.size()) +
                 " channels of parts with another data window are left out (--single-part)");
      else
        for (auto& c : pass.other_window) chans.push_back(std::move(c));
    }
  }

  // windows: the input's, or the part of the data window inside the display window
  int ow = pass.width, oh = pass.height, ox = pass.x0, oy = pass.y0;
  std::vector<float> preview_rgba;
  if (args.has("--crop-to-display")) {
    int x0 = std::max(pass.x0, pass.full_x), y0 = std::max(pass.y0, pass.full_y);
    int x1 = std::min(pass.x0 + pass.width, pass.full_x + pass.full_width);
    int y1 = std::min(pass.y0 + pass.height, pass.full_y + pass.full_height);
    if (x1 <= x0 || y1 <= y0) throw Error(in_path + ": --crop-to-display: the data window does not overlap the display window");
    int cx = x0 - pass.x0, cy = y0 - pass.y0;
    std::vector<Channel> kept;
    for (auto& c : chans) {
      if (!c.has_window) {
        c.data = crop(c.data, pass.width, 1, cx, cy, x1 - x0, y1 - y0);
      } else {  // its own window, cut to the display window
        int a0 = std::max(c.win_x, pass.full_x), b0 = std::max(c.win_y, pass.full_y);
        int a1 = std::min(c.win_x + c.win_w, pass.full_x + pass.full_width);
        int b1 = std::min(c.win_y + c.win_h, pass.full_y + pass.full_height);
        if (a1 <= a0 || b1 <= b0) {
          log_warn(in_path + ": " + c.name + ": its data window is outside the display window; left out");
          continue;
        }
        c.data = crop(c.data, c.win_w, 1, a0 - c.win_x, b0 - c.win_y, a1 - a0, b1 - b0);
        c.win_x = a0; c.win_y = b0; c.win_w = a1 - a0; c.win_h = b1 - b0;
      }
      kept.push_back(std::move(c));
    }
    chans = std::move(kept);
    if (!job.preview.empty()) preview_rgba = crop(out, pass.width, 4, cx, cy, x1 - x0, y1 - y0);
    ow = x1 - x0; oh = y1 - y0; ox = x0; oy = y0;
  }
  WriteOptions wo;
  std::string comp = args.get("--compression");
  if (comp.empty()) {
    comp = pass.compression.empty() ? "zip" : pass.compression;
    auto lv = pass.attributes.find("openexr:dwaCompressionLevel");
    if (comp.rfind("dwa", 0) == 0 && comp.find(':') == std::string::npos && lv != pass.attributes.end())
      comp += ":" + std::to_string((int)std::lround(std::strtod(lv->second.c_str(), nullptr)));
  }
  wo.compression = comp;
  wo.source = &pass;
  wo.set_origin = true;
  wo.x0 = ox;
  wo.y0 = oy;
  wo.multipart = pass.parts.size() > 1 && !args.has("--single-part");
  wo.attributes[attr::kVersion] = BOKEH_VERSION;
  wo.attributes[attr::kCamera] = cam.describe();
  wo.attributes[attr::kLens] = lens_to_json(lens);
  wo.attributes["bokeh:render_path"] = st.path;
  wo.attributes["bokeh:layers"] = std::to_string(st.layers);
  wo.attributes["bokeh:source"] = in_path;
  if (job.in_sequence) wo.attributes["bokeh:frame"] = std::to_string(job.frame);
  if (!aov_colour.empty()) wo.attributes["bokeh:aov_colour"] = aov_colour;
  if (!aov_data.empty()) wo.attributes["bokeh:aov_data"] = aov_data + (args.has("--drop-data") ? " (dropped)" : "");
  {
    size_t p = camlog.find("; from the file:");
    if (p != std::string::npos) wo.attributes["bokeh:camera_from_file"] = camlog.substr(p + 17);
  }
  write_exr_atomic(job.out, ow, oh, chans, wo);
  if (!job.preview.empty())
    write_preview(job.preview, ow, oh, preview_rgba.empty() ? out : preview_rgba,
                  (float)args.number("--preview-exposure", 0));
  last_stats = st;
  last_w = ow;
  last_h = oh;
  std::ostringstream o;
  o << job.out << " (" << ow << "x" << oh << ", " << st.path << ", " << st.layers << " layers, max radius "
    << (int)std::lround(st.max_radius) << " px";
  if (!aov_colour.empty()) o << ", colour layers " << aov_colour;
  o << ", " << (int)ms_since(t0) << " ms)";
  return o.str();
}

// Frames present on disk for a pattern (for a sequence without --frames).
std::vector<int> discover_frames(const FramePattern& p) {
  std::string dir = dir_of(p.prefix + "x");
  std::string pre = p.prefix.substr(p.prefix.find_last_of('/') == std::string::npos ? 0 : p.prefix.find_last_of('/') + 1);
  std::vector<int> frames;
  DIR* d = opendir(dir.c_str());
  if (!d) throw Error(p.text + ": directory " + dir + " cannot be read");
  while (dirent* e = readdir(d)) {
    std::string n = e->d_name;
    if (n.size() <= pre.size() + p.suffix.size() || n.compare(0, pre.size(), pre) != 0 ||
        n.compare(n.size() - p.suffix.size(), p.suffix.size(), p.suffix) != 0)
      continue;
    std::string mid = n.substr(pre.size(), n.size() - pre.size() - p.suffix.size());
    size_t k = mid[0] == '-' ? 1 : 0;
    if (k >= mid.size() || mid.size() - k < (size_t)std::max(1, p.padding)) continue;
    bool digits = true;
    for (size_t i = k; i < mid.size(); ++i) digits &= std::isdigit((unsigned char)mid[i]) != 0;
    if (!digits || mid.size() > 10) continue;
    int f = std::atoi(mid.c_str());
    if (p.format(f) == dir + "/" + n || p.format(f) == n) frames.push_back(f);
  }
  closedir(d);
  std::sort(frames.begin(), frames.end());
  if (frames.empty()) throw Error(p.text + ": no files match the pattern");
  // the full range, so that gaps are reported as missing
  std::vector<int> all;
  for (int f = frames.front(); f <= frames.back(); ++f) all.push_back(f);
  return all;
}

// Failed and missing frames are errors: printed even with --quiet.
void log_problem(const std::string& msg) {
  if (log_level() >= 1) log_info(msg);
  else std::fprintf(stderr, "%s\n", msg.c_str());
}

std::string hostname_str() {
  char h[256] = {0};
  if (gethostname(h, sizeof h - 1) != 0) return "unknown";
  return h;
}

std::string utc_now() {
  std::time_t t = std::time(nullptr);
  char b[64];
  std::strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&t));
  return b;
}

int run_sequence(const Args& args, FrameRenderer& fr, const FramePattern& in_p, int argc, char** argv) {
  FramePattern out_p = parse_pattern(args.get("--output"));
  if (!out_p.is_sequence)
    throw UsageError("-o " + out_p.text + ": a sequence needs an output pattern too (e.g. out.####.exr)");
  FramePattern depth_p = parse_pattern(args.get("--depth-file"));
  FramePattern prev_p = parse_pattern(args.get("--preview"));
  if (!prev_p.text.empty() && !prev_p.is_sequence)
    throw UsageError("--preview " + prev_p.text + ": a sequence needs a preview pattern (e.g. out.####.png)");
  std::vector<int> frames;
  if (args.has("--frames")) frames = parse_frames(args.get("--frames"));
  else if (in_p.is_sequence) frames = discover_frames(in_p);
  else frames = {0};
  if (args.has("--chunk-size") || args.has("--chunk-index")) {
    int cs = args.integer("--chunk-size", 0), ci = args.integer("--chunk-index", -1);
    if (cs < 1) throw UsageError("--chunk-size must be >= 1 (with --chunk-index I)");
    int nchunks = ((int)frames.size() + cs - 1) / cs;
    if (ci < 0 || ci >= nchunks)
      throw UsageError("--chunk-index " + std::to_string(ci) + ": must be in 0.." + std::to_string(nchunks - 1) +
                       " (" + std::to_string(frames.size()) + " frames in chunks of " + std::to_string(cs) + ")");
    frames = std::vector<int>(frames.begin() + (size_t)ci * cs,
                              frames.begin() + std::min(frames.size(), (size_t)(ci + 1) * cs));
  }
  if (access(dir_of(out_p.format(frames[0])).c_str(), W_OK) != 0)
    throw Error(out_p.text + ": output directory " + dir_of(out_p.format(frames[0])) + " does not exist or is not writable");

  // a self-contained log header: command, version, host, frames
  std::string cmdline;
  for (int i = 0; i < argc; ++i) cmdline += (i ? " " : "") + std::string(argv[i]);
  log_info("bokeh render " + std::string(BOKEH_VERSION) + " sequence: host " + hostname_str() + ", pid " +
           std::to_string(getpid()) + ", started " + utc_now());
  log_info("command: " + cmdline);
  {
    const char* job = getenv("SLURM_JOB_ID");
    const char* task = getenv("SLURM_ARRAY_TASK_ID");
    if (job || task)
      log_info(std::string("slurm: job ") + (job ? job : "?") + ", array task " + (task ? task : "-"));
  }
  log_info("frames: " + frames_to_string(frames) + " (" + std::to_string(frames.size()) + "), input " + in_p.text +
           ", output " + out_p.text);

  Summary sum;
  std::vector<Job> todo;
  std::vector<size_t> todo_at;  // index into sum.frames
  const bool skip = args.has("--skip-existing");
  for (int f : frames) {
    Job j;
    j.frame = f;
    j.in_sequence = true;
    j.in = in_p.format(f);
    j.out = out_p.format(f);
    j.depth_file = depth_p.text.empty() ? "" : depth_p.format(f);
    j.preview = prev_p.text.empty() ? "" : prev_p.format(f);
    FrameResult r;
    r.frame = f;
    r.input = j.in;
    r.output = j.out;
    if (skip && file_exists(j.out)) {
      r.status = FrameStatus::Skipped;
      r.message = "output exists";
      log_info("frame " + std::to_string(f) + ": skipped: " + j.out + " exists (--skip-existing)");
    } else if (!file_exists(j.in) || (!j.depth_file.empty() && !file_exists(j.depth_file))) {
      r.status = FrameStatus::Missing;
      std::string what = !file_exists(j.in) ? j.in : j.depth_file;
      r.message = what + ": file not found";
      log_problem("frame " + std::to_string(f) + ": MISSING: " + r.message);
    } else {
      todo.push_back(j);
      todo_at.push_back(sum.frames.size());
    }
    sum.frames.push_back(r);
  }
  auto t_all = std::chrono::steady_clock::now();
  std::vector<std::chrono::steady_clock::time_point> t_start(todo.size(), t_all);
  prefetch_loop<Loaded>(
      todo.size(), [&](size_t i) { return fr.load(todo[i]); },
      [&](size_t i, Loaded&& L) {
        auto t0 = std::chrono::steady_clock::now();
        std::string what = fr.render(todo[i], std::move(L));
        FrameResult& r = sum.frames[todo_at[i]];
        r.status = FrameStatus::Done;
        r.ms = ms_since(t0);
        log_info("frame " + std::to_string(todo[i].frame) + ": done: " + todo[i].in + " -> " + what);
      },
      [&](size_t i, const std::string& err) {
        FrameResult& r = sum.frames[todo_at[i]];
        r.status = FrameStatus::Failed;
        r.message = err;
        log_problem("frame " + std::to_string(todo[i].frame) + ": FAILED: " + err);
      });
  std::string line = sum.line();
  std::string sline = "bokeh render: summary: " + line + " in " + std::to_string((int)ms_since(t_all)) +
                      " ms, finished " + utc_now();
  if (sum.ok()) log_info(sline);
  else log_problem(sline);
  for (auto& r : sum.frames)
    if (r.status == FrameStatus::Failed || r.status == FrameStatus::Missing)
      log_problem("  " + std::string(status_name(r.status)) + " " + std::to_string(r.frame) + ": " + r.message);
  return sum.ok() ? 0 : 1;
}

}  // namespace

int cmd_render(int argc, char** argv) {
  std::vector<OptSpec> specs = {
      {"--output", "-o", "OUT.exr", "output EXR (written atomically; required); a pattern (out.####.exr) for a sequence"},
      {"--frames", "", "LIST", "frames of a sequence: 1001-1100, 1001-1100x2, 1001,1005,1010-1020 (default: those on disk)"},
      {"--skip-existing", "", "", "sequence: leave frames whose output exists alone (resume)"},
      {"--chunk-size", "", "N", "sequence: cut the frame list into chunks of N (a farm job array)"},
      {"--chunk-index", "", "I", "sequence: render chunk I (0-based) only, e.g. $SLURM_ARRAY_TASK_ID"},
      {"--focal-length", "", "MM", "lens focal length in mm"},
      {"--f-stop", "", "N", "f-number"},
      {"--focus-distance", "", "D", "focus distance, in --units"},
      {"--sensor-width", "", "MM", "sensor width in mm (default 36)"},
      {"--units", "", "m|cm|mm", "unit of depth and focus distance (default m)"},
      {"--focus-depth", "", "D", "artist mode: depth in focus (no physical camera)"},
      {"--max-radius", "", "PX", "largest sprite radius in px; in artist mode, the blur at infinity (default 256 / 32)"},
      {"--blur-scale", "", "K", "artist mode: R = K * |1/focus - 1/z| px (default: from --max-radius)"},
  };
  append_lens_specs(specs);
  std::vector<OptSpec> more = {
      {"--depth-channel", "", "NAME", "depth channel (default: Z, depth.Z, <layer>.Depth.Z, ...)"},
      {"--depth-file", "", "FILE", "read depth from a separate image (a pattern for a sequence)"},
      {"--depth-mode", "", "z|distance|inverse", "how depth is stored (default z: planar camera depth)"},
      {"--layer", "", "NAME", "beauty layer prefix, e.g. ViewLayer.Combined (default: discover)"},
      {"--colour-layers", "", "A,B", "layers to defocus like the beauty (overrides the name rule)"},
      {"--data-layers", "", "A,B", "layers to pass through untouched (overrides the name rule)"},
      {"--drop-data", "", "", "leave data layers (depth aside) out of the output"},
      {"--aov-independent", "", "", "let each colour layer make its own depth-edge and fill choices (layers then add up only approximately)"},
      {"--crop-to-display", "", "", "write only the part of the data window inside the display window"},
      {"--single-part", "", "", "write one part even when the input has several"},
      {"--cpu", "", "", "use the plain C++ path"},
      {"--opencl", "", "", "demand OpenCL: fail instead of falling back to the CPU path"},
      {"--device", "", "NAME", "OpenCL device (substring of platform/device name)"},
      {"--threads", "", "N", "CPU path threads (default: all cores)"},
      {"--layers", "", "N", "most depth layers (default 16; 1 = a plain sum, no occlusion)"},
      {"--layer-plan", "", "edges|radius", "edges: a layer boundary only where a depth edge needs one (default); radius: every boundary of the radius rule"},
      {"--exact", "", "", "evaluate every sprite pixel by pixel (O(R^2); the reference for the span path)"},
      {"--no-fill", "", "", "do not fill the background hidden behind nearer layers"},
      {"--soft-layers", "", "", "blend particles near a boundary of continuous depth into both layers (closes the layers' seams on a continuous surface; docs/renderer.md)"},
      {"--hard-layers", "", "", "each particle in exactly one depth layer (the default)"},
      {"--no-edge-snap", "", "", "keep depth-edge pixels (antialiased depth, highlight rims) where the depth puts them"},
      {"--detail", "", "PX", "draw a sprite at 1/2, 1/4 ... resolution where it keeps a radius of at least PX there (default 3; 0 = all at full resolution)"},
      {"--no-stamps", "", "", "draw every sprite band by band, not the sprites below 8 px from cached stamps"},
      {"--span-radius", "", "PX", "sprites of at least this radius take the span path (default 0.5: all but points)"},
      {"--half", "", "", "write the defocused colour as half float (default: as stored; data channels keep their type)"},
      {"--float", "", "", "write the defocused colour as float even where the input has half"},
      {"--compression", "", "NAME", "EXR compression (default: the input's, else zip)"},
      {"--drop-channels", "", "", "write only the defocused RGBA (default: pass other channels through)"},
      {"--no-camera-from-file", "", "", "ignore camera and lens attributes in the input header"},
      {"--preview", "", "OUT.png", "also write a tone-mapped sRGB preview (a pattern for a sequence)"},
      {"--preview-exposure", "", "STOPS", "exposure of the preview (default 0)"},
      {"--list-channels", "", "", "print the input's parts and channels and exit"},
      {"--runstats", "", "", "print timings and statistics"},
  };
  specs.insert(specs.end(), more.begin(), more.end());
  Args args("render",
            "bokeh render IN.exr -o OUT.exr (--focal-length MM --f-stop N --focus-distance D | --focus-depth D --max-radius PX) [options]\n"
            "       bokeh render shot.####.exr -o out.####.exr --frames 1001-1100 [--skip-existing] [options]\n"
            "IN.exr: flat (scanline or tiled, any parts) with colour and depth, or deep (deep scanline or deep tiled:\n"
            "R,G,B(,A),Z(,ZBack) per sample; the front surface and the one behind it are rendered, no fill)",
            specs,
            "bokeh render samples/pass.exr -o out.exr --focal-length 50 --f-stop 1.8 --focus-distance 2.5 --preset vintage --preview out.png");
  if (!args.start(argc, argv, 2)) return 0;
  if (args.positional().size() != 1)
    throw UsageError(args.positional().empty() ? "no input file (bokeh render IN.exr -o OUT.exr ...)"
                                               : "exactly one input file expected");
  const std::string in_path = args.positional()[0];
  FramePattern in_p = parse_pattern(in_path);
  const bool sequence = in_p.is_sequence || args.has("--frames");
  if (args.has("--frames") && !in_p.is_sequence)
    throw UsageError("--frames: the input " + in_path + " has no frame field (shot.####.exr, shot.%04d.exr, shot.@@@@.exr)");
  if (!sequence && (args.has("--skip-existing") || args.has("--chunk-size") || args.has("--chunk-index")))
    throw UsageError("--skip-existing, --chunk-size and --chunk-index are for sequences (shot.####.exr)");
  if (args.has("--list-channels")) {
    std::printf("%s", describe_channels(sequence ? in_p.format(args.has("--frames") ? parse_frames(args.get("--frames"))[0]
                                                                                   : discover_frames(in_p)[0])
                                                 : in_path).c_str());
    return 0;
  }
  const std::string out_path = args.get("--output");
  if (out_path.empty()) throw UsageError("-o OUT.exr is required");
  FrameRenderer fr(args);
  remove_temporaries_on_signal();
  // the OpenCL runtime is built while the first input is read and prepared
  std::future<void> cl_warm;
  auto warm_cl = [&] { cl_warm = fr.prewarm(); };
  if (sequence) {
    warm_cl();
    return run_sequence(args, fr, in_p, argc, argv);
  }

  if (access(dir_of(out_path).c_str(), W_OK) != 0)
    throw Error(out_path + ": output directory " + dir_of(out_path) + " does not exist or is not writable");
  std::string preview = args.get("--preview");
  if (!preview.empty() && access(dir_of(preview).c_str(), W_OK) != 0)
    throw Error(preview + ": preview directory " + dir_of(preview) + " does not exist or is not writable");
  warm_cl();
  auto t0 = std::chrono::steady_clock::now();
  Job job;
  job.in = in_path;
  job.out = out_path;
  job.preview = preview;
  job.depth_file = args.get("--depth-file");
  std::string what = fr.render(job, fr.load(job));
  double total = ms_since(t0);
  log_info("bokeh render: " + what);
  if (args.has("--runstats")) {
    const RenderStats& st = fr.last_stats;
    std::printf("prepare %.1f ms, normalise %.1f ms, coarse levels %.1f ms, gather %.1f ms, render %.1f ms, total %.1f ms\n",
                st.ms_prepare, st.ms_norm, st.ms_lod, st.ms_gather, st.ms_total, total);
    std::printf("hidden-background particles %ld, depth-edge pixels split %ld, NaN/Inf colour %ld, clamped %ld\n",
                st.hidden, st.snapped, st.invalid_color, st.clamped);
    if (st.behind) std::printf("deep: particles of the surface behind %ld\n", st.behind);
    std::printf("soft layer edges: %ld shares given to a neighbouring layer\n", st.soft);
    std::printf("layers: %d, upper bounds (px):", st.layers);
    for (float u : st.layer_upper) std::printf(" %.2f", u);
    std::printf("\ncoarsest level per layer (v: its sprites of radius >= 2^v x detail drawn at 1/2^v):");
    for (int v : st.layer_level) std::printf(" %d", v);
    std::printf(", merged particles %ld, highlights kept at full resolution %ld\n", st.lod_particles, st.lod_highlights);
  }
  return 0;
}

}  // namespace bokeh
