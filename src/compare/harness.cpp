#include "compare/harness.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>
#include <sstream>
#include <thread>
#include <unistd.h>

#include "compare/process.h"
#include "compare/types.h"
#include "core/error.h"
#include "image/camera_attrs.h"
#include "image/pass.h"

namespace fs = std::filesystem;

namespace bokeh::compare {

// ---- methods -------------------------------------------------------------------

namespace {
bool valid_name(const std::string& n) {
  if (n.empty() || n.size() > 64) return false;
  for (char c : n)
    if (!(std::isalnum((unsigned char)c) || c == '_' || c == '-' || c == '.')) return false;
  return n[0] != '.';
}
}  // namespace

const std::vector<std::string>& placeholder_names() {
  static const std::vector<std::string> n = {"input",  "output",     "focal_length", "f_stop", "focus_distance",
                                             "sensor_width", "units", "width",  "height", "lens", "exe", "max_coc"};
  return n;
}

MethodSpec parse_method(const std::string& spec, bool external) {
  const char* flag = external ? "--external" : "--method";
  size_t eq = spec.find('=');
  if (eq == std::string::npos)
    throw UsageError(std::string(flag) + " \"" + spec + "\": expected NAME=" + (external ? "'CMD {input} {output}'" : "'RENDER ARGS'"));
  MethodSpec m;
  m.name = spec.substr(0, eq);
  m.args = spec.substr(eq + 1);
  m.external = external;
  if (!valid_name(m.name))
    throw UsageError(std::string(flag) + " \"" + m.name + "\": a name is 1-64 letters, digits, '_', '-' or '.'");
  if (external) {
    // every {name} must be known; {input} and {output} must appear
    std::set<std::string> seen;
    for (size_t i = 0; i < m.args.size(); ++i) {
      if (m.args[i] == '{' && i + 1 < m.args.size() && m.args[i + 1] == '{') { ++i; continue; }
      if (m.args[i] != '{') continue;
      size_t e = m.args.find('}', i);
      if (e == std::string::npos) throw UsageError(std::string(flag) + " " + m.name + ": unclosed '{' in the template");
      std::string p = m.args.substr(i + 1, e - i - 1);
      const auto& names = placeholder_names();
      if (std::find(names.begin(), names.end(), p) == names.end()) {
        std::string all;
        for (auto& n : names) all += (all.empty() ? "{" : ", {") + n + "}";
        throw UsageError(std::string(flag) + " " + m.name + ": unknown placeholder {" + p + "} (known: " + all + ")");
      }
      seen.insert(p);
      i = e;
    }
    if (!seen.count("input") || !seen.count("output"))
      throw UsageError(std::string(flag) + " " + m.name + ": the template must use {input} and {output}");
  } else {
    for (const auto& w : split_words(m.args))
      if (w == "-o" || w == "--output" || w.rfind("--output=", 0) == 0)
        throw UsageError(std::string(flag) + " " + m.name + ": the harness sets the output; leave out -o");
  }
  return m;
}

std::vector<MethodSpec> default_methods() {
  return {{"opencl", false, "--opencl"}, {"cpu", false, "--cpu"}, {"exact", false, "--exact"},
          {"layers2", false, "--layers 2"}, {"layers1", false, "--layers 1"}};
}

std::string expand_template(const std::string& t, const std::map<std::string, std::string>& values) {
  std::string o;
  for (size_t i = 0; i < t.size(); ++i) {
    if (t[i] == '{' && i + 1 < t.size() && t[i + 1] == '{') { o += '{'; ++i; continue; }
    if (t[i] == '}' && i + 1 < t.size() && t[i + 1] == '}') { o += '}'; ++i; continue; }
    if (t[i] != '{') { o += t[i]; continue; }
    size_t e = t.find('}', i);
    if (e == std::string::npos) throw Error("unclosed '{' in the template");
    std::string p = t.substr(i + 1, e - i - 1);
    auto it = values.find(p);
    if (it == values.end() || it->second.empty())
      throw Error("placeholder {" + p + "} has no value for this input (no camera in its header? give --focal-length etc.)");
    o += shell_quote(it->second);
    i = e;
  }
  return o;
}

// ---- helpers -------------------------------------------------------------------

namespace {

std::mutex g_log_mutex;
void say(const std::string& s) {
  std::lock_guard<std::mutex> l(g_log_mutex);
  log_info(s);
}
void warn(const std::string& s) {
  std::lock_guard<std::mutex> l(g_log_mutex);
  log_warn(s);
}

std::string num17(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}
std::string num6(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.6g", v);
  return b;
}

std::string stem(const std::string& p) {
  std::string s = fs::path(p).filename().string();
  for (const char* ext : {".json", ".exr", ".EXR"}) {
    size_t n = std::strlen(ext);
    if (s.size() > n && s.compare(s.size() - n, n, ext) == 0) return s.substr(0, s.size() - n);
  }
  return s;
}

std::string safe(const std::string& s) {
  std::string o;
  for (char c : s) o += (std::isalnum((unsigned char)c) || c == '_' || c == '-' || c == '.') ? c : '_';
  return o.empty() ? "x" : o;
}

double median(std::vector<double> v) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

std::string tail_of_file(const std::string& path, size_t lines) {
  std::ifstream f(path);
  std::vector<std::string> all;
  std::string l;
  while (std::getline(f, l))
    if (!l.empty() && l[0] != '$') all.push_back(l);
  std::string o;
  for (size_t i = all.size() > lines ? all.size() - lines : 0; i < all.size(); ++i) o += (o.empty() ? "" : " | ") + all[i];
  return o;
}

void append_line(const std::string& path, const std::string& line) {
  std::ofstream f(path, std::ios::app);
  f << line << "\n";
}

std::string joined(const std::vector<std::string>& argv) {
  std::string o;
  for (auto& a : argv) o += (o.empty() ? "" : " ") + shell_quote(a);
  return o;
}

// Runs `fn(i)` for i in [0, n) on at most `jobs` threads.
void parallel_for(int n, int jobs, const std::function<void(int)>& fn) {
  std::atomic<int> next{0};
  auto worker = [&] {
    for (int i; (i = next++) < n;) fn(i);
  };
  int t = std::max(1, std::min(jobs, n));
  if (t == 1) {
    worker();
    return;
  }
  std::vector<std::thread> th;
  for (int k = 0; k < t; ++k) th.emplace_back(worker);
  for (auto& x : th) x.join();
}

double unit_mm_of(const std::string& u) {
  if (u == "m") return 1000.0;
  if (u == "cm") return 10.0;
  if (u == "mm") return 1.0;
  return -1;
}

// ---- the trace cache ---------------------------------------------------------------

void referenced_files(const nlohmann::json& j, const fs::path& dir, std::vector<std::string>& out, int depth = 0) {
  if (depth > 32) return;
  if (j.is_object()) {
    for (auto it = j.begin(); it != j.end(); ++it) {
      if ((it.key() == "file" || it.key() == "lens_file") && it.value().is_string()) {
        fs::path p = dir / it.value().get<std::string>();
        out.push_back(p.lexically_normal().string());
        if (it.key() == "lens_file") {
          std::ifstream f(p);
          if (f) {
            try {
              nlohmann::json l = nlohmann::json::parse(f);
              referenced_files(l, p.parent_path(), out, depth + 1);
            } catch (...) {
            }
          }
        }
      } else {
        referenced_files(it.value(), dir, out, depth + 1);
      }
    }
  } else if (j.is_array()) {
    for (auto& e : j) referenced_files(e, dir, out, depth + 1);
  }
}

std::string default_cache_dir(const std::string& out_dir) {
  if (const char* x = std::getenv("XDG_CACHE_HOME"); x && *x) return std::string(x) + "/bokeh/compare";
  if (const char* h = std::getenv("HOME"); h && *h) return std::string(h) + "/.cache/bokeh/compare";
  return out_dir + "/work/cache";
}

struct TraceResult {
  std::string pinhole, reference, reference_b, entry, error;
  bool hit = false;
  double seconds = 0;
};

// Traces `scene` (pinhole + reference), or finds it in the cache. The key
// hashes the bokeh executable, the scene file, every file it references and
// the trace settings.
TraceResult trace_cached(const CompareOptions& opt, const std::string& cache_dir, const std::string& scene,
                         double fstop_override, bool want_pinhole) {
  TraceResult tr;
  std::vector<std::string> args = {opt.exe, "trace", scene, "--spp", std::to_string(opt.spp), "--seed",
                                   std::to_string(opt.seed), "--pinhole-aa", std::to_string(opt.pinhole_aa)};
  if (!opt.two_references) args.push_back("--variance");
  if (opt.stratified) args.push_back("--stratified");
  if (!std::isnan(fstop_override)) {
    args.push_back("--f-stop");
    args.push_back(num17(fstop_override));
  }
  for (auto& w : split_words(opt.trace_args)) args.push_back(w);

  Hasher h;
  std::ostringstream key;
  h.add("bokeh-compare-trace-v1");
  h.add_file(opt.exe);
  key << "executable " << opt.exe << "\n";
  h.add_file(scene);
  key << "scene " << scene << "\n";
  std::vector<std::string> refs;
  try {
    std::ifstream f(scene);
    nlohmann::json j = nlohmann::json::parse(f);
    referenced_files(j, fs::path(scene).parent_path(), refs);
  } catch (...) {
    // not JSON: bokeh trace will say so; the key still covers the bytes
  }
  std::sort(refs.begin(), refs.end());
  for (auto& r : refs) {
    bool ok = h.add_file(r);
    key << "file " << r << (ok ? "" : " (missing)") << "\n";
  }
  std::string settings;
  for (size_t i = 3; i < args.size(); ++i) settings += (settings.empty() ? "" : " ") + args[i];
  h.add(settings);
  h.add(want_pinhole ? "pinhole+reference" : "reference");
  h.add(opt.two_references ? "two references" : "one reference");
  key << "settings " << settings << (want_pinhole ? "" : " (reference only)")
      << (opt.two_references ? "; a second reference with seed + 1" : "") << "\n";

  fs::path entry = fs::path(cache_dir) / (safe(stem(scene)) + "-" + h.hex());
  tr.entry = entry.string();
  tr.pinhole = want_pinhole ? (entry / "pinhole.exr").string() : "";
  tr.reference = (entry / "reference.exr").string();
  tr.reference_b = opt.two_references ? (entry / "reference_b.exr").string() : "";
  auto complete = [&] {
    return (!want_pinhole || fs::exists(tr.pinhole)) && fs::exists(tr.reference) &&
           (tr.reference_b.empty() || fs::exists(tr.reference_b));
  };
  if (!opt.no_cache && complete()) {
    tr.hit = true;
    return tr;
  }
  std::error_code ec;
  fs::create_directories(cache_dir, ec);
  std::ostringstream tmpname;
  tmpname << ".tmp-" << h.hex() << "-" << getpid() << "-" << std::hash<std::thread::id>()(std::this_thread::get_id());
  fs::path tmp = fs::path(cache_dir) / tmpname.str();
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) {
    tr.error = "cannot create " + tmp.string() + ": " + ec.message();
    return tr;
  }
  std::vector<std::string> run = args;
  run.insert(run.begin() + 3, {"--reference", (tmp / "reference.exr").string()});
  if (want_pinhole) run.insert(run.begin() + 3, {"--pinhole", (tmp / "pinhole.exr").string()});
  std::string log = (tmp / "trace.log").string();
  append_line(log, "$ " + joined(run));
  { std::ofstream k(tmp / "key.txt"); k << key.str(); }
  ProcessResult pr = run_process(run, 0, log);
  tr.seconds = pr.wall_ms / 1000.0;
  if (pr.status == ProcessResult::Status::Ok && opt.two_references) {
    // the same reference with the next seed: their difference measures the noise
    std::vector<std::string> rb = args;
    rb[6] = std::to_string(opt.seed + 1);
    rb.insert(rb.begin() + 3, {"--reference", (tmp / "reference_b.exr").string()});
    append_line(log, "$ " + joined(rb));
    pr = run_process(rb, 0, log);
    tr.seconds += pr.wall_ms / 1000.0;
  }
  if (pr.status != ProcessResult::Status::Ok) {
    tr.error = "bokeh trace " + scene + ": " + describe(pr, 0) + ": " + tail_of_file(log, 3);
    fs::remove_all(tmp, ec);
    return tr;
  }
  if (opt.no_cache) {
    // use the traced files where they are (a folder under the output, removed never)
    fs::remove_all(entry, ec);
  }
  fs::rename(tmp, entry, ec);
  if (ec) {
    // another run finished the same entry first: use it
    fs::remove_all(tmp, ec);
    if (!complete()) tr.error = "cannot store the trace in " + entry.string();
  }
  return tr;
}

// ---- loading a case --------------------------------------------------------------------

void load_case(const CompareOptions& opt, CaseData& c, const CaseData* truth) {
  ReadOptions ro;
  ro.keep_extra = false;
  RenderPass pass = read_pass(c.input, ro);
  c.width = pass.width;
  c.height = pass.height;
  c.full_width = pass.full_width;
  for (auto& kv : pass.attributes)
    if (kv.first.rfind("bokeh:", 0) == 0) c.attrs[kv.first] = kv.second;
  auto attr_num = [&](const char* k) {
    auto it = c.attrs.find(k);
    return it == c.attrs.end() ? kNaN : std::strtod(it->second.c_str(), nullptr);
  };
  double f = attr_num(attr::kFocalLength), N = attr_num(attr::kFStop), S = attr_num(attr::kFocus),
         W = attr_num(attr::kSensorWidth);
  auto ov = [&](const char* k, double& v) {
    auto it = opt.camera.find(k);
    if (it != opt.camera.end()) v = it->second;
  };
  ov("focal_length", f);
  ov("f_stop", N);
  ov("focus_distance", S);
  ov("sensor_width", W);
  if (std::isnan(W)) W = 36.0;
  auto u = c.attrs.find(attr::kUnits);
  c.units = !opt.units.empty() ? opt.units : (u != c.attrs.end() && !u->second.empty() ? u->second : "m");
  c.has_camera = !std::isnan(f) && !std::isnan(N) && !std::isnan(S);
  if (c.has_camera) {
    c.cam.mode = Camera::Mode::Physical;
    c.cam.focal_mm = f;
    c.cam.fstop = N;
    c.cam.focus = S;
    c.cam.sensor_width_mm = W;
    c.cam.unit_mm = unit_mm_of(c.units);
    c.cam.max_radius = 256;  // bokeh render's default in physical mode
    if (c.cam.unit_mm <= 0) throw Error(c.input + ": units \"" + c.units + "\": must be m, cm or mm");
    c.cam.validate();
  }
  // depth: convert to planar z as bokeh render would
  auto dm = c.attrs.find(attr::kDepthMode);
  DepthMode mode = parse_depth_mode(dm != c.attrs.end() && !dm->second.empty() ? dm->second : "z");
  double fx = c.has_camera ? c.cam.focal_mm / c.cam.sensor_width_mm * pass.full_width : 0;
  convert_depth(pass.depth, pass.width, pass.height, pass.x0, pass.y0, pass.full_width, pass.full_height, pass.full_x,
                pass.full_y, mode, fx);
  c.pinhole = from_rgba(pass.rgba, pass.width, pass.height);
  sanitize(c.pinhole);
  c.z = truth ? truth->z : pass.depth;

  // the reference: any RGB(A) image of the same window (its depth is read from the input)
  ReadOptions rr;
  rr.depth_file = c.input;
  rr.keep_extra = true;
  RenderPass ref = read_pass(c.reference, rr);
  if (ref.width != c.width || ref.height != c.height)
    throw Error(c.reference + ": " + std::to_string(ref.width) + "x" + std::to_string(ref.height) +
                ", the input is " + std::to_string(c.width) + "x" + std::to_string(c.height));
  c.ref = from_rgba(ref.rgba, ref.width, ref.height);
  long bad = sanitize(c.ref);
  if (bad) warn(c.reference + ": " + std::to_string(bad) + " NaN/Inf samples, counted as 0");
  if (!c.reference_b.empty()) {
    // two references with different seeds: the mean is the reference, and half
    // their RMS difference is its noise (unbiased, whatever the sampling)
    ReadOptions rb = rr;
    rb.keep_extra = false;
    RenderPass r2 = read_pass(c.reference_b, rb);
    if (r2.width != c.width || r2.height != c.height) throw Error(c.reference_b + ": not the size of " + c.reference);
    Image b = from_rgba(r2.rgba, r2.width, r2.height);
    sanitize(b);
    Image ta = tonemap(c.ref), tb = tonemap(b);
    c.ref_noise_lin = 0.5 * rmse(c.ref, b);
    c.ref_noise_tm = 0.5 * rmse(ta, tb);
    for (size_t i = 0; i < c.ref.rgb.size(); ++i) c.ref.rgb[i] = 0.5f * (c.ref.rgb[i] + b.rgb[i]);
  }
  const std::vector<float>* var[3] = {nullptr, nullptr, nullptr};
  for (auto& e : ref.extra)
    for (int k = 0; k < 3; ++k)
      if (e.name == std::string("var.") + "RGB"[k]) var[k] = &e.data;
  if (c.reference_b.empty() && var[0] && var[1] && var[2]) {
    // the reference's own noise: the RMS standard error of its pixels, linear and
    // through the tone map (a central difference over +-1 standard error)
    double s = 0, st = 0;
    for (int k = 0; k < 3; ++k)
      for (size_t i = 0; i < c.ref.pixels(); ++i) {
        double v = (*var[k])[i];
        if (!std::isfinite(v) || v < 0) continue;
        s += v;
        float x = c.ref.rgb[i * 3 + k], sd = (float)std::sqrt(v);
        double d = 0.5 * (srgb_encode(x + sd) - srgb_encode(x - sd));
        st += d * d;
      }
    c.ref_noise_lin = std::sqrt(s / (3.0 * c.ref.pixels()));
    c.ref_noise_tm = std::sqrt(st / (3.0 * c.ref.pixels()));
  }

  // the regions
  const Camera* cam = c.has_camera ? &c.cam : nullptr;
  std::vector<uint8_t> band = edge_band(c.z, c.width, c.height, cam, c.full_width, opt.band, &c.edges);
  size_t nb = 0;
  for (auto b : band) nb += b;
  c.band_fraction = (double)nb / band.size();
  const Image& hl_source = truth ? truth->pinhole : c.pinhole;
  std::vector<Highlight> hl = find_highlights(hl_source, c.z, cam, c.full_width, opt.highlights);
  c.n_highlights = (int)hl.size();
  c.n_isolated = 0;
  for (auto& h : hl) c.n_isolated += h.isolated;
  if (cam) {
    Camera nc = c.cam;
    nc.max_radius = 1e30;
    double m = 0;
    for (float zz : c.z) m = std::max(m, std::fabs(nc.radius_px(zz, c.full_width)));
    c.max_coc = m;
  }
  c.ctx = std::make_unique<Context>(make_context(c.ref, std::move(band), std::move(hl)));

  // placeholders for external templates
  auto& p = c.placeholders;
  p["input"] = c.input;
  p["exe"] = opt.exe;
  p["width"] = std::to_string(c.width);
  p["height"] = std::to_string(c.height);
  p["units"] = c.units;
  if (c.has_camera) {
    p["focal_length"] = num17(c.cam.focal_mm);
    p["f_stop"] = num17(c.cam.fstop);
    p["focus_distance"] = num17(c.cam.focus);
    p["sensor_width"] = num17(c.cam.sensor_width_mm);
    p["max_coc"] = num6(c.max_coc);
  }
  auto ln = c.attrs.find(attr::kLens);
  if (ln != c.attrs.end() && !ln->second.empty()) {
    fs::path lp = fs::path(opt.out_dir) / "work" / "lenses" / (c.id + ".lens.json");
    std::error_code ec;
    fs::create_directories(lp.parent_path(), ec);
    std::ofstream(lp) << ln->second << "\n";
    p["lens"] = lp.string();
  }
}

// A copy of `base`'s input for a sweep variant: depth edges blurred (sigma
// px, in 1/z so that infinity mixes), relative Gaussian noise on z, or
// (axis "coc") the same pixels with another f-number in the header.  Written
// with the input's colour and header, depth as planar z.
void write_variant_input(const CaseData& base, const std::string& path, const std::string& axis, double level,
                         double fstop = kNaN) {
  ReadOptions ro;
  ro.keep_extra = false;
  RenderPass pass = read_pass(base.input, ro);
  const int w = pass.width, h = pass.height;
  std::vector<float> z = base.z;  // planar, converted
  if (axis == "edge" && level > 0) {
    cv::Mat inv(h, w, CV_64F);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        double v = z[(size_t)y * w + x];
        inv.at<double>(y, x) = std::isfinite(v) && v > 0 ? 1.0 / v : 0.0;
      }
    cv::Mat b;
    cv::GaussianBlur(inv, b, cv::Size(0, 0), level, level, cv::BORDER_REPLICATE);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        double v = b.at<double>(y, x);
        z[(size_t)y * w + x] = v > 0 ? (float)(1.0 / v) : std::numeric_limits<float>::infinity();
      }
  } else if (axis == "noise" && level > 0) {
    std::mt19937_64 rng(12345);
    std::normal_distribution<double> n(0.0, 1.0);
    for (auto& v : z) {
      double e = n(rng);
      if (std::isfinite(v)) v = (float)std::max(0.05 * v, v * (1.0 + level * e));
    }
  }
  std::vector<Channel> ch(5);
  const char* names[5] = {"R", "G", "B", "A", "Z"};
  for (int k = 0; k < 5; ++k) {
    ch[k].name = names[k];
    ch[k].data.resize((size_t)w * h);
  }
  for (size_t i = 0; i < (size_t)w * h; ++i) {
    for (int k = 0; k < 4; ++k) ch[k].data[i] = pass.rgba[i * 4 + k];
    ch[4].data[i] = z[i];
  }
  WriteOptions wo;
  wo.source = &pass;
  for (auto& kv : base.attrs) wo.attributes[kv.first] = kv.second;
  wo.attributes[attr::kDepthMode] = "z";
  if (!std::isnan(fstop)) wo.attributes[attr::kFStop] = num17(fstop);
  wo.attributes["bokeh:compare_variant"] = axis + "=" + num6(level);
  write_exr_atomic(path, w, h, ch, wo);
}

