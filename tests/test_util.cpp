#include "test_util.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <OpenImageIO/imageio.h>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

namespace bt {

Frame::Frame(int w_, int h_, float zval, float r, float g, float b, float a) : w(w_), h(h_) {
  rgba.resize((size_t)w * h * 4);
  z.assign((size_t)w * h, zval);
  for (size_t i = 0; i < (size_t)w * h; ++i) {
    rgba[4 * i] = r; rgba[4 * i + 1] = g; rgba[4 * i + 2] = b; rgba[4 * i + 3] = a;
  }
}
void Frame::set(int x, int y, float r, float g, float b, float zval, float a) {
  size_t i = (size_t)y * w + x;
  rgba[4 * i] = r; rgba[4 * i + 1] = g; rgba[4 * i + 2] = b; rgba[4 * i + 3] = a;
  z[i] = zval;
}
bokeh::FrameInput Frame::input() const {
  bokeh::FrameInput in;
  in.rgba = rgba.data();
  in.z = z.data();
  in.width = in.full_width = w;
  in.height = in.full_height = h;
  return in;
}

std::vector<float> render(const Frame& f, const bokeh::Camera& cam, const bokeh::Lens& lens, bool opencl,
                          int max_layers, bokeh::RenderStats* st) {
  bokeh::RenderOptions o;
  o.path = opencl ? bokeh::RenderOptions::Path::OpenCL : bokeh::RenderOptions::Path::Cpu;
  o.max_layers = max_layers;
  return bokeh::render_frame(f.input(), cam, lens, o, st);
}

bokeh::Camera camera(double focus_m, double fstop) {
  bokeh::Camera c;
  c.focal_mm = 50;
  c.fstop = fstop;
  c.focus = focus_m;
  c.sensor_width_mm = 36;
  c.unit_mm = 1000;
  return c;
}

bokeh::Camera artist_camera(double focus_m, double scale) {
  bokeh::Camera c;
  c.mode = bokeh::Camera::Mode::Artist;
  c.focus = focus_m;
  c.artist_scale = scale;
  c.max_radius = 256;
  return c;
}

double depth_for_radius(const bokeh::Camera& cam, double R, int width) {
  if (cam.mode == bokeh::Camera::Mode::Artist) return 1.0 / (1.0 / cam.focus - R / cam.artist_scale);
  // R = 0.5 c w / W, c = A f (z - S) / (z (S - f))  =>  1/z = 1/S - c (S - f) / (A f S)
  double c = 2 * R * cam.sensor_width_mm / width;
  double A = cam.focal_mm / cam.fstop, S = cam.focus * cam.unit_mm, f = cam.focal_mm;
  double inv = 1.0 / S - c * (S - f) / (A * f * S);
  return 1.0 / inv / cam.unit_mm;
}

RunResult run_bokeh(const std::string& args, const std::string& env) {
  std::string cmd = env + (env.empty() ? "" : " ") + std::string(BOKEH_EXE) + " " + args + " 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  RunResult r{-1, ""};
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.output.append(buf, n);
  int st = pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

std::string temp_dir() {
  static std::string d;
  if (d.empty()) {
    char tmpl[] = "/tmp/bokeh_test_XXXXXX";
    d = mkdtemp(tmpl);
  }
  return d;
}

std::string read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}
void write_file(const std::string& path, const std::string& data) {
  std::ofstream f(path, std::ios::binary);
  f << data;
}

void write_exr(const std::string& path, int w, int h, const std::vector<std::string>& names,
               const std::vector<std::vector<float>>& data, const std::vector<int>& part_of,
               const std::vector<std::string>& part_names, bool tiled) {
  int nparts = 1;
  for (int p : part_of) nparts = std::max(nparts, p + 1);
  std::vector<OIIO::ImageSpec> specs;
  std::vector<std::vector<int>> chans(nparts);
  for (size_t c = 0; c < names.size(); ++c) chans[part_of.empty() ? 0 : part_of[c]].push_back((int)c);
  for (int p = 0; p < nparts; ++p) {
    OIIO::ImageSpec s(w, h, (int)chans[p].size(), OIIO::TypeDesc::FLOAT);
    s.channelnames.clear();
    for (int c : chans[p]) s.channelnames.push_back(names[c]);
    s.alpha_channel = -1;
    s.z_channel = -1;
    if (!part_names.empty()) s.attribute("name", part_names[p]);
    if (tiled) { s.tile_width = 16; s.tile_height = 16; }
    specs.push_back(s);
  }
  auto out = OIIO::ImageOutput::create(path);
  ASSERT_TRUE(out);
  ASSERT_TRUE(out->open(path, nparts, specs.data())) << out->geterror();
  for (int p = 0; p < nparts; ++p) {
    if (p > 0) {
      ASSERT_TRUE(out->open(path, specs[p], OIIO::ImageOutput::AppendSubimage)) << out->geterror();
    }
    std::vector<float> buf((size_t)w * h * chans[p].size());
    for (size_t i = 0; i < (size_t)w * h; ++i)
      for (size_t k = 0; k < chans[p].size(); ++k) buf[i * chans[p].size() + k] = data[chans[p][k]][i];
    ASSERT_TRUE(out->write_image(OIIO::TypeDesc::FLOAT, buf.data())) << out->geterror();
  }
  ASSERT_TRUE(out->close());
}

}  // namespace bt
