#include "trace/lens_sampler.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "kernels/bokeh_math.h"

namespace bokeh::trace {
namespace {

// A guide table for a cumulative table cdf (n + 1 entries, cdf[0] = 0):
// guide[i] is the first bin whose upper end exceeds i / n of the mass, so a
// lookup is one index plus a short forward scan.
std::vector<int> make_guide(const std::vector<double>& cdf) {
  const int n = (int)cdf.size() - 1;
  std::vector<int> g(n + 1);
  int k = 0;
  for (int i = 0; i <= n; ++i) {
    double t = cdf[n] * i / n;
    while (k < n - 1 && cdf[k + 1] <= t) ++k;
    g[i] = k;
  }
  return g;
}

// Index k of the bin holding `target` (cdf[k] <= target < cdf[k + 1]).
int find_bin(const std::vector<double>& cdf, const std::vector<int>& guide, double target) {
  const int n = (int)cdf.size() - 1;
  int i = (int)(target / cdf[n] * n);
  int k = guide[std::clamp(i, 0, n)];
  while (k < n - 1 && cdf[k + 1] <= target) ++k;
  return k;
}

}  // namespace

LensSampler::LensSampler(const std::vector<float>& block, int theta_bins, int rho_bins)
    : L_(block), nt_(theta_bins), nr_(rho_bins) {
  if ((int)L_.size() != BK_L_SIZE) throw Error("LensSampler: internal: lens block has the wrong size");
  const float* L = L_.data();
  // theta: c_k = mean of r_edge^2 over the bin (never zero)
  const double dt = 2 * M_PI / nt_;
  tcdf_.assign(nt_ + 1, 0.0);
  tval_.assign(nt_, 0.0);
  for (int k = 0; k < nt_; ++k) {
    double acc = 0;
    const int m = 8;
    for (int i = 0; i < m; ++i) {
      double t = (k + (i + 0.5) / m) * dt;
      double re = 1.0 / bk_aperture_rho(L, (float)std::cos(t), (float)std::sin(t));
      acc += re * re;
    }
    tval_[k] = acc / m;
    tcdf_[k + 1] = tcdf_[k] + tval_[k] * dt;
  }
  tmass_ = tcdf_[nt_];
  tguide_ = make_guide(tcdf_);
  // rho: d_j = mean of h = (p_far + p_near) / 2 over the closed bin.  The
  // endpoints are among the points, so d_j > 0 wherever h is positive at a bin
  // edge: every lens point with p_far > 0 or p_near > 0 can be drawn.
  const float* Pf = L + BK_L_FAR;
  const float* Pn = L + BK_L_NEAR;
  auto h = [&](float r) {
    return 0.5 * ((double)bk_profile_eval(Pf, r) * Pf[BK_P_NORM] + (double)bk_profile_eval(Pn, r) * Pn[BK_P_NORM]);
  };
  rcdf_.assign(nr_ + 1, 0.0);
  rval_.assign(nr_, 0.0);
  for (int j = 0; j < nr_; ++j) {
    const int m = 16;
    double acc = 0;
    for (int i = 0; i <= m; ++i) acc += h((float)((j + (double)i / m) / nr_));
    rval_[j] = acc / (m + 1);
    double r0 = (double)j / nr_, r1 = (double)(j + 1) / nr_;
    rcdf_[j + 1] = rcdf_[j] + rval_[j] * 0.5 * (r1 * r1 - r0 * r0);
  }
  rmass_ = rcdf_[nr_];
  rguide_ = make_guide(rcdf_);
  if (!(rmass_ > 0)) throw Error("LensSampler: the lens profiles integrate to zero");
}

LensSample LensSampler::sample(double xi1, double xi2) const {
  LensSample s;
  // theta
  double tt = xi1 * tmass_;
  int k = find_bin(tcdf_, tguide_, tt);
  double mk = tcdf_[k + 1] - tcdf_[k];
  double ft = mk > 0 ? std::clamp((tt - tcdf_[k]) / mk, 0.0, 1.0) : 0.5;
  double theta = (k + ft) * (2 * M_PI / nt_);
  double c = std::cos(theta), sn = std::sin(theta);
  double re = 1.0 / bk_aperture_rho(L_.data(), (float)c, (float)sn);
  // rho, exactly proportional to d_j * rho inside bin j
  double tr = xi2 * rmass_;
  int j = find_bin(rcdf_, rguide_, tr);
  double mj = rcdf_[j + 1] - rcdf_[j];
  if (!(mj > 0)) return s;  // pdf 0: the caller gives it no weight
  double fr = std::clamp((tr - rcdf_[j]) / mj, 0.0, 1.0);
  double r0 = (double)j / nr_, r1 = (double)(j + 1) / nr_;
  double rho = std::sqrt(r0 * r0 + fr * (r1 * r1 - r0 * r0));
  s.ux = rho * re * c;
  s.uy = rho * re * sn;
  // density on the plane: (c_k / tmass) (d_j rho / rmass) / (rho r_edge^2)
  s.pdf = (tval_[k] / tmass_) * (rval_[j] / rmass_) / (re * re);
  // u was built on the outline bk_aperture_rho gives for this direction, so
  // bk_aperture_rho(u) is rho up to rounding; the sampled value also stays
  // inside [0, 1] exactly
  s.rho = (float)rho;
  return s;
}

double LensSampler::density(const LensSample& s, bool near) const {
  const float* P = L_.data() + (near ? BK_L_NEAR : BK_L_FAR);
  return (double)bk_profile_eval(P, s.rho) * P[BK_P_NORM];
}

double LensSampler::density_at(double ux, double uy, bool near) const {
  const float* P = L_.data() + (near ? BK_L_NEAR : BK_L_FAR);
  return (double)bk_profile_eval(P, bk_aperture_rho(L_.data(), (float)ux, (float)uy)) * P[BK_P_NORM];
}

}  // namespace bokeh::trace
