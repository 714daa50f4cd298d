#include "compare/metrics.h"

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace bokeh::compare {

Image from_rgba(const std::vector<float>& rgba, int width, int height) {
  Image im(width, height);
  for (size_t i = 0; i < im.pixels(); ++i)
    for (int c = 0; c < 3; ++c) im.rgb[i * 3 + c] = rgba[i * 4 + c];
  return im;
}

long sanitize(Image& img) {
  long n = 0;
  for (float& v : img.rgb)
    if (!std::isfinite(v)) {
      v = 0.f;
      ++n;
    }
  return n;
}

float srgb_encode(float v) {
  if (!(v > 0.f)) return 0.f;  // NaN -> 0
  if (v > 1.f) v = 1.f;
  return v <= 0.0031308f ? 12.92f * v : 1.055f * std::pow(v, 1.f / 2.4f) - 0.055f;
}

float srgb_decode(float e) {
  if (!(e > 0.f)) return 0.f;
  if (e > 1.f) e = 1.f;
  return e <= 0.04045f ? e / 12.92f : std::pow((e + 0.055f) / 1.055f, 2.4f);
}

Image tonemap(const Image& lin) {
  Image t(lin.width, lin.height);
  for (size_t i = 0; i < lin.rgb.size(); ++i) t.rgb[i] = srgb_encode(lin.rgb[i]);
  return t;
}

double rmse(const Image& a, const Image& b, const std::vector<uint8_t>* mask) {
  double s = 0;
  size_t n = 0;
  for (size_t i = 0; i < a.pixels(); ++i) {
    if (mask && !(*mask)[i]) continue;
    for (int c = 0; c < 3; ++c) {
      double d = (double)a.rgb[i * 3 + c] - (double)b.rgb[i * 3 + c];
      s += d * d;
    }
    n += 3;
  }
  return n ? std::sqrt(s / (double)n) : kNaN;
}

double psnr(double e, double peak) {
  if (std::isnan(e)) return kNaN;
  if (e == 0) return std::numeric_limits<double>::infinity();
  return 20.0 * std::log10(peak / e);
}

double max_value(const Image& img) {
  double m = 0;
  for (float v : img.rgb)
    if (std::isfinite(v)) m = std::max(m, (double)v);
  return m;
}

double ssim(const std::vector<float>& a, const std::vector<float>& b, int width, int height) {
  cv::Mat x(height, width, CV_64F), y(height, width, CV_64F);
  for (int r = 0; r < height; ++r)
    for (int c = 0; c < width; ++c) {
      x.at<double>(r, c) = a[(size_t)r * width + c];
      y.at<double>(r, c) = b[(size_t)r * width + c];
    }
  const double C1 = 0.01 * 0.01, C2 = 0.03 * 0.03;
  const cv::Size win(11, 11);
  const double sigma = 1.5;
  cv::Mat mx, my, xx, yy, xy;
  cv::GaussianBlur(x, mx, win, sigma);
  cv::GaussianBlur(y, my, win, sigma);
  cv::GaussianBlur(x.mul(x), xx, win, sigma);
  cv::GaussianBlur(y.mul(y), yy, win, sigma);
  cv::GaussianBlur(x.mul(y), xy, win, sigma);
  cv::Mat mx2 = mx.mul(mx), my2 = my.mul(my), mxy = mx.mul(my);
  cv::Mat sx = xx - mx2, sy = yy - my2, sxy = xy - mxy;
  cv::Mat num = (2 * mxy + C1).mul(2 * sxy + C2);
  cv::Mat den = (mx2 + my2 + C1).mul(sx + sy + C2);
  cv::Mat map;
  cv::divide(num, den, map);
  return cv::mean(map)[0];
}

double ssim_tonemapped(const Image& a, const Image& b) {
  Image ta = tonemap(a), tb = tonemap(b);
  std::vector<float> la(a.pixels()), lb(a.pixels());
  for (size_t i = 0; i < a.pixels(); ++i) {
    la[i] = luma(&ta.rgb[i * 3]);
    lb[i] = luma(&tb.rgb[i * 3]);
  }
  return ssim(la, lb, a.width, a.height);
}

// ---- band ------------------------------------------------------------------

std::vector<uint8_t> edge_band(const std::vector<float>& z, int w, int h, const Camera* cam, int full_width,
                               const BandOptions& opt, std::vector<uint8_t>* edges_out) {
  const size_t n = (size_t)w * h;
  std::vector<double> R;
  if (cam) {
    R.resize(n);
    for (size_t i = 0; i < n; ++i) R[i] = cam->radius_px(z[i], full_width);
  }
  auto jump = [&](size_t i, size_t j) {
    if (cam) return std::fabs(R[i] - R[j]) > opt.coc_jump_px;
    double a = z[i], b = z[j];
    if (std::isinf(a) && std::isinf(b)) return false;
    if (std::isinf(a) || std::isinf(b)) return true;
    return std::fabs(a - b) / std::max(1e-30, std::min(a, b)) > opt.rel_depth_jump;
  };
  std::vector<uint8_t> edges(n, 0);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      size_t i = (size_t)y * w + x;
      if (x + 1 < w && jump(i, i + 1)) edges[i] = edges[i + 1] = 1;
      if (y + 1 < h && jump(i, i + w)) edges[i] = edges[i + w] = 1;
    }
  std::vector<uint8_t> band(n, 0);
  bool any = std::any_of(edges.begin(), edges.end(), [](uint8_t e) { return e != 0; });
  if (any) {
    cv::Mat src(h, w, CV_8U);
    for (size_t i = 0; i < n; ++i) src.data[i] = edges[i] ? 0 : 255;
    cv::Mat dist;
    cv::distanceTransform(src, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) band[(size_t)y * w + x] = dist.at<float>(y, x) <= opt.band_px ? 1 : 0;
  }
  if (edges_out) *edges_out = std::move(edges);
  return band;
}

