// The fit (Ceres): a per-pixel model of every disc through the shared lens
// maths (kernels/bokeh_math.h), shared profile / diaphragm / cat's eye
// parameters, censored saturated pixels, a robust loss, and model selection
// by BIC (docs/fit.md).
#include <ceres/ceres.h>
#include <glog/logging.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>

#include "core/error.h"
#include "fit.h"

namespace bokeh::fit {

namespace {
}  // namespace
std::vector<double> normalised_profile(const Profile& p, int bins);
namespace {

// ---- one model configuration ----
struct Config {
  ProfileFamily fam = ProfileFamily::Flat;
  int knots = 0;     // table
  int blades = 0;    // 0 = circle
  int field = 0;     // 0 none, 1 cat's eye, 2 free squeeze per disc
  bool two = false;  // separate near and far profiles
  std::string profile_name() const {
    if (fam == ProfileFamily::Table) return "table " + std::to_string(knots);
    return family_name(fam);
  }
  std::string aperture_name() const { return blades ? std::to_string(blades) + " blades" : "circle"; }
  std::string field_name() const { return field == 0 ? "none" : field == 1 ? "cats_eye" : "free"; }
};

int profile_size(const Config& c) {
  switch (c.fam) {
    case ProfileFamily::Flat: return 0;
    case ProfileFamily::Gaussian:
    case ProfileFamily::RampUp:
    case ProfileFamily::RampDown: return 1;
    case ProfileFamily::Donut:
    case ProfileFamily::Rim: return 2;
    case ProfileFamily::Table: return c.knots;
  }
  return 0;
}

Profile make_profile(const Config& c, const double* p) {
  switch (c.fam) {
    case ProfileFamily::Flat: return Profile::flat();
    case ProfileFamily::Gaussian: return Profile::gaussian((float)p[0]);
    case ProfileFamily::RampUp: return Profile::ramp_up((float)p[0]);
    case ProfileFamily::RampDown: return Profile::ramp_down((float)p[0]);
    case ProfileFamily::Donut: return Profile::donut((float)p[0], (float)p[1]);
    case ProfileFamily::Rim: return Profile::rim((float)p[0], (float)p[1]);
    case ProfileFamily::Table: {
      std::vector<float> v(c.knots);
      for (int i = 0; i < c.knots; ++i) v[i] = (float)std::max(0.0, p[i]);
      return Profile::tabulated(v);
    }
  }
  return Profile::flat();
}

// writes the profile record (family, a, b, table) the shared maths reads
void fill_record(const Config& c, const double* p, float* P) {
  P[BK_P_FAMILY] = (float)(int)c.fam;
  P[BK_P_A] = P[BK_P_B] = 0.f;
  P[BK_P_NTAB] = 0.f;
  P[BK_P_NORM] = 1.f;
  const int n = profile_size(c);
  if (c.fam == ProfileFamily::Table) {
    P[BK_P_NTAB] = (float)n;
    for (int i = 0; i < n; ++i) P[BK_P_TAB + i] = (float)std::max(0.0, p[i]);
  } else {
    if (n > 0) P[BK_P_A] = (float)p[0];
    if (n > 1) P[BK_P_B] = (float)p[1];
  }
}

// the diaphragm and cat's eye fields of a lens block, laid out as Lens::block does
void fill_aperture(int blades, double rot, double curv, double k, double g, float* L) {
  write_aperture_fields(L, blades, rot, curv, k, g);
}

struct Geometry {
  double ocx = 0, ocy = 0, halfdiag = 1;  // optical centre (full-image pixels), half diagonal
};

// One disc's model, prepared once per parameter set: the lens block fields
// and profile record the shared maths reads, the squeeze and its axis.
struct Prepared {
  float L[BK_L_NORMALS + 2 * BK_MAX_BLADES];
  float P[BK_P_SIZE];
  double cx, cy, R, bg, A, se;
  double sg = 0, rl = 0;  // Gaussian edge sigma, the light's own image radius (px)
  double reach = 0;       // |e| beyond which the edge is 0 or 1
  float s = 1.f, ex = 1.f, ey = 0.f;
  int sign = 1;
};

// ---- the edge: a straight outline seen through the light's own image (a
// uniform disc of radius rl), the pixel's box (width 1) and a Gaussian (sigma):
// E(e) = P(S + B + G <= e), S the 1D projection of the disc (a semicircle
// density), B uniform on [-1/2, 1/2], G ~ N(0, sigma^2).

// antiderivative of the semicircle CDF, in units of rl: J(-1) = 0, J(1) = 1
inline double semi_J(double u) {
  const double q = std::sqrt(std::max(0.0, 1 - u * u));
  return 0.5 * u + (-(1 - u * u) * q / 3 + u * std::asin(u) + q) / M_PI;
}
// int_{-inf}^{t} F_S, F_S the CDF of the semicircle of radius rl (a step at rl = 0)
inline double semi_I(double t, double rl) {
  if (rl < 1e-4) return t > 0 ? t : 0.0;
  if (t <= -rl) return 0.0;
  if (t >= rl) return t;
  return rl * semi_J(t / rl);
}
// CDF of S + B
inline double edge_sb(double x, double rl) { return semi_I(x + 0.5, rl) - semi_I(x - 0.5, rl); }

// Gauss-Hermite nodes and weights (n = 12, weight exp(-x^2); weights / sqrt(pi))
const double kGHx[6] = {0.31424037625435911, 0.94778839124016375, 1.5976826351526048,
                        2.2795070805010599, 3.0206370251208896, 3.8897248978697819};
const double kGHw[6] = {0.57013523626247958 / 1.7724538509055160, 0.26049231026416113 / 1.7724538509055160,
                        0.051607985615883930 / 1.7724538509055160, 0.0039053905846290589 / 1.7724538509055160,
                        8.5736870435878587e-05 / 1.7724538509055160, 2.6585516843563016e-07 / 1.7724538509055160};

inline double edge_cdf(double e, double rl, double sg) {
  if (sg < 1e-4) return edge_sb(e, rl);
  double acc = 0;
  const double k = M_SQRT2 * sg;
  for (int i = 0; i < 6; ++i) acc += kGHw[i] * (edge_sb(e - k * kGHx[i], rl) + edge_sb(e + k * kGHx[i], rl));
  return acc;
}

//   g: cx, cy, R, bg, A, sigma;  sq: s, angle (free squeeze) or null;
//   prof: profile params;  ap: rotation (rad), curvature;  cat: k, gamma
void prepare(const Config& c, const Geometry& geo, int sign, const double* g, const double* sq, const double* prof,
             const double* ap, const double* cat, const double* light, Prepared* m) {
  fill_aperture(c.blades, ap ? ap[0] : 0, ap ? ap[1] : 0, cat ? cat[0] : 0, cat ? cat[1] : 2, m->L);
  fill_record(c, prof, m->P);
  m->cx = g[0], m->cy = g[1], m->R = std::max(0.3, g[2]), m->bg = g[3], m->A = g[4];
  const double sig = std::max(0.0, g[5]);
  m->sg = sig;
  m->rl = light ? std::max(0.0, light[0]) : 0.0;
  // the total blur's standard deviation: Gaussian, the light's disc (rl^2 / 4), the pixel's box
  m->se = std::sqrt(sig * sig + m->rl * m->rl / 4 + 1.0 / 12.0);
  m->reach = m->rl + 0.5 + 5.5 * sig + 1e-6;
  m->sign = sign;
  m->s = 1.f, m->ex = 1.f, m->ey = 0.f;
  if (c.field == 2 && sq) {
    m->s = (float)std::min(1.0, std::max(0.2, sq[0]));
    m->ex = (float)std::cos(sq[1]);
    m->ey = (float)std::sin(sq[1]);
  } else if (c.field == 1 && cat) {
    double px = m->cx - geo.ocx, py = -(m->cy - geo.ocy), r = std::hypot(px, py);
    if (r > 0) {
      m->ex = (float)(px / r);
      m->ey = (float)(py / r);
      m->s = std::max(0.2f, bk_squeeze(m->L, (float)(r / geo.halfdiag)));
    }
  }
}

// Model intensity at full-image pixel centre (x, y).
// The geometric part of a pixel's model: the aperture coordinate rho and the
// edge factor (-1: outside the edge's reach, the pixel is background).  It
// depends on the centre, radius, squeeze, diaphragm, sigma and rl, not on the
// background, the scale or the profile.
struct PixelGeom {
  float rho;
  double edge;
};
inline PixelGeom geom_prepared(const Prepared& m, double x, double y) {
  const float dx = (float)(x - m.cx), dy = (float)(-(y - m.cy));
  float ux, uy;
  bk_offset_to_lens(dx, dy, (float)(m.sign * m.R), m.s, m.ex, m.ey, &ux, &uy);
  const float rho = bk_aperture_rho(m.L, ux, uy);
  const double d = std::hypot((double)dx, (double)dy);
  // signed distance to the outline along the ray from the centre, pixels
  const double e = rho > 1e-6f ? d * (1.0 - rho) / rho : 1e3;
  if (e <= -m.reach) return {rho, -1.0};
  return {rho, e >= m.reach ? 1.0 : edge_cdf(e, m.rl, m.sg)};
}
inline double eval_geom(const Prepared& m, PixelGeom pg) {
  if (pg.edge < 0) return m.bg;
  const float rho = pg.rho;
  const double edge = pg.edge;
  // the blur acts on the profile too (a finite light, the pixel's box):
  // a three-point radial average with the blur's variance, 2 delta^2 / 3 = se^2
  const float rc = rho < 1.f ? rho : 1.f;
  const float dl = (float)(1.2247 * m.se / m.R);
  const float r0 = std::fabs(rc - dl), r1 = rc + dl < 1.f ? rc + dl : 1.f;
  const double p = (bk_profile_eval(m.P, r0) + bk_profile_eval(m.P, rc) + bk_profile_eval(m.P, r1)) / 3.0;
  return m.bg + m.A * p * edge;
}
inline double eval_prepared(const Prepared& m, double x, double y) { return eval_geom(m, geom_prepared(m, x, y)); }

double eval_model(const Config& c, const Geometry& geo, int sign, double x, double y, const double* g,
                  const double* sq, const double* prof, const double* ap, const double* cat, const double* light) {
  Prepared m;
  prepare(c, geo, sign, g, sq, prof, ap, cat, light, &m);
  return eval_prepared(m, x, y);
}

struct Pixel {
  double x, y, v, w;  // full-image pixel centre, value, weight 1/sigma
  bool sat;
};

struct DiscState {
  double g[6];   // cx - ref_x, cy - ref_y, R, bg, A, sigma
  double ref_x = 0, ref_y = 0;  // the detected centre: g[0..1] are offsets from it (well-scaled numeric steps)
  double r0 = 1;                // the starting radius
  double sq[2];  // s, angle
  int sign = 1;
  int photo = 0;
  std::vector<Pixel> px;
};

inline void abs_g(const DiscState& d, double* g) {
  g[0] = d.g[0] + d.ref_x, g[1] = d.g[1] + d.ref_y;
  for (int i = 2; i < 6; ++i) g[i] = d.g[i];
}

struct State {
  Config cfg;
  std::vector<DiscState> discs;
  std::vector<double> prof[2];  // far, near
  double ap[2] = {0, 0.2};
  double cat[2] = {0, 2};
  double light[2] = {0.8, 0.8};  // the light's own image radius (px), far, near
  bool light_fixed = false;
};

// One disc: every pixel of its window is a residual.  The robust loss is
// ceres::HuberLoss applied per pixel (the residual is sign(r) sqrt(rho(r^2)),
// so one residual block can hold the whole disc; a LossFunction on the block
// would act on the disc's summed square instead).
struct DiscCost {
  const Config* cfg;
  const Geometry* geo;
  const DiscState* d;
  double clip;
  int nprof;
  double huber;
  // parameter order: g, [sq], [prof], [ap], [cat], light
  // geo_mode 0: compute everything; 1: also store each pixel's geometry in
  // *cache; 2: reuse the stored geometry (the parameters that move it are those
  // of the stored call)
  bool operator()(double const* const* par, double* r, int geo_mode = 0, std::vector<PixelGeom>* cache = nullptr) const {
    int i = 0;
    const double* g0 = par[i++];
    const double* sq = cfg->field == 2 ? par[i++] : nullptr;
    const double* prof = nprof > 0 ? par[i++] : nullptr;
    const double* ap = cfg->blades ? par[i++] : nullptr;
    const double* cat = cfg->field == 1 ? par[i++] : nullptr;
    const double* light = par[i++];
    double g[6] = {g0[0] + d->ref_x, g0[1] + d->ref_y, g0[2], g0[3], g0[4], g0[5]};
    ceres::HuberLoss loss(huber);
    Prepared pm;
    prepare(*cfg, *geo, d->sign, g, sq, prof, ap, cat, light, &pm);
    for (size_t k = 0; k < d->px.size(); ++k) {
      const Pixel& p = d->px[k];
      PixelGeom pg;
      if (geo_mode == 2) pg = (*cache)[k];
      else {
        pg = geom_prepared(pm, p.x, p.y);
        if (geo_mode == 1) (*cache)[k] = pg;
      }
      double m = eval_geom(pm, pg);
      double e;
      if (p.sat) e = m >= clip ? 0.0 : (clip - m) * p.w;  // censored: the truth is >= clip
      else e = (m - p.v) * p.w;
      if (huber > 0) {
        double rho[3];
        loss.Evaluate(e * e, rho);
        e = e >= 0 ? std::sqrt(rho[0]) : -std::sqrt(rho[0]);
      }
      r[k] = e;
    }
    return true;
  }
};

// Central differences with absolute steps per parameter: Ceres's numeric
// differentiation scales its step with |x| (1.5e-8 at x = 0), far below the
// float rounding of the shared maths, so the disc's cost differentiates itself.
class DiscCostFn : public ceres::CostFunction {
 public:
  DiscCostFn(DiscCost f, std::vector<std::vector<double>> steps) : f_(f), steps_(std::move(steps)) {
    for (auto& s : steps_) mutable_parameter_block_sizes()->push_back((int)s.size());
    set_num_residuals((int)f_.d->px.size());
  }
  bool Evaluate(double const* const* par, double* res, double** jac) const override {
    if (!jac) return f_(par, res);
    // the background, the scale and the profile leave each pixel's geometry
    // (rho, edge) as it is: their differences reuse it (the same arithmetic)
    std::vector<PixelGeom> geo(f_.d->px.size());
    if (!f_(par, res, 1, &geo)) return false;
    const int prof_block = f_.nprof > 0 ? 1 + (f_.cfg->field == 2 ? 1 : 0) : -1;
    const int nb = (int)steps_.size(), nr = num_residuals();
    std::vector<std::vector<double>> p(nb);
    std::vector<const double*> pp(nb);
    for (int b = 0; b < nb; ++b) {
      p[b].assign(par[b], par[b] + steps_[b].size());
      pp[b] = p[b].data();
    }
    std::vector<double> rp(nr), rm(nr);
    for (int b = 0; b < nb; ++b) {
      if (!jac[b]) continue;
      const int n = (int)steps_[b].size();
      for (int k = 0; k < n; ++k) {
        double h = steps_[b][k];
        const double x = p[b][k];
        const int mode = (b == 0 && (k == 3 || k == 4)) || b == prof_block ? 2 : 0;
        p[b][k] = x + h;
        f_(pp.data(), rp.data(), mode, &geo);
        p[b][k] = x - h;
        f_(pp.data(), rm.data(), mode, &geo);
        p[b][k] = x;
        for (int r = 0; r < nr; ++r) jac[b][r * n + k] = (rp[r] - rm[r]) / (2 * h);
      }
    }
    return true;
  }

