#include "lens/lens.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <cstring>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/error.h"

namespace bokeh {
namespace {

std::string fmt(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

[[noreturn]] void bad(const std::string& where, const std::string& field, double v,
                      const std::string& rule) {
  throw Error(where + "." + field + " = " + fmt(v) + ": " + rule);
}

// A few values computed from float keys, kept for the process: a lens's
// block and its profiles' moments are the same every frame of a sequence,
// and they took 10-13 ms of each 1080p frame before its parallel work began
// (two integrals of 10^5 and 65536 points per profile and block).  Keys
// compare bit for bit; the oldest entry makes way.
template <class V>
class Memo {
 public:
  template <class F>
  V get(const std::vector<float>& key, F&& compute) {
    {
      std::lock_guard<std::mutex> lock(m_);
      for (const auto& e : entries_)
        if (e.first.size() == key.size() && std::memcmp(e.first.data(), key.data(), key.size() * sizeof(float)) == 0)
          return e.second;
    }
    V v = compute();
    std::lock_guard<std::mutex> lock(m_);
    if (entries_.size() < kEntries) entries_.emplace_back(key, v);
    else entries_[next_++ % kEntries] = {key, v};
    return v;
  }

 private:
  static constexpr size_t kEntries = 8;
  std::mutex m_;
  std::vector<std::pair<std::vector<float>, V>> entries_;
  size_t next_ = 0;
};

}  // namespace

const char* family_name(ProfileFamily f) {
  switch (f) {
    case ProfileFamily::Flat: return "flat";
    case ProfileFamily::Gaussian: return "gaussian";
    case ProfileFamily::RampUp: return "ramp_up";
    case ProfileFamily::RampDown: return "ramp_down";
    case ProfileFamily::Donut: return "donut";
    case ProfileFamily::Rim: return "rim";
    case ProfileFamily::Table: return "table";
  }
  return "?";
}

ProfileFamily parse_family(const std::string& s, const std::string& where) {
  for (ProfileFamily f : {ProfileFamily::Flat, ProfileFamily::Gaussian, ProfileFamily::RampUp,
                          ProfileFamily::RampDown, ProfileFamily::Donut, ProfileFamily::Rim,
                          ProfileFamily::Table})
    if (s == family_name(f)) return f;
  if (s == "mirror") return ProfileFamily::Donut;
  if (s == "soap_bubble" || s == "bright_rim") return ProfileFamily::Rim;
  if (s == "tabulated") return ProfileFamily::Table;
  throw Error(where + " = \"" + s +
              "\": unknown profile (flat, gaussian, ramp_up, ramp_down, donut, rim, table)");
}

Profile parse_profile_spec(const std::string& spec, const std::string& where) {
  std::vector<std::string> parts;
  size_t a = 0;
  while (true) {
    size_t c = spec.find(':', a);
    parts.push_back(spec.substr(a, c == std::string::npos ? std::string::npos : c - a));
    if (c == std::string::npos) break;
    a = c + 1;
  }
  Profile p;
  p.family = parse_family(parts[0], where);
  auto val = [&](size_t i, float def) -> float {
    if (i >= parts.size() || parts[i].empty()) return def;
    char* end = nullptr;
    float v = std::strtof(parts[i].c_str(), &end);
    if (*end != '\0') throw Error(where + " = \"" + spec + "\": parameter \"" + parts[i] + "\" is not a number");
    return v;
  };
  switch (p.family) {
    case ProfileFamily::Flat: break;
    case ProfileFamily::Gaussian: p.a = val(1, 0.45f); break;
    case ProfileFamily::RampUp:
    case ProfileFamily::RampDown: p.a = val(1, 1.f); break;
    case ProfileFamily::Donut: p.a = val(1, 0.45f); p.b = val(2, 0.f); break;
    case ProfileFamily::Rim: p.a = val(1, 2.f); p.b = val(2, 0.15f); break;
    case ProfileFamily::Table: {
      if (parts.size() < 2) throw Error(where + " = \"" + spec + "\": table needs values, e.g. table:1,0.8,0.3");
      std::string v = parts[1];
      size_t b = 0;
      while (b <= v.size()) {
        size_t c = v.find(',', b);
        std::string t = v.substr(b, c == std::string::npos ? std::string::npos : c - b);
        char* end = nullptr;
        float x = std::strtof(t.c_str(), &end);
        if (t.empty() || *end != '\0') throw Error(where + " = \"" + spec + "\": \"" + t + "\" is not a number");
        p.table.push_back(x);
        if (c == std::string::npos) break;
        b = c + 1;
      }
      break;
    }
  }
  p.validate(where);
  return p;
}

void Profile::validate(const std::string& where) const {
  auto finite = [&](const char* n, float v) {
    if (!std::isfinite(v)) bad(where, n, v, "must be finite");
  };
  finite("a", a);
  finite("b", b);
  switch (family) {
    case ProfileFamily::Flat: break;
    case ProfileFamily::Gaussian:
      if (!(a > 0.02f)) bad(where, "sigma", a, "must be > 0.02");
      break;
    case ProfileFamily::RampUp:
    case ProfileFamily::RampDown:
      if (!(a >= 0.f && a <= 1.f)) bad(where, "strength", a, "must be in [0, 1]");
      break;
    case ProfileFamily::Donut:
      if (!(a >= 0.f && a < 0.95f)) bad(where, "inner", a, "must be in [0, 0.95)");
      if (!(b >= 0.f && a + b <= 1.f)) bad(where, "softness", b, "must be >= 0 with inner + softness <= 1");
      break;
    case ProfileFamily::Rim:
      if (!(a >= 0.f)) bad(where, "strength", a, "must be >= 0");
      if (!(b > 0.f && b <= 1.f)) bad(where, "width", b, "must be in (0, 1]");
      break;
    case ProfileFamily::Table: {
      if (table.size() < 2 || table.size() > BK_TABLE_MAX)
        bad(where, "values.size", (double)table.size(), "must be in [2, 64]");
      double sum = 0;
      for (size_t i = 0; i < table.size(); ++i) {
        if (!(table[i] >= 0.f) || !std::isfinite(table[i]))
          bad(where, "values[" + std::to_string(i) + "]", table[i], "must be finite and >= 0");
        sum += table[i];
      }
      if (!(sum > 0)) bad(where, "values", sum, "must not all be zero");
      break;
    }
  }
  if (!(moment1() > 1e-6)) bad(where, "profile", moment1(), "integrates to zero over the aperture");
}

float Profile::eval(float rho) const {
  float rec[BK_P_SIZE];
  write_record(rec, 1.f);
  return bk_profile_eval(rec, rho);
}

double Profile::moment1() const {
  std::vector<float> rec(BK_P_SIZE);
  write_record(rec.data(), 1.f);
  rec.insert(rec.end(), table.begin(), table.end());
  static Memo<double> memo;
  return memo.get(rec, [&] {
    // Midpoint rule on a fine grid: 1e5 panels put the error below 1e-7 for the
    // smooth families and below 1e-5 for the donut's and table's kinks.
    const int n = 100000;
    double acc = 0;
    for (int i = 0; i < n; ++i) {
      double r = (i + 0.5) / n;
      acc += bk_profile_eval(rec.data(), (float)r) * r;
    }
    return acc / n;
  });
}

void Profile::write_record(float* rec, float norm) const {
  for (int i = 0; i < BK_P_SIZE; ++i) rec[i] = 0.f;
  rec[BK_P_FAMILY] = (float)(int)family;
  rec[BK_P_A] = a;
  rec[BK_P_B] = b;
  rec[BK_P_NTAB] = (float)table.size();
  rec[BK_P_NORM] = norm;
  for (size_t i = 0; i < table.size() && i < BK_TABLE_MAX; ++i) rec[BK_P_TAB + i] = table[i];
}

void Lens::validate(const std::string& where) const {
  far.validate(where + ".far");
  near.validate(where + ".near");
  if (!(blades == 0 || (blades >= 3 && blades <= BK_MAX_BLADES)))
    bad(where, "blades", blades, "must be 0 (circle) or 3..16");
  if (!std::isfinite(rotation_deg)) bad(where, "rotation_deg", rotation_deg, "must be finite");
  if (!(curvature >= 0.f && curvature <= 1.f)) bad(where, "curvature", curvature, "must be in [0, 1]");
  if (!(cat_k >= 0.f && cat_k < 1.f)) bad(where, "cats_eye.k", cat_k, "must be in [0, 1)");
  if (!(cat_gamma > 0.f && cat_gamma <= 16.f)) bad(where, "cats_eye.gamma", cat_gamma, "must be in (0, 16]");
}

void write_aperture_fields(float* L, int blades, double rotation_rad, double curvature, double cat_k,
                           double cat_gamma) {
  L[BK_L_BLADES] = (float)blades;
  L[BK_L_CURV] = (float)curvature;
  L[BK_L_COSPIN] = blades >= 3 ? (float)std::cos(M_PI / blades) : 1.f;
  L[BK_L_CATK] = (float)cat_k;
  L[BK_L_CATG] = (float)cat_gamma;
  for (int k = 0; k < blades && k < BK_MAX_BLADES; ++k) {
    // edge k joins vertices k and k+1; its outward normal bisects them
    double a = rotation_rad + (2 * k + 1) * M_PI / blades;
    L[BK_L_NORMALS + 2 * k] = (float)std::cos(a);
    L[BK_L_NORMALS + 2 * k + 1] = (float)std::sin(a);
  }
}

void Lens::write_aperture(float* L) const {
  write_aperture_fields(L, blades, rotation_deg * M_PI / 180.0, curvature, cat_k, cat_gamma);
}

std::vector<float> Lens::block(int width, int height) const {
  // what the block depends on: the profiles' records, the aperture fields and the size
  std::vector<float> key(2 * BK_P_SIZE + 7);
  far.write_record(&key[0], 1.f);
  near.write_record(&key[BK_P_SIZE], 1.f);
  const float f[7] = {(float)blades, rotation_deg, curvature, cat_k, cat_gamma, (float)width, (float)height};
  std::copy(f, f + 7, &key[2 * BK_P_SIZE]);
  key.insert(key.end(), far.table.begin(), far.table.end());  // (whole, should a record hold less)
  key.insert(key.end(), near.table.begin(), near.table.end());
  static Memo<std::vector<float>> memo;
  return memo.get(key, [&] { return build_block(width, height); });
}

std::vector<float> Lens::build_block(int width, int height) const {
  std::vector<float> L(BK_L_SIZE, 0.f);
  write_aperture(L.data());
  L[BK_L_HALFDIAG] = (float)(0.5 * std::sqrt((double)width * width + (double)height * height));
  L[BK_L_CX] = 0.5f * (float)width;
  L[BK_L_CY] = 0.5f * (float)height;
  double theta = theta_integral();
  far.write_record(&L[BK_L_FAR], (float)(1.0 / (far.moment1() * theta)));
  near.write_record(&L[BK_L_NEAR], (float)(1.0 / (near.moment1() * theta)));
  // the span path: outline polygon and ring staircases
  const float kRingTolerance = Profile::kRingTolerance;
  std::vector<float> outline = outline_polygon(L.data());
  L[BK_L_NOUT] = (float)(outline.size() / 2);
  for (size_t i = 0; i < outline.size(); ++i) L[BK_L_OUT + i] = outline[i];
  // vertex strides for small sprites: the largest power of two dividing the
  // outline's blade sampling whose sub-polygon deviates from the outline by
  // at most 0.05 px at the class's largest radius
  {
    const float class_top[BK_RING_CLASSES] = {6.f, 12.f, 24.f, INFINITY};
    const int M = (int)L[BK_L_NOUT];
    for (int c = 0; c < BK_RING_CLASSES; ++c) {
      int best = 1;
      for (int st = 2; std::isfinite(class_top[c]) && blades >= 3 && M > 0 && M % (st * blades) == 0; st *= 2) {
        // deviation: the outline's radius against the chord's, sampled between sub-polygon vertices
        double dev = 0;
        for (int i = 0; i < M; i += st)
          for (int j = 1; j < st; ++j) {
            int a = i, b = (i + st) % M;
            double t = (double)j / st;
            double cx = L[BK_L_OUT + 2 * a] * (1 - t) + L[BK_L_OUT + 2 * b] * t;
            double cy = L[BK_L_OUT + 2 * a + 1] * (1 - t) + L[BK_L_OUT + 2 * b + 1] * t;
            int k = (i + j) % M;
            dev = std::max(dev, std::hypot(L[BK_L_OUT + 2 * k], L[BK_L_OUT + 2 * k + 1]) - std::hypot(cx, cy));
          }
        if (dev * class_top[c] > 0.05) break;
        best = st;
      }
      L[BK_L_OSTRIDE + c] = (float)best;
      // the area of the sub-polygon (shoelace), pi for the ellipse path
      double A = 0;
      if (M == 0) {
        A = M_PI;
      } else {
        int m = M / best;
        for (int i = 0; i < m; ++i) {
          int j = (i + 1) % m;
          A += 0.5 * ((double)L[BK_L_OUT + 2 * best * i] * L[BK_L_OUT + 2 * best * j + 1] -
                      (double)L[BK_L_OUT + 2 * best * j] * L[BK_L_OUT + 2 * best * i + 1]);
        }
        A = std::fabs(A);
      }
      L[BK_L_OAREA + c] = (float)A;
    }
  }
  const int class_max[BK_RING_CLASSES] = {3, 6, 10, 16};
  for (int c = 0; c < BK_RING_CLASSES; ++c) {
    far.write_rings(&L[BK_L_RFAR + c * BK_R_SIZE], kRingTolerance, class_max[c]);
    near.write_rings(&L[BK_L_RNEAR + c * BK_R_SIZE], kRingTolerance, class_max[c]);
  }
  return L;
}

std::vector<float> Lens::outline_polygon(const float* L) const {
  std::vector<float> v;
  double phi = rotation_deg * M_PI / 180.0;
  if (blades < 3 || curvature >= 1.f) return v;  // a circle: the span path solves the ellipse exactly
  if (curvature == 0.f) {
    // straight blades: the polygon itself, vertices on the unit circle
    for (int k = 0; k < blades; ++k) {
      double a = phi + 2 * M_PI * k / blades;
      v.push_back((float)std::cos(a));
      v.push_back((float)std::sin(a));
    }
    return v;
  }
  // curved blades: the outline sampled at 8 points per blade (inscribed
  // polygon; radial error about 1 - cos(pi / (8 n)), 1.2e-3 for n = 8)
  int M = std::min(BK_MAX_OUTLINE, 8 * blades);
  for (int i = 0; i < M; ++i) {
    double a = phi + 2 * M_PI * i / M;
    float c = (float)std::cos(a), sn = (float)std::sin(a);
    double re = 1.0 / bk_aperture_rho(L, c, sn);
    v.push_back((float)(re * c));
    v.push_back((float)(re * sn));
  }
  return v;
}

std::vector<std::pair<float, float>> Profile::rings(float tol, int max_rings) const {
  // candidate annulus boundaries: a uniform grid plus the profile's own kinks
  std::vector<double> b;
  for (int i = 1; i <= 48; ++i) b.push_back(i / 48.0);
  if (family == ProfileFamily::Donut) { b.push_back(a); b.push_back(a + b_soft()); }
  if (family == ProfileFamily::Rim) b.push_back(1.0 - this->b);
  if (family == ProfileFamily::Table)
    for (size_t i = 1; i + 1 < table.size(); ++i) b.push_back((double)i / (table.size() - 1));
  std::sort(b.begin(), b.end());
  std::vector<double> bb;
  for (double x : b)
    if (x > 1e-6 && (bb.empty() || x - bb.back() > 1e-6)) bb.push_back(std::min(1.0, x));
  // each annulus: its energy E = int p rho drho and area A = (r1^2 - r0^2) / 2
  float rec[BK_P_SIZE];
  write_record(rec, 1.f);
  struct Ann { double r1, E, A; };
  std::vector<Ann> an;
  double r0 = 0;
  for (double r1 : bb) {
    const int n = 400;
    double E = 0;
    for (int i = 0; i < n; ++i) {
      double r = r0 + (r1 - r0) * (i + 0.5) / n;
      E += bk_profile_eval(rec, (float)r) * r;
    }
    an.push_back({r1, E * (r1 - r0) / n, 0.5 * (r1 * r1 - r0 * r0)});
    r0 = r1;
  }
  // merge neighbours whose mean values differ least, until every step is
  // above tol * max and there are at most BK_MAX_RINGS
  auto val = [](const Ann& x) { return x.E / x.A; };
  double vmax = 0;
  for (auto& x : an) vmax = std::max(vmax, val(x));
  while (an.size() > 1) {
    size_t best = 0;
    double bd = 1e300;
    for (size_t i = 0; i + 1 < an.size(); ++i) {
      double d = std::fabs(val(an[i]) - val(an[i + 1]));
      if (d < bd) { bd = d; best = i; }
    }
    if (bd > tol * vmax && an.size() <= (size_t)max_rings) break;
    an[best] = {an[best + 1].r1, an[best].E + an[best + 1].E, an[best].A + an[best + 1].A};
    an.erase(an.begin() + best + 1);
  }
  // nested discs: amplitude of the disc of radius r1_j is v_j - v_{j+1}
  std::vector<std::pair<float, float>> out;
  for (size_t i = 0; i < an.size(); ++i) {
    double next = i + 1 < an.size() ? val(an[i + 1]) : 0.0;
    out.push_back({(float)an[i].r1, (float)(val(an[i]) - next)});
  }
  return out;
}

void Profile::write_rings(float* r, float tol, int max_rings) const {
  auto rs = rings(tol, max_rings);
  r[BK_R_COUNT] = (float)rs.size();
  for (size_t i = 0; i < rs.size(); ++i) {
    r[BK_R_RHO + i] = rs[i].first;
    r[BK_R_AMP + i] = rs[i].second;
  }
}

double Lens::theta_integral() const {
  if (blades < 3) return 2 * M_PI;
  // the aperture fields alone (theta does not depend on the profiles)
  std::vector<float> L(BK_L_SIZE, 0.f);
  write_aperture(L.data());
  const int n = 65536;
  double acc = 0;
  for (int i = 0; i < n; ++i) {
    double t = 2 * M_PI * (i + 0.5) / n;
    double re = 1.0 / bk_aperture_rho(L.data(), (float)std::cos(t), (float)std::sin(t));
    acc += re * re;
  }
  return acc * 2 * M_PI / n;
}

std::vector<std::string> preset_names() {
  return {"ideal", "gaussian", "vintage", "mirror", "soap-bubble", "cats-eye", "hexagon", "heptagon"};
}

Lens preset(const std::string& name) {
  Lens l;
  l.name = name;
  if (name == "ideal") {
  } else if (name == "gaussian") {
    l.far = l.near = Profile::gaussian(0.45f);
  } else if (name == "vintage") {
    // spherical aberration: centre-bright behind focus, bright rim in front
    l.far = Profile::ramp_down(0.6f);
    l.near = Profile::rim(1.5f, 0.2f);
    l.blades = 7;
    l.curvature = 0.3f;
    l.cat_k = 0.35f;
  } else if (name == "mirror") {
    l.far = l.near = Profile::donut(0.45f, 0.04f);
  } else if (name == "soap-bubble") {
    l.far = l.near = Profile::rim(2.5f, 0.12f);
  } else if (name == "cats-eye") {
    l.cat_k = 0.5f;
    l.cat_gamma = 2.0f;
  } else if (name == "hexagon") {
    l.blades = 6;
    l.rotation_deg = 90.f;
  } else if (name == "heptagon") {
    l.blades = 7;
    l.rotation_deg = 90.f;
    l.curvature = 0.15f;
  } else {
    std::string all;
    for (auto& n : preset_names()) all += (all.empty() ? "" : ", ") + n;
    throw Error("preset \"" + name + "\": unknown (known: " + all + ")");
  }
  return l;
}

namespace {

using nlohmann::json;

float num(const json& j, const char* key, float def, const std::string& where) {
  if (!j.contains(key)) return def;
  const json& v = j.at(key);
  if (!v.is_number()) throw Error(where + "." + key + ": must be a number");
  return v.get<float>();
}

Profile profile_from_json(const json& j, const std::string& where) {
  Profile p;
  if (j.is_string()) {
    p.family = parse_family(j.get<std::string>(), where);
  } else if (j.is_object()) {
    if (!j.contains("profile")) throw Error(where + ".profile: missing (e.g. \"flat\")");
    if (!j["profile"].is_string()) throw Error(where + ".profile: must be a string");
    p.family = parse_family(j["profile"].get<std::string>(), where + ".profile");
  } else {
    throw Error(where + ": must be a profile name or an object");
  }
  json o = j.is_object() ? j : json::object();
  switch (p.family) {
    case ProfileFamily::Flat: break;
    case ProfileFamily::Gaussian: p.a = num(o, "sigma", 0.45f, where); break;
    case ProfileFamily::RampUp:
    case ProfileFamily::RampDown: p.a = num(o, "strength", 1.f, where); break;
    case ProfileFamily::Donut:
      p.a = num(o, "inner", 0.45f, where);
      p.b = num(o, "softness", 0.f, where);
      break;
    case ProfileFamily::Rim:
      p.a = num(o, "strength", 2.f, where);
      p.b = num(o, "width", 0.15f, where);
      break;
    case ProfileFamily::Table:
      if (!o.contains("values") || !o["values"].is_array())
        throw Error(where + ".values: missing (an array of p(rho) samples from rho = 0 to 1)");
      for (auto& v : o["values"]) {
        if (!v.is_number()) throw Error(where + ".values: every entry must be a number");
        p.table.push_back(v.get<float>());
      }
      break;
  }
  return p;
}

json profile_to_json(const Profile& p) {
  json j;
  j["profile"] = family_name(p.family);
  switch (p.family) {
    case ProfileFamily::Flat: break;
    case ProfileFamily::Gaussian: j["sigma"] = p.a; break;
    case ProfileFamily::RampUp:
    case ProfileFamily::RampDown: j["strength"] = p.a; break;
    case ProfileFamily::Donut: j["inner"] = p.a; j["softness"] = p.b; break;
    case ProfileFamily::Rim: j["strength"] = p.a; j["width"] = p.b; break;
    case ProfileFamily::Table: j["values"] = p.table; break;
  }
  return j;
}

}  // namespace

Lens lens_from_json_text(const std::string& text, const std::string& source) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::parse_error& e) {
    throw Error(source + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) throw Error(source + ": the lens must be a JSON object");
  Lens l;
  if (j.contains("preset")) {
    if (!j["preset"].is_string()) throw Error(source + ": preset: must be a string");
    try {
      l = preset(j["preset"].get<std::string>());
    } catch (const Error& e) {
      throw Error(source + ": " + e.what());
    }
  }
  static const char* known[] = {"preset", "name", "profile", "far", "near", "blades", "rotation_deg",
                                "curvature", "cats_eye", "camera", "fit", "comment", "version"};
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool ok = false;
    for (const char* k : known) ok |= it.key() == k;
    if (!ok) throw Error(source + ": " + it.key() + ": unknown field");
  }
  if (j.contains("name") && j["name"].is_string()) l.name = j["name"].get<std::string>();
  if (j.contains("profile")) l.far = l.near = profile_from_json(j["profile"], source + ": profile");
  if (j.contains("far")) l.far = profile_from_json(j["far"], source + ": far");
  if (j.contains("near")) l.near = profile_from_json(j["near"], source + ": near");
  if (j.contains("blades")) {
    if (!j["blades"].is_number_integer()) throw Error(source + ": blades: must be an integer");
    l.blades = j["blades"].get<int>();
  }
  l.rotation_deg = num(j, "rotation_deg", l.rotation_deg, source + ":");
  l.curvature = num(j, "curvature", l.curvature, source + ":");
  if (j.contains("cats_eye")) {
    const json& c = j["cats_eye"];
    if (!c.is_object()) throw Error(source + ": cats_eye: must be an object {\"k\":..,\"gamma\":..}");
    l.cat_k = num(c, "k", l.cat_k, source + ": cats_eye");
    l.cat_gamma = num(c, "gamma", l.cat_gamma, source + ": cats_eye");
  }
  l.validate(source);
  return l;
}

