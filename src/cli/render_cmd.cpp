// `bokeh render`: an EXR render pass with depth in, the defocused pass out.
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <sstream>

#include "cli/args.h"
#include "cli/commands.h"
#include "cli/lens_flags.h"
#include "core/error.h"
#include "core/version.h"
#include "image/camera_attrs.h"
#include "image/pass.h"
#include "splat/render.h"

namespace bokeh {
namespace {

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

}  // namespace

int cmd_render(int argc, char** argv) {
  std::vector<OptSpec> specs = {
      {"--output", "-o", "OUT.exr", "output EXR (written atomically; required)"},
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
      {"--depth-file", "", "FILE", "read depth from a separate image"},
      {"--depth-mode", "", "z|distance|inverse", "how depth is stored (default z: planar camera depth)"},
      {"--layer", "", "NAME", "colour layer prefix, e.g. ViewLayer.Combined (default: discover)"},
      {"--cpu", "", "", "use the plain C++ path"},
      {"--opencl", "", "", "demand OpenCL: fail instead of falling back to the CPU path"},
      {"--device", "", "NAME", "OpenCL device (substring of platform/device name)"},
      {"--threads", "", "N", "CPU path threads (default: all cores)"},
      {"--layers", "", "N", "most depth layers (default 16; 1 = a plain sum, no occlusion)"},
      {"--exact", "", "", "evaluate every sprite pixel by pixel (O(R^2); the reference for the span path)"},
      {"--span-radius", "", "PX", "sprites of at least this radius take the span path (default 0.5: all but points)"},
      {"--half", "", "", "write the defocused colour as half float (pass-through channels keep their type)"},
      {"--compression", "", "NAME", "EXR compression (default zip)"},
      {"--drop-channels", "", "", "write only the defocused RGBA (default: pass other channels through)"},
      {"--no-camera-from-file", "", "", "ignore bokeh:* camera and lens attributes in the input header"},
      {"--preview", "", "OUT.png", "also write a tone-mapped sRGB preview"},
      {"--preview-exposure", "", "STOPS", "exposure of the preview (default 0)"},
      {"--list-channels", "", "", "print the input's parts and channels and exit"},
      {"--runstats", "", "", "print timings and statistics"},
  };
  specs.insert(specs.end(), more.begin(), more.end());
  Args args("render", "bokeh render IN.exr -o OUT.exr (--focal-length MM --f-stop N --focus-distance D | --focus-depth D --max-radius PX) [options]",
            specs,
            "bokeh render samples/pass.exr -o out.exr --focal-length 50 --f-stop 1.8 --focus-distance 2.5 --preset vintage --preview out.png");
  args.parse(argc, argv, 2);
  if (args.help_requested()) {
    std::printf("%s", args.help().c_str());
    return 0;
  }
  set_log_level(args.has("--quiet") ? 0 : args.has("--verbose") ? 2 : 1);
  if (args.positional().size() != 1)
    throw UsageError(args.positional().empty() ? "no input file (bokeh render IN.exr -o OUT.exr ...)"
                                               : "exactly one input file expected");
  const std::string in_path = args.positional()[0];
  if (args.has("--list-channels")) {
    std::printf("%s", describe_channels(in_path).c_str());
    return 0;
  }
  const std::string out_path = args.get("--output");
  if (out_path.empty()) throw UsageError("-o OUT.exr is required");
  if (access(dir_of(out_path).c_str(), W_OK) != 0)
    throw Error(out_path + ": output directory " + dir_of(out_path) + " does not exist or is not writable");
  std::string preview = args.get("--preview");
  if (!preview.empty() && access(dir_of(preview).c_str(), W_OK) != 0)
    throw Error(preview + ": preview directory " + dir_of(preview) + " does not exist or is not writable");

  // read the pass first: its header may carry the camera and lens
  ReadOptions ro;
  ro.depth_channel = args.get("--depth-channel");
  ro.depth_file = args.get("--depth-file");
  ro.layer = args.get("--layer");
  ro.keep_extra = !args.has("--drop-channels");
  auto t0 = std::chrono::steady_clock::now();
  RenderPass pass = read_pass(in_path, ro);
  log_verbose(in_path + ": " + std::to_string(pass.width) + "x" + std::to_string(pass.height) + ", colour " +
              pass.color_names[0] + ".., depth " + pass.depth_name + " from " + pass.depth_source);
  const bool from_file = !args.has("--no-camera-from-file");
  auto file_attr = [&](const char* key) -> std::string {
    if (!from_file) return "";
    auto it = pass.attributes.find(key);
    return it == pass.attributes.end() ? "" : it->second;
  };
  auto file_num = [&](const char* key, double def) {
    std::string s = file_attr(key);
    return s.empty() ? def : std::strtod(s.c_str(), nullptr);
  };

  // camera: explicit flags win over the file's attributes
  Camera cam;
  if (args.has("--focus-depth")) {
    cam.mode = Camera::Mode::Artist;
    cam.focus = args.number("--focus-depth", 0);
    cam.max_radius = args.number("--max-radius", 32);
    cam.artist_scale = args.number("--blur-scale", cam.max_radius * cam.focus);
  } else {
    cam.focal_mm = args.number("--focal-length", file_num(attr::kFocalLength, NAN));
    cam.fstop = args.number("--f-stop", file_num(attr::kFStop, NAN));
    cam.focus = args.number("--focus-distance", file_num(attr::kFocus, NAN));
    cam.sensor_width_mm = args.number("--sensor-width", file_num(attr::kSensorWidth, 36.0));
    std::string u = args.get("--units", file_attr(attr::kUnits).empty() ? "m" : file_attr(attr::kUnits));
    cam.unit_mm = unit_mm(u);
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

  // lens: --lens / --preset / flags, else the file's, else ideal
  std::string file_lens = file_attr(attr::kLens);
  Lens lens = lens_from_flags(args, file_lens.empty() ? nullptr : &file_lens, in_path);

  // depth convention
  std::string dm = args.get("--depth-mode", file_attr(attr::kDepthMode).empty() ? "z" : file_attr(attr::kDepthMode));
  DepthMode mode = parse_depth_mode(dm);
  // distance -> planar z needs the focal length in pixels of the focused
  // camera: the sensor sits at the image distance v = f S / (S - f)
  double fx = 0;
  if (cam.mode == Camera::Mode::Physical) {
    double S = cam.focus * cam.unit_mm, v = cam.focal_mm * S / (S - cam.focal_mm);
    fx = v / cam.sensor_width_mm * pass.full_width;
  }
  DepthStats ds = convert_depth(pass.depth, pass.width, pass.height, pass.x0, pass.y0, pass.full_width,
                                pass.full_height, pass.full_x, pass.full_y, mode, fx);
  if (ds.invalid)
    log_warn(in_path + ": " + pass.depth_name + ": " + std::to_string(ds.invalid) +
             " pixels with NaN, zero or negative depth; treated as at infinity");

  RenderOptions opt;
  if (args.has("--cpu") && args.has("--opencl")) throw UsageError("--cpu and --opencl exclude each other");
  opt.path = args.has("--cpu") ? RenderOptions::Path::Cpu
                               : args.has("--opencl") ? RenderOptions::Path::OpenCL : RenderOptions::Path::Auto;
  opt.device = args.get("--device");
  opt.threads = args.integer("--threads", 0);
  opt.max_layers = args.integer("--layers", 16);
  if (opt.max_layers < 1 || opt.max_layers > 16) throw UsageError("--layers must be in 1..16");
  opt.exact = args.has("--exact");
  opt.span_radius = (float)args.number("--span-radius", 0.5);
  if (!(opt.span_radius >= 0.5f)) throw UsageError("--span-radius must be >= 0.5 px");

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
  RenderStats st;
  std::vector<float> out = render_frame(fi, cam, lens, opt, &st);
  if (st.invalid_color)
    log_warn(in_path + ": " + std::to_string(st.invalid_color) +
             " pixels with NaN or Inf colour; replaced by the mean of their valid neighbours before the blur");
  if (st.clamped)
    log_warn(std::to_string(st.clamped) + " pixels had a blur radius beyond --max-radius " +
             std::to_string((int)cam.max_radius) + " px and were clamped");

  // output: defocused colour under the input's names, then the pass-through channels
  std::vector<Channel> chans(4);
  const char* def[4] = {"R", "G", "B", "A"};
  std::string pre = pass.color_names[0].substr(0, pass.color_names[0].size() - 1);
  for (int c = 0; c < 4; ++c) {
    chans[c].name = !pass.color_names[c].empty() ? pass.color_names[c] : pre + def[c];
    chans[c].half = args.has("--half");
    chans[c].data.resize((size_t)pass.width * pass.height);
    for (size_t i = 0; i < chans[c].data.size(); ++i) chans[c].data[i] = out[i * 4 + c];
  }
  if (ro.keep_extra) {
    if (pass.depth_source == in_path) {
      // depth passes through as stored in the input: re-read it untouched
      ReadOptions r2 = ro;
      r2.keep_extra = false;
      RenderPass raw = read_pass(in_path, r2);
      chans.push_back({pass.depth_name, std::move(raw.depth), pass.depth_half});
    }
    for (auto& e : pass.extra) chans.push_back(e);
  }
  WriteOptions wo;
  wo.compression = args.get("--compression", "zip");
  wo.source = &pass;
  wo.attributes[attr::kVersion] = BOKEH_VERSION;
  wo.attributes[attr::kCamera] = cam.describe();
  wo.attributes[attr::kLens] = lens_to_json(lens);
  wo.attributes["bokeh:render_path"] = st.path;
  wo.attributes["bokeh:layers"] = std::to_string(st.layers);
  wo.attributes["bokeh:source"] = in_path;
  write_exr_atomic(out_path, pass.width, pass.height, chans, wo);
  if (!preview.empty()) write_preview(preview, pass.width, pass.height, out, (float)args.number("--preview-exposure", 0));
  double total = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  std::ostringstream o;
  o << "bokeh render: " << out_path << " (" << pass.width << "x" << pass.height << ", " << st.path << ", "
    << st.layers << " layers, max radius " << (int)std::lround(st.max_radius) << " px, " << (int)total << " ms)";
  log_info(o.str());
  if (args.has("--runstats")) {
    std::printf("prepare %.1f ms, normalise %.1f ms, gather %.1f ms, render %.1f ms, total %.1f ms\n",
                st.ms_prepare, st.ms_norm, st.ms_gather, st.ms_total, total);
    std::printf("layers: %d, upper bounds (px):", st.layers);
    for (float u : st.layer_upper) std::printf(" %.2f", u);
    std::printf("\n");
  }
  return 0;
}

}  // namespace bokeh
