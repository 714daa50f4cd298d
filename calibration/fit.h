// bokeh fit: a lens file from a photograph of out-of-focus point lights
// (docs/fit.md).  Input (OpenImageIO), disc detection (OpenCV), the fit and
// model selection (Ceres), the diagnostic plot.
#pragma once
#include <string>
#include <vector>

#include "lens/lens.h"

namespace bokeh::fit {

// ---- input ----
enum class Transfer { Auto, Srgb, Linear, Gamma };
struct TransferSpec {
  Transfer kind = Transfer::Auto;
  double gamma = 2.2;
};
TransferSpec parse_transfer(const std::string& s);  // "srgb", "linear", "gamma:G"; throws UsageError

struct Roi {
  int x = 0, y = 0, w = 0, h = 0;  // w == 0: the whole image
};
Roi parse_roi(const std::string& s);  // "X,Y,W,H"

// A photo as linear luminance (mean of the colour channels), in [0, 1] for
// integer files (the clip level is 1), as stored for float files.
struct Photo {
  std::string path;
  int full_w = 0, full_h = 0;     // the whole image (the optical centre is its centre)
  int x0 = 0, y0 = 0, w = 0, h = 0;  // the region read (ROI)
  std::vector<float> v;           // w * h, linear
  std::vector<unsigned char> sat; // w * h, 1 where any channel is at the clip level (censored)
  float clip = 1.f;               // saturation level (linear); integer files: 1
  bool integer = true;            // 8/16-bit input
  std::string transfer_used;      // "srgb", "linear", "gamma:2.2", with where it came from
  int sign = +1;                  // +1 far (behind focus), -1 near (labelled --near)
};
Photo load_photo(const std::string& path, const TransferSpec& t, const std::string& dark, const Roi& roi);

// ---- detection ----
struct Disc {
  int photo = 0;                 // index into the photos
  double cx = 0, cy = 0;         // centre, image pixels of the full image (x right, y down; centre = integer + 0.5)
  double radius = 0;             // initial radius (geometric mean of the moment axes)
  double squeeze = 1;            // minor / major axis
  double angle = 0;              // direction of the minor axis, camera coordinates (radians, y up)
  double peak = 0, background = 0;
  int bx0 = 0, by0 = 0, bx1 = 0, by1 = 0;  // fitting window in photo (ROI) pixels, exclusive upper
  double saturated_share = 0;    // share of the disc's pixels at the clip level
  int sign = +1;
};
struct Rejection {
  int photo = 0;
  double cx = 0, cy = 0;
  std::string reason;
};
struct DetectOptions {
  double threshold = 0;           // 0: automatic (background + 25% of (peak - background))
  double max_saturated = 0.30;    // reject discs with more than this share of pixels at the clip level
  int min_area = 20;              // pixels
};
struct Detection {
  std::vector<Disc> discs;
  std::vector<Rejection> rejected;
  double noise = 0;               // background noise sigma (MAD), linear
};
Detection detect_discs(const std::vector<Photo>& photos, const DetectOptions& opt);

// ---- fit ----
struct FitOptions {
  bool select = true;              // model selection; false = fit `force_*`
  std::vector<int> blade_candidates = {0, 5, 6, 7, 8, 9};
  std::vector<int> table_knots = {4, 8};
  double perturb = 0;              // tests: start radius off by this factor, centre by perturb * R / 2 px
  unsigned seed = 1;
  int max_iterations = 60;
  // per stage, a model with more free parameters is chosen only when its BIC
  // is lower by more than this (10: "very strong" evidence, Kass & Raftery)
  double bic_margin = 10;
  bool verbose = false;
};

struct Candidate {
  std::string stage;               // "field", "aperture", "profile"
  std::string name;                // "circle", "7 blades", "gaussian", "table 8", ...
  int params = 0;
  double cost = 0;                 // robust chi^2 (2 x Ceres cost)
  double bic = 0;
  double delta_bic = 0;            // BIC - the stage's lowest BIC
  bool converged = false;
  bool chosen = false;
};

struct DiscFit {
  double cx, cy, radius, squeeze, angle, background, scale, sigma;
  double se_cx = 0, se_cy = 0, se_radius = 0;
  double light = 0;                 // the light's own image radius (px, shared per side)
  int sign = +1;
  int photo = 0;
};

struct FitResult {
  Lens lens;
  std::vector<DiscFit> discs;
  std::vector<Candidate> candidates;
  std::string field_model;          // "none", "cats_eye", "free"
  double bic_margin = 10;           // the margin the choice used
  long pixels = 0;
  double noise = 0;
  double rms = 0;                   // weighted residual rms of the chosen model
  std::vector<std::pair<std::string, double>> std_errors;  // shared parameters
  bool ill_conditioned = false;
  std::string warning;
  int iterations = 0;
};

// Throws bokeh::Error with a clear message when nothing can be fitted
// (no discs, all rejected, the solver does not converge).
FitResult fit_lens(const std::vector<Photo>& photos, const Detection& det, const FitOptions& opt);

// The model image of one fitted disc at photo pixel (x, y) (pixel centre at
// integer + 0.5, full-image coordinates), background included.
double model_value(const FitResult& r, const DiscFit& d, const Photo& ph, double x, double y);

// The lens JSON with a "fit" object (criteria, standard errors, discs).
std::string result_json(const FitResult& r, const std::vector<Photo>& photos, const Detection& det);

// Writes `text` to `path` through a temporary file and a rename.
void write_atomic(const std::string& path, const std::string& text);

// The diagnostic PNG: discs with outlines, model, residuals, radial profiles.
void write_plot(const std::string& path, const std::vector<Photo>& photos, const Detection& det,
                const FitResult& r);

// Measured radial profile of the discs: mean of (value - bg) / scale in bins
// of rho (normalised so that the mean over the disc area is 1), and the fitted
// profile normalised the same way.
void radial_profiles(const std::vector<Photo>& photos, const FitResult& r, int bins, std::vector<double>* measured,
                     std::vector<double>* fitted);
// The normalised profile p(rho) / mean over the unit disc (area weighted), at `bins` bin centres.
std::vector<double> normalised_profile(const Profile& p, int bins);

}  // namespace bokeh::fit