 private:
  DiscCost f_;
  std::vector<std::vector<double>> steps_;
};

// table: mean over the unit disc = 1 (fixes the scale against A), and a
// second-difference smoothness penalty
struct TableCost {
  int n;
  double lambda;
  bool operator()(double const* const* par, double* r) const {
    const double* t = par[0];
    // mean over the disc of the piecewise-linear profile: 2 int p rho drho
    double m = 0;
    const int N = 256;
    for (int k = 0; k < N; ++k) {
      double rho = (k + 0.5) / N, x = rho * (n - 1);
      int i = std::min(n - 2, (int)x);
      double f = x - i, v = t[i] * (1 - f) + t[i + 1] * f;
      m += 2 * v * rho / N;
    }
    r[0] = (m - 1.0) * 100.0;
    for (int i = 1; i + 1 < n; ++i) r[i] = lambda * (t[i - 1] - 2 * t[i] + t[i + 1]);
    return true;
  }
};

struct Solved {
  double cost = 0;      // 2 x final cost (robust chi^2 incl. regularisers)
  long n = 0;           // pixel residuals
  int k = 0;            // free parameters
  double bic = 0;
  bool converged = false;
  int iterations = 0;
};

void default_profile(const Config& c, std::vector<double>& p) {
  p.assign(profile_size(c), 0.0);
  switch (c.fam) {
    case ProfileFamily::Gaussian: p[0] = 0.5; break;
    case ProfileFamily::RampUp: p[0] = 0.5; break;
    case ProfileFamily::RampDown: p[0] = 0.5; break;
    case ProfileFamily::Donut: p[0] = 0.15, p[1] = 0.15; break;
    case ProfileFamily::Rim: p[0] = 0.5, p[1] = 0.2; break;
    case ProfileFamily::Table: std::fill(p.begin(), p.end(), 1.0); break;
    default: break;
  }
}

// The family's parameters closest (normalised L2) to a profile, by grid search.
std::vector<double> match_family(const Config& c, const Profile& target) {
  std::vector<double> best;
  default_profile(c, best);
  const int np = profile_size(c);
  if (np == 0) return best;
  auto tv = normalised_profile(target, 32);
  double bestd = INFINITY;
  auto try_p = [&](std::vector<double> p) {
    Profile pr = make_profile(c, p.data());
    auto v = normalised_profile(pr, 32);
    double d = 0;
    for (int i = 0; i < 32; ++i) d += (v[i] - tv[i]) * (v[i] - tv[i]);
    if (d < bestd) bestd = d, best = p;
  };
  const int G = 24;
  for (int i = 0; i <= G; ++i) {
    double u = (double)i / G;
    switch (c.fam) {
      case ProfileFamily::Gaussian: try_p({0.08 + 1.5 * u * u}); break;
      case ProfileFamily::RampUp:
      case ProfileFamily::RampDown: try_p({u}); break;
      case ProfileFamily::Donut:
        for (int j = 0; j <= G; ++j) try_p({0.85 * u, (double)j / G});
        break;
      case ProfileFamily::Rim:
        for (int j = 0; j <= G; ++j) try_p({6.0 * u, 0.04 + 0.9 * j / G});
        break;
      default: break;
    }
  }
  return best;
}

Solved solve(State& st, const Geometry& geo, const std::vector<Photo>& photos, const FitOptions& opt,
             bool robust, ceres::Problem** keep = nullptr, std::vector<std::pair<std::string, const double*>>* blocks = nullptr) {
  const Config& c = st.cfg;
  const int np = profile_size(c);
  auto* problem = new ceres::Problem();
  Solved out;
  bool has_sign[2] = {false, false};
  for (auto& d : st.discs) has_sign[d.sign < 0] = true;
  static const Pixel dummy{};
  (void)dummy;
  bool light_used[2] = {false, false};
  for (auto& d : st.discs) {
    int pi = (c.two && d.sign < 0) ? 1 : 0;
    const double clip = photos[d.photo].clip;
    {
      std::vector<std::vector<double>> steps;
      std::vector<double*> pb;
      const double As = std::max(1e-6, std::fabs(d.g[4]));
      steps.push_back({0.01, 0.01, 0.002, 1e-4 * As, 1e-4 * As, 0.005});
      pb.push_back(d.g);
      if (c.field == 2) steps.push_back({1e-3, 1e-3}), pb.push_back(d.sq);
      if (np > 0) steps.push_back(std::vector<double>(np, 1e-3)), pb.push_back(st.prof[pi].data());
      if (c.blades) steps.push_back({2e-4, 1e-3}), pb.push_back(st.ap);
      if (c.field == 1) steps.push_back({1e-3, 1e-3}), pb.push_back(st.cat);
      steps.push_back({0.005}), pb.push_back(&st.light[pi]);
      auto* f = new DiscCostFn(DiscCost{&st.cfg, &geo, &d, clip, np, robust ? 3.0 : 0.0}, steps);
      problem->AddResidualBlock(f, nullptr, pb);
      out.n += (long)d.px.size();
    }
    problem->SetParameterLowerBound(d.g, 2, 1.0);
    problem->SetParameterLowerBound(d.g, 4, 0.0);
    problem->SetParameterLowerBound(d.g, 5, 0.0);
    problem->SetParameterUpperBound(d.g, 5, 0.5 * d.g[2] + 1);
    out.k += 6;
    if (!light_used[pi]) {
      light_used[pi] = true;
      problem->SetParameterLowerBound(&st.light[pi], 0, 0.0);
      problem->SetParameterUpperBound(&st.light[pi], 0, 4.0);
      if (st.light_fixed) problem->SetParameterBlockConstant(&st.light[pi]);
      else out.k += 1;
    }
    if (c.field == 2) {
      problem->SetParameterLowerBound(d.sq, 0, 0.25);
      problem->SetParameterUpperBound(d.sq, 0, 1.0);
      out.k += 2;
    }
  }
  for (int s = 0; s < 2; ++s) {
    if (np == 0 || !(s == 0 ? (has_sign[0] || !c.two) : (c.two && has_sign[1]))) continue;
    double* p = st.prof[s].data();
    out.k += np;
    switch (c.fam) {
      case ProfileFamily::Gaussian:
        problem->SetParameterLowerBound(p, 0, 0.05), problem->SetParameterUpperBound(p, 0, 5.0);
        break;
      case ProfileFamily::RampUp:
      case ProfileFamily::RampDown:
        problem->SetParameterLowerBound(p, 0, 0.0), problem->SetParameterUpperBound(p, 0, 1.0);
        break;
      case ProfileFamily::Donut:
        problem->SetParameterLowerBound(p, 0, 0.0), problem->SetParameterUpperBound(p, 0, 0.9);
        problem->SetParameterLowerBound(p, 1, 0.0), problem->SetParameterUpperBound(p, 1, 1.0);
        break;
      case ProfileFamily::Rim:
        problem->SetParameterLowerBound(p, 0, 0.0), problem->SetParameterUpperBound(p, 0, 20.0);
        problem->SetParameterLowerBound(p, 1, 0.03), problem->SetParameterUpperBound(p, 1, 1.0);
        break;
      case ProfileFamily::Table: {
        auto* f = new ceres::DynamicNumericDiffCostFunction<TableCost, ceres::CENTRAL>(new TableCost{np, 2.0});
        f->AddParameterBlock(np);
        f->SetNumResiduals(np - 1);
        problem->AddResidualBlock(f, nullptr, p);
        for (int i = 0; i < np; ++i) problem->SetParameterLowerBound(p, i, 0.0);
        out.k -= 1;  // the normalisation removes one degree of freedom
        break;
      }
      default: break;
    }
  }
  if (c.blades) {
    problem->SetParameterLowerBound(st.ap, 1, 0.0);
    problem->SetParameterUpperBound(st.ap, 1, 1.0);
    out.k += 2;
  }
  if (c.field == 1) {
    problem->SetParameterLowerBound(st.cat, 0, 0.0);
    problem->SetParameterUpperBound(st.cat, 0, 0.95);
    problem->SetParameterLowerBound(st.cat, 1, 0.5);
    problem->SetParameterUpperBound(st.cat, 1, 6.0);
    out.k += 2;
  }
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_SCHUR;
  so.max_num_iterations = opt.max_iterations;
  so.num_threads = 1;
  so.function_tolerance = 1e-6;
  so.parameter_tolerance = 1e-8;
  so.minimizer_progress_to_stdout = false;
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary sum;
  ceres::Solve(so, problem, &sum);
  out.cost = 2 * sum.final_cost;
  out.converged = sum.IsSolutionUsable() && std::isfinite(sum.final_cost) &&
                  sum.termination_type != ceres::FAILURE;
  out.iterations = (int)sum.iterations.size();
  out.bic = out.n * std::log(std::max(out.cost, 1e-300) / out.n) + out.k * std::log((double)out.n);
  if (opt.verbose)
    std::fprintf(stderr, "  fit %-10s %-9s %-8s: initial %.6g cost %.6g, k %d, BIC %.2f, %d it, %s\n",
                 c.profile_name().c_str(), c.aperture_name().c_str(), c.field_name().c_str(), 2 * sum.initial_cost, out.cost, out.k,
                 out.bic, out.iterations, sum.message.c_str());
  if (keep) *keep = problem;
  else delete problem;
  (void)blocks;
  return out;
}

// angle of the n-fold symmetry from the discs' complex moments (lens coordinates)
double initial_rotation(const State& st, int n) {
  double re = 0, im = 0;
  for (auto& d : st.discs) {
    double mr = 0, mi = 0, norm = 0;
    for (auto& p : d.px) {
      double dx = (p.x - d.g[0] - d.ref_x) / (d.sign * d.g[2]), dy = -(p.y - d.g[1] - d.ref_y) / (d.sign * d.g[2]);
      double r = std::hypot(dx, dy);
      if (r > 1.3) continue;
      double w = std::max(0.0, p.v - d.g[3]);
      double th = std::atan2(dy, dx);
      double rn = std::pow(r, n);
      mr += w * rn * std::cos(n * th), mi += w * rn * std::sin(n * th), norm += w;
    }
    if (norm > 0) re += mr / norm, im += mi / norm;
  }
  return std::atan2(im, re) / n;  // a vertex direction
}

std::string fmtd(double v, int prec = 4) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*g", prec, v);
  return b;
}

Lens lens_of(const State& st) {
  Lens l;
  l.name = "fitted";
  const Config& c = st.cfg;
  bool has_near = false, has_far = false;
  for (auto& d : st.discs) (d.sign < 0 ? has_near : has_far) = true;
  Profile pf = make_profile(c, st.prof[0].data());
  Profile pn = c.two ? make_profile(c, st.prof[1].data()) : pf;
  if (!has_far && has_near && !c.two) pn = pf;
  l.far = pf;
  l.near = pn;
  l.blades = c.blades;
  if (c.blades) {
    double per = 2 * M_PI / c.blades, r = std::fmod(st.ap[0], per);
    if (r < 0) r += per;
    l.rotation_deg = (float)(r * 180 / M_PI);
    l.curvature = (float)std::min(1.0, std::max(0.0, st.ap[1]));
  }
  if (c.field == 1) {
    l.cat_k = (float)st.cat[0];
    l.cat_gamma = (float)st.cat[1];
  }
  return l;
}

}  // namespace

