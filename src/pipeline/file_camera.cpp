#include "pipeline/file_camera.h"

#include <cstdlib>
#include <sstream>

namespace bokeh::pipeline {

bool parse_matrix(const std::string& s, double m[16]) {
  std::string t;
  for (char c : s) t += (c == ',' || c == '[' || c == ']' || c == '{' || c == '}' || c == '(' || c == ')') ? ' ' : c;
  std::stringstream ss(t);
  int n = 0;
  double v;
  while (ss >> v) {
    if (n >= 16) return false;
    m[n++] = v;
  }
  return n == 16;
}

namespace {

bool invert4(const double a[16], double inv[16]) {
  double m[4][8];
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 8; ++j) m[i][j] = j < 4 ? a[i * 4 + j] : (j - 4 == i ? 1.0 : 0.0);
  for (int c = 0; c < 4; ++c) {
    int piv = c;
    for (int r = c + 1; r < 4; ++r)
      if (std::fabs(m[r][c]) > std::fabs(m[piv][c])) piv = r;
    if (std::fabs(m[piv][c]) < 1e-300) return false;
    if (piv != c)
      for (int j = 0; j < 8; ++j) std::swap(m[c][j], m[piv][j]);
    double d = m[c][c];
    for (int j = 0; j < 8; ++j) m[c][j] /= d;
    for (int r = 0; r < 4; ++r)
      if (r != c) {
        double f = m[r][c];
        for (int j = 0; j < 8; ++j) m[r][j] -= f * m[c][j];
      }
  }
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) inv[i * 4 + j] = m[i][j + 4];
  return true;
}

void mul4(const double a[16], const double b[16], double o[16]) {
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int k = 0; k < 4; ++k) s += a[i * 4 + k] * b[k * 4 + j];
      o[i * 4 + j] = s;
    }
}

// row vector p (x, y, z, 1) times M: NDC x, and w
bool ndc_x(const double M[16], double x, double z, double* out) {
  double X = x * M[0] + z * M[8] + M[12];
  double Wc = x * M[3] + z * M[11] + M[15];
  if (!(std::fabs(Wc) > 1e-12)) return false;
  *out = X / Wc;
  return true;
}

double num(const std::map<std::string, std::string>& a, const char* k) {
  auto it = a.find(k);
  if (it == a.end() || it->second.empty()) return NAN;
  char* end = nullptr;
  double v = std::strtod(it->second.c_str(), &end);
  return end == it->second.c_str() ? NAN : v;
}

std::string fmt(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

}  // namespace

double focal_over_width_from_ndc(const double w2c[16], const double w2n[16]) {
  double c2w[16], c2n[16];
  if (!invert4(w2c, c2w)) return NAN;
  mul4(c2w, w2n, c2n);
  // a perspective camera: NDC x moves with x/|z|; try both viewing directions
  for (double d : {-1.0, 1.0}) {
    double a, b, c;
    if (!ndc_x(c2n, -0.01, d, &a) || !ndc_x(c2n, 0.01, d, &b)) continue;
    // w must be positive in front of the camera and scale with depth (perspective)
    double w1 = d * c2n[11] + c2n[15], w2 = 2 * d * c2n[11] + c2n[15];
    if (!(w1 > 0) || !(w2 > w1 * 1.5)) continue;
    if (!ndc_x(c2n, 0.02, 2 * d, &c)) continue;
    double k = (b - a) / 0.02;  // d ndc / d (x / |z|) at |z| = 1
    if (std::isfinite(k) && std::fabs(k) > 1e-6) return std::fabs(k);
  }
  return NAN;
}

FileCamera camera_from_attributes(const std::map<std::string, std::string>& a) {
  FileCamera c;
  auto take = [&](double& dst, const char* key, const char* what, const char* unit, double scale = 1.0) {
    if (!std::isnan(dst)) return false;
    double v = num(a, key);
    if (!(std::isfinite(v) && v > 0)) return false;
    dst = v * scale;
    c.used.push_back(std::string(what) + " " + fmt(dst) + unit + " from " + key);
    return true;
  };
  // focal length (mm)
  take(c.focal_mm, "bokeh:focal_length_mm", "focal length", " mm");
  take(c.focal_mm, "cameraFocalLength", "focal length", " mm");          // V-Ray
  take(c.focal_mm, "IFM_focalLength", "focal length", " mm");           // Iray for Maya
  // f-number
  take(c.fstop, "bokeh:f_stop", "f-stop", "");
  take(c.fstop, "cameraFNumber", "f-stop", "");                          // V-Ray
  take(c.fstop, "FNumber", "f-stop", "");  // OpenEXR standard "aperture" (f-stops), as OIIO names it
  take(c.fstop, "aperture", "f-stop", "");
  // focus distance
  if (take(c.focus, "bokeh:focus_distance", "focus distance", " (scene units)")) {
  } else if (take(c.focus, "focus", "focus distance", " m")) {           // OpenEXR standard: metres
    c.focus_unit_mm = 1000.0;
  } else {
    take(c.focus, "cameraTargetDistance", "focus distance", " (scene units)");  // V-Ray
  }
  // sensor (film back) width (mm)
  take(c.sensor_width_mm, "bokeh:sensor_width_mm", "sensor width", " mm");
  take(c.sensor_width_mm, "cameraAperture", "sensor width", " mm");      // V-Ray: film width
  // field of view -> f / W
  double fov = num(a, "cameraFov");                                       // V-Ray, degrees, horizontal
  if (std::isfinite(fov) && fov > 0 && fov < 180) {
    c.focal_over_width = 0.5 / std::tan(0.5 * fov * M_PI / 180.0);
    c.used.push_back("field of view " + fmt(fov) + " deg from cameraFov");
  } else if (std::isfinite(fov = num(a, "rs/camera/fov")) && fov > 0 && fov < M_PI) {  // Redshift, radians
    c.focal_over_width = 0.5 / std::tan(0.5 * fov);
    c.used.push_back("field of view " + fmt(fov) + " rad from rs/camera/fov");
  } else if (a.count("worldToNDC")) {
    double w2n[16], w2c[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    bool ok = parse_matrix(a.at("worldToNDC"), w2n);
    if (ok && a.count("worldToCamera")) ok = parse_matrix(a.at("worldToCamera"), w2c);
    double k = ok ? focal_over_width_from_ndc(w2c, w2n) : NAN;
    if (std::isfinite(k)) {
      c.focal_over_width = k;
      c.used.push_back("focal length / film width " + fmt(k) + " from worldToNDC" +
                       (a.count("worldToCamera") ? " and worldToCamera" : ""));
    } else {
      c.seen_not_used.push_back("worldToNDC (not a perspective projection)");
    }
  }
  if (a.count("worldToCamera") && std::isnan(c.focal_over_width))
    c.seen_not_used.push_back("worldToCamera (the camera's pose does not change the blur)");
  auto u = a.find("bokeh:units");
  if (u != a.end()) c.units = u->second;
  return c;
}

}  // namespace bokeh::pipeline
