// `bokeh trace`: a scene in, a pinhole pass with depth (the input of `bokeh
// render`) and a lens-sampled reference out.
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "cli/args.h"
#include "cli/commands.h"
#include "cli/lens_flags.h"
#include "core/error.h"
#include "core/version.h"
#include "image/camera_attrs.h"
#include "image/pass.h"
#include "trace/tracer.h"

namespace bokeh {
namespace {

std::string dir_of(const std::string& p) {
  size_t s = p.find_last_of('/');
  return s == std::string::npos ? "." : (s == 0 ? "/" : p.substr(0, s));
}

void check_writable(const std::string& path) {
  if (!path.empty() && access(dir_of(path).c_str(), W_OK) != 0)
    throw Error(path + ": output directory " + dir_of(path) + " does not exist or is not writable");
}

std::string num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}

std::vector<Channel> rgba_channels(int w, int h, const std::vector<float>& rgba, const char* prefix, bool half) {
  std::vector<Channel> ch(4);
  const char* names[4] = {"R", "G", "B", "A"};
  for (int c = 0; c < 4; ++c) {
    ch[c].name = std::string(prefix) + names[c];
    ch[c].half = half;
    ch[c].data.resize((size_t)w * h);
    for (size_t i = 0; i < ch[c].data.size(); ++i) ch[c].data[i] = rgba[i * 4 + c];
  }
  return ch;
}

}  // namespace

