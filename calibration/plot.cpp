// The diagnostic PNG (OpenCV drawing): per disc the photo, the model and the
// residual side by side, and the measured against the fitted radial profile.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "fit.h"

namespace bokeh::fit {

void write_plot(const std::string& path, const std::vector<Photo>& photos, const Detection& det,
                const FitResult& r) {
  const int cell = 96, maxd = 8;
  const int nd = std::min((int)r.discs.size(), maxd);
  const int W = std::max(3 * cell + 20, 560), plotH = 260;
  const int H = 30 + nd * (cell + 6) + plotH + 40;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(30, 30, 30));
  auto text = [&](const std::string& s, int x, int y, double sc = 0.4, cv::Scalar c = cv::Scalar(230, 230, 230)) {
    cv::putText(img, s, cv::Point(x, y), cv::FONT_HERSHEY_SIMPLEX, sc, c, 1, cv::LINE_AA);
  };
  text("photo", 10, 18), text("model", 10 + cell + 4, 18), text("residual (x4, grey = 0)", 10 + 2 * (cell + 4), 18);
  for (int k = 0; k < nd; ++k) {
    const DiscFit& d = r.discs[k];
    const Photo& ph = photos[d.photo];
    const int R = (int)std::ceil(d.radius * 1.3) + 3;
    const double top = d.background + d.scale * 1.6;
    const int y0 = 26 + k * (cell + 6);
    for (int j = 0; j < cell; ++j)
      for (int i = 0; i < cell; ++i) {
        double x = d.cx - R + (i + 0.5) * 2.0 * R / cell, y = d.cy - R + (j + 0.5) * 2.0 * R / cell;
        int lx = (int)std::floor(x) - ph.x0, ly = (int)std::floor(y) - ph.y0;
        if (lx < 0 || ly < 0 || lx >= ph.w || ly >= ph.h) continue;
        size_t idx = (size_t)ly * ph.w + lx;
        double v = ph.v[idx];
        double m = model_value(r, d, ph, std::floor(x) + 0.5, std::floor(y) + 0.5);
        auto tone = [&](double a) { return (uchar)std::clamp(255.0 * std::pow(std::max(0.0, (a - d.background) / (top - d.background)), 0.6), 0.0, 255.0); };
        uchar a = tone(v), b = tone(m);
        img.at<cv::Vec3b>(y0 + j, 10 + i) = ph.sat[idx] ? cv::Vec3b(0, 0, 255) : cv::Vec3b(a, a, a);
        img.at<cv::Vec3b>(y0 + j, 10 + cell + 4 + i) = cv::Vec3b(b, b, b);
        double res = (v - m) / (top - d.background) * 4;
        uchar g = (uchar)std::clamp(128 + 127 * res, 0.0, 255.0);
        img.at<cv::Vec3b>(y0 + j, 10 + 2 * (cell + 4) + i) =
            ph.sat[idx] ? cv::Vec3b(0, 0, 160) : (res > 0 ? cv::Vec3b(128, 128, g) : cv::Vec3b(255 - g, 128, 128));
      }
    // the fitted outline on the photo
    std::vector<cv::Point> poly;
    std::vector<float> L = r.lens.block(photos[0].full_w, photos[0].full_h);
    double ex = std::cos(d.angle), ey = std::sin(d.angle);
    for (int t = 0; t < 180; ++t) {
      double th = 2 * M_PI * t / 180;
      float ux = (float)std::cos(th), uy = (float)std::sin(th);
      double re = 1.0 / bk_aperture_rho(L.data(), ux, uy);
      double lx = d.sign * d.radius * re * ux, ly = d.sign * d.radius * re * uy;
      // squeeze along (ex, ey)
      double dr = lx * ex + ly * ey;
      lx -= (1 - d.squeeze) * dr * ex, ly -= (1 - d.squeeze) * dr * ey;
      double px = (lx + R) * cell / (2.0 * R), py = (-ly + R) * cell / (2.0 * R);
      poly.push_back(cv::Point(10 + (int)(px + (d.cx - std::floor(d.cx) - 0.5) * 0), y0 + (int)py));
    }
    cv::polylines(img, poly, true, cv::Scalar(0, 200, 255), 1, cv::LINE_AA);
    char b[96];
    std::snprintf(b, sizeof b, "(%.0f,%.0f) R %.2f s %.2f", d.cx, d.cy, d.radius, d.squeeze);
    text(b, 10 + 3 * (cell + 4), y0 + 14, 0.38);
  }
  // radial profiles
  std::vector<double> meas, fitp;
  const int bins = 24;
  radial_profiles(photos, r, bins, &meas, &fitp);
  const int px0 = 50, py0 = 30 + nd * (cell + 6) + 10, pw = W - 80, ph = plotH - 40;
  double vmax = 0;
  for (double v : meas) if (std::isfinite(v)) vmax = std::max(vmax, v);
  for (double v : fitp) vmax = std::max(vmax, v);
  vmax = std::max(1.0, vmax * 1.1);
  cv::rectangle(img, cv::Rect(px0, py0, pw, ph), cv::Scalar(90, 90, 90));
  for (int t = 0; t <= 4; ++t) {
    char b[16];
    std::snprintf(b, sizeof b, "%.1f", vmax * t / 4);
    text(b, 10, py0 + ph - ph * t / 4 + 4, 0.35);
    std::snprintf(b, sizeof b, "%.2f", t / 4.0);
    text(b, px0 + pw * t / 4 - 10, py0 + ph + 14, 0.35);
  }
  auto P = [&](int bidx, double v) { return cv::Point(px0 + (int)((bidx + 0.5) * pw / bins), py0 + ph - (int)(v / vmax * ph)); };
  for (int b = 0; b + 1 < bins; ++b) cv::line(img, P(b, fitp[b]), P(b + 1, fitp[b + 1]), cv::Scalar(0, 200, 255), 2, cv::LINE_AA);
  for (int b = 0; b < bins; ++b)
    if (std::isfinite(meas[b])) cv::circle(img, P(b, meas[b]), 3, cv::Scalar(255, 255, 255), -1, cv::LINE_AA);
  std::string fam = family_name(r.lens.far.family);
  text("radial profile (normalised, mean over the disc = 1): dots measured, line fitted (" + fam + ")", px0,
       py0 - 4, 0.38);
  text("rho", px0 + pw / 2, py0 + ph + 30, 0.4);
  (void)det;
  std::string tmp = path + ".tmp.png";
  if (!cv::imwrite(tmp, img) || std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw Error(path + ": cannot write the diagnostic plot");
  }
}

}  // namespace bokeh::fit