// ---------------------------------------------------------------------------

struct FitInternal {
  State st;
  Geometry geo;
};
static thread_local std::shared_ptr<FitInternal> g_last;

FitResult fit_lens(const std::vector<Photo>& photos, const Detection& det, const FitOptions& opt) {
  if (det.discs.empty()) {
    if (det.rejected.empty()) throw Error("no discs found: nothing above the detection threshold");
    bool all_sat = true;
    for (auto& r : det.rejected) all_sat &= r.reason.rfind("too saturated", 0) == 0;
    if (all_sat)
      throw Error("all " + std::to_string(det.rejected.size()) +
                  " discs are too saturated to fit (expose shorter so that the discs do not clip)");
    throw Error("no usable discs: all " + std::to_string(det.rejected.size()) +
                " were rejected (see the reasons above)");
  }
  // Ceres logs through glog: keep its errors (e.g. a rank-deficient
  // covariance, reported by us as a warning) off stderr unless verbose
  FLAGS_minloglevel = opt.verbose ? 0 : 3;
  auto in = std::make_shared<FitInternal>();
  State& st = in->st;
  Geometry& geo = in->geo;
  geo.ocx = 0.5 * photos[0].full_w;
  geo.ocy = 0.5 * photos[0].full_h;
  geo.halfdiag = 0.5 * std::hypot((double)photos[0].full_w, (double)photos[0].full_h);
  std::mt19937 rng(opt.seed);
  std::uniform_real_distribution<double> U(-1, 1);
  const double noise = std::max(det.noise, 1e-5);
  for (auto& dd : det.discs) {
    DiscState d;
    const Photo& ph = photos[dd.photo];
    d.photo = dd.photo;
    d.sign = dd.sign;
    double R = dd.radius * (1 + opt.perturb * (U(rng) > 0 ? 1 : -1));
    d.ref_x = dd.cx;
    d.ref_y = dd.cy;
    d.r0 = R;
    d.g[0] = opt.perturb * 0.5 * dd.radius * U(rng);
    d.g[1] = opt.perturb * 0.5 * dd.radius * U(rng);
    d.g[2] = R;
    d.g[3] = dd.background;
    d.g[4] = std::max(1e-6, dd.peak - dd.background);
    d.g[5] = 0.5;
    d.sq[0] = std::max(0.3, dd.squeeze);
    d.sq[1] = dd.angle;
    const double reach = dd.radius * 1.2 + 3.5;
    for (int y = dd.by0; y < dd.by1; ++y)
      for (int x = dd.bx0; x < dd.bx1; ++x) {
        size_t i = (size_t)y * ph.w + x;
        if (std::hypot(x + ph.x0 + 0.5 - dd.cx, y + ph.y0 + 0.5 - dd.cy) > reach) continue;
        d.px.push_back({x + ph.x0 + 0.5, y + ph.y0 + 0.5, ph.v[i], 1.0 / noise, ph.sat[i] != 0});
      }
    st.discs.push_back(std::move(d));
  }
  bool has_sign[2] = {false, false};
  for (auto& d : st.discs) has_sign[d.sign < 0] = true;
  FitResult res;
  res.noise = noise;
  res.bic_margin = opt.bic_margin;
  auto add_cand = [&](const std::string& stage, const Config& c, const Solved& s, const std::string& name) {
    Candidate cd;
    cd.stage = stage;
    cd.name = name;
    cd.params = s.k;
    cd.cost = s.cost;
    cd.bic = s.bic;
    cd.converged = s.converged;
    res.candidates.push_back(cd);
    (void)c;
  };
  // The selection rule within a stage: the candidate with the fewest free
  // parameters whose BIC is within `bic_margin` of the stage's lowest BIC
  // (a more complex model must win by more than the margin); among equally
  // complex ones the lower BIC.  Returns the index into `entries`.
  struct Entry {
    State s;
    Solved r;
    size_t cand;
  };
  auto choose = [&](const std::vector<Entry>& entries) -> size_t {
    double minbic = INFINITY;
    for (auto& e : entries)
      if (e.r.converged) minbic = std::min(minbic, e.r.bic);
    size_t pick = 0;
    bool have = false;
    for (size_t i = 0; i < entries.size(); ++i) {
      const Entry& e = entries[i];
      if (!e.r.converged || e.r.bic > minbic + opt.bic_margin) continue;
      if (!have || e.r.k < entries[pick].r.k || (e.r.k == entries[pick].r.k && e.r.bic < entries[pick].r.bic))
        pick = i, have = true;
    }
    for (auto& e : entries) res.candidates[e.cand].delta_bic = e.r.bic - minbic;
    res.candidates[entries[pick].cand].chosen = true;
    return pick;
  };

  // 1. the baseline: flat circle, no field deformation; unweighted start, then
  //    a noise model sigma^2 = read^2 + gain * signal from its residuals
  st.cfg = Config{};
  st.cfg.two = has_sign[0] && has_sign[1];
  default_profile(st.cfg, st.prof[0]);
  default_profile(st.cfg, st.prof[1]);
  // the first, unweighted fit with a point light (rl = 0: an erf edge on the pixel box)
  st.light[0] = st.light[1] = 0.0;
  st.light_fixed = true;
  Solved base = solve(st, geo, photos, opt, false);
  st.light[0] = st.light[1] = 0.8;
  st.light_fixed = false;
  if (!base.converged) throw Error("the solver did not converge on the baseline model (flat circle)");
  {
    // noise model from the residuals, binned by the model value
    double s0 = 0, s1 = 0, s2 = 0, t0 = 0, t1 = 0;
    for (auto& d : st.discs)
      for (auto& p : d.px) {
        if (p.sat) continue;
        double ga[6];
        abs_g(d, ga);
        double m = eval_model(st.cfg, geo, d.sign, p.x, p.y, ga, d.sq, st.prof[0].data(), st.ap, st.cat,
                              &st.light[st.cfg.two && d.sign < 0]) - d.g[3];
        double r2 = std::pow(p.v - m - d.g[3], 2);
        m = std::max(0.0, m);
        s0 += 1, s1 += m, s2 += m * m, t0 += r2, t1 += r2 * m;
      }
    double den = s0 * s2 - s1 * s1;
    double gain = den > 0 ? (s0 * t1 - s1 * t0) / den : 0;
    double read2 = den > 0 ? (t0 - gain * s1) / s0 : t0 / std::max(1.0, s0);
    gain = std::max(0.0, gain);
    // a floor: the background's own noise, and 5% of the mean squared residual
    read2 = std::max({read2, noise * noise, 0.05 * t0 / std::max(1.0, s0), 1e-12});
    res.noise = std::sqrt(read2);
    for (auto& d : st.discs)
      for (auto& p : d.px) {
        double ga[6];
        abs_g(d, ga);
        double m = std::max(0.0, eval_model(st.cfg, geo, d.sign, p.x, p.y, ga, d.sq, st.prof[0].data(), st.ap,
                                            st.cat, &st.light[st.cfg.two && d.sign < 0]) - d.g[3]);
        p.w = 1.0 / std::sqrt(read2 + gain * m);
      }
    if (opt.verbose) std::fprintf(stderr, "  noise model: read %.4g, gain %.4g\n", std::sqrt(read2), gain);
  }
  base = solve(st, geo, photos, opt, true);
  if (!base.converged) throw Error("the solver did not converge on the baseline model (flat circle)");
  State best = st;
  Solved bests = base;

  // 2. field deformation: none, cat's eye (shared k, gamma), free squeeze per disc
  {
    double qmin = 1e9, qmax = 0;
    for (auto& d : st.discs) {
      double q = std::hypot(d.ref_x - geo.ocx, d.ref_y - geo.ocy) / geo.halfdiag;
      qmin = std::min(qmin, q), qmax = std::max(qmax, q);
    }
    std::vector<Entry> ent;
    add_cand("field", st.cfg, base, "none");
    ent.push_back({st, base, res.candidates.size() - 1});
    if (st.discs.size() >= 3 && qmax - qmin > 0.25 && qmax > 0.4) {
      State s1 = best;
      s1.cfg.field = 1;
      s1.cat[0] = 0.2, s1.cat[1] = 2.0;
      Solved r = solve(s1, geo, photos, opt, true);
      add_cand("field", s1.cfg, r, "cats_eye");
      ent.push_back({s1, r, res.candidates.size() - 1});
    }
    {
      State s2 = st;
      s2.cfg.field = 2;
      Solved r = solve(s2, geo, photos, opt, true);
      add_cand("field", s2.cfg, r, "free squeeze");
      ent.push_back({s2, r, res.candidates.size() - 1});
    }
    size_t k = choose(ent);
    best = ent[k].s, bests = ent[k].r;
  }
  // 3. aperture: circle, then polygons
  {
    State base_ap = best;
    Solved base_s = bests;
    std::vector<Entry> ent;
    add_cand("aperture", base_ap.cfg, base_s, "circle");
    ent.push_back({base_ap, base_s, res.candidates.size() - 1});
    for (int n : opt.blade_candidates) {
      if (n == 0) continue;
      State s = base_ap;
      s.cfg.blades = n;
      s.ap[0] = initial_rotation(s, n);
      s.ap[1] = 0.1;
      Solved r = solve(s, geo, photos, opt, true);
      add_cand("aperture", s.cfg, r, s.cfg.aperture_name());
      ent.push_back({s, r, res.candidates.size() - 1});
    }
    size_t k = choose(ent);
    best = ent[k].s, bests = ent[k].r;
  }
  // 4. profile: flat, the parametric families, tables with few then more knots
  {
    State base_p = best;
    std::vector<Entry> ent;
    add_cand("profile", base_p.cfg, bests, "flat");
    ent.push_back({base_p, bests, res.candidates.size() - 1});
    std::vector<Config> fams;
    for (ProfileFamily f : {ProfileFamily::Gaussian, ProfileFamily::RampUp, ProfileFamily::RampDown,
                            ProfileFamily::Donut, ProfileFamily::Rim}) {
      Config c = base_p.cfg;
      c.fam = f;
      fams.push_back(c);
    }
    for (int k : opt.table_knots) {
      Config c = base_p.cfg;
      c.fam = ProfileFamily::Table;
      c.knots = k;
      fams.push_back(c);
    }
    // tables first (they find the radius whatever the shape), then every
    // family started from its best match to the best table's profile, on the
    // table's geometry: the comparison is between optima, not starting points
    State best_table;
    double best_table_bic = INFINITY;
    for (const Config& c : fams) {
      if (c.fam != ProfileFamily::Table) continue;
      State s = base_p;
      s.cfg = c;
      default_profile(c, s.prof[0]);
      default_profile(c, s.prof[1]);
      Solved r = solve(s, geo, photos, opt, true);
      // a second start: the flat fit may have traded the profile for a wide
      // blur and a small radius (a centre-bright disc); restart from the
      // starting radius with a sharp edge and keep the better optimum
      // (the first table), or from the previous table's optimum resampled
      // to this knot count (the nested models: few knots, then more)
      {
        State s2 = base_p;
        s2.cfg = c;
        default_profile(c, s2.prof[0]);
        default_profile(c, s2.prof[1]);
        if (std::isfinite(best_table_bic)) {
          s2 = best_table;
          s2.cfg = c;
          for (int side = 0; side < 2; ++side) {
            Profile pt = make_profile(best_table.cfg, best_table.prof[side].data());
            s2.prof[side].assign(c.knots, 1.0);
            for (int i = 0; i < c.knots; ++i) s2.prof[side][i] = pt.eval((float)i / (c.knots - 1));
          }
        } else {
          for (auto& d : s2.discs) d.g[2] = d.r0, d.g[5] = 0.5;
          s2.light[0] = s2.light[1] = 0.8;
        }
        Solved r2 = solve(s2, geo, photos, opt, true);
        if (r2.converged && (!r.converged || r2.bic < r.bic)) s = s2, r = r2;
      }
      add_cand("profile", s.cfg, r, s.cfg.profile_name());
      if (r.converged && r.bic < best_table_bic) best_table = s, best_table_bic = r.bic;
      ent.push_back({s, r, res.candidates.size() - 1});
    }
    for (const Config& c : fams) {
      if (c.fam == ProfileFamily::Table) continue;
      State s = std::isfinite(best_table_bic) ? best_table : base_p;
      s.cfg = c;
      for (int side = 0; side < 2; ++side) {
        default_profile(c, s.prof[side]);
        if (std::isfinite(best_table_bic))
          s.prof[side] = match_family(c, make_profile(best_table.cfg, best_table.prof[side].data()));
      }
      // the table's scale A carries its own normalisation: rescale A to the family's
      if (std::isfinite(best_table_bic)) {
        Profile pt = make_profile(best_table.cfg, best_table.prof[0].data());
        Profile pf = make_profile(c, s.prof[0].data());
        double ratio = pt.moment1() / std::max(1e-9, pf.moment1());
        for (auto& d : s.discs) d.g[4] *= ratio;
      }
      Solved r = solve(s, geo, photos, opt, true);
      add_cand("profile", s.cfg, r, s.cfg.profile_name());
      ent.push_back({s, r, res.candidates.size() - 1});
    }
    size_t k = choose(ent);
    best = ent[k].s, bests = ent[k].r;
  }
  // 5. the chosen model once more, keeping the problem for the covariance
  st = best;
  ceres::Problem* problem = nullptr;
  Solved fin = solve(st, geo, photos, opt, true, &problem);
  std::unique_ptr<ceres::Problem> owner(problem);
  if (!fin.converged) throw Error("the solver did not converge on the chosen model");
  res.iterations = fin.iterations;
  res.pixels = fin.n;
  res.rms = std::sqrt(fin.cost / std::max(1L, fin.n));
  res.field_model = st.cfg.field_name();
  res.lens = lens_of(st);
  // uncertainty
  {
    const double scale = fin.cost / std::max(1L, fin.n - fin.k);  // residual variance factor
    ceres::Covariance::Options co;
    co.algorithm_type = ceres::DENSE_SVD;
    co.min_reciprocal_condition_number = 1e-12;
    co.null_space_rank = 0;
    co.apply_loss_function = true;
    ceres::Covariance cov(co);
    std::vector<std::pair<const double*, const double*>> blocks;
    std::vector<std::pair<std::string, std::pair<const double*, int>>> named;
    const int np = profile_size(st.cfg);
    for (int s = 0; s < (st.cfg.two ? 2 : 1); ++s)
      for (int i = 0; i < np; ++i) {
        std::string nm = (st.cfg.two ? std::string(s ? "near." : "far.") : std::string("profile.")) +
                         (st.cfg.fam == ProfileFamily::Table ? "t" + std::to_string(i)
                                                             : std::string(i == 0 ? "a" : "b"));
        named.push_back({nm, {st.prof[s].data(), i}});
      }
    if (np > 0) {
      blocks.push_back({st.prof[0].data(), st.prof[0].data()});
      if (st.cfg.two) blocks.push_back({st.prof[1].data(), st.prof[1].data()});
    }
    if (st.cfg.blades) {
      blocks.push_back({st.ap, st.ap});
      named.push_back({"rotation_deg", {st.ap, 0}});
      named.push_back({"curvature", {st.ap, 1}});
    }
    if (st.cfg.field == 1) {
      blocks.push_back({st.cat, st.cat});
      named.push_back({"cats_eye.k", {st.cat, 0}});
      named.push_back({"cats_eye.gamma", {st.cat, 1}});
    }
    for (auto& d : st.discs) blocks.push_back({d.g, d.g});
    bool ok = cov.Compute(blocks, problem);
    if (!ok) {
      res.ill_conditioned = true;
      res.warning = "the problem is ill-conditioned (covariance rank-deficient): some parameters are not determined "
                    "by this photo; their standard errors are not reported";
    } else {
      std::map<const double*, int> sizes;
      for (auto& b : blocks) sizes[b.first] = problem->ParameterBlockSize(b.first);
      for (auto& nm : named) {
        const double* b = nm.second.first;
        int n = sizes[b];
        std::vector<double> C(n * n);
        cov.GetCovarianceBlock(b, b, C.data());
        int i = nm.second.second;
        double se = std::sqrt(std::max(0.0, C[i * n + i] * scale));
        if (nm.first == "rotation_deg") se *= 180 / M_PI;
        res.std_errors.push_back({nm.first, se});
        // a shared parameter with a standard error beyond its own range: poorly determined
        double val = b[i];
        if (nm.first != "rotation_deg" && se > 0.5 * std::max(0.05, std::fabs(val)) && !res.ill_conditioned) {
          res.ill_conditioned = true;
          res.warning = "ill-conditioned: " + nm.first + " = " + fmtd(val) + " +- " + fmtd(se) +
                        " is barely determined by this photo";
        }
      }
      for (auto& d : st.discs) {
        double C[36];
        cov.GetCovarianceBlock(d.g, d.g, C);
        DiscFit f;
        f.se_cx = std::sqrt(std::max(0.0, C[0] * scale));
        f.se_cy = std::sqrt(std::max(0.0, C[7] * scale));
        f.se_radius = std::sqrt(std::max(0.0, C[14] * scale));
        f.cx = d.g[0] + d.ref_x, f.cy = d.g[1] + d.ref_y, f.radius = d.g[2], f.background = d.g[3], f.scale = d.g[4], f.sigma = d.g[5];
        res.discs.push_back(f);
      }
    }
  }
  if (res.discs.empty())
    for (auto& d : st.discs) {
      DiscFit f;
      f.cx = d.g[0] + d.ref_x, f.cy = d.g[1] + d.ref_y, f.radius = d.g[2], f.background = d.g[3], f.scale = d.g[4], f.sigma = d.g[5];
      res.discs.push_back(f);
    }
  for (size_t i = 0; i < st.discs.size(); ++i) {
    auto& d = st.discs[i];
    DiscFit& f = res.discs[i];
    f.sign = d.sign;
    f.photo = d.photo;
    f.light = st.light[st.cfg.two && d.sign < 0];
    if (st.cfg.field == 2) f.squeeze = d.sq[0], f.angle = d.sq[1];
    else if (st.cfg.field == 1) {
      double px = d.g[0] + d.ref_x - geo.ocx, py = -(d.g[1] + d.ref_y - geo.ocy), r = std::hypot(px, py);
      f.squeeze = 1 - st.cat[0] * std::pow(r / geo.halfdiag, st.cat[1]);
      f.angle = std::atan2(py, px);
    } else f.squeeze = 1, f.angle = 0;
  }
  g_last = in;
  return res;
}

