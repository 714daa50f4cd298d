// Header attribute names under which the camera and lens travel in an EXR:
// written by `bokeh trace` and `bokeh render`, read back by `bokeh render`
// (explicit flags win over them).
#pragma once
namespace bokeh::attr {
inline constexpr const char* kFocalLength = "bokeh:focal_length_mm";
inline constexpr const char* kFStop = "bokeh:f_stop";
inline constexpr const char* kFocus = "bokeh:focus_distance";
inline constexpr const char* kSensorWidth = "bokeh:sensor_width_mm";
inline constexpr const char* kUnits = "bokeh:units";
inline constexpr const char* kLens = "bokeh:lens";
inline constexpr const char* kDepthMode = "bokeh:depth_mode";
inline constexpr const char* kCamera = "bokeh:camera";
inline constexpr const char* kVersion = "bokeh:version";
}  // namespace bokeh::attr
