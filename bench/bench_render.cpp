// bench_render: ms per frame, Mpixel/s and peak memory of the splat renderer,
// per path (OpenCL, CPU) and maximum blur radius.  Prints a table and writes
// CSV.  Each configuration runs in a child process so its peak RSS is its own.
//
//   bench_render [--width 1920] [--height 1080] [--radii 8,16,32,64]
//                [--paths opencl,cpu] [--modes fast,bands,span,exact] [--detail 8]
//                [--reps 3] [--csv bench_render.csv] [--lens vintage|LENS.json]
//                [--frame ramp|constant|PASS.exr] [--layers 16] [--layer-plan edges|radius]
//                [--threads N]   (the host's passes; 0, the default: every core.
//                                 --threads 1 --paths cpu under callgrind gives
//                                 per-function counts on the benchmark's frames)
//
// Modes: fast = the CLI default (levels of detail at --detail PX, stamps for
// the full-resolution sprites below 2 x detail px), bands = levels of detail with every
// sprite drawn band by band (--no-stamps), span = every sprite at full
// resolution band by band (--detail 0 --no-stamps), exact = every sprite pixel
// by pixel (--exact).  Each path also runs the memory floor: a
// kernel (or loop) that reads the input once and writes the output once; the
// table gives each render's time as a multiple of it.
//
// The frame: a textured ground plane receding from the camera (blur from the
// near limit through focus to the far limit) with a band of HDR highlights,
// through the artist camera so the largest radius is exactly the one asked.
// --frame constant blurs every pixel by exactly R_max (the case the platform
// notes measured for disc gathers and tile-binned sprites).  --frame PASS.exr
// renders a pass from disk (its colour and planar depth, its own size),
// focused at its bokeh:focus_distance attribute (else its median depth),
// through the artist camera scaled so that its largest radius is R_max: a
// scene with depth edges, which the ramp has none of.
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

#include <thread>

#include "cl/cl.h"
#include "image/camera_attrs.h"
#include "image/pass.h"
#include "lens/lens.h"
#include "splat/render.h"

using namespace bokeh;

