// The tracer's scene: a thin-lens camera, the lens model, and primitives whose
// radiance does not depend on the view direction (emissive and unlit
// textured surfaces).  Format: docs/scene-format.md.
#pragma once
#include <memory>
#include <string>
#include <vector>

#include "lens/lens.h"
#include "trace/vec3.h"

namespace bokeh::trace {

// A linear RGB float image for textures (rows top to bottom).
struct TextureImage {
  int width = 0, height = 0;
  std::vector<float> rgb;  // 3 floats per pixel, linear
};
// Reads an image through OpenImageIO; 8-bit and 16-bit integer files and any
// file tagged sRGB are decoded from sRGB to linear unless `linear` says they
// already are.  Throws bokeh::Error naming the file.
std::shared_ptr<const TextureImage> load_texture_image(const std::string& path, int linear /* -1 auto, 0, 1 */);

// Where a ray met a surface, with the surface's two parametrisations.
struct SurfacePoint {
  Vec3 p;            // world position
  double mu = 0, mv = 0;  // metric surface coordinates (scene units)
  double nu = 0, nv = 0;  // normalised coordinates: [0, 1]^2 over a finite primitive, metric / scale on planes
};

struct Texture {
  enum class Kind { Constant, Checker, Gradient, Image };
  Kind kind = Kind::Constant;
  Vec3 a, b;               // constant colour = a; checker / gradient colours
  double scale = 1.0;      // checker square size; image tile size on planes
  Vec3 from, to;           // gradient end points (world)
  std::shared_ptr<const TextureImage> image;
  Vec3 eval(const SurfacePoint& sp) const;
};

struct Material {
  Texture radiance;        // emitted (emissive) or unlit (albedo under unit light) radiance
  double strength = 1.0;   // multiplies the texture
  bool emissive = false;
};

struct Primitive {
  enum class Type { Sphere, Plane, Rectangle, Disc };
  Type type = Type::Sphere;
  Vec3 c;                  // sphere / disc / rectangle centre, a point of a plane
  Vec3 n;                  // unit normal (plane, disc, rectangle)
  Vec3 t1, t2;             // plane / disc: unit tangents; rectangle: edge vectors (full length)
  Vec3 d1, d2;             // rectangle: dual vectors, local coordinate = dot(q, d1)
  double radius = 0;       // sphere / disc
  double scale = 1.0;      // for image textures on planes (material's)
  int material = 0;
};

struct Hit {
  double t = 0;
  int prim = -1;
};

struct CameraSpec {
  int width = 0, height = 0;
  double focal_mm = 50, sensor_width_mm = 36, fstop = 2.8;
  double focus = 0;        // focus distance, scene units (along the optical axis)
  std::string units = "m";
  double unit_mm = 1000;
  Vec3 position{0, 0, 0}, look_at{0, 0, 1}, up{0, 1, 0};
};

struct Scene {
  std::string source;      // file name for messages
  CameraSpec camera;
  Lens lens;
  Vec3 background;         // radiance at infinity
  std::vector<Material> materials;
  std::vector<Primitive> prims;

  // Nearest hit with t in (tmin, tmax); `d` need not be normalised.
  bool intersect(const Vec3& o, const Vec3& d, double tmin, double tmax, Hit* hit) const;
  // Radiance leaving the hit point (view independent).
  Vec3 radiance(const Hit& h, const Vec3& o, const Vec3& d) const;
};

// Parses a scene.  `source` names it in messages; relative file names
// (lens_file, image textures) resolve against `base_dir`.  Throws
// bokeh::Error "<source>: <field> = <value>: <rule>".
Scene scene_from_json_text(const std::string& text, const std::string& source, const std::string& base_dir);
Scene load_scene(const std::string& path);

}  // namespace bokeh::trace
