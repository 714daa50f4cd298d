// The report: results.csv / results.json / sweep.csv / where_methods_fail.csv,
// error maps and crops, the charts (plot_report.py) and report.html.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>
#include <unistd.h>

#include "compare/process.h"
#include "compare/types.h"
#include "core/error.h"
#include "core/version.h"
#include "image/pass.h"

namespace fs = std::filesystem;

namespace bokeh::compare {

std::string fmt(double v, int prec) {
  if (std::isnan(v)) return "";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char b[64];
  std::snprintf(b, sizeof b, "%.*g", prec, v);
  return b;
}

const std::vector<MetricCol>& metric_columns() {
  static const std::vector<MetricCol> cols = {
      {"rmse_tm", [](const RunRow& r) { return r.m.rmse_tm; }, false, "RMSE, tone-mapped (clip to [0,1], sRGB)"},
      {"psnr_tm", [](const RunRow& r) { return r.m.psnr_tm; }, true, "PSNR, tone-mapped, peak 1 (dB)"},
      {"ssim_tm", [](const RunRow& r) { return r.m.ssim_tm; }, true, "SSIM of the tone-mapped luma"},
      {"rmse_lin", [](const RunRow& r) { return r.m.rmse_lin; }, false, "RMSE, linear HDR"},
      {"psnr_lin", [](const RunRow& r) { return r.m.psnr_lin; }, true, "PSNR, linear, peak = the reference's max (dB)"},
      {"band_rmse_tm", [](const RunRow& r) { return r.m.band_rmse_tm; }, false, "tone-mapped RMSE in the depth-edge band"},
      {"else_rmse_tm", [](const RunRow& r) { return r.m.else_rmse_tm; }, false, "tone-mapped RMSE outside the band"},
      {"band_rmse_lin", [](const RunRow& r) { return r.m.band_rmse_lin; }, false, "linear RMSE in the depth-edge band"},
      {"else_rmse_lin", [](const RunRow& r) { return r.m.else_rmse_lin; }, false, "linear RMSE outside the band"},
      {"hl_energy_err", [](const RunRow& r) { return r.m.hl_energy_err; }, false,
       "isolated highlights: mean |E - E_ref| / E_ref"},
      {"hl_centroid_err_px", [](const RunRow& r) { return r.m.hl_centroid_err; }, false,
       "isolated highlights: mean centroid offset (px)"},
      {"hl_radius_err", [](const RunRow& r) { return r.m.hl_radius_err; }, false,
       "isolated highlights: mean |r - r_ref| / r_ref (second-moment radius)"},
  };
  return cols;
}

std::vector<std::string> metric_names() {
  std::vector<std::string> n;
  for (auto& c : metric_columns()) n.push_back(c.name);
  return n;
}

namespace {

const MetricCol* metric_by_name(const std::string& n) {
  for (auto& c : metric_columns())
    if (n == c.name) return &c;
  return nullptr;
}

std::string csv_field(const std::string& s) {
  if (s.find_first_of(",\"\n") == std::string::npos) return s;
  std::string o = "\"";
  for (char c : s) o += c == '"' ? std::string("\"\"") : std::string(1, c);
  return o + "\"";
}

std::string html(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '<': o += "&lt;"; break;
      case '>': o += "&gt;"; break;
      case '&': o += "&amp;"; break;
      case '"': o += "&quot;"; break;
      default: o += c;
    }
  }
  return o;
}

