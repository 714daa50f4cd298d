// `bokeh compare`: runs methods (our renderer at several settings, external
// commands) on pinhole passes, measures them against references, and writes
// the report (docs/compare.md).  The CLI parses flags into CompareOptions;
// everything else lives here.
#pragma once
#include <map>
#include <string>
#include <vector>

#include "compare/metrics.h"

namespace bokeh::compare {

struct MethodSpec {
  std::string name;       // [A-Za-z0-9_.-]+, unique
  bool external = false;  // false: `bokeh render` with `args`; true: a /bin/sh command template
  std::string args;
};
// "NAME=ARGS" -> MethodSpec; throws bokeh::UsageError on a bad name or template.
MethodSpec parse_method(const std::string& spec, bool external);
// The methods used when none is given.
std::vector<MethodSpec> default_methods();
// The placeholders an external template may use.
const std::vector<std::string>& placeholder_names();
// Replaces {name} by shell-quoted values ({{ and }} are literal braces).
// Throws bokeh::Error naming a placeholder with no value.
std::string expand_template(const std::string& tmpl, const std::map<std::string, std::string>& values);

struct CompareOptions {
  std::string exe;                      // the bokeh executable (trace and render run through it)
  std::vector<std::string> scenes;      // scene files: traced, cached
  std::vector<std::pair<std::string, std::string>> pairs;  // (input EXR, reference EXR)
  std::vector<MethodSpec> methods;      // empty: default_methods()
  std::string render_args;              // appended to every render method before its own arguments
  std::string out_dir;
  std::string command_line;             // for the report

  // tracing (scene inputs)
  int spp = 64;
  int pinhole_aa = 8;                   // bokeh trace --pinhole-aa: N x N samples per pinhole pixel
  bool stratified = true;
  bool two_references = true;           // trace a second reference (seed + 1): the mean is the reference,
                                        // the difference measures its noise
  unsigned long long seed = 0;
  std::string trace_args;               // extra `bokeh trace` arguments (part of the cache key)
  std::string cache_dir;                // empty: $XDG_CACHE_HOME/bokeh/compare or ~/.cache/bokeh/compare
  bool no_cache = false;                // trace into the output folder, never reuse

  // running
  int repeat = 3;                       // time = median of this many runs
  int jobs = 1;
  double timeout_s = 300;
  std::map<std::string, double> camera; // explicit camera for pair inputs: focal_length, f_stop, focus_distance, sensor_width
  std::string units;                    // with the explicit camera

  // metrics and images
  BandOptions band;
  HighlightOptions highlights;
  int crops = 3;                        // worst-region crops per method
  int crop_size = 0;                    // 0: min(48, width / 4, height / 3)

  // stability sweep
  bool sweep = false;
  bool sweep_only = false;              // skip the comparison at the scenes' own settings
  std::vector<double> sweep_coc = {1, 2, 4, 8, 16, 32, 64, 128};  // max |sprite radius| over the frame, px
  std::vector<double> sweep_edge = {0, 1, 2, 4, 8};                // depth-edge blur sigma, px
  std::vector<double> sweep_noise = {0, 0.01, 0.03, 0.1, 0.3};     // relative depth noise sigma
  int sweep_repeat = 1;
  std::string sweep_metric = "rmse_tm";
  double fail_threshold = 0.05;         // a method fails where sweep_metric exceeds this
  double rise_factor = 2.0;             // ... and its error "rises" where it exceeds rise_factor x its first level's
  double rise_min = 0.005;              //     and by at least this much

  // report
  std::string python = "/usr/bin/python3";
  bool plots = true;
  bool strict = false;                  // exit 1 when a method or the plots failed
};

// Runs the comparison and writes the report. Returns the exit status: 0
// (also when some methods failed, unless strict), 1 on failures with strict.
// Throws bokeh::Error / UsageError for problems with the options themselves.
int run_compare(const CompareOptions& opt);

// The names of the metric columns (results.csv), in report order.
std::vector<std::string> metric_names();

// The embedded plotting script (src/compare/plot_report.py).
extern const char* const kPlotScript;

}  // namespace bokeh::compare
