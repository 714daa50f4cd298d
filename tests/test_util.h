// Helpers shared by the tests: synthetic frames, EXR files, running the CLI.
#pragma once
#include <string>
#include <vector>

#include "lens/lens.h"
#include "splat/render.h"

namespace bt {

struct Frame {
  int w = 0, h = 0;
  std::vector<float> rgba, z;
  Frame(int w_, int h_, float zval, float r = 0, float g = 0, float b = 0, float a = 1);
  void set(int x, int y, float r, float g, float b, float zval, float a = 1);
  bokeh::FrameInput input() const;
};

// Renders on the CPU or the OpenCL path (OpenCL demanded: fails the test if absent).
std::vector<float> render(const Frame& f, const bokeh::Camera& cam, const bokeh::Lens& lens, bool opencl,
                          int max_layers = 16, bokeh::RenderStats* st = nullptr);

// A 50 mm f/2 camera focused at 2 m on a 36 mm sensor.
bokeh::Camera camera(double focus_m = 2.0, double fstop = 2.0);
// Artist camera: R = scale (1/focus - 1/z), so any radius below scale/focus
// (the blur at infinity) is reachable.
bokeh::Camera artist_camera(double focus_m = 2.0, double scale = 1000.0);
// The depth (m) at which `cam` gives signed radius R px for an image `width` wide.
double depth_for_radius(const bokeh::Camera& cam, double R, int width);

struct RunResult {
  int status;
  std::string output;  // stdout + stderr
};
RunResult run_bokeh(const std::string& args, const std::string& env = "");

std::string temp_dir();  // a fresh directory per test process
std::string read_file(const std::string& path);
void write_file(const std::string& path, const std::string& data);

// Writes an EXR with the given channel names (planar data, each w*h) as one
// part, or as several parts (part_of[c] = part index) with the given part names.
void write_exr(const std::string& path, int w, int h, const std::vector<std::string>& names,
               const std::vector<std::vector<float>>& data, const std::vector<int>& part_of = {},
               const std::vector<std::string>& part_names = {}, bool tiled = false);

}  // namespace bt