std::string base64_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return "";
  std::string d((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  static const char* t = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string o;
  o.reserve((d.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < d.size(); i += 3) {
    unsigned v = ((unsigned char)d[i] << 16) | ((unsigned char)d[i + 1] << 8) | (unsigned char)d[i + 2];
    o += t[v >> 18];
    o += t[(v >> 12) & 63];
    o += t[(v >> 6) & 63];
    o += t[v & 63];
  }
  if (i < d.size()) {
    unsigned v = (unsigned char)d[i] << 16;
    if (i + 1 < d.size()) v |= (unsigned char)d[i + 1] << 8;
    o += t[v >> 18];
    o += t[(v >> 12) & 63];
    o += i + 1 < d.size() ? t[(v >> 6) & 63] : '=';
    o += '=';
  }
  return o;
}

std::string img_tag(const std::string& path, const std::string& alt, const std::string& cls = "") {
  std::string b = base64_file(path);
  if (b.empty()) return "<span class=missing>(" + html(alt) + ": no image)</span>";
  return "<img" + (cls.empty() ? "" : " class=\"" + cls + "\"") + " alt=\"" + html(alt) + "\" title=\"" + html(alt) +
         "\" src=\"data:image/png;base64," + b + "\">";
}

const MethodSpec& method_of(const Report& r, const RunRow& row) { return (*r.methods)[row.method_idx]; }
const CaseData& case_of(const Report& r, const RunRow& row) { return *(*r.cases)[row.case_idx]; }

// ---- images ----------------------------------------------------------------------

// matplotlib's "inferno", 9 stops (sRGB-encoded)
const float kInferno[9][3] = {{0.001462f, 0.000466f, 0.013866f}, {0.087411f, 0.044556f, 0.224813f},
                              {0.258234f, 0.038571f, 0.406485f}, {0.416331f, 0.090203f, 0.432943f},
                              {0.578304f, 0.148039f, 0.404411f}, {0.735683f, 0.215906f, 0.330245f},
                              {0.865006f, 0.316822f, 0.226055f}, {0.954506f, 0.468744f, 0.099874f},
                              {0.988362f, 0.998364f, 0.644924f}};

void colormap(float t, float* rgb_linear) {
  if (!(t > 0)) t = 0;
  if (t > 1) t = 1;
  float x = t * 8.f;
  int i = std::min(7, (int)x);
  float f = x - i;
  for (int c = 0; c < 3; ++c) rgb_linear[c] = srgb_decode(kInferno[i][c] * (1 - f) + kInferno[i + 1][c] * f);
}

// An RGBA buffer for write_preview (which clips and sRGB-encodes).
struct Canvas {
  int w, h;
  std::vector<float> rgba;
  Canvas(int w_, int h_, float grey) : w(w_), h(h_), rgba((size_t)w_ * h_ * 4, srgb_decode(grey)) {
    for (size_t i = 0; i < (size_t)w * h; ++i) rgba[i * 4 + 3] = 1;
  }
  void set(int x, int y, const float* rgb) {
    float* p = &rgba[((size_t)y * w + x) * 4];
    p[0] = rgb[0];
    p[1] = rgb[1];
    p[2] = rgb[2];
  }
};

std::vector<float> rgba_of(const Image& im) {
  std::vector<float> o(im.pixels() * 4, 1.f);
  for (size_t i = 0; i < im.pixels(); ++i)
    for (int c = 0; c < 3; ++c) o[i * 4 + c] = im.rgb[i * 3 + c];
  return o;
}

double percentile(std::vector<float> v, double q) {
  if (v.empty()) return 0;
  size_t k = std::min(v.size() - 1, (size_t)(q * (v.size() - 1)));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

void write_map(const std::string& path, const std::vector<float>& err, int w, int h, double lo, double hi, bool log) {
  Canvas cv(w, h, 0);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double e = err[(size_t)y * w + x];
      double t = log ? (std::log10(std::max(e, 1e-30)) - lo) / (hi - lo) : e / hi;
      float c[3];
      colormap((float)t, c);
      cv.set(x, y, c);
    }
  write_preview(path, w, h, cv.rgba);
}

}  // namespace

void write_images(Report& r) {
  const std::string out = r.opt->out_dir;
  for (size_t ci = 0; ci < r.cases->size(); ++ci) {
    CaseData& c = *(*r.cases)[ci];
    if (!c.axis.empty() || !c.run || !c.error.empty()) continue;
    std::vector<RunRow*> rows;
    for (auto& row : *r.rows)
      if (row.case_idx == (int)ci && row.ok()) rows.push_back(&row);
    const std::string rel = "images/" + c.id;
    std::error_code ec;
    fs::create_directories(out + "/" + rel, ec);
    try {
      write_preview(out + "/" + rel + "/reference.png", c.width, c.height, rgba_of(c.ref));
      write_preview(out + "/" + rel + "/input.png", c.width, c.height, rgba_of(c.pinhole));
      // the edge band over the reference, for checking the regions
      Canvas band(c.width, c.height, 0);
      for (size_t i = 0; i < c.ref.pixels(); ++i) {
        float tm[3];
        for (int k = 0; k < 3; ++k) tm[k] = srgb_encode(c.ref.rgb[i * 3 + k]) * 0.6f;
        if (c.ctx->band[i]) tm[0] = 0.4f + tm[0], tm[1] *= 0.5f, tm[2] *= 0.5f;
        if (c.edges[i]) tm[0] = tm[1] = tm[2] = 1.f;
        for (int k = 0; k < 3; ++k) tm[k] = srgb_decode(std::min(1.f, tm[k]));
        band.set((int)(i % c.width), (int)(i / c.width), tm);
      }
      for (auto& h : c.ctx->highlights) {  // highlight discs: ring pixels in cyan (isolated) or grey
        for (int a = 0; a < 360; a += 2) {
          int x = (int)std::floor(h.x + h.window * std::cos(a * M_PI / 180));
          int y = (int)std::floor(h.y + h.window * std::sin(a * M_PI / 180));
          if (x < 0 || y < 0 || x >= c.width || y >= c.height) continue;
          float col[3] = {0, h.isolated ? 1.f : 0.3f, h.isolated ? 1.f : 0.3f};
          band.set(x, y, col);
        }
      }
      write_preview(out + "/" + rel + "/regions.png", c.width, c.height, band.rgba);
    } catch (const Error& e) {
      r.warnings.push_back(c.id + ": " + e.what());
    }
    if (rows.empty()) continue;
    // shared scales, so that the maps of one scene compare: the median over the
    // methods of their 99.5th (tone-mapped) / 99.9th (linear) percentiles, so that
    // one bad method saturates instead of darkening everyone else's map
    std::vector<std::vector<float>> etm(rows.size()), elin(rows.size());
    std::vector<double> p_tm, p_lin;
    for (size_t k = 0; k < rows.size(); ++k) {
      etm[k] = abs_error_tm(c.ctx->reference_tm, tonemap(rows[k]->out));
      elin[k] = abs_error_lin(c.ref, rows[k]->out);
      p_tm.push_back(percentile(etm[k], 0.995));
      p_lin.push_back(std::log10(std::max(1e-6, percentile(elin[k], 0.999))));
    }
    std::sort(p_tm.begin(), p_tm.end());
    std::sort(p_lin.begin(), p_lin.end());
    Report::Scales sc;
    sc.tm = std::max(1e-3, p_tm[p_tm.size() / 2]);
    const double hi = p_lin[p_lin.size() / 2];
    sc.lin_hi = std::ceil(hi * 2) / 2;
    sc.lin_lo = sc.lin_hi - 4;
    r.scales[(int)ci] = sc;
    const int size = r.opt->crop_size > 0 ? r.opt->crop_size : std::max(8, std::min({48, c.width / 4, c.height / 3}));
    const int up = std::max(1, 144 / size);
    for (size_t k = 0; k < rows.size(); ++k) {
      RunRow& row = *rows[k];
      const std::string name = method_of(r, row).name;
      try {
        row.img_output = rel + "/" + name + ".png";
        write_preview(out + "/" + row.img_output, c.width, c.height, rgba_of(row.out));
        row.img_err_tm = rel + "/" + name + "_err_tm.png";
        write_map(out + "/" + row.img_err_tm, etm[k], c.width, c.height, 0, sc.tm, false);
        row.img_err_lin = rel + "/" + name + "_err_lin.png";
        write_map(out + "/" + row.img_err_lin, elin[k], c.width, c.height, sc.lin_lo, sc.lin_hi, true);
        auto wins = worst_windows(etm[k], c.width, c.height, size, r.opt->crops);
        for (size_t wi = 0; wi < wins.size(); ++wi) {
          const Window& w = wins[wi];
          const int pw = w.size * up, gap = 4;
          Canvas cv(3 * pw + 2 * gap, pw, 0.5f);
          for (int y = 0; y < pw; ++y)
            for (int x = 0; x < pw; ++x) {
              int sx = w.x + x / up, sy = w.y + y / up;
              float a[3], b[3], e[3];
              for (int ch = 0; ch < 3; ++ch) {
                a[ch] = std::min(1.f, std::max(0.f, c.ref.at(sx, sy)[ch]));
                b[ch] = std::min(1.f, std::max(0.f, row.out.at(sx, sy)[ch]));
              }
              colormap((float)(etm[k][(size_t)sy * c.width + sx] / sc.tm), e);
              cv.set(x, y, a);
              cv.set(pw + gap + x, y, b);
              cv.set(2 * (pw + gap) + x, y, e);
            }
          std::string p = rel + "/" + name + "_crop" + std::to_string(wi + 1) + ".png";
          write_preview(out + "/" + p, cv.w, cv.h, cv.rgba);
          row.img_crops.push_back(p + "#" + std::to_string(w.x) + "," + std::to_string(w.y) + "," +
                                  std::to_string(w.size));
        }
      } catch (const Error& e) {
        r.warnings.push_back(c.id + " / " + name + ": " + e.what());
      }
    }
  }
}

// ---- the "where methods fail" table ------------------------------------------------------

std::vector<FailRow> fail_table(const Report& r) {
  std::vector<FailRow> out;
  const MetricCol* mc = metric_by_name(r.opt->sweep_metric);
  if (!mc) mc = &metric_columns()[0];
  std::vector<std::string> scenes;
  for (auto& c : *r.cases)
    if (!c->axis.empty() && std::find(scenes.begin(), scenes.end(), c->scene) == scenes.end()) scenes.push_back(c->scene);
  for (const char* axis : {"coc", "edge", "noise"}) {
    for (size_t mi = 0; mi < r.methods->size(); ++mi) {
      std::vector<FailRow> per;
      for (auto& sc : scenes) {
        FailRow f;
        f.axis = axis;
        f.scene = sc;
        f.method = (*r.methods)[mi].name;
        std::vector<std::pair<double, const RunRow*>> pts;
        for (auto& row : *r.rows) {
          const CaseData& c = case_of(r, row);
          if (row.method_idx == (int)mi && c.axis == axis && c.scene == sc) pts.push_back({c.level, &row});
        }
        if (pts.empty()) continue;
        std::sort(pts.begin(), pts.end(), [](auto& a, auto& b) { return a.first < b.first; });
        for (auto& p : pts) {
          f.levels.push_back(p.first);
          f.values.push_back(p.second->ok() ? mc->get(*p.second) : kNaN);
          f.lin_values.push_back(p.second->ok() ? p.second->m.rmse_lin : kNaN);
          f.tm_values.push_back(p.second->ok() ? p.second->m.rmse_tm : kNaN);
          f.level_status.push_back(p.second->status);
        }
        per.push_back(std::move(f));
      }
      if (per.empty()) continue;
      // the mean over scenes, at the levels they share
      if (per.size() > 1) {
        FailRow all;
        all.axis = axis;
        all.scene = "all (mean)";
        all.method = (*r.methods)[mi].name;
        all.levels = per[0].levels;
        for (size_t li = 0; li < all.levels.size(); ++li) {
          double s = 0, sl = 0, st_ = 0;
          int n = 0;
          std::string st = "ok";
          for (auto& f : per) {
            auto it = std::find(f.levels.begin(), f.levels.end(), all.levels[li]);
            if (it == f.levels.end()) continue;
            size_t k = it - f.levels.begin();
            if (f.level_status[k] != "ok") st = f.level_status[k];
            else s += f.values[k], sl += f.lin_values[k], st_ += f.tm_values[k], ++n;
          }
          all.values.push_back(n && st == "ok" ? s / n : kNaN);
          all.lin_values.push_back(n && st == "ok" ? sl / n : kNaN);
          all.tm_values.push_back(n && st == "ok" ? st_ / n : kNaN);
          all.level_status.push_back(st);
        }
        per.insert(per.begin(), std::move(all));
      }
      // The reference's noise at each level. A level is noise-limited where the
      // method's linear RMSE is below 2x the reference's linear noise and its
      // tone-mapped RMSE below 2.5x the tone-mapped noise: then the error says more
      // about the reference than about the method. (Both: the linear noise is
      // dominated by highlights, and the tone-mapped estimate misses speckle, a
      // rare hit on a light clipping to 1.)
      const bool tm = mc->name == std::string("rmse_tm"), lin = mc->name == std::string("rmse_lin");
      auto noise_of = [&](const std::string& scene, double L, bool in_tm) {
        double v = 0;
        int cnt = 0;
        for (auto& c : *r.cases)
          if (c->axis == axis && c->level == L && (scene == "all (mean)" || c->scene == scene)) {
            double x = in_tm ? c->ref_noise_tm : c->ref_noise_lin;
            if (!std::isnan(x)) v += x, ++cnt;
          }
        return cnt ? v / cnt : kNaN;
      };
      auto noise_at = [&](const std::string& scene, double L) { return tm || lin ? noise_of(scene, L, tm) : kNaN; };
      if (mi == 0 && (tm || lin)) {
        for (auto& f : per) {
          FailRow n;
          n.axis = axis;
          n.scene = f.scene;
          n.method = "(reference noise)";
          n.levels = f.levels;
          for (double L : f.levels) {
            n.values.push_back(noise_at(f.scene, L));
            n.level_status.push_back("ok");
            n.noise_limited.push_back(false);
          }
          out.push_back(std::move(n));
        }
      }
      for (auto& f : per) {
        for (size_t k = 0; k < f.levels.size(); ++k) {
          double nl = noise_of(f.scene, f.levels[k], false), nt = noise_of(f.scene, f.levels[k], true);
          f.noise_limited.push_back(!std::isnan(nl) && !std::isnan(nt) && f.level_status[k] == "ok" &&
                                    f.lin_values[k] < 2 * nl && f.tm_values[k] < 2.5 * nt);
        }
        double v0 = f.values.empty() ? kNaN : f.values[0];
        for (size_t k = 0; k < f.levels.size(); ++k) {
          std::string L = fmt(f.levels[k]);
          if (f.fails_at.empty()) {
            if (f.level_status[k] != "ok") f.fails_at = L + " (" + f.level_status[k] + ")";
            else if (f.values[k] > r.opt->fail_threshold) {
              if (!f.noise_limited[k]) f.fails_at = L;
              else if (f.unclear_at.empty()) f.unclear_at = L;
            }
          }
          if (f.rises_at.empty() && !std::isnan(v0) && f.level_status[k] == "ok" && !f.noise_limited[k] &&
              f.values[k] > r.opt->rise_factor * v0 && f.values[k] - v0 > r.opt->rise_min)
            f.rises_at = L;
        }
        out.push_back(std::move(f));
      }
    }
  }
  return out;
}

// ---- tables --------------------------------------------------------------------------

namespace {

nlohmann::json num_json(double v) {
  if (std::isnan(v) || std::isinf(v)) return nullptr;
  return v;
}

nlohmann::json row_json(const Report& r, const RunRow& row) {
  const CaseData& c = case_of(r, row);
  const MethodSpec& m = method_of(r, row);
  nlohmann::json j;
  j["scene"] = c.scene;
  j["case"] = c.id;
  j["axis"] = c.axis;
  j["level"] = num_json(c.level);
  j["method"] = m.name;
  j["kind"] = m.external ? "external" : "render";
  j["args"] = m.args;
  j["command"] = row.command;
  j["status"] = row.status;
  j["message"] = row.message;
  j["time_ms"] = num_json(row.time_ms);
  j["time_ms_runs"] = row.times_ms;
  j["time_min_ms"] = num_json(row.time_min_ms);
  j["time_max_ms"] = num_json(row.time_max_ms);
  j["internal_ms"] = num_json(row.internal_time_ms);
  j["peak_rss_mib"] = num_json(row.peak_rss_mib);
  for (auto& mc : metric_columns()) {
    double v = mc.get(row);
    j[mc.name] = num_json(v);
    if (std::isinf(v)) j[std::string(mc.name) + "_infinite"] = true;
  }
  j["hl_count"] = row.m.hl_count;
  j["nonfinite"] = row.nonfinite;
  j["layers"] = row.layers;
  j["render_path"] = row.render_path;
  j["log"] = row.log;
  j["output"] = row.output;
  if (!row.img_err_tm.empty()) {
    j["images"] = {{"output", row.img_output}, {"error_tm", row.img_err_tm}, {"error_lin", row.img_err_lin},
                   {"crops", row.img_crops}};
  }
  nlohmann::json hl = nlohmann::json::array();
  for (auto& e : row.m.per_highlight) {
    const Highlight& h = c.ctx->highlights[e.index];
    hl.push_back({{"x", h.x}, {"y", h.y}, {"z", num_json(h.z)}, {"radius_px", h.radius_px}, {"window", h.window},
                  {"energy_ref", e.ref.energy}, {"energy", e.out.energy}, {"cx_ref", e.ref.cx}, {"cy_ref", e.ref.cy},
                  {"cx", e.out.cx}, {"cy", e.out.cy}, {"r_ref", e.ref.radius}, {"r", e.out.radius},
                  {"energy_err", e.energy_rel}, {"centroid_err_px", e.centroid_px}, {"radius_err", e.radius_rel}});
  }
  j["highlights"] = hl;
  return j;
}

void write_csv(const Report& r, const std::string& path, bool sweep) {
  std::ofstream f(path + ".tmp");
  f << "scene,case,axis,level,method,kind,status,message,time_ms,time_min_ms,time_max_ms,runs,internal_ms,peak_rss_mib";
  for (auto& mc : metric_columns()) f << "," << mc.name;
  f << ",hl_count,nonfinite,layers,max_coc_px,band_fraction,ref_noise_rmse_lin,ref_noise_rmse_tm,width,height,args\n";
  for (auto& row : *r.rows) {
    const CaseData& c = case_of(r, row);
    if (c.axis.empty() == sweep) continue;
    const MethodSpec& m = method_of(r, row);
    f << csv_field(c.scene) << "," << csv_field(c.id) << "," << c.axis << "," << fmt(c.level) << "," << m.name << ","
      << (m.external ? "external" : "render") << "," << csv_field(row.status) << "," << csv_field(row.message) << ","
      << fmt(row.time_ms) << "," << fmt(row.time_min_ms) << "," << fmt(row.time_max_ms) << "," << row.times_ms.size()
      << "," << fmt(row.internal_time_ms) << "," << fmt(row.peak_rss_mib, 4);
    for (auto& mc : metric_columns()) f << "," << fmt(mc.get(row));
    f << "," << row.m.hl_count << "," << row.nonfinite << "," << row.layers << "," << fmt(c.max_coc, 4) << ","
      << fmt(c.band_fraction, 4) << "," << fmt(c.ref_noise_lin) << "," << fmt(c.ref_noise_tm) << "," << c.width << "," << c.height << ","
      << csv_field(m.args) << "\n";
  }
  f.close();
  fs::rename(path + ".tmp", path);
}

}  // namespace

void write_tables(Report& r) {
  const std::string out = r.opt->out_dir;
  write_csv(r, out + "/results.csv", false);
  bool any_sweep = false;
  for (auto& c : *r.cases) any_sweep |= !c->axis.empty();
  if (any_sweep) write_csv(r, out + "/sweep.csv", true);

  nlohmann::json j;
  j["bokeh_version"] = BOKEH_VERSION;
  j["command"] = r.opt->command_line;
  j["seconds"] = r.seconds;
  j["host_threads"] = std::thread::hardware_concurrency();
  const CompareOptions& o = *r.opt;
  j["settings"] = {{"spp", o.spp}, {"stratified", o.stratified}, {"seed", o.seed}, {"trace_args", o.trace_args},
                   {"repeat", o.repeat}, {"jobs", o.jobs}, {"timeout_s", o.timeout_s},
                   {"render_args", o.render_args},
                   {"band_px", o.band.band_px}, {"edge_coc_jump_px", o.band.coc_jump_px},
                   {"edge_rel_depth_jump", o.band.rel_depth_jump}, {"highlight_threshold", o.highlights.threshold},
                   {"sweep_metric", o.sweep_metric}, {"fail_threshold", o.fail_threshold},
                   {"rise_factor", o.rise_factor}, {"rise_min", o.rise_min}, {"sweep_repeat", o.sweep_repeat}};
  j["methods"] = nlohmann::json::array();
  for (auto& m : *r.methods) j["methods"].push_back({{"name", m.name}, {"kind", m.external ? "external" : "render"}, {"args", m.args}});
  j["cases"] = nlohmann::json::array();
  for (auto& c : *r.cases) {
    nlohmann::json cj = {{"id", c->id}, {"scene", c->scene}, {"axis", c->axis}, {"level", num_json(c->level)},
                         {"run", c->run}, {"scene_file", c->scene_path}, {"input", c->input},
                         {"reference", c->reference}, {"reference_b", c->reference_b}, {"error", c->error}, {"cache_hit", c->cache_hit},
                         {"cache_entry", c->cache_entry}, {"trace_s", c->trace_s}, {"width", c->width},
                         {"height", c->height}, {"max_coc_px", num_json(c->max_coc)},
                         {"band_fraction", num_json(c->band_fraction)}, {"highlights", c->n_highlights},
                         {"isolated_highlights", c->n_isolated}, {"ref_noise_rmse_lin", num_json(c->ref_noise_lin)}, {"ref_noise_rmse_tm", num_json(c->ref_noise_tm)},
                         {"peak", c->ctx ? num_json(c->ctx->peak) : nlohmann::json(nullptr)}};
    if (c->has_camera)
      cj["camera"] = {{"focal_length_mm", c->cam.focal_mm}, {"f_stop", c->cam.fstop},
                      {"focus_distance", c->cam.focus}, {"sensor_width_mm", c->cam.sensor_width_mm},
                      {"units", c->units}};
    j["cases"].push_back(cj);
  }
  j["rows"] = nlohmann::json::array();
  for (auto& row : *r.rows) j["rows"].push_back(row_json(r, row));
  j["where_methods_fail"] = nlohmann::json::array();
  for (auto& f : r.fail) {
    nlohmann::json v = nlohmann::json::array();
    for (double x : f.values) v.push_back(num_json(x));
    j["where_methods_fail"].push_back({{"axis", f.axis}, {"scene", f.scene}, {"method", f.method},
                                       {"levels", f.levels}, {"values", v}, {"status", f.level_status},
                                       {"noise_limited", f.noise_limited},
                                       {"fails_at", f.fails_at}, {"unclear_at", f.unclear_at}, {"rises_at", f.rises_at}});
  }
  j["warnings"] = r.warnings;
  {
    std::ofstream f(out + "/results.json.tmp");
    f << j.dump(1) << "\n";
  }
  fs::rename(out + "/results.json.tmp", out + "/results.json");

  if (!r.fail.empty()) {
    std::ofstream f(out + "/where_methods_fail.csv.tmp");
    f << "axis,scene,method,metric,fail_threshold,fails_at,unclear_at,rises_at,levels,values,noise_limited_levels\n";
    for (auto& x : r.fail) {
      std::string lv, vv, nl;
      for (size_t k = 0; k < x.levels.size(); ++k) {
        lv += (k ? " " : "") + fmt(x.levels[k]);
        vv += (k ? " " : "") + (x.level_status[k] == "ok" ? fmt(x.values[k], 4) : x.level_status[k]);
        if (k < x.noise_limited.size() && x.noise_limited[k]) nl += (nl.empty() ? "" : " ") + fmt(x.levels[k]);
      }
      f << x.axis << "," << csv_field(x.scene) << "," << x.method << "," << r.opt->sweep_metric << ","
        << fmt(r.opt->fail_threshold) << "," << csv_field(x.fails_at.empty() ? "-" : x.fails_at) << ","
        << csv_field(x.unclear_at.empty() ? "-" : x.unclear_at) << "," << csv_field(x.rises_at.empty() ? "-" : x.rises_at) << "," << csv_field(lv) << "," << csv_field(vv) << ","
        << csv_field(nl) << "\n";
    }
    f.close();
    fs::rename(out + "/where_methods_fail.csv.tmp", out + "/where_methods_fail.csv");
  }
}

// ---- charts --------------------------------------------------------------------------

void run_plots(Report& r) {
  const std::string out = r.opt->out_dir;
  const std::string script = out + "/plot_report.py";
  {
    std::ofstream f(script);
    f << kPlotScript;
  }
  if (access(r.opt->python.c_str(), X_OK) != 0) {
    r.plot_status = "charts not made: " + r.opt->python + " is not an executable (install python3-matplotlib, or --python PATH)";
    return;
  }
  std::error_code ec;
  fs::create_directories(out + "/work/mpl", ec);
  const std::string log = out + "/work/plot.log";
  std::ofstream(log, std::ios::trunc).close();
  std::vector<std::string> argv = {"/usr/bin/env", "MPLBACKEND=Agg", "MPLCONFIGDIR=" + out + "/work/mpl", r.opt->python,
                                   script, out};
  ProcessResult pr = run_process(argv, 300, log);
  if (pr.status != ProcessResult::Status::Ok) {
    std::ifstream f(log);
    std::string all((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    if (all.size() > 600) all = "..." + all.substr(all.size() - 600);
    r.plot_status = "charts not made: " + r.opt->python + " " + script + ": " + describe(pr, 300) + ": " + all;
  }
}

// ---- HTML ------------------------------------------------------------------------------

namespace {

std::string cell(double v, int prec = 4) {
  std::string s = fmt(v, prec);
  return s.empty() ? "&ndash;" : s;
}

void results_table(std::ostream& h, const Report& r, const std::vector<const RunRow*>& rows, bool with_scene) {
  // best per metric (within the rows shown, per scene), marked
  h << "<table><tr>";
  if (with_scene) h << "<th>scene</th>";
  h << "<th>method</th><th>status</th><th title='median wall clock of the subprocess'>time ms</th>"
       "<th title='bokeh render --runstats total'>internal ms</th><th>peak MiB</th>";
  for (auto& mc : metric_columns()) h << "<th title=\"" << html(mc.help) << "\">" << mc.name << "</th>";
  h << "<th>hl n</th><th>layers</th></tr>\n";
  for (auto* row : rows) {
    const CaseData& c = case_of(r, *row);
    const MethodSpec& m = method_of(r, *row);
    h << "<tr>";
    if (with_scene) h << "<td>" << html(c.id) << "</td>";
    h << "<td title=\"" << html(row->command) << "\"><b>" << html(m.name) << "</b> <small>" << html(m.args)
      << "</small></td>";
    if (row->ok()) h << "<td class=ok>ok" << (row->message.empty() ? "" : " <small>(" + html(row->message) + ")</small>") << "</td>";
    else h << "<td class=bad title=\"" << html(row->message) << "\">" << html(row->status) << "<br><small>"
           << html(row->message.substr(0, 160)) << "</small></td>";
    h << "<td>" << cell(row->time_ms, 4) << "</td><td>" << cell(row->internal_time_ms, 4) << "</td><td>"
      << cell(row->peak_rss_mib, 4) << "</td>";
    for (auto& mc : metric_columns()) {
      double v = row->ok() ? mc.get(*row) : kNaN;
      bool best = row->ok() && !std::isnan(v);
      if (best)
        for (auto& o : *r.rows)
          if (o.case_idx == row->case_idx && o.ok()) {
            double w = mc.get(o);
            if (!std::isnan(w) && (mc.higher_is_better ? w > v : w < v)) best = false;
          }
      h << "<td" << (best ? " class=best" : "") << ">" << cell(v) << "</td>";
    }
    h << "<td>" << row->m.hl_count << "</td><td>" << html(row->layers) << "</td></tr>\n";
  }
  h << "</table>\n";
}

}  // namespace

void write_html(Report& r) {
  const std::string out = r.opt->out_dir;
  std::ostringstream h;
  h << "<!DOCTYPE html>\n<html><head><meta charset=utf-8><title>bokeh compare</title>\n<style>\n"
       "body{font-family:sans-serif;margin:1.5em;max-width:1600px;color:#222}\n"
       "table{border-collapse:collapse;font-size:12px;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 5px;"
       "text-align:right}th{background:#eee}td:first-child,td:nth-child(2){text-align:left}\n"
       ".noisy{color:#999;font-style:italic}.ok{color:#060}.bad{color:#b00;text-align:left}.best{background:#dfd;font-weight:bold}.fail{background:#fdd}"
       ".missing{color:#999}\nimg{image-rendering:pixelated;margin:2px}img.chart{max-width:100%;image-rendering:auto}\n"
       ".grid td{text-align:center;vertical-align:top;font-size:11px}\nsmall{color:#666}code{background:#f4f4f4}\n"
       ".warn{background:#fff3cd;padding:.5em;border:1px solid #e0c060}\n</style></head><body>\n";
  h << "<h1>bokeh compare</h1>\n<p><code>" << html(r.opt->command_line) << "</code><br>bokeh " << BOKEH_VERSION << ", "
    << std::thread::hardware_concurrency() << " hardware threads, -j " << r.opt->jobs << ", time = median of "
    << r.opt->repeat << " run(s)" << (r.fail.empty() ? "" : " (sweep: " + std::to_string(r.opt->sweep_repeat) + ")")
    << " (wall clock of the subprocess), " << cell(r.seconds, 3) << " s in all.</p>\n";
  if (!r.warnings.empty()) {
    h << "<div class=warn><b>Warnings</b><ul>";
    for (auto& w : r.warnings) h << "<li>" << html(w) << "</li>";
    h << "</ul></div>\n";
  }
  std::vector<const RunRow*> main_rows;
  for (auto& row : *r.rows)
    if (case_of(r, row).axis.empty()) main_rows.push_back(&row);

  if (!main_rows.empty()) {
    h << "<h2>Speed against accuracy</h2>\n<p>One point per method; the Pareto front (no other method is both "
         "faster and more accurate) is marked. Left: tone-mapped RMSE; right: linear RMSE (clipping hides "
         "highlight errors, so both are shown). The overall chart averages the error over the scenes and takes "
         "the geometric mean of the times.</p>\n";
    h << img_tag(out + "/charts/chart_overall.png", "error against time, all scenes", "chart") << "\n";
    h << "<h2>All results</h2>\n";
    results_table(h, r, main_rows, true);
  }

  for (size_t ci = 0; ci < r.cases->size(); ++ci) {
    const CaseData& c = *(*r.cases)[ci];
    if (!c.axis.empty() || !c.run) continue;
    h << "<h2 id=\"" << html(c.id) << "\">" << html(c.id) << "</h2>\n<p><small>input " << html(c.input)
      << "<br>reference " << html(c.reference) << (c.cache_hit ? " (cached)" : "") << "</small><br>";
    if (!c.error.empty()) {
      h << "<span class=bad>" << html(c.error) << "</span></p>\n";
      continue;
    }
    h << c.width << "x" << c.height << ", max sprite radius " << cell(c.max_coc, 3) << " px, edge band "
      << cell(100 * c.band_fraction, 3) << "% of the frame, " << c.n_highlights << " highlight(s) (" << c.n_isolated
      << " isolated), linear peak " << cell(c.ctx->peak, 4)
      << ", reference noise (RMS; from two seeds, or the reference's var.* channels): linear "
      << cell(c.ref_noise_lin, 3) << ", tone-mapped " << cell(c.ref_noise_tm, 3) << "</p>\n";
    h << img_tag(out + "/charts/chart_" + c.id + ".png", "error against time, " + c.id, "chart") << "\n";
    std::vector<const RunRow*> rows;
    for (auto* row : main_rows)
      if (row->case_idx == (int)ci) rows.push_back(row);
    results_table(h, r, rows, false);
    const std::string rel = out + "/images/" + c.id;
    auto sc = r.scales.find((int)ci);
    h << "<table class=grid><tr><td>reference<br>" << img_tag(rel + "/reference.png", "reference") << "</td><td>input (pinhole)<br>"
      << img_tag(rel + "/input.png", "pinhole input") << "</td><td>regions: edges white, band red, highlight discs cyan<br>"
      << img_tag(rel + "/regions.png", "regions") << "</td></tr></table>\n";
    if (sc != r.scales.end()) {
      h << "<p>Error maps: tone-mapped |error| (mean over RGB) from 0 to " << cell(sc->second.tm, 3)
        << " (black to yellow, inferno); linear luminance |error| on a log scale, 10^" << cell(sc->second.lin_lo, 3)
        << " to 10^" << cell(sc->second.lin_hi, 3) << ". Crops: the worst windows by tone-mapped error, "
           "reference | method | error.</p>\n<table class=grid>";
      for (auto* row : rows) {
        if (!row->ok()) continue;
        const std::string name = method_of(r, *row).name;
        h << "<tr><td><b>" << html(name) << "</b><br>" << img_tag(out + "/" + row->img_output, name) << "</td><td>tone-mapped error<br>"
          << img_tag(out + "/" + row->img_err_tm, name + " tone-mapped error") << "</td><td>linear error (log)<br>"
          << img_tag(out + "/" + row->img_err_lin, name + " linear error") << "</td><td>";
        for (auto& cp : row->img_crops) {
          std::string file = cp.substr(0, cp.find('#'));
          h << img_tag(out + "/" + file, name + " crop at " + cp.substr(cp.find('#') + 1)) << "<br>";
        }
        h << "</td></tr>\n";
      }
      h << "</table>\n";
    }
  }

  if (!r.fail.empty()) {
    h << "<h2>Stability sweep: where methods fail</h2>\n<p>Metric <code>" << html(r.opt->sweep_metric)
      << "</code>. <b>fails at</b>: the first level where it exceeds " << cell(r.opt->fail_threshold)
      << " (or the run did not succeed); <b>rises at</b>: the first level where it exceeds " << cell(r.opt->rise_factor)
      << " times its value at the first level, and by more than " << cell(r.opt->rise_min)
      << ". Grey italic: <i>noise-limited</i> levels, where the method's linear RMSE is below 2x the "
         "reference's own linear noise and its tone-mapped RMSE below 2.5x the tone-mapped noise (half the RMS "
         "difference of the two references; the first row of each axis shows it in the table's metric), so that the error says more about the reference than about the "
         "method. They neither fail nor rise; <b>unclear at</b> is the first of them above the threshold. Axes: <b>coc</b> = the largest sprite radius in the frame (px), set through the f-number and re-traced; "
         "<b>edge</b> = Gaussian blur of the input depth (sigma px, in 1/z) against the clean reference; "
         "<b>noise</b> = relative Gaussian noise on the input depth (sigma, z' = z (1 + sigma n)).</p>\n";
    for (const char* axis : {"coc", "edge", "noise"}) {
      std::vector<const FailRow*> fr;
      for (auto& f : r.fail)
        if (f.axis == axis) fr.push_back(&f);
      if (fr.empty()) continue;
      h << "<h3>" << axis << "</h3>\n" << img_tag(out + "/charts/sweep_" + axis + ".png", std::string("sweep ") + axis, "chart")
        << "\n<table><tr><th>method</th><th>scene</th>";
      for (double L : fr[0]->levels) h << "<th>" << cell(L) << "</th>";
      h << "<th>fails at</th><th title='first level above the threshold where the reference noise decides'>unclear at</th><th>rises at</th></tr>\n";
      for (auto* f : fr) {
        h << "<tr><td>" << html(f->method) << "</td><td>" << html(f->scene) << "</td>";
        for (size_t k = 0; k < f->values.size(); ++k) {
          bool bad = f->level_status[k] != "ok" || f->values[k] > r.opt->fail_threshold;
          bool noisy = k < f->noise_limited.size() && f->noise_limited[k];
          h << "<td" << (noisy ? " class=noisy" : bad ? " class=fail" : "") << ">"
            << (f->level_status[k] == "ok" ? cell(f->values[k]) : html(f->level_status[k])) << "</td>";
        }
        h << "<td>" << (f->fails_at.empty() ? "&ndash;" : html(f->fails_at)) << "</td><td>"
          << (f->unclear_at.empty() ? "&ndash;" : html(f->unclear_at)) << "</td><td>"
          << (f->rises_at.empty() ? "&ndash;" : html(f->rises_at)) << "</td></tr>\n";
      }
      h << "</table>\n";
    }
    std::vector<const RunRow*> sweep_rows;
    for (auto& row : *r.rows)
      if (!case_of(r, row).axis.empty()) sweep_rows.push_back(&row);
    h << "<details><summary>every sweep run (" << sweep_rows.size() << ")</summary>\n";
    results_table(h, r, sweep_rows, true);
    h << "</details>\n";
  }

  h << "<h2>Definitions</h2>\n<ul>"
       "<li><b>_tm</b>: on the tone-mapped image: clip to [0, 1], then the sRGB transfer function. <b>_lin</b>: on "
       "the linear HDR values. RMSE over R, G and B.</li>"
       "<li><b>psnr_lin</b> uses the reference's largest RGB value as the peak; <b>psnr_tm</b> uses 1. Identical "
       "images give inf (null in results.json, with <code>psnr_*_infinite: true</code>).</li>"
       "<li><b>ssim_tm</b>: SSIM (Gaussian window sigma 1.5, K1 0.01, K2 0.03) of the tone-mapped Rec. 709 luma, "
       "averaged over the frame.</li>"
       "<li><b>band</b>: pixels within " << cell(r.opt->band.band_px) << " px of an edge, an edge being a pair of "
       "4-neighbours in the input whose signed sprite radius differs by more than " << cell(r.opt->band.coc_jump_px)
    << " px (without a camera: whose depth differs by more than " << cell(100 * r.opt->band.rel_depth_jump)
    << "%). <b>else</b>: all other pixels.</li>"
       "<li><b>highlights</b>: connected components of input pixels with luminance above "
    << cell(r.opt->highlights.threshold) << "; each is measured in a disc of its sprite radius plus its own size plus "
    << cell(r.opt->highlights.margin_px) << " px, with the reference's median luminance on the ring outside the disc "
       "subtracted; discs that overlap another highlight's are not isolated and are left out. Energy = the sum, "
       "centroid and radius = first and second moments.</li>"
       "<li><b>time</b>: wall clock of the subprocess (start, read, render, write), median of the runs; "
       "<b>internal</b>: the render's own total from <code>--runstats</code>; <b>peak MiB</b>: ru_maxrss of the "
       "child from wait4, the largest of the runs.</li></ul>\n"
       "<p>Files: results.csv, results.json" << (r.fail.empty() ? "" : ", sweep.csv, where_methods_fail.csv")
    << ", charts/, images/, runs/ (each run's output and log). Regenerate the charts with <code>python3 "
    << html(out) << "/plot_report.py " << html(out) << "</code>.</p>\n</body></html>\n";
  std::ofstream f(out + "/report.html.tmp");
  f << h.str();
  f.close();
  fs::rename(out + "/report.html.tmp", out + "/report.html");
}

}  // namespace bokeh::compare
