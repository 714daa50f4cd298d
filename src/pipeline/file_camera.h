// The camera from an EXR header: our own bokeh:* attributes, the OpenEXR
// standard ones (focus, aperture, worldToCamera, worldToNDC) and the names
// V-Ray, Redshift and Iray write (docs/pipeline.md has the table).  Explicit flags
// win over all of them; `used` says which attribute gave each value.
#pragma once
#include <cmath>
#include <map>
#include <string>
#include <vector>

namespace bokeh::pipeline {

struct FileCamera {
  double focal_mm = NAN;
  double fstop = NAN;
  double focus = NAN;          // in `focus_unit_mm` units (NAN unit: the caller's --units)
  double focus_unit_mm = NAN;  // 1000 for OpenEXR's "focus" (metres), NAN = scene units
  double sensor_width_mm = NAN;
  double focal_over_width = NAN;  // f / sensor width, from a field of view or worldToNDC
  std::string units;           // bokeh:units
  std::vector<std::string> used;  // "focal length 50 mm from cameraFocalLength", ...
  std::vector<std::string> seen_not_used;  // e.g. worldToCamera (no bearing on the blur)
};

// Reads the camera attributes from `attrs` (name -> text, as RenderPass::attributes).
FileCamera camera_from_attributes(const std::map<std::string, std::string>& attrs);

// Parses "a, b, c, ..." (16 numbers) into a row-major 4x4; false if it is not one.
bool parse_matrix(const std::string& s, double m[16]);

// f / W of a perspective camera from worldToCamera (identity when absent) and
// worldToNDC (Imath row vectors, NDC x in [0, 1] across the display window,
// the RenderMan convention); NAN when not a perspective projection.
double focal_over_width_from_ndc(const double w2c[16], const double w2n[16]);

}  // namespace bokeh::pipeline