double model_value(const FitResult& r, const DiscFit& d, const Photo& ph, double x, double y) {
  // the model through the lens file's own parameters
  const Lens& l = r.lens;
  Config c;
  c.fam = (d.sign < 0 ? l.near : l.far).family;
  const Profile& p = d.sign < 0 ? l.near : l.far;
  std::vector<double> prof;
  switch (c.fam) {
    case ProfileFamily::Flat: break;
    case ProfileFamily::Gaussian:
    case ProfileFamily::RampUp:
    case ProfileFamily::RampDown: prof = {p.a}; break;
    case ProfileFamily::Donut:
    case ProfileFamily::Rim: prof = {p.a, p.b}; break;
    case ProfileFamily::Table:
      c.knots = (int)p.table.size();
      prof.assign(p.table.begin(), p.table.end());
      break;
  }
  prof.resize(std::max<size_t>(prof.size(), 2));
  c.blades = l.blades;
  c.field = 2;  // the disc's own squeeze (fitted or from the cat's eye)
  Geometry geo;
  double g[6] = {d.cx, d.cy, d.radius, d.background, d.scale, d.sigma};
  double sq[2] = {d.squeeze, d.angle};
  double ap[2] = {l.rotation_deg * M_PI / 180, l.curvature};
  double cat[2] = {0, 2};
  double light[1] = {d.light};
  return eval_model(c, geo, d.sign, x, y, g, sq, prof.data(), ap, cat, light);
}

