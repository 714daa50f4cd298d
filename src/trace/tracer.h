// The reference ray tracer (docs/tracer.md): a pinhole pass with depth, the
// input of `bokeh render`, and a lens-sampled reference with the lens model of
// model.md sections 1-5.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "lens/lens.h"
#include "trace/scene.h"

namespace bokeh::trace {

// The thin-lens camera in world space.  The sensor sits at the image distance
// v = f S / (S - f), so the pinhole projection has a focal length of
// fx = v * width / sensor_width pixels; with it the CoC of a point at depth z
// is exactly model.md's c(z) and matches Camera::radius_px.
struct TraceCamera {
  int width = 0, height = 0;
  Vec3 o, right, up, fwd;     // lens centre and camera axes (x right, y up, z forward)
  double fx = 0;              // pinhole focal length, pixels
  double focus = 0;           // S, scene units
  double lens_radius = 0;     // A / 2, scene units
  double image_distance_mm = 0;
  CameraSpec spec;

  explicit TraceCamera(const CameraSpec& c);
  // The renderer's camera for the same lens (header attributes, radius_px).
  Camera camera() const;
  // The point of the focus plane z = S that image position (px, py) sees
  // (pixel centres at integer + 0.5, rows going down).
  Vec3 focus_point(double px, double py) const;
  // World position of a (squeezed) unit-aperture lens point, camera coords.
  Vec3 lens_point(double ux, double uy) const { return o + (right * ux + up * uy) * lens_radius; }
  // Planar camera depth of a world point.
  double depth(const Vec3& p) const { return dot(p - o, fwd); }
  // Pinhole image position of a world point in front of the camera.
  bool project(const Vec3& p, double* px, double* py) const;
};

struct TraceOptions {
  int spp = 64;               // reference samples per pixel
  bool stratified = false;    // Owen-scrambled Sobol lens and film samples instead of independent ones
  uint64_t seed = 0;
  int threads = 0;            // 0 = all cores
  int pinhole_aa = 4;         // pinhole colour: aa x aa jittered sub-pixel samples
  bool variance = false;      // reference: also the per-pixel variance of the mean
  bool progress = true;
  void validate() const;      // throws bokeh::Error naming the field
};

struct TraceStats {
  long long rays = 0;
  double seconds = 0;
  int threads = 0;
  double rays_per_second() const { return seconds > 0 ? rays / seconds : 0; }
};

struct PinholeImage {
  int width = 0, height = 0;
  std::vector<float> rgba;    // 4 per pixel: radiance (premultiplied), alpha = geometry coverage
  std::vector<float> z;       // planar depth of the ray through the pixel centre, +inf on a miss
};

struct ReferenceImage {
  int width = 0, height = 0;
  int spp = 0;
  std::vector<float> rgba;    // 4 per pixel
  std::vector<float> var;     // 4 per pixel when requested: sample variance / spp
};

PinholeImage render_pinhole(const Scene& scene, const TraceOptions& opt, TraceStats* stats = nullptr);
ReferenceImage render_reference(const Scene& scene, const TraceOptions& opt, TraceStats* stats = nullptr);

}  // namespace bokeh::trace
