// Disc detection (OpenCV): threshold, connected components, moments; the
// rejection rules of docs/fit.md.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>

#include "fit.h"

namespace bokeh::fit {

static std::string fmt_pos(double x, double y) {
  char b[64];
  std::snprintf(b, sizeof b, "(%.1f, %.1f)", x, y);
  return b;
}

Detection detect_discs(const std::vector<Photo>& photos, const DetectOptions& opt) {
  Detection det;
  std::vector<double> noises;
  for (size_t pi = 0; pi < photos.size(); ++pi) {
    const Photo& ph = photos[pi];
    cv::Mat img(ph.h, ph.w, CV_32F, (void*)ph.v.data());
    // background and noise: median and MAD of the whole region (discs cover a small share)
    std::vector<float> s(ph.v);
    size_t mid = s.size() / 2;
    std::nth_element(s.begin(), s.begin() + mid, s.end());
    const double bg = s[mid];
    for (auto& v : s) v = std::fabs(v - (float)bg);
    std::nth_element(s.begin(), s.begin() + mid, s.end());
    const double sigma = std::max(1.4826 * s[mid], 1e-6);
    noises.push_back(sigma);
    double peak = 0;
    for (float v : ph.v) peak = std::max(peak, (double)v);
    double thr = opt.threshold > 0 ? opt.threshold : bg + std::max(6 * sigma, 0.04 * (peak - bg));
    cv::Mat blur;
    cv::GaussianBlur(img, blur, cv::Size(3, 3), 0.8);
    cv::Mat mask = blur > thr;  // CV_8U 0/255
    cv::Mat labels, stats, cents;
    int n = cv::connectedComponentsWithStats(mask, labels, stats, cents, 8, CV_32S);
    struct Cand {
      Disc d;
      int label;
      bool ok = true;
      std::string why;
    };
    std::vector<Cand> cands;
    for (int l = 1; l < n; ++l) {
      int area = stats.at<int>(l, cv::CC_STAT_AREA);
      if (area < opt.min_area) continue;
      int bx = stats.at<int>(l, cv::CC_STAT_LEFT), by = stats.at<int>(l, cv::CC_STAT_TOP);
      int bw = stats.at<int>(l, cv::CC_STAT_WIDTH), bh = stats.at<int>(l, cv::CC_STAT_HEIGHT);
      Cand c;
      c.label = l;
      Disc& d = c.d;
      d.photo = (int)pi;
      d.sign = ph.sign;
      // moments of the binary region; saturated share
      double m00 = 0, m10 = 0, m01 = 0, pk = 0;
      long nsat = 0;
      for (int y = by; y < by + bh; ++y)
        for (int x = bx; x < bx + bw; ++x)
          if (labels.at<int>(y, x) == l) {
            m00 += 1, m10 += x + 0.5, m01 += y + 0.5;
            nsat += ph.sat[(size_t)y * ph.w + x];
            pk = std::max(pk, (double)ph.v[(size_t)y * ph.w + x]);
          }
      double mx = m10 / m00, my = m01 / m00, sxx = 0, syy = 0, sxy = 0;
      for (int y = by; y < by + bh; ++y)
        for (int x = bx; x < bx + bw; ++x)
          if (labels.at<int>(y, x) == l) {
            double dx = x + 0.5 - mx, dy = y + 0.5 - my;
            sxx += dx * dx, syy += dy * dy, sxy += dx * dy;
          }
      sxx /= m00, syy /= m00, sxy /= m00;
      double tr = sxx + syy, det2 = std::sqrt(std::max(0.0, 0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy));
      double l1 = 0.5 * tr + det2, l2 = std::max(1e-6, 0.5 * tr - det2);
      double a = 2 * std::sqrt(l1), b = 2 * std::sqrt(l2);
      // the minor axis direction, image coordinates, then camera (y up)
      double ang_major = 0.5 * std::atan2(2 * sxy, sxx - syy);
      double mix = -std::sin(ang_major), miy = std::cos(ang_major);
      d.cx = mx + ph.x0;
      d.cy = my + ph.y0;
      d.radius = a;
      d.squeeze = std::min(1.0, b / a);
      d.angle = std::atan2(-miy, mix);
      d.peak = pk;
      d.background = bg;
      d.saturated_share = nsat / m00;
      int margin = std::max(4, (int)std::ceil(0.35 * a));
      d.bx0 = std::max(0, bx - margin);
      d.by0 = std::max(0, by - margin);
      d.bx1 = std::min(ph.w, bx + bw + margin);
      d.by1 = std::min(ph.h, by + bh + margin);
      if (bx <= 1 || by <= 1 || bx + bw >= ph.w - 1 || by + bh >= ph.h - 1) {
        c.ok = false;
        c.why = "touches the border of the image or region";
      } else {
        // overlapping discs merge into one blob that is not convex
        std::vector<std::vector<cv::Point>> contours;
        cv::Mat one = (labels(cv::Rect(bx, by, bw, bh)) == l);
        cv::findContours(one, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
        double carea = 0, harea = 0;
        for (auto& ct : contours) {
          carea += cv::contourArea(ct);
          std::vector<cv::Point> hull;
          cv::convexHull(ct, hull);
          harea += cv::contourArea(hull);
        }
        double solidity = harea > 0 ? carea / harea : 1;
        // the deepest dent of the outline: two overlapping discs leave a waist
        double depth = 0;
        for (auto& ct : contours) {
          if (ct.size() < 8) continue;
          std::vector<int> hull_idx;
          cv::convexHull(ct, hull_idx, false, false);
          std::sort(hull_idx.begin(), hull_idx.end());
          if (hull_idx.size() < 3) continue;
          std::vector<cv::Vec4i> defects;
          try {
            cv::convexityDefects(ct, hull_idx, defects);
          } catch (const cv::Exception&) {
            defects.clear();
          }
          for (auto& df : defects) depth = std::max(depth, df[3] / 256.0);
        }
        const double max_depth = std::max(1.6, 0.12 * a);
        if (contours.size() > 1 || solidity < 0.88 || depth > max_depth) {
          char b2[160];
          std::snprintf(b2, sizeof b2,
                        "overlaps another disc (blob not convex: solidity %.2f (min 0.88), dent %.1f px (max %.1f))",
                        solidity, depth, max_depth);
          c.ok = false;
          c.why = b2;
        } else if (d.saturated_share > opt.max_saturated) {
          char b2[128];
          std::snprintf(b2, sizeof b2, "too saturated (%.0f%% of its pixels at the clip level > %.0f%%)",
                        100 * d.saturated_share, 100 * opt.max_saturated);
          c.ok = false;
          c.why = b2;
        }
      }
      cands.push_back(c);
    }
    // discs whose fitting windows overlap another disc's region are too close
    for (size_t i = 0; i < cands.size(); ++i)
      for (size_t j = 0; j < cands.size(); ++j) {
        if (i == j) continue;
        const Disc &a = cands[i].d, &b = cands[j].d;
        double dist = std::hypot(a.cx - b.cx, a.cy - b.cy);
        if (dist < 1.25 * (a.radius + b.radius) + 4 && cands[i].ok) {
          cands[i].ok = false;
          cands[i].why = "overlaps or nearly touches the disc at " + fmt_pos(b.cx, b.cy);
        }
      }
    for (auto& c : cands) {
      if (c.ok) det.discs.push_back(c.d);
      else det.rejected.push_back({(int)pi, c.d.cx, c.d.cy, c.why});
    }
  }
  std::sort(noises.begin(), noises.end());
  det.noise = noises.empty() ? 0 : noises[noises.size() / 2];
  return det;
}

}  // namespace bokeh::fit