// ---- highlights --------------------------------------------------------------

std::vector<Highlight> find_highlights(const Image& pin, const std::vector<float>& z, const Camera* cam,
                                       int full_width, const HighlightOptions& opt) {
  const int w = pin.width, h = pin.height;
  cv::Mat mask(h, w, CV_8U);
  for (size_t i = 0; i < pin.pixels(); ++i) mask.data[i] = luma(&pin.rgb[i * 3]) > opt.threshold ? 255 : 0;
  cv::Mat labels, stats, centroids;
  int nl = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  std::vector<Highlight> out;
  std::vector<std::vector<float>> zs(nl);
  std::vector<double> sw(nl, 0), sx(nl, 0), sy(nl, 0);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      int l = labels.at<int>(y, x);
      if (l <= 0) continue;
      double Y = luma(pin.at(x, y));
      sw[l] += Y;
      sx[l] += Y * (x + 0.5);
      sy[l] += Y * (y + 0.5);
      zs[l].push_back(z[(size_t)y * w + x]);
    }
  for (int l = 1; l < nl; ++l) {
    Highlight hl;
    hl.area = stats.at<int>(l, cv::CC_STAT_AREA);
    hl.x = sx[l] / sw[l];
    hl.y = sy[l] / sw[l];
    auto& v = zs[l];
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    hl.z = v[v.size() / 2];
    hl.radius_px = cam ? std::fabs(cam->radius_px(hl.z, full_width)) : 0.0;
    double own = std::sqrt(hl.area / M_PI);
    hl.window = (cam ? hl.radius_px : opt.fallback_radius) + own + opt.margin_px;
    out.push_back(hl);
  }
  // brightest first, at most max_count
  std::vector<size_t> order(out.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::vector<Highlight> sorted;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return sw[a + 1] > sw[b + 1]; });
  for (size_t i = 0; i < order.size() && (int)sorted.size() < opt.max_count; ++i) sorted.push_back(out[order[i]]);
  for (size_t i = 0; i < sorted.size(); ++i)
    for (size_t j = i + 1; j < sorted.size(); ++j)
      if (std::hypot(sorted[i].x - sorted[j].x, sorted[i].y - sorted[j].y) < sorted[i].window + sorted[j].window)
        sorted[i].isolated = sorted[j].isolated = false;
  return sorted;
}