int cmd_trace(int argc, char** argv) {
  std::vector<OptSpec> specs = {
      {"--pinhole", "", "IN.exr", "write the pinhole pass: RGBA + Z, camera and lens in the header"},
      {"--reference", "", "REF.exr", "write the lens-sampled reference (RGBA)"},
      {"--spp", "", "N", "reference samples per pixel (default 64)"},
      {"--stratified", "", "", "stratified lens and film samples (Owen-scrambled Sobol) instead of independent ones"},
      {"--seed", "", "S", "random seed (default 0); the same seed gives the same images"},
      {"--threads", "", "T", "threads (default: all cores)"},
      {"--pinhole-aa", "", "N", "pinhole colour: N x N jittered samples per pixel (default 4)"},
      {"--variance", "", "", "reference: add channels var.R, var.G, var.B, var.A (variance of each pixel's mean)"},
      {"--f-stop", "", "N", "override the scene's f-number"},
      {"--focus-distance", "", "D", "override the scene's focus distance (scene units)"},
  };
  append_lens_specs(specs);
  std::vector<OptSpec> more = {
      {"--half", "", "", "write half-float colour channels (Z stays float)"},
      {"--preview", "", "OUT.png", "also write an sRGB preview of the reference"},
      {"--pinhole-preview", "", "OUT.png", "also write an sRGB preview of the pinhole pass"},
      {"--preview-exposure", "", "STOPS", "exposure of the previews (default 0)"},
  };
  specs.insert(specs.end(), more.begin(), more.end());
  Args args("trace",
            "bokeh trace SCENE.json [--pinhole IN.exr] [--reference REF.exr --spp N [--stratified]] [--seed S] "
            "[--threads T] [lens flags]",
            specs,
            "bokeh trace samples/scenes/01_point_lights.json --pinhole pass.exr --reference ref.exr --spp 256 "
            "--stratified\n  bokeh render pass.exr -o dof.exr   # camera and lens come from the pass's header");
  if (!args.start(argc, argv, 2)) return 0;
  if (args.positional().size() != 1)
    throw UsageError(args.positional().empty() ? "no scene file (bokeh trace SCENE.json --pinhole IN.exr ...)"
                                               : "exactly one scene file expected");
  const std::string scene_path = args.positional()[0];
  const std::string pin_path = args.get("--pinhole"), ref_path = args.get("--reference");
  if (pin_path.empty() && ref_path.empty())
    throw UsageError("nothing to do: give --pinhole IN.exr, --reference REF.exr or both");
  if (!ref_path.empty() && pin_path == ref_path) throw UsageError("--pinhole and --reference name the same file");
  if (ref_path.empty() && (args.has("--spp") || args.has("--stratified") || args.has("--variance")))
    log_warn("--spp, --stratified and --variance apply to the reference, and no --reference was given");
  check_writable(pin_path);
  check_writable(ref_path);
  check_writable(args.get("--preview"));
  check_writable(args.get("--pinhole-preview"));

  trace::Scene scene = trace::load_scene(scene_path);
  if (args.has("--f-stop")) {
    scene.camera.fstop = args.number("--f-stop", 0);
    if (!(scene.camera.fstop > 0)) throw UsageError("--f-stop = " + args.get("--f-stop") + ": must be > 0");
  }
  if (args.has("--focus-distance")) {
    scene.camera.focus = args.number("--focus-distance", 0);
    if (!(scene.camera.focus * scene.camera.unit_mm > scene.camera.focal_mm))
      throw UsageError("--focus-distance = " + args.get("--focus-distance") +
                       ": must be beyond the focal length (" + num(scene.camera.focal_mm / scene.camera.unit_mm) +
                       " " + scene.camera.units + ")");
  }
  // lens: the scene's, unless --lens / --preset replace it; profile, blade and cat's eye flags override
  std::vector<OptSpec> lens_specs;
  append_lens_specs(lens_specs);
  bool lens_flags = false;
  for (auto& o : lens_specs) lens_flags |= args.has(o.name);
  if (lens_flags) {
    const std::string scene_lens = lens_to_json(scene.lens);
    scene.lens = lens_from_flags(args, &scene_lens, scene_path);
  }

  trace::TraceOptions opt;
  opt.spp = args.integer("--spp", 64);
  opt.stratified = args.has("--stratified");
  if (args.has("--seed")) {
    const std::string s = args.get("--seed");
    char* end = nullptr;
    unsigned long long v = std::strtoull(s.c_str(), &end, 10);
    if (s.empty() || *end != '\0' || s[0] == '-') throw UsageError("--seed = \"" + s + "\": must be an integer >= 0");
    opt.seed = v;
  }
  opt.threads = args.integer("--threads", 0);
  opt.pinhole_aa = args.integer("--pinhole-aa", 4);
  opt.variance = args.has("--variance");
  try {
    opt.validate();
  } catch (const Error& e) {
    throw UsageError(std::string("--") + e.what());
  }
  const trace::TraceCamera cam(scene.camera);
  const Camera rcam = cam.camera();
  rcam.validate();
  log_verbose(scene_path + ": " + std::to_string(cam.width) + "x" + std::to_string(cam.height) + ", " +
              std::to_string(scene.prims.size()) + " primitives; " + rcam.describe() + "; image distance " +
              num(cam.image_distance_mm) + " mm, fx " + num(cam.fx) + " px");
  log_verbose("lens: " + lens_to_json(scene.lens));
  const float exposure = (float)args.number("--preview-exposure", 0);

  const bool half = args.has("--half");
  WriteOptions wo;
  wo.attributes[attr::kVersion] = BOKEH_VERSION;
  wo.attributes[attr::kFocalLength] = num(scene.camera.focal_mm);
  wo.attributes[attr::kFStop] = num(scene.camera.fstop);
  wo.attributes[attr::kFocus] = num(scene.camera.focus);
  wo.attributes[attr::kSensorWidth] = num(scene.camera.sensor_width_mm);
  wo.attributes[attr::kUnits] = scene.camera.units;
  wo.attributes[attr::kLens] = lens_to_json(scene.lens);
  wo.attributes[attr::kCamera] = rcam.describe();
  wo.attributes["bokeh:source"] = scene_path;

  if (!pin_path.empty()) {
    trace::TraceStats st;
    trace::PinholeImage pin = trace::render_pinhole(scene, opt, &st);
    std::vector<Channel> ch = rgba_channels(pin.width, pin.height, pin.rgba, "", half);
    ch.push_back({"Z", pin.z, false});
    WriteOptions w = wo;
    w.attributes[attr::kDepthMode] = "z";
    w.attributes["bokeh:trace"] = "pinhole, " + std::to_string(opt.pinhole_aa * opt.pinhole_aa) +
                                  " jittered samples per pixel, Z from the pixel centre";
    write_exr_atomic(pin_path, pin.width, pin.height, ch, w);
    if (args.has("--pinhole-preview")) write_preview(args.get("--pinhole-preview"), pin.width, pin.height, pin.rgba, exposure);
    std::ostringstream o;
    o.precision(3);
    o << "bokeh trace: " << pin_path << " (pinhole " << pin.width << "x" << pin.height << ", " << st.rays / 1e6
      << " M rays in " << st.seconds << " s, " << st.rays_per_second() / 1e6 << " M rays/s, " << st.threads
      << " threads)";
    log_info(o.str());
  }
  if (!ref_path.empty()) {
    trace::TraceStats st;
    trace::ReferenceImage ref = trace::render_reference(scene, opt, &st);
    std::vector<Channel> ch = rgba_channels(ref.width, ref.height, ref.rgba, "", half);
    if (opt.variance) {
      std::vector<Channel> v = rgba_channels(ref.width, ref.height, ref.var, "var.", false);
      ch.insert(ch.end(), v.begin(), v.end());
    }
    WriteOptions w = wo;
    w.attributes["bokeh:trace"] = "reference, " + std::to_string(opt.spp) + " spp, " +
                                  (opt.stratified ? "stratified (Owen-scrambled Sobol)" : "independent") +
                                  ", seed " + std::to_string(opt.seed);
    write_exr_atomic(ref_path, ref.width, ref.height, ch, w);
    if (args.has("--preview")) write_preview(args.get("--preview"), ref.width, ref.height, ref.rgba, exposure);
    std::ostringstream o;
    o.precision(3);
    o << "bokeh trace: " << ref_path << " (reference " << ref.width << "x" << ref.height << ", " << opt.spp
      << " spp " << (opt.stratified ? "stratified" : "independent") << ", " << st.rays / 1e6 << " M rays in "
      << st.seconds << " s, " << st.rays_per_second() / 1e6 << " M rays/s, " << st.threads << " threads)";
    log_info(o.str());
  }
  return 0;
}

}  // namespace bokeh
