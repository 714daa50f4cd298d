#include "trace/tracer.h"

#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <thread>

#include "core/error.h"
#include "kernels/bokeh_math.h"
#include "trace/lens_sampler.h"
#include "trace/sampling.h"

namespace bokeh::trace {

TraceCamera::TraceCamera(const CameraSpec& c) : width(c.width), height(c.height), spec(c) {
  o = c.position;
  fwd = normalize(c.look_at - c.position);
  right = normalize(cross(fwd, c.up));
  up = cross(right, fwd);
  const double S = c.focus * c.unit_mm;
  image_distance_mm = c.focal_mm * S / (S - c.focal_mm);
  fx = image_distance_mm * c.width / c.sensor_width_mm;
  focus = c.focus;
  lens_radius = 0.5 * (c.focal_mm / c.fstop) / c.unit_mm;
}

Camera TraceCamera::camera() const {
  Camera cam;
  cam.mode = Camera::Mode::Physical;
  cam.focal_mm = spec.focal_mm;
  cam.fstop = spec.fstop;
  cam.focus = spec.focus;
  cam.sensor_width_mm = spec.sensor_width_mm;
  cam.unit_mm = spec.unit_mm;
  return cam;
}

Vec3 TraceCamera::focus_point(double px, double py) const {
  // film point in camera coordinates (pixels, y up), then scaled to z = S
  double x = px - 0.5 * width, y = -(py - 0.5 * height);
  return o + (right * (x / fx) + up * (y / fx) + fwd) * focus;
}

bool TraceCamera::project(const Vec3& p, double* px, double* py) const {
  Vec3 q = p - o;
  double z = dot(q, fwd);
  if (!(z > 0)) return false;
  *px = 0.5 * width + fx * dot(q, right) / z;
  *py = 0.5 * height - fx * dot(q, up) / z;
  return true;
}

void TraceOptions::validate() const {
  if (spp < 1 || spp > (1 << 24)) throw Error("spp = " + std::to_string(spp) + ": must be in 1..16777216");
  if (threads < 0) throw Error("threads = " + std::to_string(threads) + ": must be >= 0 (0 = all cores)");
  if (pinhole_aa < 1 || pinhole_aa > 64)
    throw Error("pinhole_aa = " + std::to_string(pinhole_aa) + ": must be in 1..64");
}

namespace {

// Runs rows(y) for every image row on `threads` threads (rows handed out in
// order through a counter; each row writes only its own pixels, so the result
// does not depend on the schedule) with a progress bar.
template <class F>
int for_rows(int height, int threads, const char* label, bool progress, F rows) {
  int T = threads > 0 ? threads : (int)std::max(1u, std::thread::hardware_concurrency());
  T = std::min(T, height);
  std::atomic<int> next{0}, done{0};
  std::mutex mu;
  Progress prog(label, progress ? height : 0);
  std::exception_ptr err;
  auto work = [&]() {
    try {
      for (int y; (y = next.fetch_add(1)) < height;) {
        rows(y);
        int d = done.fetch_add(1) + 1;
        std::lock_guard<std::mutex> lk(mu);
        prog.update(d);
      }
    } catch (...) {
      std::lock_guard<std::mutex> lk(mu);
      if (!err) err = std::current_exception();
      next = height;
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < T; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  if (err) std::rethrow_exception(err);
  prog.finish();
  return T;
}

double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace

PinholeImage render_pinhole(const Scene& scene, const TraceOptions& opt, TraceStats* stats) {
  opt.validate();
  const TraceCamera cam(scene.camera);
  PinholeImage im;
  im.width = cam.width;
  im.height = cam.height;
  im.rgba.assign((size_t)im.width * im.height * 4, 0.f);
  im.z.assign((size_t)im.width * im.height, std::numeric_limits<float>::infinity());
  const int aa = opt.pinhole_aa;
  double t0 = now_s();
  int T = for_rows(im.height, opt.threads, "trace pinhole", opt.progress, [&](int y) {
    for (int x = 0; x < im.width; ++x) {
      const size_t p = (size_t)y * im.width + x;
      Pcg32 rng(pixel_key(opt.seed, p, 4));
      // depth: one ray through the pixel centre, as production renderers write it
      Hit h;
      Vec3 d = cam.focus_point(x + 0.5, y + 0.5) - cam.o;
      if (scene.intersect(cam.o, d, 1e-9, INFINITY, &h)) im.z[p] = (float)cam.depth(cam.o + d * h.t);
      // colour: aa x aa jittered sub-pixel samples (box filter)
      Vec3 acc;
      double cov = 0;
      for (int j = 0; j < aa; ++j)
        for (int i = 0; i < aa; ++i) {
          double px = x + (i + rng.uniform()) / aa, py = y + (j + rng.uniform()) / aa;
          Vec3 ds = cam.focus_point(px, py) - cam.o;
          if (scene.intersect(cam.o, ds, 1e-9, INFINITY, &h)) {
            acc += scene.radiance(h, cam.o, ds);
            cov += 1;
          } else {
            acc += scene.background;
          }
        }
      const double k = 1.0 / (aa * aa);
      im.rgba[4 * p] = (float)(acc.x * k);
      im.rgba[4 * p + 1] = (float)(acc.y * k);
      im.rgba[4 * p + 2] = (float)(acc.z * k);
      im.rgba[4 * p + 3] = (float)(cov * k);
    }
  });
  if (stats) {
    stats->seconds = now_s() - t0;
    stats->rays = (long long)im.width * im.height * (aa * aa + 1);
    stats->threads = T;
  }
  return im;
}

ReferenceImage render_reference(const Scene& scene, const TraceOptions& opt, TraceStats* stats) {
  opt.validate();
  const TraceCamera cam(scene.camera);
  const std::vector<float> block = scene.lens.block(cam.width, cam.height);
  const LensSampler sampler(block);
  const float* L = sampler.block();
  const int N = opt.spp;
  ReferenceImage im;
  im.width = cam.width;
  im.height = cam.height;
  im.spp = N;
  im.rgba.assign((size_t)im.width * im.height * 4, 0.f);
  if (opt.variance) im.var.assign((size_t)im.width * im.height * 4, 0.f);
  double t0 = now_s();
  int T = for_rows(im.height, opt.threads, "trace reference", opt.progress, [&](int y) {
    for (int x = 0; x < im.width; ++x) {
      const size_t p = (size_t)y * im.width + x;
      Pcg32 rng(pixel_key(opt.seed, p, 1));
      const Sobol4 sobol(pixel_key(opt.seed, p, 2));
      double sum[4] = {0, 0, 0, 0}, sq[4] = {0, 0, 0, 0};
      for (int s = 0; s < N; ++s) {
        // film position inside the pixel and a point of the lens's primary sample space
        double jx, jy, xi1, xi2;
        if (opt.stratified) {
          // one 4D point: lens (the dimensions that matter most) first
          double q[4];
          sobol.sample((uint32_t)s, q);
          xi1 = q[0];
          xi2 = q[1];
          jx = q[2];
          jy = q[3];
        } else {
          jx = rng.uniform();
          jy = rng.uniform();
          xi1 = rng.uniform();
          xi2 = rng.uniform();
        }
        const double px = x + jx, py = y + jy;
        double v[4] = {0, 0, 0, 0};
        LensSample ls = sampler.sample(xi1, xi2);
        if (ls.pdf > 0) {
          // cat's eye: squeeze the lens point along this film point's radial direction
          float ex, ey;
          const double sq_f = bk_film_squeeze(L, (float)px, (float)py, &ex, &ey);
          const double ur = ls.ux * ex + ls.uy * ey;
          const double ux = ls.ux + (sq_f - 1.0) * ur * ex, uy = ls.uy + (sq_f - 1.0) * ur * ey;
          // ray from the lens point through the focus-plane point of this film position
          const Vec3 a = cam.lens_point(ux, uy);
          const Vec3 d = cam.focus_point(px, py) - a;
          Hit h;
          Vec3 rad;
          bool near = false;
          if (scene.intersect(a, d, 1e-9, INFINITY, &h)) {
            near = cam.depth(a + d * h.t) < cam.focus;
            rad = scene.radiance(h, a, d);
            v[3] = 1;
          } else {
            rad = scene.background;  // at infinity: behind focus
          }
          // weight: the profile of the hit's side of the focus plane over the mixture density
          const double w = sampler.density(ls, near) / ls.pdf;
          v[0] = rad.x * w;
          v[1] = rad.y * w;
          v[2] = rad.z * w;
          v[3] *= w;
        }
        for (int c = 0; c < 4; ++c) {
          sum[c] += v[c];
          sq[c] += v[c] * v[c];
        }
      }
      for (int c = 0; c < 4; ++c) {
        const double m = sum[c] / N;
        im.rgba[4 * p + c] = (float)m;
        if (opt.variance)
          im.var[4 * p + c] = N > 1 ? (float)(std::fmax(0.0, sq[c] - N * m * m) / ((double)N * (N - 1))) : 0.f;
      }
    }
  });
  if (stats) {
    stats->seconds = now_s() - t0;
    stats->rays = (long long)im.width * im.height * N;
    stats->threads = T;
  }
  return im;
}

}  // namespace bokeh::trace
