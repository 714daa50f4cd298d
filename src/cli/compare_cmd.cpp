// `bokeh compare`: methods against references; speed against accuracy
// (docs/compare.md).  Flags become CompareOptions; src/compare does the rest.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <sstream>

#include "cli/args.h"
#include "compare/harness.h"
#include "compare/process.h"
#include "core/error.h"

namespace bokeh {

namespace {

std::vector<double> number_list(const std::string& flag, const std::string& s) {
  std::vector<double> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) {
    char* end = nullptr;
    double x = std::strtod(item.c_str(), &end);
    if (item.empty() || *end != '\0' || !std::isfinite(x) || x < 0)
      throw UsageError(flag + " = \"" + s + "\": must be a comma-separated list of numbers >= 0");
    v.push_back(x);
  }
  return v;
}

}  // namespace

int cmd_compare(int argc, char** argv) {
  std::vector<OptSpec> specs = {
      {"--scene", "", "SCENE.json", "a scene to trace (repeatable; scene files may also be given as arguments)"},
      {"--input", "", "IN.exr", "an input pass with depth from any renderer (repeatable, paired with --reference in order)"},
      {"--reference", "", "REF.exr", "the reference render of the matching --input"},
      {"--method", "", "NAME='ARGS'", "our renderer: bokeh render IN -o OUT ARGS (repeatable; default: opencl, cpu, exact, layers2, layers1)"},
      {"--external", "", "NAME='CMD'", "any command, a /bin/sh template with {input} {output} {focal_length} {f_stop} "
                                       "{focus_distance} {sensor_width} {units} {width} {height} {lens} {exe} {max_coc} (repeatable)"},
      {"--no-defaults", "", "", "no default methods when no --method is given (only the --external ones)"},
      {"--render-args", "", "'ARGS'", "added to every --method before its own arguments"},
      {"--out", "-o", "DIR", "report folder: report.html, results.csv, results.json, charts/, images/, runs/ (required)"},
      {"--spp", "", "N", "reference samples per pixel for scenes (default 64)"},
      {"--pinhole-aa", "", "N", "N x N samples per pinhole pixel (default 8; the input's own aliasing is an error every method inherits)"},
      {"--independent", "", "", "independent lens samples for the reference (default: stratified)"},
      {"--one-reference", "", "", "trace one reference, not two with seeds S and S+1 (half the tracing; no noise estimate but var.*)"},
      {"--seed", "", "S", "trace seed (default 0)"},
      {"--trace-args", "", "'ARGS'", "more bokeh trace arguments (lens flags...), part of the cache key"},
      {"--cache", "", "DIR", "trace cache (default $XDG_CACHE_HOME/bokeh/compare or ~/.cache/bokeh/compare)"},
      {"--no-cache", "", "", "always trace, into DIR/work/traces"},
      {"--repeat", "", "N", "runs per method; time = their median (default 3)"},
      {"--jobs", "-j", "N", "runs side by side (default 1: timings under load are not comparable)"},
      {"--timeout", "", "S", "seconds per run before it is killed and reported as timeout (default 300)"},
      {"--focal-length", "", "MM", "camera for inputs without bokeh:* header attributes (also given to every --method)"},
      {"--f-stop", "", "N", "  \"  f-number"},
      {"--focus-distance", "", "D", "  \"  focus distance, in --units"},
      {"--sensor-width", "", "MM", "  \"  sensor width (default 36)"},
      {"--units", "", "m|cm|mm", "  \"  unit of depth and focus distance (default: the header's, else m)"},
      {"--band", "", "PX", "edge band half-width (default 4)"},
      {"--edge-coc", "", "PX", "an edge: neighbours whose sprite radius differs by more than this (default 1)"},
      {"--edge-depth", "", "REL", "without a camera: neighbours whose depth differs by more than this fraction (default 0.1)"},
      {"--highlight-threshold", "", "Y", "highlights: input pixels with luminance above this (default 2)"},
      {"--crops", "", "N", "worst-region crops per method (default 3)"},
      {"--crop-size", "", "PX", "crop size (default min(48, width/4, height/3))"},
      {"--sweep", "", "", "also run the stability sweep (blur size, depth-edge sharpness, depth noise)"},
      {"--sweep-only", "", "", "run only the sweep"},
      {"--sweep-coc", "", "LIST", "largest sprite radius levels, px (default 1,2,4,8,16,32,64,128; empty: skip)"},
      {"--sweep-edge", "", "LIST", "depth-edge blur sigmas, px (default 0,1,2,4,8)"},
      {"--sweep-noise", "", "LIST", "relative depth noise sigmas (default 0,0.01,0.03,0.1,0.3)"},
      {"--sweep-repeat", "", "N", "runs per sweep point (default 1)"},
      {"--sweep-metric", "", "NAME", "metric of the where-methods-fail table (default rmse_tm)"},
      {"--fail-threshold", "", "X", "a method fails where the metric exceeds this (default 0.05)"},
      {"--rise-factor", "", "X", "its error rises where it exceeds X times its first level's (default 2) ..."},
      {"--rise-min", "", "X", "... and by more than this (default 0.005)"},
      {"--python", "", "PATH", "python with matplotlib for the charts (default /usr/bin/python3)"},
      {"--no-plots", "", "", "skip the charts"},
      {"--strict", "", "", "exit 1 when a run or the charts failed (default: report it and exit 0)"},
  };
  const std::set<std::string> repeatable = {"--scene", "--input", "--reference", "--method", "--external"};
  Args args("compare",
            "bokeh compare [SCENE.json ...] [--input IN.exr --reference REF.exr ...] --out DIR "
            "[--method NAME='ARGS' ...] [--external NAME='CMD {input} {output}' ...] [--sweep] [options]",
            specs,
            "bokeh compare samples/scenes/01_point_lights.json samples/scenes/04_sharp_fg_over_blurred_bg.json "
            "--out report \\\n      --method default='' --method layers1='--layers 1' --method cpu='--cpu' "
            "--external copy='cp {input} {output}'\n"
            "  bokeh compare --input shot.exr --reference shot_cycles.exr --out report --focal-length 50 --f-stop 2 "
            "--focus-distance 3\n"
            "  bokeh compare samples/scenes/0[134]*.json --out sweep --sweep-only --spp 64");

  // the repeatable options first (Args keeps one value per option)
  std::vector<std::pair<std::string, std::string>> rep;
  std::vector<char*> rest = {argv[0], argv[1]};
  for (int i = 2; i < argc; ++i) {
    std::string a = argv[i];
    std::string name = a, val;
    bool inline_val = false;
    size_t eq = a.find('=');
    if (a.rfind("--", 0) == 0 && eq != std::string::npos) {
      name = a.substr(0, eq);
      val = a.substr(eq + 1);
      inline_val = true;
    }
    if (repeatable.count(name)) {
      if (!inline_val) {
        if (i + 1 >= argc) throw UsageError(name + " needs a value");
        val = argv[++i];
      }
      rep.push_back({name, val});
      continue;
    }
    rest.push_back(argv[i]);
    // skip the value of any other option that takes one, whatever it looks like
    if (!inline_val)
      for (auto& s : specs)
        if ((s.name == a || (!s.alias.empty() && s.alias == a)) && !s.value.empty() && i + 1 < argc) {
          rest.push_back(argv[++i]);
          break;
        }
  }
  if (!args.start((int)rest.size(), rest.data(), 2)) return 0;

  compare::CompareOptions o;
  o.exe = compare::self_exe();
  std::ostringstream cl;
  cl << "bokeh";
  for (int i = 1; i < argc; ++i) cl << " " << compare::shell_quote(argv[i]);
  o.command_line = cl.str();
  std::vector<std::string> inputs, refs;
  for (auto& kv : rep) {
    if (kv.first == "--scene") o.scenes.push_back(kv.second);
    else if (kv.first == "--input") inputs.push_back(kv.second);
    else if (kv.first == "--reference") refs.push_back(kv.second);
    else if (kv.first == "--method") o.methods.push_back(compare::parse_method(kv.second, false));
    else if (kv.first == "--external") o.methods.push_back(compare::parse_method(kv.second, true));
  }
  for (auto& p : args.positional()) o.scenes.push_back(p);
  if (inputs.size() != refs.size())
    throw UsageError(std::to_string(inputs.size()) + " --input and " + std::to_string(refs.size()) +
                     " --reference: give them in pairs");
  for (size_t i = 0; i < inputs.size(); ++i) o.pairs.push_back({inputs[i], refs[i]});
  bool any_render = false;
  for (auto& m : o.methods) any_render |= !m.external;
  if (!any_render && !args.has("--no-defaults")) {
    auto d = compare::default_methods();
    o.methods.insert(o.methods.begin(), d.begin(), d.end());
  }
  if (o.methods.empty()) throw UsageError("no methods: --no-defaults needs --external or --method");

  o.render_args = args.get("--render-args");
  o.out_dir = args.get("--out");
  if (o.out_dir.empty()) throw UsageError("--out DIR is required");
  o.spp = args.integer("--spp", 64);
  o.stratified = !args.has("--independent");
  o.two_references = !args.has("--one-reference");
  o.pinhole_aa = args.integer("--pinhole-aa", 8);
  if (o.pinhole_aa < 1 || o.pinhole_aa > 64) throw UsageError("--pinhole-aa must be in 1..64");
  {
    std::string s = args.get("--seed", "0");
    char* end = nullptr;
    o.seed = std::strtoull(s.c_str(), &end, 10);
    if (s.empty() || *end != '\0' || s[0] == '-') throw UsageError("--seed = \"" + s + "\": must be an integer >= 0");
  }
  o.trace_args = args.get("--trace-args");
  o.cache_dir = args.get("--cache");
  o.no_cache = args.has("--no-cache");
  o.repeat = args.integer("--repeat", 3);
  o.jobs = args.integer("--jobs", 1);
  o.timeout_s = args.number("--timeout", 300);
  if (!(o.timeout_s > 0)) throw UsageError("--timeout must be > 0");
  for (auto& f : {std::pair<const char*, const char*>{"--focal-length", "focal_length"}, {"--f-stop", "f_stop"},
                  {"--focus-distance", "focus_distance"}, {"--sensor-width", "sensor_width"}})
    if (args.has(f.first)) {
      double v = args.number(f.first, 0);
      if (!(v > 0)) throw UsageError(std::string(f.first) + " must be > 0");
      o.camera[f.second] = v;
    }
  o.units = args.get("--units");
  if (!o.units.empty() && o.units != "m" && o.units != "cm" && o.units != "mm")
    throw UsageError("--units = \"" + o.units + "\": must be m, cm or mm");
  o.band.band_px = args.number("--band", 4);
  o.band.coc_jump_px = args.number("--edge-coc", 1);
  o.band.rel_depth_jump = args.number("--edge-depth", 0.1);
  o.highlights.threshold = args.number("--highlight-threshold", 2);
  o.crops = args.integer("--crops", 3);
  o.crop_size = args.integer("--crop-size", 0);
  o.sweep = args.has("--sweep") || args.has("--sweep-only");
  o.sweep_only = args.has("--sweep-only");
  if (args.has("--sweep-coc")) o.sweep_coc = args.get("--sweep-coc").empty() ? std::vector<double>{} : number_list("--sweep-coc", args.get("--sweep-coc"));
  if (args.has("--sweep-edge")) o.sweep_edge = args.get("--sweep-edge").empty() ? std::vector<double>{} : number_list("--sweep-edge", args.get("--sweep-edge"));
  if (args.has("--sweep-noise")) o.sweep_noise = args.get("--sweep-noise").empty() ? std::vector<double>{} : number_list("--sweep-noise", args.get("--sweep-noise"));
  for (double c : o.sweep_coc)
    if (!(c > 0)) throw UsageError("--sweep-coc: radii must be > 0");
  o.sweep_repeat = args.integer("--sweep-repeat", 1);
  if (o.sweep_repeat < 1) throw UsageError("--sweep-repeat must be >= 1");
  o.sweep_metric = args.get("--sweep-metric", "rmse_tm");
  {
    bool known = false;
    std::string all;
    for (auto& c : compare::metric_names()) {
      known |= c == o.sweep_metric;
      all += (all.empty() ? "" : ", ") + c;
    }
    if (!known) throw UsageError("--sweep-metric = \"" + o.sweep_metric + "\": one of " + all);
  }
  o.fail_threshold = args.number("--fail-threshold", 0.05);
  o.rise_factor = args.number("--rise-factor", 2.0);
  o.rise_min = args.number("--rise-min", 0.005);
  o.python = args.get("--python", "/usr/bin/python3");
  o.plots = !args.has("--no-plots");
  o.strict = args.has("--strict");
  // children are forked from a small helper started now, so that their peak
  // memory does not include a copy of ours (compare/process.h)
  const std::string helper = compare::spawn_helper_path();
  if (helper.empty()) log_warn("no bokeh-spawn beside bokeh: peak memory of each method includes ~45 MiB of bokeh's own");
  if (!compare::start_spawn_server(helper)) log_warn("cannot start the spawn helper; peak memory includes the harness's");
  return compare::run_compare(o);
}

}  // namespace bokeh