Lens load_lens(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw Error(path + ": cannot open lens file");
  std::stringstream ss;
  ss << f.rdbuf();
  return lens_from_json_text(ss.str(), path);
}

std::string lens_to_json(const Lens& l) {
  json j;
  j["version"] = 1;
  j["name"] = l.name;
  j["far"] = profile_to_json(l.far);
  j["near"] = profile_to_json(l.near);
  j["blades"] = l.blades;
  j["rotation_deg"] = l.rotation_deg;
  j["curvature"] = l.curvature;
  j["cats_eye"] = {{"k", l.cat_k}, {"gamma", l.cat_gamma}};
  return j.dump(2);
}

void Camera::validate() const {
  auto bad_cam = [](const std::string& f, double v, const std::string& rule) {
    throw Error("camera." + f + " = " + fmt(v) + ": " + rule);
  };
  if (!(max_radius > 0 && max_radius <= 2048)) bad_cam("max_radius", max_radius, "must be in (0, 2048] px");
  if (mode == Mode::Artist) {
    if (!(focus > 0) || !std::isfinite(focus)) bad_cam("focus_depth", focus, "must be > 0 and finite");
    if (!(artist_scale >= 0) || !std::isfinite(artist_scale))
      bad_cam("blur_scale", artist_scale, "must be >= 0 and finite");
    return;
  }
  if (!(focal_mm > 0) || !std::isfinite(focal_mm)) bad_cam("focal_length", focal_mm, "must be > 0 mm");
  if (!(fstop > 0) || !std::isfinite(fstop)) bad_cam("f_stop", fstop, "must be > 0");
  if (!(sensor_width_mm > 0) || !std::isfinite(sensor_width_mm))
    bad_cam("sensor_width", sensor_width_mm, "must be > 0 mm");
  if (!(unit_mm > 0)) bad_cam("units", unit_mm, "must be > 0 mm per unit");
  if (!std::isfinite(focus) || !(focus * unit_mm > focal_mm))
    bad_cam("focus_distance", focus,
            "must be finite and beyond the focal length (" + fmt(focal_mm / unit_mm) + " scene units)");
}

std::string Camera::describe() const {
  std::ostringstream o;
  if (mode == Mode::Artist)
    o << "artist camera: focus depth " << focus << ", blur scale " << artist_scale
      << " px*units, max radius " << max_radius << " px";
  else
    o << "physical camera: f = " << focal_mm << " mm, N = " << fstop << ", focus " << focus
      << " units (" << unit_mm << " mm/unit), sensor width " << sensor_width_mm
      << " mm, max radius " << max_radius << " px";
  return o.str();
}

}  // namespace bokeh
