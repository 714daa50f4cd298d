// The lens model (docs/lens-model.md): bokeh profiles, diaphragm, cat's eye,
// and the camera that turns depth into a signed circle-of-confusion radius.
// One JSON format for renderer, tracer and fitter.
#pragma once
#include <cmath>
#include <string>
#include <vector>

#include "kernels/bokeh_math.h"

namespace bokeh {

enum class ProfileFamily { Flat, Gaussian, RampUp, RampDown, Donut, Rim, Table };

const char* family_name(ProfileFamily f);
// Parses "flat", "gaussian", "ramp_up", "ramp_down", "donut", "rim", "table".
// Throws naming `where` when unknown.
ProfileFamily parse_family(const std::string& s, const std::string& where);

// A radial density p(rho) on [0, 1]. Parameters per family:
//   gaussian: a = sigma (> 0)          ramp_up / ramp_down: a = strength in [0, 1]
//   donut: a = inner radius [0, 1), b = edge softness >= 0
//   rim: a = rim strength >= 0, b = rim width (0, 1]
//   table: values at equally spaced rho = k / (n - 1), n in [2, 64], all >= 0
struct Profile {
  ProfileFamily family = ProfileFamily::Flat;
  float a = 0.f, b = 0.f;
  std::vector<float> table;

  static Profile flat() { return {}; }
  static Profile gaussian(float sigma) { return {ProfileFamily::Gaussian, sigma, 0.f, {}}; }
  static Profile ramp_up(float t) { return {ProfileFamily::RampUp, t, 0.f, {}}; }
  static Profile ramp_down(float t) { return {ProfileFamily::RampDown, t, 0.f, {}}; }
  static Profile donut(float inner, float soft = 0.f) { return {ProfileFamily::Donut, inner, soft, {}}; }
  static Profile rim(float strength, float width) { return {ProfileFamily::Rim, strength, width, {}}; }
  static Profile tabulated(std::vector<float> v) { return {ProfileFamily::Table, 0.f, 0.f, std::move(v)}; }

  // Throws bokeh::Error "<where>.<field> = <value>: <rule>".
  void validate(const std::string& where) const;
  // Evaluates the unnormalised p(rho) through the shared header.
  float eval(float rho) const;
  // M1 = integral_0^1 p(rho) rho drho (double precision quadrature).
  double moment1() const;
  // Writes this profile's record (BK_P_SIZE floats) with the given norm.
  void write_record(float* rec, float norm) const;
  // The span path's staircase: nested flat discs (radius, amplitude), outer
  // radius ascending; each annulus keeps the profile's energy, and neighbours
  // closer than tol * max(p) are merged (a flat profile is one disc).
  std::vector<std::pair<float, float>> rings(float tol = kRingTolerance, int max_rings = BK_MAX_RINGS) const;
  void write_rings(float* rec, float tol = kRingTolerance, int max_rings = BK_MAX_RINGS) const;
  static constexpr float kRingTolerance = 0.02f;
  float b_soft() const { return b; }
};

struct Lens {
  std::string name = "custom";
  Profile far = Profile::flat();
  Profile near = Profile::flat();
  int blades = 0;              // 0 = circle, else 3..16
  float rotation_deg = 0.f;    // angle of the first blade vertex, counter-clockwise from +x
  float curvature = 0.f;       // 0 = straight blades, 1 = circle
  float cat_k = 0.f;           // squeeze at the corner: s(1) = 1 - k, k in [0, 1)
  float cat_gamma = 2.f;       // > 0

  void validate(const std::string& where) const;
  // Theta = integral over theta of r_edge(theta)^2 (aperture area = Theta / 2).
  double theta_integral() const;
  // The flat float block the shared maths reads, for an image of width x height
  // pixels whose optical centre is the image centre.
  // (Kept for the process, keyed by the lens's fields and the size: the
  // same every frame of a sequence.)
  std::vector<float> block(int width, int height) const;
  // Writes the diaphragm and cat's eye fields of a lens block.
  void write_aperture(float* L) const;
  // The outline as a convex polygon (x0, y0, x1, y1, ...) counter-clockwise in
  // camera coordinates; L is a block with the blade data filled in.
  std::vector<float> outline_polygon(const float* L) const;