namespace {
template <class F>
void for_disc(const Image& img, double cx, double cy, double r0, double r1, F f) {
  int x0 = std::max(0, (int)std::floor(cx - r1)), x1 = std::min(img.width - 1, (int)std::ceil(cx + r1));
  int y0 = std::max(0, (int)std::floor(cy - r1)), y1 = std::min(img.height - 1, (int)std::ceil(cy + r1));
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x) {
      double d = std::hypot(x + 0.5 - cx, y + 0.5 - cy);
      if (d > r0 && d <= r1) f(x, y);
      else if (r0 < 0 && d <= r1) f(x, y);
    }
}
}  // namespace

void set_backgrounds(std::vector<Highlight>& hl, const Image& ref) {
  for (auto& h : hl) {
    std::vector<float> ring;
    for_disc(ref, h.x, h.y, h.window, h.window + 2.0, [&](int x, int y) { ring.push_back(luma(ref.at(x, y))); });
    if (ring.empty()) {
      h.background = 0;
      continue;
    }
    std::nth_element(ring.begin(), ring.begin() + ring.size() / 2, ring.end());
    h.background = ring[ring.size() / 2];
  }
}

Moments measure(const Image& img, const Highlight& h) {
  Moments m;
  double sx = 0, sy = 0, sxx = 0;
  for_disc(img, h.x, h.y, -1.0, h.window, [&](int x, int y) {
    double wgt = std::max(0.0, (double)luma(img.at(x, y)) - h.background);
    m.energy += wgt;
    sx += wgt * (x + 0.5);
    sy += wgt * (y + 0.5);
    sxx += wgt * ((x + 0.5) * (x + 0.5) + (y + 0.5) * (y + 0.5));
  });
  if (m.energy > 0) {
    m.cx = sx / m.energy;
    m.cy = sy / m.energy;
    double var = sxx / m.energy - (m.cx * m.cx + m.cy * m.cy);
    m.radius = std::sqrt(std::max(0.0, var));
  } else {
    m.cx = h.x;
    m.cy = h.y;
  }
  return m;
}

Context make_context(const Image& reference, std::vector<uint8_t> band, std::vector<Highlight> highlights) {
  Context c;
  c.reference = &reference;
  c.reference_tm = tonemap(reference);
  c.band = std::move(band);
  c.highlights = std::move(highlights);
  set_backgrounds(c.highlights, reference);
  for (auto& h : c.highlights) c.reference_moments.push_back(measure(reference, h));
  c.peak = max_value(reference);
  if (!(c.peak > 0)) c.peak = 1.0;
  return c;
}

Metrics compute_metrics(const Context& ctx, const Image& out) {
  const Image& ref = *ctx.reference;
  Metrics m;
  Image out_tm = tonemap(out);
  m.rmse_lin = rmse(out, ref);
  m.psnr_lin = psnr(m.rmse_lin, ctx.peak);
  m.rmse_tm = rmse(out_tm, ctx.reference_tm);
  m.psnr_tm = psnr(m.rmse_tm, 1.0);
  m.ssim_tm = ssim_tonemapped(out, ref);
  std::vector<uint8_t> inv(ctx.band.size());
  for (size_t i = 0; i < inv.size(); ++i) inv[i] = !ctx.band[i];
  m.band_rmse_lin = rmse(out, ref, &ctx.band);
  m.else_rmse_lin = rmse(out, ref, &inv);
  m.band_rmse_tm = rmse(out_tm, ctx.reference_tm, &ctx.band);
  m.else_rmse_tm = rmse(out_tm, ctx.reference_tm, &inv);
  double se = 0, sc = 0, sr = 0;
  int n = 0;
  for (size_t i = 0; i < ctx.highlights.size(); ++i) {
    const Highlight& h = ctx.highlights[i];
    const Moments& r = ctx.reference_moments[i];
    if (!h.isolated || !(r.energy > 0) || !(r.radius > 0)) continue;
    HighlightError e;
    e.index = (int)i;
    e.ref = r;
    e.out = measure(out, h);
    e.energy_rel = std::fabs(e.out.energy - r.energy) / r.energy;
    e.centroid_px = std::hypot(e.out.cx - r.cx, e.out.cy - r.cy);
    e.radius_rel = std::fabs(e.out.radius - r.radius) / r.radius;
    se += e.energy_rel;
    sc += e.centroid_px;
    sr += e.radius_rel;
    ++n;
    m.per_highlight.push_back(e);
  }
  m.hl_count = n;
  if (n) {
    m.hl_energy_err = se / n;
    m.hl_centroid_err = sc / n;
    m.hl_radius_err = sr / n;
  }
  return m;
}

