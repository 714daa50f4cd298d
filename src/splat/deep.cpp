#include "splat/deep.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/error.h"

namespace bokeh {

DeepPlanes split_deep(const std::vector<uint32_t>& offset, const std::vector<float>& rgba,
                      const std::vector<float>& z, int width, int height, const Camera& cam, int full_width) {
  const size_t n = (size_t)width * height;
  if (offset.size() != n + 1 || rgba.size() != 4 * (size_t)offset[n] || z.size() != (size_t)offset[n])
    throw Error("deep input: sample arrays do not match the frame");
  const float inf = std::numeric_limits<float>::infinity();
  DeepPlanes D;
  D.front_rgba.assign(4 * n, 0.f);
  D.front_z.assign(n, inf);
  D.behind_rgba.assign(4 * n, 0.f);
  D.behind_z.assign(n, inf);
  D.samples = (long)offset[n];
  for (size_t p = 0; p < n; ++p) {
    const uint32_t b = offset[p], e = offset[p + 1];
    D.max_samples = std::max(D.max_samples, (int)(e - b));
    float acc[2][4] = {{0, 0, 0, 0}, {0, 0, 0, 0}};
    int group = -1;   // 0: front surface, 1: behind
    double R0 = 0;
    bool any[2] = {false, false};
    for (uint32_t k = b; k < e; ++k) {
      const float* c = &rgba[4 * (size_t)k];
      if (!(std::isfinite(c[0]) && std::isfinite(c[1]) && std::isfinite(c[2]) && std::isfinite(c[3]))) {
        ++D.dropped;
        continue;
      }
      if (group < 0) {
        group = 0;
        R0 = cam.radius_px(z[k], full_width);
        D.front_z[p] = z[k];
      } else if (group == 0) {
        double R = cam.radius_px(z[k], full_width);
        if (R - R0 > std::max((double)kDeepSurfaceGap, std::fabs(R0) / 3.0)) {
          group = 1;
          D.behind_z[p] = z[k];
        } else {
          ++D.merged_front;
        }
      }
      float* a = acc[group];
      const float t = 1.f - a[3];
      for (int i = 0; i < 4; ++i) a[i] += t * c[i];
      any[group] = true;
    }
    if (group < 0) ++D.empty;
    for (int i = 0; i < 4; ++i) D.front_rgba[4 * p + i] = acc[0][i];
    if (any[1]) {
      for (int i = 0; i < 4; ++i) D.behind_rgba[4 * p + i] = acc[1][i];
      ++D.pixels_behind;
    }
  }
  return D;
}

}  // namespace bokeh
