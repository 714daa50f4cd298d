#include "cl/cl.h"

#include <cstdint>
#include <cstring>

#include "core/error.h"

namespace bokeh {

const char* cl_error_name(cl_int e) {
  switch (e) {
#define C(x) case x: return #x;
    C(CL_SUCCESS) C(CL_DEVICE_NOT_FOUND) C(CL_DEVICE_NOT_AVAILABLE) C(CL_COMPILER_NOT_AVAILABLE)
    C(CL_MEM_OBJECT_ALLOCATION_FAILURE) C(CL_OUT_OF_RESOURCES) C(CL_OUT_OF_HOST_MEMORY)
    C(CL_PROFILING_INFO_NOT_AVAILABLE) C(CL_MEM_COPY_OVERLAP) C(CL_IMAGE_FORMAT_MISMATCH)
    C(CL_IMAGE_FORMAT_NOT_SUPPORTED) C(CL_BUILD_PROGRAM_FAILURE) C(CL_MAP_FAILURE)
    C(CL_INVALID_VALUE) C(CL_INVALID_DEVICE_TYPE) C(CL_INVALID_PLATFORM) C(CL_INVALID_DEVICE)
    C(CL_INVALID_CONTEXT) C(CL_INVALID_QUEUE_PROPERTIES) C(CL_INVALID_COMMAND_QUEUE)
    C(CL_INVALID_HOST_PTR) C(CL_INVALID_MEM_OBJECT) C(CL_INVALID_BINARY) C(CL_INVALID_BUILD_OPTIONS)
    C(CL_INVALID_PROGRAM) C(CL_INVALID_PROGRAM_EXECUTABLE) C(CL_INVALID_KERNEL_NAME)
    C(CL_INVALID_KERNEL_DEFINITION) C(CL_INVALID_KERNEL) C(CL_INVALID_ARG_INDEX) C(CL_INVALID_ARG_VALUE)
    C(CL_INVALID_ARG_SIZE) C(CL_INVALID_KERNEL_ARGS) C(CL_INVALID_WORK_DIMENSION)
    C(CL_INVALID_WORK_GROUP_SIZE) C(CL_INVALID_WORK_ITEM_SIZE) C(CL_INVALID_GLOBAL_OFFSET)
    C(CL_INVALID_EVENT_WAIT_LIST) C(CL_INVALID_EVENT) C(CL_INVALID_OPERATION) C(CL_INVALID_BUFFER_SIZE)
    C(CL_INVALID_GLOBAL_WORK_SIZE)
#undef C
    case -1001: return "CL_PLATFORM_NOT_FOUND_KHR";
    default: return "CL_UNKNOWN_ERROR";
  }
}

void cl_check(cl_int err, const char* what) {
  if (err == CL_SUCCESS) return;
  std::string w = what;
  size_t p = w.find('(');
  if (p != std::string::npos) w = w.substr(0, p);
  throw Error("OpenCL: " + w + ": " + cl_error_name(err) + " (" + std::to_string(err) + ")");
}

namespace {
std::string dev_str(cl_device_id d, cl_device_info what) {
  size_t n = 0;
  clGetDeviceInfo(d, what, 0, nullptr, &n);
  std::string s(n, '\0');
  clGetDeviceInfo(d, what, n, s.data(), nullptr);
  while (!s.empty() && s.back() == '\0') s.pop_back();
  return s;
}
std::string plat_str(cl_platform_id p, cl_platform_info what) {
  size_t n = 0;
  clGetPlatformInfo(p, what, 0, nullptr, &n);
  std::string s(n, '\0');
  clGetPlatformInfo(p, what, n, s.data(), nullptr);
  while (!s.empty() && s.back() == '\0') s.pop_back();
  return s;
}
}  // namespace

std::unique_ptr<ClRuntime> ClRuntime::create(const std::string& hint, std::string* why) {
  cl_uint np = 0;
  cl_int err = clGetPlatformIDs(0, nullptr, &np);
  if (err != CL_SUCCESS || np == 0) {
    *why = std::string("no OpenCL platform (clGetPlatformIDs: ") + cl_error_name(err) +
           "); is pocl-opencl-icd installed?";
    return nullptr;
  }
  std::vector<cl_platform_id> plats(np);
  clGetPlatformIDs(np, plats.data(), nullptr);
  struct Cand { cl_platform_id p; cl_device_id d; std::string name; bool gpu; };
  std::vector<Cand> cands;
  for (auto p : plats) {
    cl_uint nd = 0;
    if (clGetDeviceIDs(p, CL_DEVICE_TYPE_ALL, 0, nullptr, &nd) != CL_SUCCESS || nd == 0) continue;
    std::vector<cl_device_id> devs(nd);
    clGetDeviceIDs(p, CL_DEVICE_TYPE_ALL, nd, devs.data(), nullptr);
    for (auto d : devs) {
      cl_device_type t = 0;
      clGetDeviceInfo(d, CL_DEVICE_TYPE, sizeof(t), &t, nullptr);
      cands.push_back({p, d, plat_str(p, CL_PLATFORM_NAME) + " / " + dev_str(d, CL_DEVICE_NAME),
                       (t & CL_DEVICE_TYPE_GPU) != 0});
    }
  }
  if (cands.empty()) {
    *why = "OpenCL platforms found but no devices";
    return nullptr;
  }
  const Cand* pick = nullptr;
  if (!hint.empty()) {
    for (auto& c : cands)
      if (c.name.find(hint) != std::string::npos) { pick = &c; break; }
    if (!pick) {
      std::string all;
      for (auto& c : cands) all += "\n  " + c.name;
      *why = "no OpenCL device matches \"" + hint + "\"; devices:" + all;
      return nullptr;
    }
  } else {
    for (auto& c : cands)
      if (c.gpu) { pick = &c; break; }
    if (!pick) pick = &cands[0];
  }
  std::unique_ptr<ClRuntime> rt(new ClRuntime());
  rt->plat_ = pick->p;
  rt->dev_ = pick->d;
  rt->name_ = pick->name;
  clGetDeviceInfo(rt->dev_, CL_DEVICE_MAX_WORK_GROUP_SIZE, sizeof(size_t), &rt->max_wg_, nullptr);
  cl_uint cus = 1;
  if (clGetDeviceInfo(rt->dev_, CL_DEVICE_MAX_COMPUTE_UNITS, sizeof cus, &cus, nullptr) == CL_SUCCESS && cus > 0)
    rt->cus_ = (int)cus;
  cl_device_type type = 0;
  clGetDeviceInfo(rt->dev_, CL_DEVICE_TYPE, sizeof type, &type, nullptr);
  rt->cpu_ = (type & CL_DEVICE_TYPE_CPU) != 0;
  cl_bool unified = CL_FALSE;
  cl_uint align_bits = 0;
  if (clGetDeviceInfo(rt->dev_, CL_DEVICE_HOST_UNIFIED_MEMORY, sizeof unified, &unified, nullptr) == CL_SUCCESS &&
      clGetDeviceInfo(rt->dev_, CL_DEVICE_MEM_BASE_ADDR_ALIGN, sizeof align_bits, &align_bits, nullptr) ==
          CL_SUCCESS &&
      unified && align_bits >= 8) {
    rt->unified_ = true;
    rt->align_ = align_bits / 8;
  }
  try {
    cl_int e = 0;
    rt->ctx_ = clCreateContext(nullptr, 1, &rt->dev_, nullptr, nullptr, &e);
    BK_CL(e);
    rt->queue_ = clCreateCommandQueue(rt->ctx_, rt->dev_, 0, &e);
    BK_CL(e);
    std::string src = kernel_source();
    const char* s = src.c_str();
    size_t len = src.size();
    rt->prog_ = clCreateProgramWithSource(rt->ctx_, 1, &s, &len, &e);
    BK_CL(e);
    // No fast-math: the CPU path must be reproduced.
    e = clBuildProgram(rt->prog_, 1, &rt->dev_, "-cl-fp32-correctly-rounded-divide-sqrt", nullptr, nullptr);
    if (e != CL_SUCCESS) {
      size_t n = 0;
      clGetProgramBuildInfo(rt->prog_, rt->dev_, CL_PROGRAM_BUILD_LOG, 0, nullptr, &n);
      std::string log(n, '\0');
      clGetProgramBuildInfo(rt->prog_, rt->dev_, CL_PROGRAM_BUILD_LOG, n, log.data(), nullptr);
      throw Error("OpenCL: kernel build failed on " + rt->name_ + ": " + cl_error_name(e) + "\n" + log);
    }
  } catch (const Error& e) {
    *why = e.what();
    return nullptr;
  }
  return rt;
}

ClRuntime::~ClRuntime() {
  for (auto& k : kernels_) clReleaseKernel(k.second);
  if (prog_) clReleaseProgram(prog_);
  if (queue_) clReleaseCommandQueue(queue_);
  if (ctx_) clReleaseContext(ctx_);
}

cl_mem ClRuntime::buffer(cl_mem_flags flags, size_t bytes, const void* host) {
  cl_int e = 0;
  if (bytes == 0) bytes = 4;
  cl_mem m = clCreateBuffer(ctx_, flags | (host ? CL_MEM_COPY_HOST_PTR : 0), bytes, const_cast<void*>(host), &e);
  BK_CL(e);
  return m;
}

cl_mem ClRuntime::buffer_over(cl_mem_flags flags, size_t bytes, void* host) {
  if (!host || bytes == 0 || !unified_ || (uintptr_t)host % align_ != 0) return buffer(flags, bytes, host);
  cl_int e = 0;
  cl_mem m = clCreateBuffer(ctx_, flags | CL_MEM_USE_HOST_PTR, bytes, host, &e);
  BK_CL(e);
  return m;
}

cl_kernel ClRuntime::kernel(const char* name) {
  for (auto& k : kernels_)
    if (k.first == name) return k.second;
  cl_int e = 0;
  cl_kernel k = clCreateKernel(prog_, name, &e);
  cl_check(e, (std::string("clCreateKernel ") + name).c_str());
  kernels_.push_back({name, k});
  return k;
}

}  // namespace bokeh
