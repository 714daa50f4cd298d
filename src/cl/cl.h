// A thin RAII layer over OpenCL: device choice, program build from the
// embedded kernel sources, checked calls that keep their text.
#pragma once
#include <CL/cl.h>

#include <memory>
#include <string>
#include <vector>

namespace bokeh {

const char* cl_error_name(cl_int err);
// Throws bokeh::Error "what: CL_NAME (code)" when err != CL_SUCCESS.
void cl_check(cl_int err, const char* what);
#define BK_CL(call) ::bokeh::cl_check((call), #call)

// The kernel sources, with the shared headers spliced in (generated at build time).
std::string kernel_source();

class ClRuntime {
 public:
  // Picks a device: `hint` (substring of platform or device name, or empty for
  // the first GPU, else the first device). Returns nullptr and sets *why when
  // no OpenCL device is available.
  static std::unique_ptr<ClRuntime> create(const std::string& hint, std::string* why);
  ~ClRuntime();

  cl_context context() const { return ctx_; }
  cl_command_queue queue() const { return queue_; }
  cl_device_id device() const { return dev_; }
  cl_program program() const { return prog_; }
  const std::string& device_name() const { return name_; }
  size_t max_work_group() const { return max_wg_; }
  int compute_units() const { return cus_; }  // CL_DEVICE_MAX_COMPUTE_UNITS (>= 1)
  bool is_cpu() const { return cpu_; }        // CL_DEVICE_TYPE_CPU

  cl_mem buffer(cl_mem_flags flags, size_t bytes, const void* host = nullptr);
  // A buffer over `bytes` of host memory that the host leaves untouched while
  // the buffer lives: on a device that shares the host's memory (PoCL on a
  // CPU), with `host` aligned to the device's base address alignment, the
  // kernels use it in place (CL_MEM_USE_HOST_PTR); otherwise it is copied.
  cl_mem buffer_over(cl_mem_flags flags, size_t bytes, void* host);
  // the alignment buffer_over needs to use host memory in place (bytes; 0:
  // it always copies)
  size_t in_place_alignment() const { return unified_ ? align_ : 0; }
  cl_kernel kernel(const char* name);  // cached; owned by the runtime

 private:
  ClRuntime() = default;
  cl_platform_id plat_ = nullptr;
  cl_device_id dev_ = nullptr;
  cl_context ctx_ = nullptr;
  cl_command_queue queue_ = nullptr;
  cl_program prog_ = nullptr;
  std::string name_;
  size_t max_wg_ = 1;
  int cus_ = 1;
  bool cpu_ = false;
  bool unified_ = false;  // CL_DEVICE_HOST_UNIFIED_MEMORY
  size_t align_ = 0;      // CL_DEVICE_MEM_BASE_ADDR_ALIGN, in bytes
  std::vector<std::pair<std::string, cl_kernel>> kernels_;
};

// RAII for a cl_mem.
class ClBuffer {
 public:
  ClBuffer() = default;
  explicit ClBuffer(cl_mem m) : m_(m) {}
  ClBuffer(const ClBuffer&) = delete;
  ClBuffer& operator=(const ClBuffer&) = delete;
  ClBuffer(ClBuffer&& o) noexcept : m_(o.m_) { o.m_ = nullptr; }
  ClBuffer& operator=(ClBuffer&& o) noexcept {
    if (this != &o) {
      if (m_) clReleaseMemObject(m_);
      m_ = o.m_;
      o.m_ = nullptr;
    }
    return *this;
  }
  ~ClBuffer() { if (m_) clReleaseMemObject(m_); }
  cl_mem get() const { return m_; }
  const cl_mem* ptr() const { return &m_; }

 private:
  cl_mem m_ = nullptr;
};

}  // namespace bokeh