 private:
  std::vector<float> build_block(int width, int height) const;
};

// The diaphragm and cat's eye fields of a lens block (BK_L_BLADES .. the blade
// normals), for callers that vary them without building a whole block (the
// fitter); rotation in radians.
void write_aperture_fields(float* L, int blades, double rotation_rad, double curvature, double cat_k,
                           double cat_gamma);

// Named presets: "ideal" (flat circle), "gaussian", "vintage" (ramp-down
// centre-bright far, bright-rim near), "mirror" (donut), "soap-bubble"
// (bright rim), "anamorphic-ish" (cat's eye heavy), "hexagon", "heptagon".
std::vector<std::string> preset_names();
Lens preset(const std::string& name);  // throws on unknown, listing names

// A profile from a flag: "flat", "gaussian:0.4", "ramp_up:0.8", "donut:0.45:0.05",
// "rim:2:0.15", "table:1,0.9,0.6,0.2".
Profile parse_profile_spec(const std::string& spec, const std::string& where);

// JSON (see docs/lens-format.md). `source` names the file for messages.
Lens lens_from_json_text(const std::string& text, const std::string& source);
Lens load_lens(const std::string& path);
std::string lens_to_json(const Lens& lens);

// The camera: how depth becomes a signed CoC radius in pixels.
struct Camera {
  enum class Mode { Physical, Artist };
  Mode mode = Mode::Physical;
  // physical (model.md section 1)
  double focal_mm = 50.0;
  double fstop = 2.8;
  double focus = 0.0;          // focus distance, scene units
  double sensor_width_mm = 36.0;
  double unit_mm = 1000.0;     // mm per scene unit (m -> 1000)
  // artist: R = scale * (1/focus - 1/z), clamped to +-max_radius
  double artist_scale = 0.0;   // pixels * scene units
  double max_radius = 256.0;   // clamp for both modes, pixels

  void validate() const;
  // Signed sprite radius (pixels): > 0 behind focus, < 0 in front. `width_px`
  // is the image (display) width. z in scene units, may be +inf.
  // (inline: it runs per pixel; the frame's pass over the depth takes 9%
  // fewer instructions than through a call)
  double radius_px(double z, int width_px) const;
  // The same function of z for one width, its constants worked out once:
  // coc(w)(z) is radius_px(z, w), bit for bit (the same operations in the
  // same order).  For passes over a frame's depth: through the camera's
  // fields the divisions by constants were redone per pixel.
  struct Coc {
    bool artist = false;
    double k0 = 0, k1 = 0, S = 0, unit = 0, Sf = 0, width = 0, sensor = 0, max_radius = 0;
    double operator()(double z) const;
  };
  Coc coc(int width_px) const;
  std::string describe() const;
};

inline Camera::Coc Camera::coc(int width_px) const {
  Coc f;
  f.artist = mode == Mode::Artist;
  if (f.artist) {
    f.k0 = artist_scale;
    f.k1 = 1.0 / focus;
  } else {
    const double A = focal_mm / fstop;
    f.k0 = A * focal_mm;
    f.S = focus * unit_mm;
    f.unit = unit_mm;
    f.Sf = f.S - focal_mm;
    f.width = width_px;
    f.sensor = sensor_width_mm;
  }
  f.max_radius = max_radius;
  return f;
}

inline double Camera::Coc::operator()(double z) const {
  double R;
  if (artist) {
    double inv = std::isinf(z) ? 0.0 : 1.0 / z;
    R = k0 * (k1 - inv);
  } else {
    const double zu = z * unit;
    double c = std::isinf(z) ? k0 / Sf : k0 * (zu - S) / (zu * Sf);
    R = 0.5 * c * width / sensor;
  }
  if (R > max_radius) R = max_radius;
  if (R < -max_radius) R = -max_radius;
  return R;
}

inline double Camera::radius_px(double z, int width_px) const { return coc(width_px)(z); }

}  // namespace bokeh
