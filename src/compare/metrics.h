// Image metrics of the comparison harness (docs/compare.md, "Metrics"):
// RMSE / PSNR / SSIM on linear HDR values and on a tone-mapped, clipped copy;
// the band around depth discontinuities; isolated highlights.
#pragma once
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "lens/lens.h"

namespace bokeh::compare {

// Linear RGB, 3 floats per pixel, row-major, top row first.
struct Image {
  int width = 0, height = 0;
  std::vector<float> rgb;
  Image() = default;
  Image(int w, int h, float v = 0.f) : width(w), height(h), rgb((size_t)w * h * 3, v) {}
  size_t pixels() const { return (size_t)width * height; }
  float* at(int x, int y) { return &rgb[((size_t)y * width + x) * 3]; }
  const float* at(int x, int y) const { return &rgb[((size_t)y * width + x) * 3]; }
};

// From 4-float RGBA (alpha dropped).
Image from_rgba(const std::vector<float>& rgba, int width, int height);
// NaN and +-Inf become 0; returns how many samples were replaced.
long sanitize(Image& img);

// The tone map of every "_tm" metric: clip to [0, 1], then the sRGB transfer
// function (the one `bokeh render --preview` writes).
float srgb_encode(float linear);
float srgb_decode(float encoded);
Image tonemap(const Image& linear);
// Rec. 709 luma weights, applied to whatever values are given (linear
// luminance for linear RGB, luma for tone-mapped RGB).
inline float luma(const float* p) { return 0.2126f * p[0] + 0.7152f * p[1] + 0.0722f * p[2]; }

// RMSE over the RGB samples of the pixels where mask != 0 (all pixels when
// mask is null). NaN when the mask selects nothing.
double rmse(const Image& a, const Image& b, const std::vector<uint8_t>* mask = nullptr);
// 20 log10(peak / rmse): +inf when rmse == 0, NaN when rmse is NaN.
double psnr(double rmse, double peak);
// Largest RGB sample (the linear PSNR's peak: the reference's maximum).
double max_value(const Image& img);

// Mean SSIM (Wang et al. 2004: Gaussian window sigma 1.5, 11 x 11, K1 = 0.01,
// K2 = 0.03, dynamic range 1) of two single-channel images given as
// width * height floats, through OpenCV. The map is averaged over the whole
// image (OpenCV's default reflected border). Identical images give 1.
double ssim(const std::vector<float>& a, const std::vector<float>& b, int width, int height);
// SSIM of the tone-mapped luma of two linear images.
double ssim_tonemapped(const Image& a, const Image& b);

// ---- band around depth discontinuities ----------------------------------
struct BandOptions {
  double band_px = 4.0;        // pixels within this distance of an edge pixel are in the band
  double coc_jump_px = 1.0;    // edge: the signed sprite radius jumps by more than this between 4-neighbours
  double rel_depth_jump = 0.1; // without a camera: |z1 - z2| / min(z1, z2) above this
};
// `z` is planar depth (scene units, +inf allowed), `cam` may be null (then
// the relative depth jump decides). `full_width` is the display width the
// camera's pixel radii refer to. Returns the band mask (1 = in the band) and,
// through `edges`, the edge pixels themselves.
std::vector<uint8_t> edge_band(const std::vector<float>& z, int width, int height, const Camera* cam,
                               int full_width, const BandOptions& opt, std::vector<uint8_t>* edges = nullptr);

// ---- isolated highlights -------------------------------------------------
struct HighlightOptions {
  double threshold = 2.0;       // pinhole luminance above this is a highlight (above any unlit surface)
  double margin_px = 3.0;       // added to the window radius
  double fallback_radius = 24;  // window radius without a camera
  int max_count = 256;
};
struct Highlight {
  double x = 0, y = 0;   // pinhole centroid (px, pixel centres at i + 0.5)
  double z = 0;          // median depth of the component
  double radius_px = 0;  // |signed sprite radius| at z (0 without a camera)
  double window = 0;     // radius of the measuring disc
  double background = 0; // reference luminance on the ring just outside the disc (median)
  int area = 0;          // pinhole pixels
  bool isolated = true;  // its disc overlaps no other highlight's disc
};
std::vector<Highlight> find_highlights(const Image& pinhole, const std::vector<float>& z, const Camera* cam,
                                       int full_width, const HighlightOptions& opt);
// Fills each highlight's background level from the reference.
void set_backgrounds(std::vector<Highlight>& hl, const Image& reference);

// The moments of one highlight in one image: weights w = max(0, Y - background)
// over the disc (Y linear luminance): energy sum w, centroid, and the radius
// sqrt(sum w |x - c|^2 / sum w) (a uniform disc of radius R gives R / sqrt 2).
struct Moments {
  double energy = 0, cx = 0, cy = 0, radius = 0;
};
Moments measure(const Image& img, const Highlight& h);

// ---- everything for one method's output ---------------------------------
struct Context {
  const Image* reference = nullptr;
  Image reference_tm;
  std::vector<uint8_t> band;    // edge band mask
  std::vector<Highlight> highlights;
  std::vector<Moments> reference_moments;  // per highlight
  double peak = 1.0;            // linear PSNR peak
};
Context make_context(const Image& reference, std::vector<uint8_t> band, std::vector<Highlight> highlights);

struct HighlightError {
  int index = 0;
  Moments ref, out;
  double energy_rel = 0, centroid_px = 0, radius_rel = 0;
};

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
struct Metrics {
  double rmse_lin = kNaN, psnr_lin = kNaN, rmse_tm = kNaN, psnr_tm = kNaN, ssim_tm = kNaN;
  double band_rmse_lin = kNaN, else_rmse_lin = kNaN, band_rmse_tm = kNaN, else_rmse_tm = kNaN;
  int hl_count = 0;  // isolated highlights measured
  double hl_energy_err = kNaN;    // mean |E - E_ref| / E_ref
  double hl_centroid_err = kNaN;  // mean centroid distance, px
  double hl_radius_err = kNaN;    // mean |r - r_ref| / r_ref
  std::vector<HighlightError> per_highlight;
};
Metrics compute_metrics(const Context& ctx, const Image& out);

// Per-pixel error for maps and crops: mean over RGB of |a - b| after the tone map.
std::vector<float> abs_error_tm(const Image& a_tm, const Image& b_tm);
// Per-pixel linear luminance |a - b|.
std::vector<float> abs_error_lin(const Image& a, const Image& b);

// Non-overlapping size x size windows with the largest summed error, worst
// first (at most `count`, none whose sum is 0). Returns top-left corners.
struct Window {
  int x = 0, y = 0, size = 0;
  double sum = 0;
};
std::vector<Window> worst_windows(const std::vector<float>& err, int width, int height, int size, int count);

}  // namespace bokeh::compare
