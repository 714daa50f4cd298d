#include "cli/lens_flags.h"

#include "core/error.h"

namespace bokeh {

void append_lens_specs(std::vector<OptSpec>& specs) {
  std::string presets;
  for (auto& n : preset_names()) presets += (presets.empty() ? "" : ", ") + n;
  std::vector<OptSpec> s = {
      {"--lens", "", "LENS.json", "lens file (docs/lens-format.md)"},
      {"--preset", "", "NAME", "built-in lens: " + presets},
      {"--profile", "", "SPEC", "near and far profile, e.g. gaussian:0.4, donut:0.45, rim:2:0.15, table:1,0.8,0.4"},
      {"--far-profile", "", "SPEC", "profile behind the focus plane"},
      {"--near-profile", "", "SPEC", "profile in front of the focus plane"},
      {"--blades", "", "N", "diaphragm blades (0 = circle, 3..16)"},
      {"--rotation", "", "DEG", "blade rotation, degrees counter-clockwise"},
      {"--curvature", "", "C", "blade curvature, 0 = straight .. 1 = circle"},
      {"--cats-eye", "", "K", "cat's eye squeeze at the corners, s = 1 - K q^gamma"},
      {"--cats-eye-gamma", "", "G", "cat's eye falloff exponent (default 2)"},
  };
  specs.insert(specs.end(), s.begin(), s.end());
}

Lens lens_from_flags(const Args& a, const std::string* file_lens, const std::string& file_name) {
  Lens l;
  if (a.has("--lens") && a.has("--preset")) throw UsageError("--lens and --preset exclude each other");
  if (a.has("--lens")) l = load_lens(a.get("--lens"));
  else if (a.has("--preset")) l = preset(a.get("--preset"));
  else if (file_lens) {
    l = lens_from_json_text(*file_lens, file_name + ": header bokeh:lens");
    log_verbose("lens taken from the header of " + file_name);
  } else l = preset("ideal");
  if (a.has("--profile")) l.far = l.near = parse_profile_spec(a.get("--profile"), "--profile");
  if (a.has("--far-profile")) l.far = parse_profile_spec(a.get("--far-profile"), "--far-profile");
  if (a.has("--near-profile")) l.near = parse_profile_spec(a.get("--near-profile"), "--near-profile");
  l.blades = a.integer("--blades", l.blades);
  l.rotation_deg = (float)a.number("--rotation", l.rotation_deg);
  l.curvature = (float)a.number("--curvature", l.curvature);
  l.cat_k = (float)a.number("--cats-eye", l.cat_k);
  l.cat_gamma = (float)a.number("--cats-eye-gamma", l.cat_gamma);
  l.validate(a.has("--lens") ? a.get("--lens") : "lens");
  return l;
}

}  // namespace bokeh
