// Lens sampling for the ray tracer (model.md section 5).
//
// The density of a unit-aperture lens point u under a profile X is
//     p_X(u) = p_X(rho(u)) * P_X[BK_P_NORM],      rho = |u| / r_edge(theta)
// (bk_profile_eval, bk_aperture_rho).  We sample from their 50/50 mixture
//     g(u) = (p_far(u) + p_near(u)) / 2,
// which is separable in polar form: theta with density r_edge(theta)^2 / Theta,
// and rho with density proportional to h(rho) rho, h = (p_far + p_near) / 2.
// Both come from tables (a piecewise-constant r_edge^2 over theta bins and a
// piecewise-constant h over rho bins, sampled exactly within each bin), and
// sample() returns the density of the point it actually drew, so the weight
// p_X(u) / g(u) is exact: the estimator is unbiased whatever the table size.
#pragma once
#include <vector>

namespace bokeh::trace {

struct LensSample {
  double ux = 0, uy = 0;  // unit-aperture lens point, camera coordinates (y up), before squeeze
  double pdf = 0;         // density of (ux, uy) on the plane
  float rho = 0;          // aperture-relative radius, from bk_aperture_rho
};

class LensSampler {
 public:
  // `block` is Lens::block(width, height): outline, profiles and norms.
  explicit LensSampler(const std::vector<float>& block, int theta_bins = 2048, int rho_bins = 1024);

  // Maps a point of the unit square (xi1 -> theta, xi2 -> rho) to the lens.
  LensSample sample(double xi1, double xi2) const;

  // p_far(u) or p_near(u) at a sample: the normalised profile density.
  double density(const LensSample& s, bool near) const;
  // The same for any lens point (used by tests).
  double density_at(double ux, double uy, bool near) const;

  const float* block() const { return L_.data(); }

 private:
  std::vector<float> L_;
  int nt_, nr_;
  std::vector<double> tcdf_, tval_;  // theta: cumulative mass, bin value c_k (~ r_edge^2)
  std::vector<double> rcdf_, rval_;  // rho: cumulative mass, bin value d_j (~ h)
  std::vector<int> tguide_, rguide_;  // guide tables for O(1) lookups
  double tmass_ = 0, rmass_ = 0;
};

}  // namespace bokeh::trace