std::vector<float> abs_error_tm(const Image& a, const Image& b) {
  std::vector<float> e(a.pixels());
  for (size_t i = 0; i < e.size(); ++i)
    e[i] = (std::fabs(a.rgb[i * 3] - b.rgb[i * 3]) + std::fabs(a.rgb[i * 3 + 1] - b.rgb[i * 3 + 1]) +
            std::fabs(a.rgb[i * 3 + 2] - b.rgb[i * 3 + 2])) / 3.f;
  return e;
}

std::vector<float> abs_error_lin(const Image& a, const Image& b) {
  std::vector<float> e(a.pixels());
  for (size_t i = 0; i < e.size(); ++i) e[i] = std::fabs(luma(&a.rgb[i * 3]) - luma(&b.rgb[i * 3]));
  return e;
}

std::vector<Window> worst_windows(const std::vector<float>& err, int w, int h, int size, int count) {
  std::vector<Window> out;
  size = std::max(1, std::min(size, std::min(w, h)));
  // summed-area table
  std::vector<double> S((size_t)(w + 1) * (h + 1), 0.0);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      S[(size_t)(y + 1) * (w + 1) + x + 1] = err[(size_t)y * w + x] + S[(size_t)y * (w + 1) + x + 1] +
                                              S[(size_t)(y + 1) * (w + 1) + x] - S[(size_t)y * (w + 1) + x];
  auto sum = [&](int x, int y) {
    return S[(size_t)(y + size) * (w + 1) + x + size] - S[(size_t)y * (w + 1) + x + size] -
           S[(size_t)(y + size) * (w + 1) + x] + S[(size_t)y * (w + 1) + x];
  };
  for (int k = 0; k < count; ++k) {
    Window best;
    best.sum = 0;
    bool found = false;
    for (int y = 0; y + size <= h; ++y)
      for (int x = 0; x + size <= w; ++x) {
        bool overlaps = false;
        for (auto& o : out)
          if (x < o.x + size && o.x < x + size && y < o.y + size && o.y < y + size) {
            overlaps = true;
            break;
          }
        if (overlaps) continue;
        double s = sum(x, y);
        if (s > best.sum) {
          best = {x, y, size, s};
          found = true;
        }
      }
    if (!found) break;
    // centre the window on its error (the first maximum of a plateau sits at a corner)
    double sw = 0, sx = 0, sy = 0;
    for (int y = best.y; y < best.y + size; ++y)
      for (int x = best.x; x < best.x + size; ++x) {
        double e = err[(size_t)y * w + x];
        sw += e;
        sx += e * (x + 0.5);
        sy += e * (y + 0.5);
      }
    if (sw > 0) {
      int cx = (int)std::lround(sx / sw - 0.5 * size), cy = (int)std::lround(sy / sw - 0.5 * size);
      cx = std::max(0, std::min(w - size, cx));
      cy = std::max(0, std::min(h - size, cy));
      bool overlaps = false;
      for (auto& o : out)
        if (cx < o.x + size && o.x < cx + size && cy < o.y + size && o.y < cy + size) overlaps = true;
      if (!overlaps) {
        best.x = cx;
        best.y = cy;
        best.sum = sum(cx, cy);
      }
    }
    out.push_back(best);
  }
  return out;
}

}  // namespace bokeh::compare
