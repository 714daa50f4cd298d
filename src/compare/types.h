// The harness's internal records, shared by harness.cpp (running) and
// report.cpp (tables, images, charts, HTML).
#pragma once
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "compare/harness.h"
#include "compare/metrics.h"
#include "lens/lens.h"

namespace bokeh::compare {

// One input / reference pair: a scene at its own settings, a sweep variant,
// or a pair given on the command line.
struct CaseData {
  std::string id;           // file-safe, unique: "04_sharp_fg" or "04_sharp_fg__coc16"
  std::string scene;        // the scene's (or input's) name
  std::string axis;         // "" (the comparison proper), "coc", "edge" or "noise"
  double level = kNaN;
  bool run = true;          // false: prepared only as the base of sweep variants
  int base = -1;            // sweep variants: the case they derive from
  std::string scene_path, input, reference;
  std::string reference_b;  // a second reference (another seed), or empty
  std::string error;        // preparation failed: every method's row says so
  bool traced = false, cache_hit = false;
  std::string cache_entry;
  double trace_s = 0;

  int width = 0, height = 0, full_width = 0;
  bool has_camera = false;
  Camera cam;
  std::string units = "m";
  std::map<std::string, std::string> attrs;  // the input's bokeh:* header attributes
  Image pinhole, ref;
  std::vector<float> z;     // planar depth of the true geometry (for degraded inputs: the clean one)
  std::vector<uint8_t> edges;
  std::unique_ptr<Context> ctx;
  double max_coc = kNaN;    // max |signed sprite radius| over the frame, px
  double band_fraction = kNaN;
  int n_highlights = 0, n_isolated = 0;
  // The reference's noise (RMS over pixels and RGB): from two references, half
  // their RMS difference (the noise of their mean); from one, its var.*
  // channels if it has them (an overestimate for stratified samples, an
  // underestimate where few samples hit a light).
  double ref_noise_lin = kNaN;
  double ref_noise_tm = kNaN;   // the same on the tone-mapped images
  std::map<std::string, std::string> placeholders;
};

struct RunRow {
  int case_idx = 0, method_idx = 0;
  std::string status = "not run";  // ok, failed, crashed, timeout, no output, bad output, input failed, bad template
  std::string message;
  std::string command;             // as run (shell words)
  std::vector<double> times_ms, internal_ms;
  double time_ms = kNaN, time_min_ms = kNaN, time_max_ms = kNaN, internal_time_ms = kNaN;
  double peak_rss_mib = kNaN;
  Metrics m;
  long nonfinite = 0;
  std::string layers, render_path;
  std::string output, log;         // absolute paths
  Image out;                       // kept for the images of the comparison proper
  std::string img_output, img_err_tm, img_err_lin;  // paths relative to the output folder
  std::vector<std::string> img_crops;
  bool ok() const { return status == "ok"; }
};

struct FailRow {
  std::string axis, scene, method;
  std::vector<double> levels, values;
  std::vector<std::string> level_status;  // "ok" or the failure
  std::vector<double> lin_values, tm_values;  // linear and tone-mapped RMSE at each level (for noise_limited)
  std::vector<bool> noise_limited;        // RMSE below 2x (linear) and 2.5x (tone-mapped) the reference's noise
  std::string fails_at, rises_at;         // a level, or "" when not within the sweep
  std::string unclear_at;                 // the first noise-limited level above the threshold (before fails_at)
};

struct Report {
  const CompareOptions* opt = nullptr;
  std::vector<std::unique_ptr<CaseData>>* cases = nullptr;
  const std::vector<MethodSpec>* methods = nullptr;
  std::vector<RunRow>* rows = nullptr;
  std::vector<FailRow> fail;
  std::vector<std::string> warnings;
  std::string plot_status;  // "" = charts made
  struct Scales {
    double tm = 0;              // the tone-mapped error map's full scale
    double lin_lo = 0, lin_hi = 0;  // log10 range of the linear error map
  };
  std::map<int, Scales> scales;  // per case index
  double seconds = 0;
};

// report.cpp
std::vector<FailRow> fail_table(const Report& r);
void write_tables(Report& r);
void write_images(Report& r);
void run_plots(Report& r);
void write_html(Report& r);
std::string fmt(double v, int prec = 6);  // "inf", "" for NaN, %.{prec}g
// The numeric metric columns (name, getter), in report order.
struct MetricCol {
  const char* name;
  double (*get)(const RunRow&);
  bool higher_is_better;
  const char* help;
};
const std::vector<MetricCol>& metric_columns();

}  // namespace bokeh::compare
