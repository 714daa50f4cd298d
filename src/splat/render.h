// The splat renderer: particles from a render pass, depth layers, and the
// two paths (OpenCL and plain C++) that evaluate the same shared maths.
#pragma once
#include <future>
#include <memory>
#include <string>
#include <vector>

#include "lens/lens.h"

namespace bokeh {

class ClRuntime;

// Depth layers in signed-radius space (front to back = ascending signed R).
// Rule (docs/renderer.md): |R| < 1 px is the in-focus layer; on each side a
// layer starting at the first occupied radius a spans max(2 px, 0.5 |a|);
// empty ranges make no layer; more than max_layers merge the narrowest
// neighbours.  `upper[l]` is the exclusive upper bound of layer l.
//
// Soft assignment (docs/renderer.md, "Soft layer edges"): `zone[l]` is the
// half-width in R of the blend zone around the boundary b = upper[l] between
// layers l and l + 1 (0: a hard boundary): a quarter of the narrower of the
// two layers' planned widths, so a particle is in at most one zone.  A
// particle in (b - zone, b + zone) lies in the front layer l with the
// fraction wf = (b + zone - R) / (2 zone) of itself and whole in the back
// layer l + 1 (zone_of; render.cpp, add_soft_shares; highlights stay in their
// own layer).  Hard: the far edge of
// the layer that holds focus (|R| < 1), and a boundary where the layer in
// front holds no radius within the zone below b (a jump in depth, not a
// continuous surface).
struct LayerPlan {
  std::vector<float> upper;
  std::vector<float> zone;  // count() - 1 entries
  int count() const { return (int)upper.size(); }
  int layer_of(float R) const;
  // layer_of(R[i]) for i < n, into out[i] (the same layers, a row at a time)
  void layers_of(const float* R, size_t n, unsigned char* out) const;
  // The boundary whose blend zone holds a particle at R of layer `own`, and
  // its front-layer fraction *wfront; -1 (and 1) outside every zone.
  int zone_of(float R, int own, float* wfront) const;
};
// (threads: how many the histogram may use; the plan does not depend on it)
// Edge-driven plan (`edges` given, the default render's): of the rule's
// boundaries only those that some depth edge needs are kept.  `edges` holds
// pairs of signed radii (the two sides of a depth edge, in either order); a
// pair whose radii fall in different layers of the rule must stay in
// different layers, and the fewest boundaries that keep every such pair apart
// are kept (greedily, each at the far end of the first pair not yet cut).  A
// surface of continuous depth, however steep, makes no pair: it stays in one
// layer, where the plain sum of its sprites is the right image (nothing on it
// occludes anything) and no layer seam crosses it.
LayerPlan plan_layers(const std::vector<float>& signed_radius, const std::vector<unsigned char>& valid,
                      int max_layers, int threads = 1, const std::vector<float>* edges = nullptr);

struct RenderOptions {
  enum class Path { Auto, Cpu, OpenCL };
  Path path = Path::Auto;       // Auto: OpenCL, falling back to CPU with a logged warning
  std::string device;           // OpenCL device hint (substring)
  int threads = 0;              // CPU path threads; 0 = hardware concurrency
  int max_layers = 16;          // 1 = a single layer (plain sum, no occlusion)
  // The layer plan (plan_layers): true keeps only the boundaries that a depth
  // edge needs (`--layer-plan edges`, the default); false every boundary of
  // the radius rule (`--layer-plan radius`).
  bool edge_layers = true;
  // Sprites of at least this radius (px) take the span path (polygon outline,
  // ring staircase, O(R) per sprite); smaller ones, and all with `exact`, are
  // evaluated pixel by pixel (O(R^2)).
  float span_radius = 0.5f;
  bool exact = false;
  // Full-resolution span-path sprites below BK_STAMP_RMAX (8 px) are drawn
  // from cached stamps at radius and squeeze nodes (docs/renderer.md,
  // "Stamps"); false draws each one band by band.
  bool stamps = true;
  // Levels of detail (docs/renderer.md): a sprite of radius at least
  // 2^v * detail px (v >= 1) is drawn at 1/2^v resolution (merged particles,
  // bilinear read-back), so it keeps a radius of `detail` to 2 * detail
  // level pixels; highlights stay at full resolution.  0 draws every sprite at
  // full resolution (as does `exact`).  The default, 3, is within 1% of the
  // exact path's error against the ray-traced reference on every case of the
  // blur sweep, as 4 and 8 are (README, "Speed"; 2 is not: up to 3.7% over).
  float detail = 3.f;
  // Fill the background hidden behind nearer layers (docs/renderer.md).
  bool fill_hidden = true;
  // Give each pixel at a depth edge the depth of the side its colour belongs
  // to (antialiased depth, one-sample depth under antialiased colour).
  bool snap_edges = true;
  // Soft layer edges (docs/renderer.md, `--soft-layers`): particles within a
  // blend zone at a boundary of continuous depth between two layers lie in
  // both, so the layers' seams on a continuous surface close.  Off by
  // default: against the ray-traced references it measures no better
  // (docs/renderer.md); false: each particle belongs to exactly one layer.
  bool soft_layers = false;
  // CPU path: run the stripes' code built for AVX2 where the processor has
  // it (the same bytes as the baseline x86-64 build, which false forces).
  bool cpu_avx2 = true;
};

struct RenderStats {
  std::string path;             // "opencl: <device>" or "cpu (N threads)"
  std::string fallback_reason;  // why OpenCL was not used, if it was not
  int layers = 0;
  std::vector<float> layer_upper;
  long invalid_color = 0;       // NaN / Inf colour pixels (spread as nothing, filled around)
  long clamped = 0;             // radii clamped to the camera's max radius
  long hidden = 0;              // hidden-background particles added
  long snapped = 0;             // edge pixels moved to the depth of their colour's side
  std::vector<int> layer_level; // per layer: its coarsest level (0: all at full resolution, v: some sprites at 1/2^v)
  long lod_particles = 0;       // merged particles of the coarse levels
  long lod_highlights = 0;      // highlights of coarse layers kept at full resolution
  long behind = 0;              // particles of the surface behind (FrameInput::behind_rgba)
  long soft = 0;                // shares given to a neighbouring layer (soft layer edges)
  double max_radius = 0;
  double ms_prepare = 0, ms_norm = 0, ms_lod = 0, ms_gather = 0, ms_total = 0;
};

// Input of a render: linear premultiplied RGBA and planar depth z in scene
// units (+inf allowed), width x height pixels of the data window, which sits
// at (x0 - full_x, y0 - full_y) inside a full_width x full_height display
// window (the optical centre is the display window's centre).
struct FrameInput {
  const float* rgba = nullptr;
  const float* z = nullptr;
  // Optional RGBA that drives the colour-dependent choices (which depth-edge
  // pixels split and how, how much a pixel lends to the hidden-background
  // fill); they are then applied linearly to `rgba`.  Render the colour passes
  // of a frame with the beauty as their guide and they add up to the beauty
  // after defocus exactly as before.  Null: `rgba` guides itself.
  const float* guide = nullptr;
  // Optional second surface per pixel (deep input, splat/deep.h): what lies
  // behind the pixel's own surface, as one more particle of its own: RGBA
  // premultiplied with its own colour (not dimmed by the front one: the
  // layered compositor does the occlusion) and planar z.  Pixels with nothing
  // behind hold 0 in all four channels.  Given (both pointers set), these
  // particles take the place of the hidden-background fill and of the
  // depth-edge splits: fill_hidden and snap_edges are off for the render.
  const float* behind_rgba = nullptr;
  const float* behind_z = nullptr;
  int width = 0, height = 0;
  int offset_x = 0, offset_y = 0;
  int full_width = 0, full_height = 0;
};

// The particles of a guide (FrameInput::guide), prepared once for all the
// colour layers it guides.  A guided render prepares the guide's particles
// alongside its own (the same depth-edge splits, fill and merging decisions);
// they depend on the guide's colour, the depth, the camera, the lens and the
// options, not on the layer's colour, so a pass with n colour layers need not
// prepare them n times.  Pass the same cache to the beauty's own render
// (FrameInput::guide null: it is its own guide) and to every layer's render
// with guide = the beauty's rgba: the first fills it, the rest reuse it; the
// output is the same as without the cache.  The cache is keyed on the
// addresses of the guide's colour, the depth, the camera, the lens and the
// options and on the frame's size: the caller keeps those objects alive and
// unchanged between the renders that share it (any other key refills it).
struct GuideCache {
  const void* key[5] = {nullptr, nullptr, nullptr, nullptr, nullptr};
  int width = 0, height = 0;
  std::vector<float> col;  // the guide's particle colours, before merging into levels
  int reused = 0;          // renders that took them from here
};

// Whether the CPU path has a build for AVX2 and this processor runs it
// (RenderOptions::cpu_avx2).
bool cpu_avx2_available();

// Renders; returns RGBA (width * height * 4).  Throws bokeh::Error.
std::vector<float> render_frame(const FrameInput& in, const Camera& cam, const Lens& lens,
                                const RenderOptions& opt, RenderStats* stats = nullptr,
                                GuideCache* guide_cache = nullptr);

// Asks the C allocator to keep freed frame-sized buffers for the next frame
// instead of handing them back to the kernel (a fresh page costs a fault and
// a zeroing: about 10% of a 1080p frame).  Process-wide; programs that render
// several frames (sequences, benchmarks) call it once at start-up.
void retain_frame_memory();

// The OpenCL runtime for a device hint ("" = the default pick), built on the
// first call and kept for the life of the process, so repeated renders
// (sequences, benchmarks) build the kernels once.  Returns nullptr (and the
// reason) when OpenCL is unavailable.  (A process that forks without exec
// should not hold one: the child has none of the runtime's threads.)
std::shared_ptr<ClRuntime> shared_cl_runtime(const std::string& device, std::string* why);

// Builds that runtime on another thread, so that it overlaps reading the
// input and preparing the particles (PoCL's start-up, about 0.37 s on the
// CI machine, is otherwise the first frame's); the first shared_cl_runtime
// call waits for it.  The future is ready when the runtime is built or has
// failed; a failure is not kept, so that call tries again and reports it.
// Hold the future while the work it overlaps runs: its destructor waits.
std::future<void> prewarm_cl_runtime(const std::string& device);

}  // namespace bokeh
