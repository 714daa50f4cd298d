// bench_render: ms per frame, Mpixel/s and peak memory of the splat renderer,
// per path (OpenCL, CPU) and maximum blur radius.  Prints a table and writes
// CSV.  Each configuration runs in a child process so its peak RSS is its own.
//
//   bench_render [--width 1920] [--height 1080] [--radii 8,16,32,64]
//                [--paths opencl,cpu] [--reps 3] [--csv bench_render.csv]
//                [--lens vintage] [--frame ramp|constant]
//
// The frame: a textured ground plane receding from the camera (blur from the
// near limit through focus to the far limit) with a band of HDR highlights,
// through the artist camera so the largest radius is exactly the one asked.
// --frame constant blurs every pixel by exactly R_max (the case the platform
// notes measured for disc gathers and tile-binned sprites).
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "lens/lens.h"
#include "splat/render.h"

using namespace bokeh;

namespace {

struct Frame {
  int w, h;
  std::vector<float> rgba, z;
};

Frame make_frame(int w, int h, double focus, double rmax, double scale, bool constant) {
  Frame f{w, h, std::vector<float>((size_t)w * h * 4), std::vector<float>((size_t)w * h)};
  if (constant) {
    // the platform prototype's case: every pixel blurred by exactly rmax
    float z = (float)(1.0 / (1.0 / focus - rmax / scale));
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        size_t i = (size_t)y * w + x;
        bool ch = ((x / 24) + (y / 24)) % 2;
        f.rgba[4 * i] = ch ? 0.7f : 0.15f; f.rgba[4 * i + 1] = 0.4f; f.rgba[4 * i + 2] = 0.3f; f.rgba[4 * i + 3] = 1;
        f.z[i] = z;
      }
    return f;
  }
  // inverse depth runs linearly down the frame: from 1/focus + rmax/(2 scale)
  // (near, R = -rmax/2) at the bottom to 1/focus - rmax/scale (far, R = rmax) at the top
  for (int y = 0; y < h; ++y) {
    double t = (double)y / (h - 1);
    double inv = 1.0 / focus - rmax / scale + t * (1.5 * rmax / scale);
    float z = (float)(1.0 / inv);
    for (int x = 0; x < w; ++x) {
      size_t i = (size_t)y * w + x;
      bool ch = ((x / 24) + (y / 24)) % 2;
      float r = ch ? 0.7f : 0.15f, g = ch ? 0.55f : 0.2f, b = 0.3f + 0.4f * (float)x / w;
      if ((x % 97 == 13) && (y % 61 == 7)) { r = 60; g = 45; b = 30; }  // highlights
      f.rgba[4 * i] = r; f.rgba[4 * i + 1] = g; f.rgba[4 * i + 2] = b; f.rgba[4 * i + 3] = 1;
      f.z[i] = z;
    }
  }
  return f;
}

struct Result {
  double median_ms = 0, min_ms = 0, max_ms = 0, peak_mb = 0;
  double prep_ms = 0, norm_ms = 0, gather_ms = 0, lod_ms = 0;
  int layers = 0;
  char path[128] = {0};
  bool ok = false;
  char err[256] = {0};
};