// ---- running one method on one case ------------------------------------------------------

void run_method(const CompareOptions& opt, const CaseData& c, const MethodSpec& m, RunRow& row, int repeat) {
  fs::path dir = fs::path(opt.out_dir) / "runs" / c.id / m.name;
  std::error_code ec;
  fs::create_directories(dir, ec);
  row.output = (dir / "out.exr").string();
  row.log = (dir / "log.txt").string();
  std::ofstream(row.log, std::ios::trunc).close();
  if (!c.error.empty()) {
    row.status = "input failed";
    row.message = c.error;
    return;
  }
  std::vector<std::string> argv;
  if (m.external) {
    auto values = c.placeholders;
    values["output"] = row.output;
    try {
      argv = {"/bin/sh", "-c", expand_template(m.args, values)};
    } catch (const Error& e) {
      row.status = "bad template";
      row.message = e.what();
      return;
    }
    row.command = argv[2];
  } else {
    argv = {opt.exe, "render", c.input, "-o", row.output, "--runstats"};
    static const std::pair<const char*, const char*> cam_flags[] = {{"focal_length", "--focal-length"},
                                                                   {"f_stop", "--f-stop"},
                                                                   {"focus_distance", "--focus-distance"},
                                                                   {"sensor_width", "--sensor-width"}};
    for (auto& cf : cam_flags) {
      auto it = opt.camera.find(cf.first);
      if (it != opt.camera.end()) {
        argv.push_back(cf.second);
        argv.push_back(num17(it->second));
      }
    }
    if (!opt.units.empty()) {
      argv.push_back("--units");
      argv.push_back(opt.units);
    }
    for (auto& w : split_words(opt.render_args)) argv.push_back(w);
    for (auto& w : split_words(m.args)) argv.push_back(w);
    row.command = joined(argv);
  }
  double rss = 0;
  for (int r = 0; r < repeat; ++r) {
    fs::remove(row.output, ec);
    append_line(row.log, "$ " + row.command);
    ProcessResult pr = run_process(argv, opt.timeout_s, row.log);
    rss = std::max(rss, pr.maxrss_kib / 1024.0);
    if (pr.status != ProcessResult::Status::Ok) {
      row.status = status_name(pr.status);
      row.message = describe(pr, opt.timeout_s) + (r ? " (run " + std::to_string(r + 1) + ")" : "");
      std::string t = tail_of_file(row.log, 3);
      if (!t.empty()) row.message += ": " + t;
      row.peak_rss_mib = rss;
      return;
    }
    if (!fs::exists(row.output)) {
      row.status = "no output";
      row.message = "exited 0 without writing " + row.output;
      return;
    }
    row.times_ms.push_back(pr.wall_ms);
  }
  row.peak_rss_mib = rss;
  row.time_ms = median(row.times_ms);
  row.time_min_ms = *std::min_element(row.times_ms.begin(), row.times_ms.end());
  row.time_max_ms = *std::max_element(row.times_ms.begin(), row.times_ms.end());
  // bokeh render --runstats: "prepare ... total X ms"
  {
    std::ifstream f(row.log);
    std::string l;
    while (std::getline(f, l))
      if (l.rfind("prepare ", 0) == 0) {
        size_t k = l.rfind("total ");
        if (k != std::string::npos) row.internal_ms.push_back(std::strtod(l.c_str() + k + 6, nullptr));
      }
    row.internal_time_ms = median(row.internal_ms);
  }
  try {
    ReadOptions ro;
    ro.depth_file = c.input;  // outputs need not carry depth
    ro.keep_extra = false;
    RenderPass o = read_pass(row.output, ro);
    if (o.width != c.width || o.height != c.height)
      throw Error(std::to_string(o.width) + "x" + std::to_string(o.height) + ", the reference is " +
                  std::to_string(c.width) + "x" + std::to_string(c.height));
    auto l = o.attributes.find("bokeh:layers");
    if (l != o.attributes.end()) row.layers = l->second;
    auto p = o.attributes.find("bokeh:render_path");
    if (p != o.attributes.end()) row.render_path = p->second;
    row.out = from_rgba(o.rgba, o.width, o.height);
  } catch (const Error& e) {
    row.status = "bad output";
    row.message = e.what();
    return;
  }
  row.nonfinite = sanitize(row.out);
  row.m = compute_metrics(*c.ctx, row.out);
  row.status = "ok";
  if (row.nonfinite) row.message = std::to_string(row.nonfinite) + " NaN/Inf samples counted as 0";
}

}  // namespace

