// `bokeh fit`: a lens file from a photograph of out-of-focus point lights
// (docs/fit.md).  The work is in calibration/ (library bokeh_calibration).
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <sstream>

#include "cli/args.h"
#include "cli/commands.h"
#include "core/error.h"
#include "fit.h"

namespace bokeh {

namespace {
std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> v;
  std::stringstream ss(s);
  std::string t;
  while (std::getline(ss, t, ','))
    if (!t.empty()) v.push_back(t);
  return v;
}
std::string dir_of(const std::string& p) {
  size_t s = p.find_last_of('/');
  return s == std::string::npos ? "." : (s == 0 ? "/" : p.substr(0, s));
}
}  // namespace

int cmd_fit(int argc, char** argv) {
  std::vector<OptSpec> specs = {
      {"--output", "-o", "LENS.json", "the fitted lens file (written only when the fit succeeds)"},
      {"--transfer", "", "CURVE", "srgb, linear or gamma:G for 8/16-bit files (default: oiio:ColorSpace metadata, "
                                  "else srgb; float files are linear)"},
      {"--dark", "", "DARK", "dark frame subtracted from every photo (same size, same transfer)"},
      {"--roi", "", "X,Y,W,H", "fit only this region (pixels; the optical centre stays the image centre)"},
      {"--plot", "", "DIAG.png", "diagnostic image: discs, model, residuals, radial profiles"},
      {"--near", "", "PHOTO[,PHOTO]", "photos of lights in front of the focus plane (near profile)"},
      {"--far", "", "PHOTO[,PHOTO]", "photos of lights behind the focus plane (far profile; the default for "
                                     "positional photos)"},
      {"--threshold", "", "T", "detection threshold, linear (default: background + max(6 sigma, 4% of the peak))"},
      {"--max-saturated", "", "F", "reject discs with more than this share of clipped pixels (default 0.3)"},
      {"--blades", "", "N,N,...", "blade counts to try besides the circle (default 5,6,7,8,9)"},
      {"--knots", "", "K,K,...", "tabulated-profile knot counts to try (default 4,8)"},
      {"--bic-margin", "", "D", "a model with more parameters must lower the BIC by more than D (default 10)"},
  };
  Args args("fit", "bokeh fit PHOTO... -o LENS.json [--transfer srgb|linear|gamma:G] [--dark DARK] "
                   "[--roi X,Y,W,H] [--plot DIAG.png] [--near PHOTO] [--far PHOTO]",
            specs, "bokeh fit lights.jpg -o mylens.json --plot diag.png\n  bokeh render shot.exr -o dof.exr --lens mylens.json");
  if (!args.start(argc, argv, 2)) return 0;
  std::vector<std::pair<std::string, int>> files;
  for (auto& p : args.positional()) files.push_back({p, +1});
  for (auto& p : split_list(args.get("--far"))) files.push_back({p, +1});
  for (auto& p : split_list(args.get("--near"))) files.push_back({p, -1});
  if (files.empty()) throw UsageError("no photo (bokeh fit PHOTO... -o LENS.json)");
  const std::string out = args.get("--output");
  if (out.empty()) throw UsageError("no output: give -o LENS.json");
  if (access(dir_of(out).c_str(), W_OK) != 0)
    throw Error(out + ": output directory " + dir_of(out) + " does not exist or is not writable");
  const fit::TransferSpec tr = fit::parse_transfer(args.get("--transfer"));
  const fit::Roi roi = fit::parse_roi(args.get("--roi"));
  std::vector<fit::Photo> photos;
  for (auto& f : files) {
    photos.push_back(fit::load_photo(f.first, tr, args.get("--dark"), roi));
    photos.back().sign = f.second;
    if (photos.back().full_w != photos.front().full_w || photos.back().full_h != photos.front().full_h)
      throw Error(f.first + ": all photos must have the same size (the optical centre is the image centre)");
    log_info(f.first + ": " + std::to_string(photos.back().full_w) + "x" + std::to_string(photos.back().full_h) +
             ", transfer " + photos.back().transfer_used + (f.second < 0 ? ", near" : ", far"));
  }
  fit::DetectOptions dopt;
  dopt.threshold = args.number("--threshold", 0);
  dopt.max_saturated = args.number("--max-saturated", 0.3);
  fit::Detection det = fit::detect_discs(photos, dopt);
  for (auto& r : det.rejected) {
    char b[512];
    std::snprintf(b, sizeof b, "disc at (%.1f, %.1f) in %s rejected: %s", r.cx, r.cy, photos[r.photo].path.c_str(),
                  r.reason.c_str());
    std::printf("%s\n", b);
  }
  std::printf("%zu disc(s) found, %zu rejected\n", det.discs.size(), det.rejected.size());
  fit::FitOptions fopt;
  fopt.verbose = log_level() >= 2;
  if (args.has("--blades")) {
    fopt.blade_candidates = {0};
    for (auto& s : split_list(args.get("--blades"))) {
      int n = std::atoi(s.c_str());
      if (n != 0 && (n < 3 || n > 16)) throw UsageError("--blades: " + s + ": must be 0 or 3..16");
      fopt.blade_candidates.push_back(n);
    }
  }
  if (args.has("--knots")) {
    fopt.table_knots.clear();
    for (auto& s : split_list(args.get("--knots"))) {
      int n = std::atoi(s.c_str());
      if (n < 2 || n > BK_TABLE_MAX) throw UsageError("--knots: " + s + ": must be 2..64");
      fopt.table_knots.push_back(n);
    }
  }
  fopt.bic_margin = args.number("--bic-margin", 10);
  if (!(fopt.bic_margin >= 0)) throw UsageError("--bic-margin: must be >= 0");
  fit::FitResult r = fit::fit_lens(photos, det, fopt);
  // summary
  std::printf("model selection (BIC = n ln(chi2/n) + k ln n, n = %ld pixels; per stage the fewest parameters "
              "within %g of the lowest BIC):\n",
              r.pixels, r.bic_margin);
  std::string stage;
  for (auto& c : r.candidates) {
    if (c.stage != stage) std::printf("  %s:\n", (stage = c.stage).c_str());
    std::printf("    %-14s k = %4d  chi2 = %12.1f  BIC = %12.2f  dBIC = %9.2f%s%s\n", c.name.c_str(), c.params, c.cost,
                c.bic, c.delta_bic, c.converged ? "" : "  (did not converge)", c.chosen ? "  <- chosen" : "");
  }
  std::printf("fitted lens:\n%s\n", lens_to_json(r.lens).c_str());
  for (auto& s : r.std_errors) std::printf("  std error %-16s %.4g\n", s.first.c_str(), s.second);
  for (size_t i = 0; i < r.discs.size(); ++i) {
    auto& d = r.discs[i];
    std::printf("  disc %zu: centre (%.2f, %.2f) +- (%.3f, %.3f), radius %.3f +- %.3f px, squeeze %.3f, edge sigma %.2f px%s\n",
                i, d.cx, d.cy, d.se_cx, d.se_cy, d.radius, d.se_radius, d.squeeze, d.sigma, d.sign < 0 ? ", near" : "");
  }
  if (!r.discs.empty()) std::printf("  light's own image radius %.3f px (fitted, shared)\n", r.discs[0].light);
  std::printf("weighted residual rms %.3f (1 = the noise model)\n", r.rms);
  if (r.ill_conditioned) log_warn(r.warning);
  if (args.has("--plot")) {
    fit::write_plot(args.get("--plot"), photos, det, r);
    std::printf("wrote %s\n", args.get("--plot").c_str());
  }
  fit::write_atomic(out, fit::result_json(r, photos, det));
  std::printf("wrote %s\n", out.c_str());
  return 0;
}

}  // namespace bokeh