Result run_config(const Frame& f, const Lens& lens, double rmax, bool opencl, int reps, float detail) {
  Result r;
  Camera cam;
  cam.mode = Camera::Mode::Artist;
  cam.focus = 3.0;
  cam.artist_scale = 1000.0;
  cam.max_radius = rmax;
  FrameInput in;
  in.rgba = f.rgba.data();
  in.z = f.z.data();
  in.width = in.full_width = f.w;
  in.height = in.full_height = f.h;
  RenderOptions o;
  o.path = opencl ? RenderOptions::Path::OpenCL : RenderOptions::Path::Cpu;
  o.detail = detail;
  try {
    std::vector<double> ms;
    RenderStats st;
    if (opencl) render_frame(in, cam, lens, o, &st);  // warm up: kernel build and first launch
    for (int i = 0; i < reps; ++i) {
      auto t0 = std::chrono::steady_clock::now();
      render_frame(in, cam, lens, o, &st);
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(ms.begin(), ms.end());
    r.median_ms = ms[ms.size() / 2];
    r.min_ms = ms.front();
    r.max_ms = ms.back();
    r.layers = st.layers;
    r.prep_ms = st.ms_prepare;
    r.norm_ms = st.ms_norm;
    r.gather_ms = st.ms_gather;
    r.lod_ms = st.ms_lod;
    std::snprintf(r.path, sizeof r.path, "%s", st.path.c_str());
    r.ok = true;
  } catch (const std::exception& e) {
    std::snprintf(r.err, sizeof r.err, "%s", e.what());
  }
  struct rusage ru;
  getrusage(RUSAGE_SELF, &ru);
  r.peak_mb = ru.ru_maxrss / 1024.0;
  return r;
}

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> v;
  std::stringstream ss(s);
  for (std::string t; std::getline(ss, t, ',');) v.push_back(t);
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  int w = 1920, h = 1080, reps = 3;
  std::string radii = "8,16,32,64", paths = "opencl,cpu", csv = "bench_render.csv", lens_name = "vintage";
  std::string frame = "ramp";
  float detail = 0.f;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) { std::fprintf(stderr, "%s needs a value\n", a.c_str()); std::exit(2); }
      return argv[++i];
    };
    if (a == "--width") w = std::stoi(next());
    else if (a == "--height") h = std::stoi(next());
    else if (a == "--radii") radii = next();
    else if (a == "--paths") paths = next();
    else if (a == "--reps") reps = std::stoi(next());
    else if (a == "--csv") csv = next();
    else if (a == "--lens") lens_name = next();
    else if (a == "--frame") frame = next();
    else if (a == "--detail") detail = std::stof(next());
    else { std::fprintf(stderr, "usage: bench_render [--width W] [--height H] [--radii 8,16] [--paths opencl,cpu] [--reps N] [--csv F] [--lens PRESET] [--frame ramp|constant]\n"); return 2; }
  }
  Lens lens = preset(lens_name);
  char host[256] = {0};
  gethostname(host, sizeof host - 1);
  std::printf("bench_render: %dx%d, %s frame, lens %s, %d reps (median), %ld cores, host %s\n", w, h, frame.c_str(),
              lens_name.c_str(), reps, sysconf(_SC_NPROCESSORS_ONLN), host);
  std::printf("%-8s %6s %10s %10s %10s %9s %8s %6s %8s %8s %8s  %s\n", "path", "R_max", "median_ms", "min_ms", "max_ms",
              "Mpix/s", "peak_MB", "layers", "prep_ms", "norm_ms", "splat_ms", "device");
  std::ofstream out(csv);
  out << "frame,lens,path,r_max,width,height,median_ms,min_ms,max_ms,mpix_per_s,peak_mb,layers,device\n";
  for (const std::string& p : split(paths))
    for (const std::string& rs : split(radii)) {
      double rmax = std::stod(rs);
      int fd[2];
      if (pipe(fd) != 0) return 1;
      pid_t pid = fork();
      if (pid == 0) {
        close(fd[0]);
        Frame f = make_frame(w, h, 3.0, rmax, 1000.0, frame == "constant");
        Result r = run_config(f, lens, rmax, p == "opencl", reps, detail);
        if (write(fd[1], &r, sizeof r) != (ssize_t)sizeof r) _exit(1);
        _exit(0);
      }
      close(fd[1]);
      Result r;
      bool got = read(fd[0], &r, sizeof r) == (ssize_t)sizeof r;
      close(fd[0]);
      int status = 0;
      waitpid(pid, &status, 0);
      if (!got || !r.ok) {
        std::printf("%-8s %6.0f  FAILED: %s\n", p.c_str(), rmax, got ? r.err : "child crashed");
        continue;
      }
      double mpix = (double)w * h / 1e6 / (r.median_ms / 1000.0);
      std::printf("%-8s %6.0f %10.1f %10.1f %10.1f %9.2f %8.0f %6d %8.1f %8.1f %8.1f  %s\n", p.c_str(), rmax, r.median_ms,
                  r.min_ms, r.max_ms, mpix, r.peak_mb, r.layers, r.prep_ms, r.norm_ms, r.gather_ms, r.path);
      std::fflush(stdout);
      out << frame << "," << lens_name << "," << p << "," << rmax << "," << w << "," << h << "," << r.median_ms << "," << r.min_ms << "," << r.max_ms
          << "," << mpix << "," << r.peak_mb << "," << r.layers << ",\"" << r.path << "\"\n";
    }
  std::printf("wrote %s\n", csv.c_str());
  return 0;
}