std::vector<double> normalised_profile(const Profile& p, int bins) {
  std::vector<double> v(bins);
  double m1 = p.moment1();  // mean over the unit disc = 2 M1
  for (int i = 0; i < bins; ++i) v[i] = p.eval((i + 0.5f) / bins) / (2 * m1);
  return v;
}

void radial_profiles(const std::vector<Photo>& photos, const FitResult& r, int bins, std::vector<double>* measured,
                     std::vector<double>* fitted) {
  std::vector<double> sum(bins, 0), cnt(bins, 0);
  const Lens& l = r.lens;
  std::vector<float> L = l.block(photos[0].full_w, photos[0].full_h);
  for (auto& d : r.discs) {
    const Photo& ph = photos[d.photo];
    // the disc's scale in units of the normalised profile: A * 2 M1
    const Profile& p = d.sign < 0 ? l.near : l.far;
    double norm = d.scale * 2 * p.moment1();
    int R = (int)std::ceil(d.radius) + 2;
    float ex = (float)std::cos(d.angle), ey = (float)std::sin(d.angle);
    for (int y = (int)d.cy - R; y <= (int)d.cy + R; ++y)
      for (int x = (int)d.cx - R; x <= (int)d.cx + R; ++x) {
        int lx = x - ph.x0, ly = y - ph.y0;
        if (lx < 0 || ly < 0 || lx >= ph.w || ly >= ph.h) continue;
        size_t i = (size_t)ly * ph.w + lx;
        if (ph.sat[i]) continue;
        float dx = (float)(x + 0.5 - d.cx), dy = (float)(-(y + 0.5 - d.cy));
        float ux, uy;
        bk_offset_to_lens(dx, dy, (float)(d.sign * d.radius), (float)d.squeeze, ex, ey, &ux, &uy);
        float rho = bk_aperture_rho(L.data(), ux, uy);
        // keep a pixel and a half away from the soft edge
        if (rho >= 1.f - 1.5f / (float)d.radius) continue;
        int b = std::min(bins - 1, (int)(rho * bins));
        sum[b] += (ph.v[i] - d.background) / norm;
        cnt[b] += 1;
      }
  }
  measured->assign(bins, NAN);
  for (int b = 0; b < bins; ++b)
    if (cnt[b] > 0) (*measured)[b] = sum[b] / cnt[b];
  // fitted: averaged over the far profile (near when there are only near discs)
  bool far = false;
  for (auto& d : r.discs) far |= d.sign > 0;
  *fitted = normalised_profile(far ? l.far : l.near, bins);
}

