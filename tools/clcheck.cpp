// Compiles the OpenCL kernels on every available device (run at build time
// and as a test), so a broken .cl file fails the build, not a user's render.
// Exit 0 when every device builds them; 1 when one fails; with no OpenCL
// platform, exit 0 with a warning unless --require is given.
#include <CL/cl.h>

#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

namespace bokeh { std::string kernel_source(); }

int main(int argc, char** argv) {
  bool require = argc > 1 && !std::strcmp(argv[1], "--require");
  cl_uint np = 0;
  if (clGetPlatformIDs(0, nullptr, &np) != CL_SUCCESS || np == 0) {
    std::fprintf(stderr, "clcheck: WARNING: no OpenCL platform; kernels not compiled\n");
    return require ? 1 : 0;
  }
  std::vector<cl_platform_id> plats(np);
  clGetPlatformIDs(np, plats.data(), nullptr);
  std::string src = bokeh::kernel_source();
  const char* s = src.c_str();
  size_t len = src.size();
  int built = 0, failed = 0;
  for (auto p : plats) {
    cl_uint nd = 0;
    if (clGetDeviceIDs(p, CL_DEVICE_TYPE_ALL, 0, nullptr, &nd) != CL_SUCCESS) continue;
    std::vector<cl_device_id> devs(nd);
    clGetDeviceIDs(p, CL_DEVICE_TYPE_ALL, nd, devs.data(), nullptr);
    for (auto d : devs) {
      char name[256] = {0};
      clGetDeviceInfo(d, CL_DEVICE_NAME, sizeof(name) - 1, name, nullptr);
      cl_int e;
      cl_context ctx = clCreateContext(nullptr, 1, &d, nullptr, nullptr, &e);
      if (e != CL_SUCCESS) { std::fprintf(stderr, "clcheck: %s: no context (%d)\n", name, e); ++failed; continue; }
      cl_program prog = clCreateProgramWithSource(ctx, 1, &s, &len, &e);
      e = clBuildProgram(prog, 1, &d, "-cl-fp32-correctly-rounded-divide-sqrt", nullptr, nullptr);
      if (e != CL_SUCCESS) {
        size_t n = 0;
        clGetProgramBuildInfo(prog, d, CL_PROGRAM_BUILD_LOG, 0, nullptr, &n);
        std::string log(n, '\0');
        clGetProgramBuildInfo(prog, d, CL_PROGRAM_BUILD_LOG, n, log.data(), nullptr);
        std::fprintf(stderr, "clcheck: %s: kernel build FAILED (%d)\n%s\n", name, e, log.c_str());
        ++failed;
      } else {
        for (const char* k : {"bk_norm", "bk_stripes"}) {
          cl_kernel kk = clCreateKernel(prog, k, &e);
          if (e != CL_SUCCESS) { std::fprintf(stderr, "clcheck: %s: kernel %s missing\n", name, k); ++failed; }
          else clReleaseKernel(kk);
        }
        std::printf("clcheck: kernels build on %s\n", name);
        ++built;
      }
      clReleaseProgram(prog);
      clReleaseContext(ctx);
    }
  }
  if (require && built == 0) return 1;
  return failed ? 1 : 0;
}