// ---- the whole run ----------------------------------------------------------------------------

int run_compare(const CompareOptions& opt_in) {
  auto t_start = std::chrono::steady_clock::now();
  CompareOptions opt = opt_in;
  if (opt.exe.empty()) opt.exe = self_exe();
  if (opt.exe.empty() || access(opt.exe.c_str(), X_OK) != 0) throw Error("cannot find the bokeh executable (" + opt.exe + ")");
  if (opt.out_dir.empty()) throw UsageError("--out DIR is required");
  if (opt.scenes.empty() && opt.pairs.empty())
    throw UsageError("nothing to compare: give scene files (--scene S.json or positional) or --input IN.exr --reference REF.exr");
  if (opt.repeat < 1) throw UsageError("--repeat must be >= 1");
  if (opt.jobs < 1) throw UsageError("-j must be >= 1");
  if (opt.spp < 1) throw UsageError("--spp must be >= 1");
  std::error_code ec;
  fs::create_directories(opt.out_dir, ec);
  if (ec || access(opt.out_dir.c_str(), W_OK) != 0) throw Error(opt.out_dir + ": cannot create or write the output folder");
  opt.out_dir = fs::absolute(opt.out_dir).lexically_normal().string();
  for (auto& s : opt.scenes) {
    if (!fs::exists(s)) throw Error(s + ": file not found");
    s = fs::absolute(s).lexically_normal().string();
  }
  for (auto& p : opt.pairs) {
    for (auto* f : {&p.first, &p.second}) {
      if (!fs::exists(*f)) throw Error(*f + ": file not found");
      *f = fs::absolute(*f).lexically_normal().string();
    }
  }
  if (opt.methods.empty()) opt.methods = default_methods();
  {
    std::set<std::string> names;
    for (auto& m : opt.methods)
      if (!names.insert(m.name).second) throw UsageError("two methods are named \"" + m.name + "\"");
  }
  if (opt.jobs > 1)
    warn("-j " + std::to_string(opt.jobs) + ": methods run side by side, so their times include each other's load; "
         "use -j 1 for timings you report");
  const std::string cache_dir =
      opt.no_cache ? opt.out_dir + "/work/traces" : (opt.cache_dir.empty() ? default_cache_dir(opt.out_dir) : opt.cache_dir);

  // 1. base cases: scenes (traced) and pairs
  std::vector<std::unique_ptr<CaseData>> cases;
  std::set<std::string> ids;
  auto unique_id = [&](std::string id) {
    std::string u = id;
    for (int k = 2; ids.count(u); ++k) u = id + "_" + std::to_string(k);
    ids.insert(u);
    return u;
  };
  for (auto& s : opt.scenes) {
    auto c = std::make_unique<CaseData>();
    c->scene = stem(s);
    c->id = unique_id(safe(c->scene));
    c->scene_path = s;
    c->traced = true;
    c->run = !opt.sweep_only;
    cases.push_back(std::move(c));
  }
  for (auto& p : opt.pairs) {
    auto c = std::make_unique<CaseData>();
    c->scene = stem(p.first);
    c->id = unique_id(safe(c->scene));
    c->input = p.first;
    c->reference = p.second;
    c->run = !opt.sweep_only;
    cases.push_back(std::move(c));
  }
  const size_t n_base = cases.size();
  std::atomic<int> traced_done{0};
  int n_trace = (int)opt.scenes.size();
  if (n_trace) say("bokeh compare: preparing " + std::to_string(n_trace) + " scene(s) (cache " + cache_dir + ")");
  auto prepare = [&](CaseData& c, double fstop, const CaseData* truth) {
    if (c.traced) {
      const bool want_pinhole = c.base < 0;
      TraceResult tr = trace_cached(opt, cache_dir, c.scene_path, fstop, want_pinhole);
      c.cache_entry = tr.entry;
      c.cache_hit = tr.hit;
      c.trace_s = tr.seconds;
      if (!tr.error.empty()) {
        c.error = tr.error;
        warn(c.id + ": " + c.error);
        return;
      }
      c.reference = tr.reference;
      c.reference_b = tr.reference_b;
      if (want_pinhole) {
        c.input = tr.pinhole;
      } else {
        // the pinhole image does not depend on the f-number: the base's, with the new one in its header
        const CaseData& base = *cases[c.base];
        c.input = (fs::path(opt.out_dir) / "work" / "inputs" / (c.id + ".exr")).string();
        try {
          write_variant_input(base, c.input, "coc", c.level, fstop);
        } catch (const Error& e) {
          c.error = e.what();
          warn(c.id + ": " + c.error);
          return;
        }
      }
      char b[64];
      std::snprintf(b, sizeof b, "%.1f s", tr.seconds);
      say("  [" + std::to_string(++traced_done) + "] " + c.id + ": " + (tr.hit ? "cached" : std::string("traced in ") + b) +
          " (" + tr.entry + ")");
    }
    try {
      load_case(opt, c, truth);
    } catch (const Error& e) {
      c.error = e.what();
      warn(c.id + ": " + c.error);
    }
  };
  parallel_for((int)n_base, opt.jobs, [&](int i) { prepare(*cases[i], kNaN, nullptr); });

  // 2. sweep variants
  if (opt.sweep) {
    std::vector<std::unique_ptr<CaseData>> var;
    std::vector<double> var_fstop;
    for (size_t b = 0; b < n_base; ++b) {
      CaseData& base = *cases[b];
      auto add = [&](const std::string& axis, double level, double fstop) {
        auto c = std::make_unique<CaseData>();
        c->scene = base.scene;
        c->axis = axis;
        c->level = level;
        c->base = (int)b;
        c->scene_path = base.scene_path;
        c->id = unique_id(base.id + "__" + axis + safe(num6(level)));
        var.push_back(std::move(c));
        var_fstop.push_back(fstop);
      };
      if (!base.error.empty()) {
        warn(base.id + ": not swept (" + base.error + ")");
        continue;
      }
      if (base.traced && base.has_camera && base.max_coc > 0) {
        for (double L : opt.sweep_coc) add("coc", L, base.cam.fstop * base.max_coc / L);
      } else if (!opt.sweep_coc.empty()) {
        warn(base.id + ": no blur-size sweep (it needs a scene to re-trace and a camera)");
      }
      for (double L : opt.sweep_edge) add("edge", L, kNaN);
      for (double L : opt.sweep_noise) add("noise", L, kNaN);
    }
    say("bokeh compare: preparing " + std::to_string(var.size()) + " sweep variant(s)");
    fs::create_directories(fs::path(opt.out_dir) / "work" / "inputs", ec);
    parallel_for((int)var.size(), opt.jobs, [&](int i) {
      CaseData& c = *var[i];
      const CaseData& base = *cases[c.base];
      if (c.axis == "coc") {
        c.traced = true;
        prepare(c, var_fstop[i], nullptr);
      } else {
        c.reference = base.reference;
        c.reference_b = base.reference_b;
        c.input = (fs::path(opt.out_dir) / "work" / "inputs" / (c.id + ".exr")).string();
        try {
          write_variant_input(base, c.input, c.axis, c.level);
        } catch (const Error& e) {
          c.error = e.what();
          return;
        }
        prepare(c, kNaN, &base);
      }
    });
    for (auto& v : var) cases.push_back(std::move(v));
  }

  // 3. the methods on every case
  std::vector<RunRow> rows;
  for (size_t ci = 0; ci < cases.size(); ++ci) {
    if (!cases[ci]->run && cases[ci]->axis.empty()) continue;
    for (size_t mi = 0; mi < opt.methods.size(); ++mi) {
      RunRow r;
      r.case_idx = (int)ci;
      r.method_idx = (int)mi;
      rows.push_back(std::move(r));
    }
  }
  say("bokeh compare: " + std::to_string(rows.size()) + " run(s): " + std::to_string(opt.methods.size()) +
      " method(s) x " + std::to_string(rows.size() / std::max<size_t>(1, opt.methods.size())) + " input(s), -j " +
      std::to_string(opt.jobs));
  std::atomic<int> done{0};
  parallel_for((int)rows.size(), opt.jobs, [&](int i) {
    RunRow& r = rows[i];
    const CaseData& c = *cases[r.case_idx];
    const MethodSpec& m = opt.methods[r.method_idx];
    int rep = c.axis.empty() ? opt.repeat : opt.sweep_repeat;
    run_method(opt, c, m, r, rep);
    if (!c.axis.empty()) r.out = Image();  // sweep rows keep only their numbers
    std::ostringstream o;
    o << "  [" << ++done << "/" << rows.size() << "] " << c.id << " / " << m.name << ": " << r.status;
    if (r.ok()) {
      char b[160];
      std::snprintf(b, sizeof b, ", %.0f ms (median of %d), rmse_tm %.4f, psnr_tm %.1f dB, ssim %.4f", r.time_ms,
                    (int)r.times_ms.size(), r.m.rmse_tm, r.m.psnr_tm, r.m.ssim_tm);
      o << b;
    } else {
      o << " (" << r.message << ")";
    }
    say(o.str());
  });

  // 4. the report
  Report rep;
  rep.opt = &opt;
  rep.cases = &cases;
  rep.methods = &opt.methods;
  rep.rows = &rows;
  int n_bad = 0;
  for (auto& r : rows)
    if (!r.ok()) ++n_bad;
  if (n_bad)
    rep.warnings.push_back(std::to_string(n_bad) + " of " + std::to_string(rows.size()) +
                           " runs did not succeed; see the status column");
  for (auto& c : cases)
    if (!c->error.empty()) rep.warnings.push_back(c->id + ": " + c->error);
  if (opt.sweep) rep.fail = fail_table(rep);
  write_images(rep);
  rep.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  write_tables(rep);
  if (opt.plots) run_plots(rep);
  if (!rep.plot_status.empty()) {
    warn(rep.plot_status);
    rep.warnings.push_back(rep.plot_status);
  }
  write_html(rep);
  say("bokeh compare: " + opt.out_dir + "/report.html, results.csv, results.json" +
      (opt.sweep ? ", sweep.csv, where_methods_fail.csv" : "") + " (" + std::to_string((int)std::lround(rep.seconds)) +
      " s" + (n_bad ? ", " + std::to_string(n_bad) + " run(s) not ok" : "") + ")");
  if (opt.strict && (n_bad || !rep.plot_status.empty())) return 1;
  return 0;
}

}  // namespace bokeh::compare