std::string result_json(const FitResult& r, const std::vector<Photo>& photos, const Detection& det) {
  nlohmann::ordered_json j = nlohmann::ordered_json::parse(lens_to_json(r.lens));
  nlohmann::ordered_json f;
  std::vector<std::string> ph;
  for (auto& p : photos) ph.push_back(p.path);
  f["photos"] = ph;
  f["discs"] = r.discs.size();
  f["rejected"] = det.rejected.size();
  f["pixels"] = r.pixels;
  f["criterion"] = "BIC = n ln(chi2 / n) + k ln n";
  f["rule"] = "per stage, the fewest parameters within the margin of the lowest BIC";
  f["bic_margin"] = r.bic_margin;
  nlohmann::ordered_json cands = nlohmann::ordered_json::array();
  for (auto& c : r.candidates)
    cands.push_back({{"stage", c.stage}, {"model", c.name}, {"params", c.params}, {"chi2", c.cost},
                     {"bic", c.bic}, {"delta_bic", c.delta_bic}, {"converged", c.converged}, {"chosen", c.chosen}});
  f["candidates"] = cands;
  f["field_model"] = r.field_model;
  nlohmann::ordered_json se;
  for (auto& s : r.std_errors) se[s.first] = s.second;
  f["std_errors"] = se;
  f["ill_conditioned"] = r.ill_conditioned;
  if (!r.warning.empty()) f["warning"] = r.warning;
  nlohmann::ordered_json dj = nlohmann::ordered_json::array();
  for (auto& d : r.discs)
    dj.push_back({{"x", d.cx}, {"y", d.cy}, {"radius", d.radius}, {"radius_se", d.se_radius},
                  {"squeeze", d.squeeze}, {"edge_sigma", d.sigma}, {"light_radius", d.light},
                  {"near", d.sign < 0}});
  f["disc_fits"] = dj;
  j["fit"] = f;
  return j.dump(2) + "\n";
}

}  // namespace bokeh::fit