namespace {

struct Frame {
  int w, h;
  std::vector<float> rgba, z;
  double focus = 3.0, scale = 1000.0;  // the artist camera's
};

Frame make_frame(int w, int h, double focus, double rmax, double scale, bool constant) {
  Frame f{w, h, std::vector<float>((size_t)w * h * 4), std::vector<float>((size_t)w * h), focus, scale};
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

// A pass from disk (--frame PASS.exr), its camera scaled so that its largest
// radius is rmax.  (Read once, before the children are forked: a child of a
// process whose image library has started threads must not call it again.)
Frame load_frame(const std::string& path) {
  ReadOptions ro;
  ro.keep_extra = false;
  RenderPass pass = read_pass(path, ro);
  // depth to planar z as bokeh render does: the file's bokeh:depth_mode
  // (default z), a distance through its camera's focal length in pixels
  auto attr = [&](const char* k) {
    auto it = pass.attributes.find(k);
    return it == pass.attributes.end() ? std::string() : it->second;
  };
  const std::string dm = attr(attr::kDepthMode), fl = attr(attr::kFocalLength), sw = attr(attr::kSensorWidth);
  const double fx = !fl.empty() && !sw.empty() ? std::stod(fl) / std::stod(sw) * pass.full_width : 0.0;
  convert_depth(pass.depth, pass.width, pass.height, pass.x0, pass.y0, pass.full_width, pass.full_height,
                pass.full_x, pass.full_y, parse_depth_mode(dm.empty() ? "z" : dm), fx);
  Frame f{pass.width, pass.height, std::move(pass.rgba), std::move(pass.depth)};
  std::vector<float> zs;
  for (float z : f.z)
    if (std::isfinite(z) && z > 0.f) zs.push_back(z);
  if (zs.empty()) throw std::runtime_error(path + ": no finite positive depth");
  const std::string fd = attr(attr::kFocus);
  if (!fd.empty()) f.focus = std::stod(fd);
  else {
    std::nth_element(zs.begin(), zs.begin() + zs.size() / 2, zs.end());
    f.focus = zs[zs.size() / 2];
  }
  return f;
}

// The artist scale that makes the frame's largest radius rmax.
double scale_for(const Frame& f, double rmax) {
  double m = 0;  // (at infinity too: 1 / z = 0)
  for (float z : f.z)
    if (z > 0.f) m = std::max(m, std::fabs(1.0 / f.focus - 1.0 / (double)z));
  return m > 0 ? rmax / m : 1.0;
}

struct Result {
  double median_ms = 0, min_ms = 0, max_ms = 0, peak_mb = 0;
  double prep_ms = 0, norm_ms = 0, gather_ms = 0, lod_ms = 0;
  int layers = 0;
  char path[128] = {0};
  bool ok = false;
  char err[256] = {0};
};

// Median, min and max of the runs' times; the process's peak memory.
void set_times(Result& r, std::vector<double> ms) {
  std::sort(ms.begin(), ms.end());
  r.median_ms = ms[ms.size() / 2];
  r.min_ms = ms.front();
  r.max_ms = ms.back();
}

void set_peak(Result& r) {
  struct rusage ru;
  getrusage(RUSAGE_SELF, &ru);
  r.peak_mb = ru.ru_maxrss / 1024.0;
}

Result run_config(const Frame& f, const Lens& lens, double rmax, bool opencl, int reps, float detail, bool exact,
                  bool stamps, int layers, bool edge_layers, int threads) {
  Result r;
  Camera cam;
  cam.mode = Camera::Mode::Artist;
  cam.focus = f.focus;
  cam.artist_scale = f.scale;
  cam.max_radius = rmax;
  FrameInput in;
  in.rgba = f.rgba.data();
  in.z = f.z.data();
  in.width = in.full_width = f.w;
  in.height = in.full_height = f.h;
  RenderOptions o;
  o.path = opencl ? RenderOptions::Path::OpenCL : RenderOptions::Path::Cpu;
  o.detail = detail;
  o.exact = exact;
  o.stamps = stamps;
  o.max_layers = layers;
  o.edge_layers = edge_layers;
  o.threads = threads;
  try {
    std::vector<double> ms;
    RenderStats st;
    if (opencl) render_frame(in, cam, lens, o, &st);  // warm up: kernel build and first launch
    for (int i = 0; i < reps; ++i) {
      auto t0 = std::chrono::steady_clock::now();
      render_frame(in, cam, lens, o, &st);
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    set_times(r, ms);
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
  set_peak(r);
  return r;
}

// The memory floor: read colour + depth once, write colour once (median of reps).
Result run_floor(const Frame& f, bool opencl, int reps) {
  Result r;
  const size_t n = (size_t)f.w * f.h;
  std::vector<float> out(4 * n);
  std::vector<double> ms;
  try {
    if (opencl) {
      std::string why;
      auto rt = shared_cl_runtime("", &why);
      if (!rt) throw std::runtime_error("OpenCL unavailable: " + why);
      ClBuffer bin(rt->buffer(CL_MEM_READ_ONLY, n * 16, f.rgba.data()));
      ClBuffer bz(rt->buffer(CL_MEM_READ_ONLY, n * 4, f.z.data()));
      ClBuffer bout(rt->buffer(CL_MEM_WRITE_ONLY, n * 16));
      cl_kernel k = rt->kernel("bk_memory_floor");
      int ni = (int)n;
      clSetKernelArg(k, 0, sizeof(cl_mem), bin.ptr());
      clSetKernelArg(k, 1, sizeof(cl_mem), bz.ptr());
      clSetKernelArg(k, 2, sizeof(cl_mem), bout.ptr());
      clSetKernelArg(k, 3, sizeof(int), &ni);
      size_t l = 64, g = (n + l - 1) / l * l;
      for (int i = 0; i < reps + 1; ++i) {
        auto t0 = std::chrono::steady_clock::now();
        BK_CL(clEnqueueNDRangeKernel(rt->queue(), k, 1, nullptr, &g, &l, 0, nullptr, nullptr));
        BK_CL(clFinish(rt->queue()));
        if (i > 0) ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      }
      std::snprintf(r.path, sizeof r.path, "opencl: %s", rt->device_name().c_str());
    } else {
      int th = (int)std::max(1u, std::thread::hardware_concurrency());
      for (int i = 0; i < reps + 1; ++i) {
        auto t0 = std::chrono::steady_clock::now();
        std::vector<std::thread> pool;
        for (int t = 0; t < th; ++t)
          pool.emplace_back([&, t] {
            size_t a = n * t / th, b = n * (t + 1) / th;
            for (size_t p = a; p < b; ++p) {
              bool on = f.z[p] > 0.f;
              for (int c = 0; c < 4; ++c) out[4 * p + c] = on ? f.rgba[4 * p + c] : 0.f;
            }
          });
        for (auto& t : pool) t.join();
        if (i > 0) ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      }
      std::snprintf(r.path, sizeof r.path, "cpu (%d threads)", th);
    }
    set_times(r, ms);
    r.ok = true;
  } catch (const std::exception& e) {
    std::snprintf(r.err, sizeof r.err, "%s", e.what());
  }
  set_peak(r);
  return r;
}

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> v;
  std::stringstream ss(s);
  for (std::string t; std::getline(ss, t, ',');) v.push_back(t);
  return v;
}


std::string cpu_model() {
  std::ifstream f("/proc/cpuinfo");
  for (std::string line; std::getline(f, line);)
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown CPU";
}

// Runs fn in a child process so its peak RSS is its own.
template <class F>
bool in_child(F&& fn, Result* r) {
  int fd[2];
  if (pipe(fd) != 0) return false;
  pid_t pid = fork();
  if (pid == 0) {
    close(fd[0]);
    Result x = fn();
    if (write(fd[1], &x, sizeof x) != (ssize_t)sizeof x) _exit(1);
    _exit(0);
  }
  close(fd[1]);
  bool got = read(fd[0], r, sizeof *r) == (ssize_t)sizeof *r;
  close(fd[0]);
  int status = 0;
  waitpid(pid, &status, 0);
  if (!got) std::snprintf(r->err, sizeof r->err, "child crashed");
  return got && r->ok;
}

}  // namespace

int main(int argc, char** argv) {
  bokeh::retain_frame_memory();  // as the CLI does: repeated frames reuse their buffers
  int w = 1920, h = 1080, reps = 3, layers = 16, threads = 0;
  std::string plan = "edges";
  std::string radii = "8,16,32,64", paths = "opencl,cpu", csv = "bench_render.csv", lens_name = "vintage";
  std::string frame = "ramp", modes = "fast,span";
  float detail = bokeh::RenderOptions{}.detail;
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
    else if (a == "--modes") modes = next();
    else if (a == "--reps") reps = std::stoi(next());
    else if (a == "--csv") csv = next();
    else if (a == "--lens") lens_name = next();
    else if (a == "--frame") frame = next();
    else if (a == "--detail") detail = std::stof(next());
    else if (a == "--layers") layers = std::stoi(next());
    else if (a == "--threads") threads = std::stoi(next());  // the host's passes (0: every core); for profiling
    else if (a == "--layer-plan") {
      plan = next();
      if (plan != "edges" && plan != "radius") {
        std::fprintf(stderr, "--layer-plan must be edges or radius, not %s\n", plan.c_str());
        return 2;
      }
    }
    else {
      std::fprintf(stderr, "usage: bench_render [--width W] [--height H] [--radii 8,16] [--paths opencl,cpu] "
                           "[--modes fast,bands,span,exact] [--detail PX] [--layers N] [--layer-plan edges|radius] [--threads N] [--reps N] [--csv F] [--lens PRESET] "
                           "[--frame ramp|constant|PASS.exr]\n");
      return 2;
    }
  }
  const bool from_file = frame != "ramp" && frame != "constant";
  Frame disk;
  if (from_file) {  // its own size
    try {
      disk = load_frame(frame);
    } catch (const std::exception& e) {
      std::fprintf(stderr, "bench_render: %s\n", e.what());
      return 2;
    }
    w = disk.w;
    h = disk.h;
  }
  auto frame_for = [&](double rmax) {
    if (!from_file) return make_frame(w, h, 3.0, rmax, 1000.0, frame == "constant");
    Frame f = disk;
    f.scale = scale_for(f, rmax);
    return f;
  };
  // a preset name, or a lens file (ends in .json)
  Lens lens = lens_name.size() > 5 && lens_name.substr(lens_name.size() - 5) == ".json" ? load_lens(lens_name)
                                                                                     : preset(lens_name);
  char host[256] = {0};
  gethostname(host, sizeof host - 1);
  const std::string cpu = cpu_model();
  std::printf("bench_render: %dx%d, %s frame, lens %s, layers <= %d (plan: %s), detail %g px (fast), %d reps (median)\n",
              w, h, frame.c_str(), lens_name.c_str(), layers, plan.c_str(), detail, reps);
  std::printf("machine: %s, %ld cores, host %s\n", cpu.c_str(), sysconf(_SC_NPROCESSORS_ONLN), host);
  std::printf("%-7s %-6s %5s %10s %10s %10s %8s %8s %6s %8s %8s %8s %7s  %s\n", "path", "mode", "R_max", "median_ms",
              "min_ms", "max_ms", "Mpix/s", "peak_MB", "layers", "prep_ms", "norm_ms", "splat_ms", "x_floor", "device");
  std::printf("(splat_ms: coarse levels + full-resolution stripes and composite)\n");
  std::ofstream out(csv);
  out << "frame,lens,path,mode,detail,r_max,width,height,median_ms,min_ms,max_ms,mpix_per_s,peak_mb,layers,prep_ms,"
         "norm_ms,splat_ms,floor_ms,x_floor,cpu,device,layer_plan,max_layers\n";
  for (const std::string& p : split(paths)) {
    const bool ocl = p == "opencl";
    Result fl;
    if (!in_child([&] { return run_floor(frame_for(8.0), ocl, 20); }, &fl)) {
      std::printf("%-7s floor FAILED: %s\n", p.c_str(), fl.err);
      continue;
    }
    std::printf("%-7s %-6s %5s %10.2f %10.2f %10.2f %8.1f %8.0f %6s %8s %8s %8s %7s  %s\n", p.c_str(), "floor", "-",
                fl.median_ms, fl.min_ms, fl.max_ms, (double)w * h / 1e6 / (fl.median_ms / 1000.0), fl.peak_mb, "-", "-",
                "-", "-", "1.0", fl.path);
    out << frame << "," << lens_name << "," << p << ",floor,0,0," << w << "," << h << "," << fl.median_ms << ","
        << fl.min_ms << "," << fl.max_ms << "," << (double)w * h / 1e6 / (fl.median_ms / 1000.0) << "," << fl.peak_mb
        << ",0,0,0,0," << fl.median_ms << ",1,\"" << cpu << "\",\"" << fl.path << "\",,\n";
    for (const std::string& m : split(modes))
      for (const std::string& rs : split(radii)) {
        double rmax = std::stod(rs);
        float d = m == "fast" || m == "bands" ? detail : 0.f;
        Result r;
        bool ok = in_child(
            [&] {
              Frame f = frame_for(rmax);
              return run_config(f, lens, rmax, ocl, reps, d, m == "exact", m == "fast", layers, plan == "edges", threads);
            },
            &r);
        if (!ok) {
          std::printf("%-7s %-6s %5.0f  FAILED: %s\n", p.c_str(), m.c_str(), rmax, r.err);
          continue;
        }
        double mpix = (double)w * h / 1e6 / (r.median_ms / 1000.0);
        std::printf("%-7s %-6s %5.0f %10.1f %10.1f %10.1f %8.2f %8.0f %6d %8.1f %8.1f %8.1f %7.0f  %s (coarse %.1f ms)\n",
                    p.c_str(), m.c_str(), rmax, r.median_ms, r.min_ms, r.max_ms, mpix, r.peak_mb, r.layers, r.prep_ms,
                    r.norm_ms, r.gather_ms, r.median_ms / fl.median_ms, r.path, r.lod_ms);
        std::fflush(stdout);
        out << frame << "," << lens_name << "," << p << "," << m << "," << d << "," << rmax << "," << w << "," << h
            << "," << r.median_ms << "," << r.min_ms << "," << r.max_ms << "," << mpix << "," << r.peak_mb << ","
            << r.layers << "," << r.prep_ms << "," << r.norm_ms << "," << r.gather_ms << "," << fl.median_ms << ","
            << r.median_ms / fl.median_ms << ",\"" << cpu << "\",\"" << r.path << "\"," << plan << "," << layers
            << "\n";
      }
  }
  std::printf("wrote %s\n", csv.c_str());
  return 0;
}
