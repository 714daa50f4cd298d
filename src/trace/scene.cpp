#include "trace/scene.h"

#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/error.h"

namespace bokeh::trace {

using nlohmann::json;

namespace {

std::string fmt(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

// All messages read "<source>: <field> = <value>: <rule>" or "<source>: <field>: <rule>".
struct Ctx {
  std::string source;
  std::string base_dir;
  [[noreturn]] void bad(const std::string& field, const std::string& rule) const {
    throw Error(source + ": " + field + ": " + rule);
  }
  [[noreturn]] void bad(const std::string& field, double v, const std::string& rule) const {
    throw Error(source + ": " + field + " = " + fmt(v) + ": " + rule);
  }
  void known(const json& j, const std::string& where, std::initializer_list<const char*> keys) const {
    for (auto it = j.begin(); it != j.end(); ++it) {
      bool ok = false;
      for (const char* k : keys) ok |= it.key() == k;
      if (!ok) {
        std::string all;
        for (const char* k : keys) all += (all.empty() ? "" : ", ") + std::string(k);
        bad(where.empty() ? it.key() : where + "." + it.key(), "unknown field (known: " + all + ")");
      }
    }
  }
  const json& object(const json& j, const std::string& where) const {
    if (!j.is_object()) bad(where, "must be an object");
    return j;
  }
  double number(const json& j, const char* key, const std::string& where, double def, bool required) const {
    if (!j.contains(key)) {
      if (required) bad(where + "." + key, "missing (a number)");
      return def;
    }
    const json& v = j.at(key);
    if (!v.is_number()) bad(where + "." + key, "must be a number");
    double x = v.get<double>();
    if (!std::isfinite(x)) bad(where + "." + key, x, "must be finite");
    return x;
  }
  Vec3 vec3(const json& j, const char* key, const std::string& where, const Vec3* def) const {
    if (!j.contains(key)) {
      if (!def) bad(where + "." + key, "missing (an array of 3 numbers)");
      return *def;
    }
    return vec3v(j.at(key), where + "." + key);
  }
  Vec3 vec3v(const json& v, const std::string& field) const {
    if (!v.is_array() || v.size() != 3) bad(field, "must be an array of 3 numbers");
    double c[3];
    for (int i = 0; i < 3; ++i) {
      if (!v[i].is_number()) bad(field + "[" + std::to_string(i) + "]", "must be a number");
      c[i] = v[i].get<double>();
      if (!std::isfinite(c[i])) bad(field + "[" + std::to_string(i) + "]", c[i], "must be finite");
    }
    return {c[0], c[1], c[2]};
  }
  std::string path(const std::string& p) const {
    if (p.empty() || p[0] == '/' || base_dir.empty()) return p;
    return base_dir + "/" + p;
  }
};

double unit_mm_of(const std::string& u) {
  if (u == "m") return 1000.0;
  if (u == "cm") return 10.0;
  if (u == "mm") return 1.0;
  return -1.0;
}

CameraSpec parse_camera(const Ctx& cx, const json& j) {
  const std::string w = "camera";
  cx.object(j, w);
  cx.known(j, w, {"resolution", "focal_length_mm", "sensor_width_mm", "fov_deg", "position", "look_at", "up",
                  "focus_distance", "f_stop", "units", "comment"});
  CameraSpec c;
  if (!j.contains("resolution")) cx.bad(w + ".resolution", "missing ([width, height] in pixels)");
  const json& r = j["resolution"];
  if (!r.is_array() || r.size() != 2 || !r[0].is_number_integer() || !r[1].is_number_integer())
    cx.bad(w + ".resolution", "must be [width, height], two integers");
  c.width = r[0].get<int>();
  c.height = r[1].get<int>();
  if (c.width < 1 || c.width > 16384) cx.bad(w + ".resolution[0]", c.width, "must be in 1..16384");
  if (c.height < 1 || c.height > 16384) cx.bad(w + ".resolution[1]", c.height, "must be in 1..16384");
  c.focal_mm = cx.number(j, "focal_length_mm", w, 50, true);
  if (!(c.focal_mm > 0)) cx.bad(w + ".focal_length_mm", c.focal_mm, "must be > 0");
  c.fstop = cx.number(j, "f_stop", w, 2.8, true);
  if (!(c.fstop > 0)) cx.bad(w + ".f_stop", c.fstop, "must be > 0");
  if (j.contains("units")) {
    if (!j["units"].is_string()) cx.bad(w + ".units", "must be a string: \"m\", \"cm\" or \"mm\"");
    c.units = j["units"].get<std::string>();
  }
  c.unit_mm = unit_mm_of(c.units);
  if (c.unit_mm < 0) cx.bad(w + ".units = \"" + c.units + "\"", "must be \"m\", \"cm\" or \"mm\"");
  c.focus = cx.number(j, "focus_distance", w, 0, true);
  if (!(c.focus * c.unit_mm > c.focal_mm))
    cx.bad(w + ".focus_distance", c.focus,
           "must be beyond the focal length (" + fmt(c.focal_mm / c.unit_mm) + " " + c.units + ")");
  if (j.contains("sensor_width_mm") && j.contains("fov_deg"))
    cx.bad(w, "give sensor_width_mm or fov_deg, not both");
  c.sensor_width_mm = cx.number(j, "sensor_width_mm", w, 36, false);
  if (!(c.sensor_width_mm > 0)) cx.bad(w + ".sensor_width_mm", c.sensor_width_mm, "must be > 0");
  if (j.contains("fov_deg")) {
    // horizontal field of view of the focused camera: the sensor sits at the
    // image distance v = f S / (S - f), so W = 2 v tan(fov / 2)
    double fov = cx.number(j, "fov_deg", w, 40, true);
    if (!(fov > 0 && fov < 170)) cx.bad(w + ".fov_deg", fov, "must be in (0, 170) degrees");
    double S = c.focus * c.unit_mm;
    double v = c.focal_mm * S / (S - c.focal_mm);
    c.sensor_width_mm = 2 * v * std::tan(0.5 * fov * M_PI / 180.0);
  }
  Vec3 zero{0, 0, 0}, yup{0, 1, 0};
  c.position = cx.vec3(j, "position", w, &zero);
  c.look_at = cx.vec3(j, "look_at", w, nullptr);
  c.up = cx.vec3(j, "up", w, &yup);
  Vec3 fw = c.look_at - c.position;
  if (!(length(fw) > 0)) cx.bad(w + ".look_at", "must differ from camera.position");
  if (!(length(cross(normalize(fw), c.up)) > 1e-6)) cx.bad(w + ".up", "must not be parallel to the view direction");
  return c;
}

Texture parse_texture(const Ctx& cx, const json& v, const std::string& field) {
  Texture t;
  if (v.is_array()) {
    t.a = cx.vec3v(v, field);
    return t;
  }
  if (!v.is_object() || v.size() != 1)
    cx.bad(field, "must be [r, g, b] or one of {\"checker\": ..}, {\"gradient\": ..}, {\"image\": ..}");
  const std::string kind = v.begin().key();
  const json& o = v.begin().value();
  const std::string w = field + "." + kind;
  cx.object(o, w);
  if (kind == "checker") {
    cx.known(o, w, {"a", "b", "scale"});
    t.kind = Texture::Kind::Checker;
    t.a = cx.vec3(o, "a", w, nullptr);
    t.b = cx.vec3(o, "b", w, nullptr);
    t.scale = cx.number(o, "scale", w, 1, false);
    if (!(t.scale > 0)) cx.bad(w + ".scale", t.scale, "must be > 0 (square size, scene units)");
  } else if (kind == "gradient") {
    cx.known(o, w, {"a", "b", "from", "to"});
    t.kind = Texture::Kind::Gradient;
    t.a = cx.vec3(o, "a", w, nullptr);
    t.b = cx.vec3(o, "b", w, nullptr);
    t.from = cx.vec3(o, "from", w, nullptr);
    t.to = cx.vec3(o, "to", w, nullptr);
    if (!(length(t.to - t.from) > 0)) cx.bad(w + ".to", "must differ from " + w + ".from");
  } else if (kind == "image") {
    cx.known(o, w, {"file", "scale", "linear"});
    t.kind = Texture::Kind::Image;
    if (!o.contains("file") || !o["file"].is_string()) cx.bad(w + ".file", "missing (an image file name)");
    t.scale = cx.number(o, "scale", w, 1, false);
    if (!(t.scale > 0)) cx.bad(w + ".scale", t.scale, "must be > 0 (tile size on planes, scene units)");
    int lin = -1;
    if (o.contains("linear")) {
      if (!o["linear"].is_boolean()) cx.bad(w + ".linear", "must be true or false");
      lin = o["linear"].get<bool>() ? 1 : 0;
    }
    try {
      t.image = load_texture_image(cx.path(o["file"].get<std::string>()), lin);
    } catch (const Error& e) {
      throw Error(cx.source + ": " + w + ".file: " + e.what());
    }
  } else {
    cx.bad(field + "." + kind, "unknown texture (checker, gradient, image)");
  }
  return t;
}

Material parse_material(const Ctx& cx, const json& j, const std::string& w) {
  cx.object(j, w);
  cx.known(j, w, {"emission", "color", "strength", "comment"});
  Material m;
  bool e = j.contains("emission"), c = j.contains("color");
  if (e == c) cx.bad(w, "give exactly one of \"emission\" (emitter) or \"color\" (unlit albedo)");
  m.emissive = e;
  m.radiance = parse_texture(cx, e ? j["emission"] : j["color"], w + (e ? ".emission" : ".color"));
  m.strength = cx.number(j, "strength", w, 1, false);
  if (!(m.strength >= 0)) cx.bad(w + ".strength", m.strength, "must be >= 0");
  auto nonneg = [&](const Vec3& v, const char* f) {
    for (int i = 0; i < 3; ++i)
      if (!(v[i] >= 0)) cx.bad(w + "." + f, v[i], "colours must be >= 0");
  };
  nonneg(m.radiance.a, "a");
  nonneg(m.radiance.b, "b");
  return m;
}

// Unit tangents for a plane or disc with unit normal n: t1 along the hint
// (projected into the plane) or, by default, perpendicular to a helper axis
// (+y unless the normal is nearly vertical, then +x); t2 = n x t1.
void tangents(const Vec3& n, const Vec3* hint, Vec3* t1, Vec3* t2) {
  if (hint) {
    *t1 = normalize(*hint - n * dot(*hint, n));
  } else {
    Vec3 h = std::fabs(n.y) < 0.9 ? Vec3{0, 1, 0} : Vec3{1, 0, 0};
    *t1 = normalize(cross(h, n));
  }
  *t2 = cross(n, *t1);
}

Primitive parse_primitive(const Ctx& cx, const json& j, const std::string& w,
                          const std::map<std::string, int>& named, std::vector<Material>& mats) {
  cx.object(j, w);
  if (!j.contains("type") || !j["type"].is_string())
    cx.bad(w + ".type", "missing (sphere, plane, rectangle, disc)");
  std::string type = j["type"].get<std::string>();
  Primitive p;
  if (type == "sphere") {
    cx.known(j, w, {"type", "center", "radius", "material", "name", "comment"});
    p.type = Primitive::Type::Sphere;
    p.c = cx.vec3(j, "center", w, nullptr);
    p.radius = cx.number(j, "radius", w, 0, true);
    if (!(p.radius > 0)) cx.bad(w + ".radius", p.radius, "must be > 0");
  } else if (type == "plane") {
    cx.known(j, w, {"type", "point", "normal", "tangent", "material", "name", "comment"});
    p.type = Primitive::Type::Plane;
    p.c = cx.vec3(j, "point", w, nullptr);
    Vec3 n = cx.vec3(j, "normal", w, nullptr);
    if (!(length(n) > 0)) cx.bad(w + ".normal", "must not be zero");
    p.n = normalize(n);
    Vec3 hint;
    if (j.contains("tangent")) hint = cx.vec3(j, "tangent", w, nullptr);
    if (j.contains("tangent") && !(length(cross(hint, p.n)) > 1e-9)) cx.bad(w + ".tangent", "must not be parallel to the normal");
    tangents(p.n, j.contains("tangent") ? &hint : nullptr, &p.t1, &p.t2);
  } else if (type == "disc") {
    cx.known(j, w, {"type", "center", "normal", "radius", "tangent", "material", "name", "comment"});
    p.type = Primitive::Type::Disc;
    p.c = cx.vec3(j, "center", w, nullptr);
    Vec3 n = cx.vec3(j, "normal", w, nullptr);
    if (!(length(n) > 0)) cx.bad(w + ".normal", "must not be zero");
    p.n = normalize(n);
    p.radius = cx.number(j, "radius", w, 0, true);
    if (!(p.radius > 0)) cx.bad(w + ".radius", p.radius, "must be > 0");
    Vec3 hint;
    if (j.contains("tangent")) hint = cx.vec3(j, "tangent", w, nullptr);
    if (j.contains("tangent") && !(length(cross(hint, p.n)) > 1e-9)) cx.bad(w + ".tangent", "must not be parallel to the normal");
    tangents(p.n, j.contains("tangent") ? &hint : nullptr, &p.t1, &p.t2);
  } else if (type == "rectangle") {
    cx.known(j, w, {"type", "center", "u", "v", "material", "name", "comment"});
    p.type = Primitive::Type::Rectangle;
    p.c = cx.vec3(j, "center", w, nullptr);
    p.t1 = cx.vec3(j, "u", w, nullptr);
    p.t2 = cx.vec3(j, "v", w, nullptr);
    Vec3 n = cross(p.t1, p.t2);
    if (!(length(n) > 1e-12 * length(p.t1) * length(p.t2)) || !(length(p.t1) > 0))
      cx.bad(w + ".v", "the edges u and v must be non-zero and not parallel");
    p.n = normalize(n);
    double uu = dot(p.t1, p.t1), vv = dot(p.t2, p.t2), uv = dot(p.t1, p.t2), det = uu * vv - uv * uv;
    p.d1 = (p.t1 * vv - p.t2 * uv) * (1.0 / det);
    p.d2 = (p.t2 * uu - p.t1 * uv) * (1.0 / det);
  } else {
    cx.bad(w + ".type = \"" + type + "\"", "unknown primitive (sphere, plane, rectangle, disc)");
  }
  if (!j.contains("material")) cx.bad(w + ".material", "missing (a material object or the name of one in \"materials\")");
  const json& m = j["material"];
  if (m.is_string()) {
    auto it = named.find(m.get<std::string>());
    if (it == named.end()) cx.bad(w + ".material = \"" + m.get<std::string>() + "\"", "no such entry in \"materials\"");
    p.material = it->second;
  } else {
    mats.push_back(parse_material(cx, m, w + ".material"));
    p.material = (int)mats.size() - 1;
  }
  p.scale = mats[p.material].radiance.scale;
  return p;
}

}  // namespace

Scene scene_from_json_text(const std::string& text, const std::string& source, const std::string& base_dir) {
  Ctx cx{source, base_dir};
  json j;
  try {
    j = json::parse(text);
  } catch (const json::parse_error& e) {
    throw Error(source + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) throw Error(source + ": the scene must be a JSON object");
  cx.known(j, "", {"camera", "lens", "lens_file", "preset", "background", "materials", "primitives", "comment",
                   "version", "name"});
  Scene s;
  s.source = source;
  if (!j.contains("camera")) cx.bad("camera", "missing");
  s.camera = parse_camera(cx, j["camera"]);
  int nl = (int)j.contains("lens") + (int)j.contains("lens_file") + (int)j.contains("preset");
  if (nl > 1) cx.bad("lens", "give one of \"lens\", \"lens_file\" and \"preset\"");
  if (j.contains("lens")) {
    if (!j["lens"].is_object()) cx.bad("lens", "must be a lens object (docs/lens-format.md)");
    s.lens = lens_from_json_text(j["lens"].dump(), source + ": lens");
  } else if (j.contains("lens_file")) {
    if (!j["lens_file"].is_string()) cx.bad("lens_file", "must be a file name");
    s.lens = load_lens(cx.path(j["lens_file"].get<std::string>()));
  } else if (j.contains("preset")) {
    if (!j["preset"].is_string()) cx.bad("preset", "must be a preset name");
    try {
      s.lens = preset(j["preset"].get<std::string>());
    } catch (const Error& e) {
      throw Error(source + ": " + e.what());
    }
  } else {
    s.lens = preset("ideal");
  }
  Vec3 black{0, 0, 0};
  s.background = cx.vec3(j, "background", "", &black);
  for (int i = 0; i < 3; ++i)
    if (!(s.background[i] >= 0)) cx.bad("background", s.background[i], "radiance must be >= 0");
  std::map<std::string, int> named;
  if (j.contains("materials")) {
    const json& m = cx.object(j["materials"], "materials");
    for (auto it = m.begin(); it != m.end(); ++it) {
      s.materials.push_back(parse_material(cx, it.value(), "materials." + it.key()));
      named[it.key()] = (int)s.materials.size() - 1;
    }
  }
  if (!j.contains("primitives") || !j["primitives"].is_array())
    cx.bad("primitives", "missing (an array of sphere, plane, rectangle and disc objects)");
  const json& ps = j["primitives"];
  for (size_t i = 0; i < ps.size(); ++i)
    s.prims.push_back(parse_primitive(cx, ps[i], "primitives[" + std::to_string(i) + "]", named, s.materials));
  return s;
}

Scene load_scene(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw Error(path + ": cannot open scene file");
  std::stringstream ss;
  ss << f.rdbuf();
  size_t sl = path.find_last_of('/');
  std::string dir = sl == std::string::npos ? "" : (sl == 0 ? "/" : path.substr(0, sl));
  return scene_from_json_text(ss.str(), path, dir);
}

// ---- geometry ----

bool Scene::intersect(const Vec3& o, const Vec3& d, double tmin, double tmax, Hit* hit) const {
  double best = tmax;
  int bi = -1;
  const double dd = dot(d, d);
  for (size_t i = 0; i < prims.size(); ++i) {
    const Primitive& p = prims[i];
    double t;
    if (p.type == Primitive::Type::Sphere) {
      // |o + t d - c|^2 = r^2
      Vec3 oc = o - p.c;
      double b = dot(oc, d) / dd;
      double c = (dot(oc, oc) - p.radius * p.radius) / dd;
      double disc = b * b - c;
      if (disc < 0) continue;
      double sq = std::sqrt(disc);
      t = -b - sq;
      if (t <= tmin) t = -b + sq;
    } else {
      double den = dot(d, p.n);
      if (den == 0) continue;
      t = dot(p.c - o, p.n) / den;
      if (!(t > tmin && t < best)) continue;
      if (p.type != Primitive::Type::Plane) {
        Vec3 q = o + d * t - p.c;
        if (p.type == Primitive::Type::Disc) {
          if (dot(q, q) > p.radius * p.radius) continue;
        } else {
          double a = dot(q, p.d1), b = dot(q, p.d2);
          if (std::fabs(a) > 0.5 || std::fabs(b) > 0.5) continue;
        }
      }
    }
    if (t > tmin && t < best) {
      best = t;
      bi = (int)i;
    }
  }
  if (bi < 0) return false;
  hit->t = best;
  hit->prim = bi;
  return true;
}

Vec3 Scene::radiance(const Hit& h, const Vec3& o, const Vec3& d) const {
  const Primitive& p = prims[h.prim];
  const Material& m = materials[p.material];
  SurfacePoint sp;
  sp.p = o + d * h.t;
  if (m.radiance.kind != Texture::Kind::Constant) {
    Vec3 q = sp.p - p.c;
    switch (p.type) {
      case Primitive::Type::Sphere: {
        // pole +y, longitude from +x towards -z; nv = 1 at the north pole
        Vec3 l = q * (1.0 / p.radius);
        double phi = std::atan2(-l.z, l.x);
        double th = std::acos(std::fmax(-1.0, std::fmin(1.0, l.y)));
        sp.nu = phi / (2 * M_PI) + 0.5;
        sp.nv = 1.0 - th / M_PI;
        sp.mu = sp.nu * 2 * M_PI * p.radius;
        sp.mv = sp.nv * M_PI * p.radius;
        break;
      }
      case Primitive::Type::Plane:
        sp.mu = dot(q, p.t1);
        sp.mv = dot(q, p.t2);
        sp.nu = sp.mu / p.scale;
        sp.nv = sp.mv / p.scale;
        break;
      case Primitive::Type::Disc:
        sp.mu = dot(q, p.t1);
        sp.mv = dot(q, p.t2);
        sp.nu = 0.5 + 0.5 * sp.mu / p.radius;
        sp.nv = 0.5 + 0.5 * sp.mv / p.radius;
        break;
      case Primitive::Type::Rectangle: {
        sp.nu = dot(q, p.d1) + 0.5;
        sp.nv = dot(q, p.d2) + 0.5;
        sp.mu = sp.nu * length(p.t1);
        sp.mv = sp.nv * length(p.t2);
        break;
      }
    }
  }
  return m.radiance.eval(sp) * m.strength;
}

Vec3 Texture::eval(const SurfacePoint& sp) const {
  switch (kind) {
    case Kind::Constant: return a;
    case Kind::Checker: {
      long k = (long)std::floor(sp.mu / scale) + (long)std::floor(sp.mv / scale);
      return (k & 1) ? b : a;
    }
    case Kind::Gradient: {
      Vec3 ax = to - from;
      double t = dot(sp.p - from, ax) / dot(ax, ax);
      t = std::fmax(0.0, std::fmin(1.0, t));
      return a * (1 - t) + b * t;
    }
    case Kind::Image: {
      // bilinear, repeating; nv = 0 is the bottom row
      const TextureImage& im = *image;
      double x = (sp.nu - std::floor(sp.nu)) * im.width - 0.5;
      double y = (1.0 - (sp.nv - std::floor(sp.nv))) * im.height - 0.5;
      long x0 = (long)std::floor(x), y0 = (long)std::floor(y);
      double fx = x - x0, fy = y - y0;
      auto at = [&](long xi, long yi) {
        xi = ((xi % im.width) + im.width) % im.width;
        yi = ((yi % im.height) + im.height) % im.height;
        const float* p = &im.rgb[3 * ((size_t)yi * im.width + xi)];
        return Vec3{p[0], p[1], p[2]};
      };
      return at(x0, y0) * ((1 - fx) * (1 - fy)) + at(x0 + 1, y0) * (fx * (1 - fy)) + at(x0, y0 + 1) * ((1 - fx) * fy) +
             at(x0 + 1, y0 + 1) * (fx * fy);
    }
  }
  return a;
}

}  // namespace bokeh::trace
