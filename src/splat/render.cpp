#include "splat/render.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <climits>
#include <cstdint>
#include <cmath>
#include <cstring>
#include <map>
#include <mutex>
#include <thread>

#ifdef __SSE2__
#include <emmintrin.h>
#endif
#ifdef __linux__
#include <malloc.h>
#include <sys/mman.h>
#endif

#include "cl/cl.h"
#include "core/error.h"
#include "kernels/bokeh_splat.h"

namespace bokeh {
namespace {

double now_ms() {
  using namespace std::chrono;
  return duration<double, std::milli>(steady_clock::now().time_since_epoch()).count();
}

// An allocator that leaves trivial elements uninitialised where a vector
// grows without a value (resize(n)): the particle grids and the frame-sized
// scratch are filled in parallel, and zeroing the grids first took one
// thread 20-40 ms a 1080p frame.  resize(n, value) and assign still
// initialise.  Its blocks start on a page, so an OpenCL device that shares
// the host's memory reads them in place (ClRuntime::buffer_over).
template <class T>
struct NoInit : std::allocator<T> {
  template <class U>
  struct rebind {
    using other = NoInit<U>;
  };
  NoInit() = default;
  template <class U>
  NoInit(const NoInit<U>&) noexcept {}
  // aligned by hand within a plain block kAlign bytes larger, the block's
  // address kept just before the data: glibc's aligned allocation asks for
  // more than the size each time, so a frame's freed blocks never fitted
  // the next frame's requests and the heap grew (peak +130 MB at 1080p)
  static constexpr std::size_t kAlign = 4096;
  T* allocate(std::size_t n) {
    char* raw = static_cast<char*>(::operator new(n * sizeof(T) + kAlign));
    char* p = raw + (kAlign - (reinterpret_cast<std::uintptr_t>(raw) & (kAlign - 1)));
    std::memcpy(p - sizeof(char*), &raw, sizeof(char*));  // raw <= p - 16: room for it
    return reinterpret_cast<T*>(p);
  }
  void deallocate(T* p, std::size_t) noexcept {
    char* raw;
    std::memcpy(&raw, reinterpret_cast<char*>(p) - sizeof(char*), sizeof(char*));
    ::operator delete(raw);
  }
  template <class U>
  void construct(U* p) noexcept {
    ::new ((void*)p) U;
  }
  template <class U, class... A>
  void construct(U* p, A&&... a) {
    ::new ((void*)p) U(std::forward<A>(a)...);
  }
};
template <class T>
using GridVec = std::vector<T, NoInit<T>>;

// A coarse level (bokeh_splat.h, "Coarse levels"): the merged particles of
// the layers drawn at 1/2^v resolution, as a list in row order, in the
// shared coarse arrays of Particles (all levels one after another).
struct Level {
  int v = 0, lw = 0, lh = 0, roff = 0, rmax = 0, nslots = 0, nrows = 0;
  std::vector<int> layers;  // the global layers, slot order
  size_t pbase = 0;          // its first particle in the coarse arrays
  size_t rbase = 0;          // its nrows + 1 rowstart entries (from 0: indices into its own particles)
  size_t mbase = 0;          // its nrows rowmax entries
  size_t obase = 0;          // offset of its first layer image in the coarse buffer (floats)
  size_t fbase = 0;          // offset of its first layer's row flags
};

constexpr unsigned char kNoLevel = 255;

struct Particles {
  int w = 0, h = 0, pw = 0, ph = 0, pad = 0, rmax = 0, nlayers = 1, ngrids = 1;
  std::vector<float> L;
  // per particle of every grid (resize leaves them uninitialised: every element is written)
  GridVec<float> col, geo, nrm;
  GridVec<int> lay;  // global layer; after build_levels, the full-resolution slot
  // per particle of every grid, its level (LevelRule; kNoLevel: no
  // particle); per particle row, the levels it holds (bit v); per layer, the
  // levels grid 0 holds (bit v).  prepare writes grid 0's, as it writes the
  // grid (a pass of its own over the grid read 40 MB for a float per
  // particle); build_levels the other grids'.
  GridVec<unsigned char> plev;
  std::vector<unsigned> rowlev, laylev;
  std::vector<int> rowmax;
  // per particle row (as rowmax), the work its sprites make: the sum of
  // their footprints + 1 (stripe_order)
  std::vector<long> rowcost;
  float span_radius = 3.f;
  int stamps = 0;                // full-resolution sprites below BK_STAMP_RMAX from stamps
  int nslots = 1;                // layers drawn at full resolution
  std::vector<int> lmeta;        // BK_LM_SIZE ints per layer
  std::vector<Level> levels;
  // the coarse levels' particles (colour, geometry, position, normalisation,
  // slot) and rows, level after level (Level's offsets)
  GridVec<float> lcol, lgeo, lpos, lnrm;
  GridVec<int> llay;
  std::vector<int> lrowstart, lrowmax;
  int ncoarse = 0;               // coarse parts of layers (bokeh_splat.h, lmeta)
  size_t lod_floats = 0;
  size_t lod_rows = 0;           // row flags of the coarse layers
};

// Asks the kernel to back [p, p + bytes) with 2 MB pages where it can: the
// frame-sized buffers then take 512x fewer page faults (tens of ms a 1080p
// frame; transparent huge pages in "madvise" mode).
void advise_huge(void* p, size_t bytes) {
#ifdef __linux__
  const uintptr_t huge = (uintptr_t)2 << 20;
  uintptr_t a = ((uintptr_t)p + huge - 1) & ~(huge - 1);
  uintptr_t e = ((uintptr_t)p + bytes) & ~(huge - 1);
  if (e > a) madvise((void*)a, e - a, MADV_HUGEPAGE);
#else
  (void)p;
  (void)bytes;
#endif
}

// Reserves room for n elements of v, untouched, in such memory.
template <class T, class A>
void reserve_huge(std::vector<T, A>& v, size_t n) {
  if (v.capacity() >= n) return;
  std::vector<T, A>().swap(v);
  v.reserve(n);
  advise_huge(v.data(), n * sizeof(T));
}

// A frame-sized scratch vector of n elements, left uninitialised (GridVec)
// in such memory: its user fills it in parallel.
template <class T>
GridVec<T> uninit_huge(size_t n) {
  GridVec<T> v;
  reserve_huge(v, n);
  v.resize(n);
  return v;
}

int thread_count(int requested) {
  int n = requested > 0 ? requested : (int)std::thread::hardware_concurrency();
  return std::max(1, n);
}

// Runs f(i, worker) for i in [0, n) on `threads` threads, dynamically
// scheduled; worker in [0, threads) names the calling thread.
template <class F>
void parallel_for(int n, int threads, F&& f) {
  std::atomic<int> next{0};
  auto work = [&](int worker) {
    for (int i; (i = next.fetch_add(1)) < n;) f(i, worker);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < std::min(threads, n); ++t) pool.emplace_back(work, t);
  work(0);
  for (auto& t : pool) t.join();
}

// f(gx, x) along a row of a particle grid padded by pad on each side of a
// frame w wide: x is the frame column that grid column gx repeats (column 0
// in the left padding, w - 1 in the right one), in gx order.
template <class F>
void padded_row(int pad, int w, F&& f) {
  for (int gx = 0; gx < pad; ++gx) f(gx, 0);
  for (int x = 0; x < w; ++x) f(pad + x, x);
  for (int gx = pad + w; gx < w + 2 * pad; ++gx) f(gx, w - 1);
}

}  // namespace

// The blend zone's half-width as a fraction of the narrower of its two
// layers' planned widths (render.h, LayerPlan): a quarter, so the zones at the
// two ends of a layer never meet.  Measured on the receding plane of
// Layers.SoftEdgesRemoveSeamsOnARecedingPlane: seam error 0.81x / 0.77x /
// 0.76x the hard layers' at 0.15 / 0.25 / 0.4 (docs/renderer.md).
constexpr float kZoneFraction = 0.25f;

// The first layer whose upper bound is above R (the last for R above them
// all, or NaN): upper is strictly increasing (plan_layers), so a binary
// search gives the same layer as a scan from the front (the scan cost ~70
// instructions a call at 16 layers).  A frame's pixels take layers_of below,
// a row at a time.
int LayerPlan::layer_of(float R) const {
  const float* u = upper.data();
  return (int)(std::upper_bound(u, u + upper.size() - 1, R) - u);
}

// layer_of for n radii (a frame row): upper is strictly increasing, so the
// first bound above R is the count of bounds at or below it, taken sixteen
// radii at a time (per bound one broadcast, then a compare and a subtract per
// four radii; the binary search branched per pixel); NaN, at or above no
// bound, takes the last layer, as layer_of gives it.
void LayerPlan::layers_of(const float* R, size_t n, unsigned char* out) const {
  static_assert(BK_MAX_LAYERS <= 256, "a layer is kept in a byte");
  typedef float f4 __attribute__((vector_size(16)));
  typedef int i4 __attribute__((vector_size(16)));
  const int nb = count() - 1;
  const float* u = upper.data();
  const i4 last = {nb, nb, nb, nb};
  size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    f4 r0, r1, r2, r3;  // (named, not an array: kept in registers)
    std::memcpy(&r0, R + i, sizeof r0);
    std::memcpy(&r1, R + i + 4, sizeof r1);
    std::memcpy(&r2, R + i + 8, sizeof r2);
    std::memcpy(&r3, R + i + 12, sizeof r3);
    i4 c0 = {0, 0, 0, 0}, c1 = c0, c2 = c0, c3 = c0;
    for (int k = 0; k < nb; ++k) {
      const f4 b = {u[k], u[k], u[k], u[k]};
      c0 -= (i4)(b <= r0);  // (true: -1)
      c1 -= (i4)(b <= r1);
      c2 -= (i4)(b <= r2);
      c3 -= (i4)(b <= r3);
    }
    const i4 v[4] = {r0 == r0 ? c0 : last, r1 == r1 ? c1 : last, r2 == r2 ? c2 : last, r3 == r3 ? c3 : last};
    for (int q = 0; q < 4; ++q)
      for (int j = 0; j < 4; ++j) out[i + 4 * q + j] = (unsigned char)v[q][j];
  }
  for (; i < n; ++i) out[i] = (unsigned char)layer_of(R[i]);
}

LayerPlan plan_layers(const std::vector<float>& R, const std::vector<unsigned char>& valid, int max_layers,
                      int threads, const std::vector<float>* edges) {
  LayerPlan plan;
  if (max_layers <= 1) {
    plan.upper = {INFINITY};
    return plan;
  }
  // histogram of signed radii in 1/32 px bins (no sort of the whole frame),
  // in chunks: each chunk's range, then each worker's occupied bins
  threads = std::max(1, threads);
  constexpr size_t kChunk = 1 << 16;
  const int nchunks = (int)((R.size() + kChunk - 1) / kChunk);
  std::vector<float> clo(nchunks, INFINITY), chi(nchunks, -INFINITY);
  parallel_for(nchunks, threads, [&](int c, int) {
    float l = INFINITY, h = -INFINITY;
    for (size_t i = c * kChunk; i < std::min(R.size(), (c + 1) * kChunk); ++i)
      if (valid[i]) { l = std::min(l, R[i]); h = std::max(h, R[i]); }
    clo[c] = l;
    chi[c] = h;
  });
  float lo = INFINITY, hi = -INFINITY;
  for (int c = 0; c < nchunks; ++c) { lo = std::min(lo, clo[c]); hi = std::max(hi, chi[c]); }
  if (!(lo <= hi)) {
    plan.upper = {INFINITY};
    return plan;
  }
  const float bin = 1.f / 32;
  const long nb = (long)std::floor((hi - lo) / bin) + 1;
  std::vector<std::vector<unsigned char>> occ_w(threads, std::vector<unsigned char>(nb, 0));
  parallel_for(nchunks, threads, [&](int c, int worker) {
    unsigned char* o = occ_w[worker].data();
    for (size_t i = c * kChunk; i < std::min(R.size(), (c + 1) * kChunk); ++i)
      if (valid[i]) o[std::min(nb - 1, (long)((R[i] - lo) / bin))] = 1;
  });
  std::vector<unsigned char> occ(nb, 0);
  for (const auto& o : occ_w)
    for (long q = 0; q < nb; ++q) occ[q] |= o[q];
  // intervals [start, end): a layer starts at the first occupied radius a
  std::vector<std::pair<float, float>> iv;
  long b = 0;
  while (b < nb) {
    if (!occ[b]) { ++b; continue; }
    float a = lo + b * bin, end;
    if (std::fabs(a) < 1.f) end = 1.f;                       // the in-focus layer
    else if (a > 0) end = a + std::max(2.f, 0.5f * a);       // far side: half the radius outward
    else end = std::min(-1.f, a + std::max(2.f, -a / 3.f));  // near side: a third toward focus
    iv.push_back({a, end});
    long nbi = (long)std::ceil((end - lo) / bin);
    b = std::max(b + 1, nbi);
  }
  // only the boundaries a depth edge needs (render.h): each edge's two radii
  // in different layers, with the fewest boundaries (the pairs' layer
  // intervals stabbed greedily, by their far ends)
  if (edges && iv.size() > 1) {
    const int k = (int)iv.size();
    LayerPlan fine;  // the rule's layers
    for (int q = 0; q < k; ++q) fine.upper.push_back(q + 1 < k ? iv[q + 1].first : INFINITY);
    std::vector<unsigned char> need((size_t)k * k, 0);  // need[far * k + near]
    for (size_t e = 0; e + 1 < edges->size(); e += 2) {
      int a = fine.layer_of((*edges)[e]), b = fine.layer_of((*edges)[e + 1]);
      if (a > b) std::swap(a, b);
      if (a < b) need[(size_t)b * k + a] = 1;
    }
    std::vector<unsigned char> cut(k, 0);  // cut[m]: a boundary between fine layers m - 1 and m
    int last = -1;
    for (int b = 1; b < k; ++b)
      for (int a = b - 1; a >= 0; --a)
        if (need[(size_t)b * k + a] && last <= a) { cut[b] = 1; last = b; }
    std::vector<std::pair<float, float>> kept;
    for (int q = 0; q < k; ++q) {
      if (q == 0 || cut[q]) kept.push_back(iv[q]);
      else kept.back().second = iv[q].second;
    }
    iv.swap(kept);
  }
  // too many: merge the neighbours whose union is narrowest
  while ((int)iv.size() > max_layers) {
    size_t best = 0;
    float bw = INFINITY;
    for (size_t k = 0; k + 1 < iv.size(); ++k) {
      float wdt = iv[k + 1].second - iv[k].first;
      if (wdt < bw) { bw = wdt; best = k; }
    }
    iv[best].second = iv[best + 1].second;
    iv.erase(iv.begin() + best + 1);
  }
  for (size_t k = 0; k < iv.size(); ++k) plan.upper.push_back(k + 1 < iv.size() ? iv[k + 1].first : INFINITY);
  // blend zones (render.h, LayerPlan): a quarter of the narrower planned
  // width on each side of the boundary; hard at the in-focus layer's far
  // edge and where the layer in front holds no radius within the zone below b
  auto holds_focus = [&](size_t k) { return iv[k].first < 1.f && iv[k].second > -1.f; };
  for (size_t k = 0; k + 1 < iv.size(); ++k) {
    float b = iv[k + 1].first;
    float z = kZoneFraction * std::min(iv[k].second - iv[k].first, iv[k + 1].second - iv[k + 1].first);
    // the in-focus layer takes no particle from behind it (a background would
    // bleed over its sharp edges) and gives none of its own to a layer behind;
    // with the near layer in front of it it blends
    bool soft = z > 0.f && !holds_focus(k) && (b <= 0.f || !holds_focus(k + 1));
    if (soft) {
      long b0 = std::max(0L, (long)std::floor((b - z - lo) / bin)), b1 = (long)std::floor((b - lo) / bin);
      bool near_b = false;
      for (long q = b0; q < b1 && q < nb && !near_b; ++q) near_b = occ[q] != 0;
      soft = near_b;
    }
    plan.zone.push_back(soft ? z : 0.f);
  }
  return plan;
}

int LayerPlan::zone_of(float R, int own, float* wfront) const {
  for (int k = std::max(0, own - 1); k <= own && k < (int)zone.size(); ++k) {
    float b = upper[k], z = zone[k];
    if (z > 0.f && R > b - z && R < b + z) {
      *wfront = std::clamp((b + z - R) / (2.f * z), 0.f, 1.f);
      return k;
    }
  }
  *wfront = 1.f;
  return -1;
}

namespace {

// Hidden background (docs/renderer.md): for each layer, back to front, a
// pull pyramid of its particles at quarter resolution; a pixel whose own
// particle is nearer gets one hidden particle of the rear-most layer behind it
// that has particles within reach (the cell distance at which the pyramid
// finds them is at most the larger blur radius of the two, + 8 px) and that
// fills at least a tenth of that neighbourhood (a surface continuing behind
// the occluder, not a small object beside it): the layer's local mean colour,
// alpha and radius, scaled by the own particle's alpha (what it hides).  Grid 1 of the particle arrays holds them.
constexpr float kFillCap = 2.0f;

// The squeeze and radial direction (g[0], g[1], g[2]) of the film position
// of padded-grid particle (gx, gy) (outside the frame for the padding).
// Without squeeze the direction is moot and fixed, so runs of equal sprites
// share a normalisation.
void film_geometry(const Particles& P, int gx, int gy, float* g) {
  g[0] = bk_film_squeeze(P.L.data(), gx - P.pad + 0.5f, gy - P.pad + 0.5f, &g[1], &g[2]);
  if (g[0] == 1.f) { g[1] = 1.f; g[2] = 0.f; }
}

// Grid 0's coarse particles (level >= 1) may lack their squeeze and
// direction: prepare leaves them at none (1; 1, 0) where every particle it
// would have taken them with (the four mirror images) is coarse, for such a
// particle merges into its block, which takes the squeeze of its centroid.
// Where one is needed after all (a highlight that stays, a block that
// splits, a copy on another grid), it is taken here: film_geometry of the
// particle's position, the same bits.  g4 is its geometry record.
bool coarse_level(unsigned char v) { return v != 0 && v != kNoLevel; }
constexpr float kNoSqueeze[3] = {1.f, 1.f, 0.f};  // what such a particle holds (film_geometry's layout)
void grid0_geometry(const Particles& P, size_t p, float* g4) {
  const size_t q = p % ((size_t)P.pw * P.ph);
  film_geometry(P, (int)(q % P.pw), (int)(q / P.pw), g4 + 1);
}

// Edge pixels split between two surfaces (snap_edge_depths).
struct EdgeSplit {
  std::vector<float> prim;          // the pixels' colours, the near part where split
  GridVec<float> sec, secR;         // the far part of a split pixel: colour, radius
                                    // (set and read only where on: not zeroed)
  std::vector<unsigned char> on;    // split here
};

// Depth edges in a render pass are antialiased two ways that both mislead a
// splat: an averaged depth puts an edge pixel between the two surfaces (a
// "ghost" at a depth where nothing is), and a one-sample depth gives the rim
// pixels of a bright in-focus highlight the background's depth (they bloom
// into a halo and the highlight loses energy).  At a depth edge (edge_jump:
// across the pixel the signed radius jumps by more than kEdgeGap px beyond
// what the surface's own slope next to the pixel explains) the pixel's
// colour is taken as a mix alpha cn + (1 - alpha) cf of the nearer and the
// farther surface's purest neighbours (each side's least like the other).  A ghost (a depth between the two) and
// a far-surface pixel whose energy is mostly the near surface's (a highlight's
// rim) are split into the two parts, each at its surface's depth (the far
// part takes the second particle grid); a rim must be dimmer than the near
// surface, a ghost between the two in brightness.  Returns how many changed.
constexpr float kEdgeGap = 1.5f;

// The smallest and largest radius among the valid pixels of the 3x3
// neighbourhood of valid pixel (x, y).
void radius_range(const std::vector<float>& R, const std::vector<unsigned char>& valid, int w, int h, int x, int y,
                  float* lo, float* hi) {
  size_t i = (size_t)y * w + x;
  *lo = *hi = R[i];
  for (int dy = -1; dy <= 1; ++dy)
    for (int dx = -1; dx <= 1; ++dx) {
      int qx = x + dx, qy = y + dy;
      if (qx < 0 || qy < 0 || qx >= w || qy >= h) continue;
      size_t q = (size_t)qy * w + qx;
      if (!valid[q]) continue;
      *lo = std::min(*lo, R[q]);
      *hi = std::max(*hi, R[q]);
    }
}

// How far the signed radius jumps across valid pixel (x, y) beyond the
// surface's own slope: over the four lines through it (row, column,
// diagonals), the largest |R(c + d) - R(c - d)| - 2 min(|R(c + 2d) -
// R(c + d)|, |R(c - d) - R(c - 2d)|).  A smooth surface, however steep,
// gives about 0 (the jump across the pixel is twice the slope beside it); a
// step between two surfaces gives its height, whether the pixel is a ghost
// between them or on either side, and so does a feature one pixel wide (the
// smaller slope is the flat side's).  An outer pixel missing (the frame's
// edge, an invalid pixel) takes the other side's slope; both missing: the
// line says nothing (next to the frame's corners).  Without the
// slope term (the 3x3 spread alone), a receding floor whose radius changes
// by more than 0.75 px per pixel was a "depth edge" everywhere and a third
// of its pixels were split (docs/renderer.md, "Antialiased depth").
float edge_jump(const std::vector<float>& R, const std::vector<unsigned char>& valid, int w, int h, int x, int y) {
  auto at = [&](int dx, int dy, float* r) {
    int qx = x + dx, qy = y + dy;
    if (qx < 0 || qy < 0 || qx >= w || qy >= h) return false;
    size_t q = (size_t)qy * w + qx;
    if (!valid[q]) return false;
    *r = R[q];
    return true;
  };
  static const int dirs[4][2] = {{1, 0}, {0, 1}, {1, 1}, {1, -1}};
  float best = 0.f;
  for (const auto& d : dirs) {
    float a, b, a2, b2;
    if (!at(d[0], d[1], &a) || !at(-d[0], -d[1], &b)) continue;
    bool ha = at(2 * d[0], 2 * d[1], &a2), hb = at(-2 * d[0], -2 * d[1], &b2);
    if (!ha && !hb) continue;
    float oa = ha ? std::fabs(a2 - a) : 0.f, ob = hb ? std::fabs(b - b2) : 0.f;
    float slope = 2.f * (ha && hb ? std::min(oa, ob) : oa + ob);
    best = std::max(best, std::fabs(a - b) - slope);
  }
  return best;
}

// Per pixel of row y, whether every step from it to a neighbour in the frame
// is at most g (NaN: no), into calm[0, w).  The jump edge_jump measures
// across a pixel is at most twice its largest step, |R(c + d) - R(c - d)|
// <= |R(c + d) - R(c)| + |R(c) - R(c - d)|, and its slope term only lowers
// it: so with g below half kEdgeGap (0.49 of it, out of rounding's reach) a
// calm pixel (kCalmStep) is no edge, and depth_edges skips the four
// lines' arithmetic for it (the same result;
// on the demo composition scaled to
// 1920 x 1200, 22k edge pixels split, the edge analysis took 1.12e9 ->
// 0.32e9 instructions, the frame 7.14e9 -> 6.34e9).  Neighbours
// outside the frame are the pixel's own row or column again (a step of 0 or
// one already taken), so the loop runs without tests.
constexpr float kCalmStep = 0.49f * kEdgeGap;
// (SSE2, four pixels at a time, where the compiler has it: the same
// subtractions, absolute values and comparisons as the scalar test, so the
// same mask; 2.6x fewer instructions on the 1080p ramp and the 1200p demo;
// other targets take the scalar loop.)  Returns whether
// every pixel of the row is calm.
bool calm_row(const std::vector<float>& R, int w, int h, int y, float g, unsigned char* calm) {
  const float* r0 = &R[(size_t)y * w];
  const float* ru = y > 0 ? r0 - w : r0;
  const float* rd = y + 1 < h ? r0 + w : r0;
  auto at = [&](int x, int xl, int xr) {
    const float c = r0[x];
    bool ok = std::fabs(r0[xl] - c) <= g;
    ok &= std::fabs(r0[xr] - c) <= g;
    ok &= std::fabs(ru[xl] - c) <= g;
    ok &= std::fabs(ru[x] - c) <= g;
    ok &= std::fabs(ru[xr] - c) <= g;
    ok &= std::fabs(rd[xl] - c) <= g;
    ok &= std::fabs(rd[x] - c) <= g;
    ok &= std::fabs(rd[xr] - c) <= g;
    return (unsigned char)ok;
  };
  if (w == 1) {
    calm[0] = at(0, 0, 0);
    return calm[0] != 0;
  }
  unsigned char all = calm[0] = at(0, 0, 1);
  int x = 1;
#ifdef __SSE2__
  const __m128 vg = _mm_set1_ps(g), sign = _mm_set1_ps(-0.f);
  for (; x + 4 < w; x += 4) {
    const __m128 c = _mm_loadu_ps(r0 + x);
    auto step = [&](const float* q) { return _mm_cmple_ps(_mm_andnot_ps(sign, _mm_sub_ps(_mm_loadu_ps(q), c)), vg); };
    __m128 ok = _mm_and_ps(step(r0 + x - 1), step(r0 + x + 1));
    ok = _mm_and_ps(ok, _mm_and_ps(step(ru + x - 1), step(ru + x)));
    ok = _mm_and_ps(ok, _mm_and_ps(step(ru + x + 1), step(rd + x - 1)));
    ok = _mm_and_ps(ok, _mm_and_ps(step(rd + x), step(rd + x + 1)));
    const int m = _mm_movemask_ps(ok);
    for (int k = 0; k < 4; ++k) calm[x + k] = (unsigned char)(m >> k & 1);
    all &= (unsigned char)(m == 15);
  }
#endif
  for (; x + 1 < w; ++x) all &= calm[x] = at(x, x - 1, x + 1);
  all &= calm[w - 1] = at(w - 1, w - 2, w - 1);
  return all != 0;
}

// The pixels at a depth edge (edge_jump above kEdgeGap), per row: each with
// the smallest and largest radius of its 3x3 neighbourhood, the two surfaces
// either side (a ghost between them included).  The splits
// (snap_edge_depths) take these pixels, the layer plan their radius pairs
// (render.h, plan_layers; append_pairs).  None: the frame needs no edge
// analysis.  (Until 8dea2a1 a frame of valid pixels took a test of its own,
// no neighbour step above kEdgeGap / 2, the same argument as calm_row's; it
// could say yes where edge_jump found no edge, and the analysis then ran for
// nothing.)  Pixels where skip is set are left out.
struct EdgePixel {
  int x;
  float lo, hi;
};
using EdgeRows = std::vector<std::vector<EdgePixel>>;
EdgeRows depth_edges(const std::vector<float>& R, const std::vector<unsigned char>& valid, int w, int h,
                     int threads, const unsigned char* skip = nullptr) {
  EdgeRows rows(h);
  std::vector<std::vector<unsigned char>> calm_w(threads, std::vector<unsigned char>(w));
  parallel_for(h, threads, [&](int y, int worker) {
    unsigned char* calm = calm_w[worker].data();
    if (calm_row(R, w, h, y, kCalmStep, calm)) return;  // no edge in this row
    for (int x = 0; x < w; ++x) {
      const size_t i = (size_t)y * w + x;
      if (valid[i] && !calm[x] && !(skip && skip[i]) && edge_jump(R, valid, w, h, x, y) > kEdgeGap) {
        EdgePixel e{x, 0.f, 0.f};
        radius_range(R, valid, w, h, x, y, &e.lo, &e.hi);
        rows[y].push_back(e);
      }
    }
  });
  return rows;
}
bool any_edge(const EdgeRows& rows) {
  for (const auto& r : rows)
    if (!r.empty()) return true;
  return false;
}
// The edge pixels' radius pairs (lo, hi), appended to pairs.
void append_pairs(const EdgeRows& rows, std::vector<float>& pairs) {
  for (const auto& r : rows)
    for (const EdgePixel& e : r) pairs.insert(pairs.end(), {e.lo, e.hi});
}

// The layer plan's pairs of depth steps filtered over a few pixels (an
// antialiased or resized depth pass): the full-resolution test reads such a
// step as a steep surface (the slope term cancels it), so the same test runs
// again on the frame's 4 x 4 block means of the radius, where the step is
// sharp again; its pairs join the plan's, never the splits' (a split needs a
// pixel's own two surfaces).  Blocks next to an edge the full-resolution test
// found (`where`, its pixels per row) are left out: a block holding a sharp
// edge averages its two surfaces into a radius between them, and its pairs
// with either side would part radii of one surface.  A plane stays a plane
// (the means are linear in x and y where R is); a curved surface makes a pair
// where its radius bends by more than kEdgeGap / 6 px per block squared, which
// only adds a boundary.
void blurred_edge_pairs(const std::vector<float>& R, const std::vector<unsigned char>& valid, int w, int h,
                        int threads, const EdgeRows& where, std::vector<float>& pairs) {
  constexpr int s = 4;
  const int w4 = (w + s - 1) / s, h4 = (h + s - 1) / s;
  if (w4 < 3 || h4 < 3) return;
  std::vector<float> R4((size_t)w4 * h4, NAN);
  std::vector<unsigned char> v4((size_t)w4 * h4, 0), near((size_t)w4 * h4, 0);
  parallel_for(h4, threads, [&](int by, int) {
    const int y0 = by * s, y1 = std::min(h, by * s + s);
    const float* r0 = &R[(size_t)y0 * w];
    const unsigned char* v0 = &valid[(size_t)y0 * w];
    for (int bx = 0; bx < w4; ++bx) {
      double sum = 0;
      int n = 0;
      const int x0 = bx * s, x1 = std::min(w, bx * s + s);
      for (int y = y0; y < y1; ++y) {
        const float* r = r0 + (size_t)(y - y0) * w;
        const unsigned char* v = v0 + (size_t)(y - y0) * w;
        for (int x = x0; x < x1; ++x)
          if (v[x]) { sum += r[x]; ++n; }
      }
      if (n) {
        R4[(size_t)by * w4 + bx] = (float)(sum / n);
        v4[(size_t)by * w4 + bx] = 1;
      }
    }
  });
  for (int y = 0; y < (int)where.size(); ++y)
    for (const EdgePixel& e : where[y])
      for (int by = std::max(0, y / s - 1); by <= std::min(h4 - 1, y / s + 1); ++by)
        for (int bx = std::max(0, e.x / s - 1); bx <= std::min(w4 - 1, e.x / s + 1); ++bx)
          near[(size_t)by * w4 + bx] = 1;
  append_pairs(depth_edges(R4, v4, w4, h4, threads, near.data()), pairs);
}

long snap_edge_depths(const float* rgba, std::vector<float>& R, const std::vector<unsigned char>& valid, int w,
                      int h, int threads, const EdgeRows& edges, EdgeSplit& es) {
  std::vector<float> out(R);
  std::vector<long> moved(h, 0);
  es.prim.assign(rgba, rgba + 4 * (size_t)w * h);
  es.sec.resize(4 * (size_t)w * h);
  es.secR.resize((size_t)w * h);
  es.on.assign((size_t)w * h, 0);
  // the pixels depth_edges found in R (which this reads, and writes to out)
  parallel_for(h, threads, [&](int y, int) {
    for (const EdgePixel& e : edges[y]) {
      const int x = e.x;
      const size_t i = (size_t)y * w + x;
      const float lo = e.lo, hi = e.hi;
      float gap = hi - lo;
      // the two surfaces: neighbours within a quarter of the gap of either end
      const float* c = rgba + 4 * i;
      int nn = 0, nf = 0;
      double rn = 0, rf = 0;
      size_t qn[8], qf[8];
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          if (!dx && !dy) continue;
          int qx = x + dx, qy = y + dy;
          if (qx < 0 || qy < 0 || qx >= w || qy >= h) continue;
          size_t q = (size_t)qy * w + qx;
          if (!valid[q]) continue;
          if (R[q] <= lo + 0.25f * gap) { qn[nn++] = q; rn += R[q]; }
          else if (R[q] >= hi - 0.25f * gap) { qf[nf++] = q; rf += R[q]; }
        }
      if (!nn || !nf) continue;
      // each surface's purest colour: its neighbour least like the other side
      auto l1d = [&](const float* a, const float* b) {
        return std::fabs(a[0] - b[0]) + std::fabs(a[1] - b[1]) + std::fabs(a[2] - b[2]);
      };
      const float *cn = rgba + 4 * qn[0], *cf = rgba + 4 * qf[0];
      for (int pass = 0; pass < 2; ++pass) {
        float bn = -1, bf = -1;
        for (int k = 0; k < nn; ++k) { float d = l1d(rgba + 4 * qn[k], cf); if (d > bn) { bn = d; cn = rgba + 4 * qn[k]; } }
        for (int k = 0; k < nf; ++k) { float d = l1d(rgba + 4 * qf[k], cn); if (d > bf) { bf = d; cf = rgba + 4 * qf[k]; } }
      }
      // this pixel as a mix alpha cn + (1 - alpha) cf; the near surface's share of its energy
      double num = 0, den = 0;
      for (int k = 0; k < 3; ++k) {
        num += (c[k] - cf[k]) * (double)(cn[k] - cf[k]);
        den += (cn[k] - cf[k]) * (double)(cn[k] - cf[k]);
      }
      if (den <= 0) continue;
      double alpha = std::clamp(num / den, 0.0, 1.0);
      bool on_near0 = R[i] <= lo + 0.25f * gap, on_far0 = R[i] >= hi - 0.25f * gap;
      bool ghost = !on_near0 && !on_far0;
      // act only on a ghost, or on a pixel on the far surface whose energy is
      // mostly the near one's (the rim of a highlight with the background's
      // depth); ordinary mixed edge pixels keep their depth (measured: moving
      // them makes the sample scenes worse, docs/renderer.md)
      double en = alpha * (std::fabs(cn[0]) + std::fabs(cn[1]) + std::fabs(cn[2]));
      double ep = std::fabs(c[0]) + std::fabs(c[1]) + std::fabs(c[2]);
      bool rim = on_far0 && ep > 0 && en > 0.8 * ep;
      // a rim is part of something brighter in front; a ghost's brightness lies
      // between the two sides'.  A third surface between them (a light behind
      // a bar, in front of the sky) is neither.
      double bn = std::fabs(cn[0]) + std::fabs(cn[1]) + std::fabs(cn[2]);
      double bf = std::fabs(cf[0]) + std::fabs(cf[1]) + std::fabs(cf[2]);
      if (rim && bn < ep) rim = false;
      if (ghost && (ep < 0.9 * std::min(bn, bf) - 1e-3 || ep > 1.1 * std::max(bn, bf) + 1e-3)) ghost = false;
      if (!ghost && !rim) continue;
      // only a pixel that really is a mix of the two (not a third surface)
      double res = 0;
      for (int k = 0; k < 3; ++k) res += std::fabs(c[k] - (alpha * cn[k] + (1 - alpha) * cf[k]));
      if (res > 0.25 * ep + 1e-3) continue;
      // split: alpha cn at the near surface, the rest at the far one (both
      // premultiplied, so the two parts add up to the pixel exactly)
      float Rn = (float)(rn / nn), Rf = (float)(rf / nf);
      if (alpha < 0.02 || alpha > 0.98) {
        // one surface only: move the pixel if it sits elsewhere
        bool near = alpha > 0.5;
        if ((near && on_near0) || (!near && on_far0)) continue;
        out[i] = near ? Rn : Rf;
        ++moved[y];
        continue;
      }
      float a = (float)alpha;
      for (int k = 0; k < 3; ++k) {
        float nearc = std::min(c[k], std::max(0.f, a * cn[k]));
        es.prim[4 * i + k] = nearc;
        es.sec[4 * i + k] = c[k] - nearc;
      }
      es.prim[4 * i + 3] = a * c[3];
      es.sec[4 * i + 3] = (1.f - a) * c[3];
      es.secR[i] = Rf;
      es.on[i] = 1;
      out[i] = Rn;
      ++moved[y];
    }
  });
  R.swap(out);
  long m = 0;
  for (long v : moved) m += v;
  return m;
}

void add_hidden_background(Particles& P, const float* rgba, const float* guide, const std::vector<float>& R,
                           const std::vector<unsigned char>& valid, const LayerPlan& plan,
                           const std::vector<unsigned char>& lpx, int threads, bool fill, const EdgeSplit& es,
                           RenderStats& st) {
  const int w = P.w, h = P.h, cs = 4;
  const int cw = (w + cs - 1) / cs, chh = (h + cs - 1) / cs;
  GridVec<int> own = uninit_huge<int>((size_t)w * h);
  // each pixel's own layer, and each layer's bounding box (pixels) and
  // largest |R|: the fill of layer l reads and writes nothing farther from its
  // box than its search can reach (per row, then merged: min and max)
  const int L = P.nlayers;
  struct RowBox {
    int x0[BK_MAX_LAYERS], x1[BK_MAX_LAYERS];
    float maxR[BK_MAX_LAYERS];
  };
  std::vector<RowBox> rowbox(h);
  // hidden particle per pixel: colour, R, layer (-1 none)
  // (the far parts of split edge pixels take the second grid first; the
  // colour and R are read only where the layer is set, and set with it)
  GridVec<float> hc = uninit_huge<float>((size_t)w * h * 4), hr = uninit_huge<float>((size_t)w * h);
  GridVec<int> hl = uninit_huge<int>((size_t)w * h);
  const bool splits = !es.on.empty();
  // per 4x4 cell, the nearest layer among its pixels that nothing hides yet
  // (own layer, no hidden particle; INT_MAX: none): layer l's fill has work
  // in a cell exactly where this is below l
  // and the largest |R| among those pixels (open_R): a surface found farther
  // from the cell than that, and than its own |R|, plus 8 px, fills none of
  // them (the test in the fill below)
  std::vector<int> open_min((size_t)cw * chh, INT_MAX);
  std::vector<float> open_R((size_t)cw * chh, 0.f);
  auto cell_open = [&](int cx0, int cy0) {
    int m = INT_MAX;
    float r = 0.f;
    for (int y = cy0 * cs; y < std::min(h, cy0 * cs + cs); ++y)
      for (int x = cx0 * cs; x < std::min(w, cx0 * cs + cs); ++x) {
        size_t i = (size_t)y * w + x;
        if (own[i] >= 0 && hl[i] < 0) {
          m = std::min(m, own[i]);
          r = std::max(r, std::fabs(R[i]));
        }
      }
    open_min[(size_t)cy0 * cw + cx0] = m;
    open_R[(size_t)cy0 * cw + cx0] = r;
  };
  // one pass per row of cells: its pixel rows' own layers, boxes and hidden
  // particles, then its cells
  parallel_for(chh, threads, [&](int cy0, int) {
    for (int y = cy0 * cs; y < std::min(h, cy0 * cs + cs); ++y) {
      RowBox b;  // on the stack: rows that share a cache line are not written per pixel
      for (int l = 0; l < L; ++l) { b.x0[l] = w; b.x1[l] = -1; b.maxR[l] = 0.f; }
      for (int x = 0; x < w; ++x) {
        const size_t i = (size_t)y * w + x;
        const int l = valid[i] ? lpx[i] : -1;
        own[i] = l;
        if (splits && es.on[i]) {
          for (int k = 0; k < 4; ++k) hc[4 * i + k] = es.sec[4 * i + k];
          hr[i] = es.secR[i];
          hl[i] = plan.layer_of(es.secR[i]);
        } else {
          hl[i] = -1;
        }
        if (l < 0) continue;
        b.x0[l] = std::min(b.x0[l], x);
        b.x1[l] = std::max(b.x1[l], x);
        b.maxR[l] = std::max(b.maxR[l], std::fabs(R[i]));
      }
      rowbox[y] = b;
    }
    if (fill)
      for (int cx0 = 0; cx0 < cw; ++cx0) cell_open(cx0, cy0);
  });
  std::vector<int> bx0(L, w), bx1(L, -1), by0(L, h), by1(L, -1);
  std::vector<float> lmaxR(L, 0.f);
  for (int y = 0; y < h; ++y)
    for (int l = 0; l < L; ++l) {
      const RowBox& b = rowbox[y];
      if (b.x1[l] < 0) continue;
      bx0[l] = std::min(bx0[l], b.x0[l]); bx1[l] = std::max(bx1[l], b.x1[l]);
      by0[l] = std::min(by0[l], y); by1[l] = std::max(by1[l], y);
      lmaxR[l] = std::max(lmaxR[l], b.maxR[l]);
    }
  // per cell, the surface its search found for the layer at hand: rgba mean
  // and R mean, and the pyramid level it was found at (-1: none)
  GridVec<float> cell = uninit_huge<float>((size_t)cw * chh * 5);
  GridVec<int> cell_lev = uninit_huge<int>((size_t)cw * chh);
  // The pyramid: level 0 sums per 4x4 cell of a layer's particles (rgba, R,
  // count), each level above the 2x2 cells of the one below, up to one cell.
  // Allocated (zeroed) once for all layers: a layer writes only the cells
  // over its box, [c0 >> k, c1 >> k] at level k, and clears them after its
  // fill; everything else stays zero, as in a fresh pyramid.
  std::vector<int> lw{cw}, lh{chh};
  while (lw.back() > 1 || lh.back() > 1) {
    lw.push_back((lw.back() + 1) / 2);
    lh.push_back((lh.back() + 1) / 2);
  }
  std::vector<std::vector<float>> lev(lw.size());
  // rear-most layers first: where several surfaces could be behind an occluder,
  // the farthest one present is the one it hides (occluders are in front)
  for (int l = P.nlayers - 1; fill && l >= 1; --l) {
    if (bx1[l] < 0) continue;  // no particles in this layer
    // the window around the layer's box that its search can reach: the
    // coarsest level searched has cells of S <= reach_max px, and a cell's
    // 3x3 neighbourhood there lies within 2 S - cs px of the cell, so a cell
    // farther than 2 reach_max from the box finds none of this layer's
    // particles (and a cell that the window's edge cuts finds none either)
    const double reach_max = std::max((double)lmaxR[l], st.max_radius) + 8.0;
    const int margin = (int)std::ceil(2.0 * reach_max) + 2 * cs;
    const int wx0 = std::max(0, bx0[l] - margin), wx1 = std::min(w - 1, bx1[l] + margin);
    const int wy0 = std::max(0, by0[l] - margin), wy1 = std::min(h - 1, by1[l] + margin);
    const int cy_lo = wy0 / cs, cy_hi = wy1 / cs, cx_lo = wx0 / cs, cx_hi = wx1 / cs;
    bool any = false, need = false;
    for (int cy0 = cy_lo; cy0 <= cy_hi && !need; ++cy0)
      for (int cx0 = cx_lo; cx0 <= cx_hi; ++cx0)
        if (open_min[(size_t)cy0 * cw + cx0] < l) { need = true; break; }
    if (!need) continue;
    if (lev[0].empty())
      for (size_t k = 0; k < lev.size(); ++k) lev[k].assign((size_t)lw[k] * lh[k] * 6, 0.f);
    std::vector<float>& base = lev[0];
    // the layer's box in level-0 cells: its particles' cells
    const int bc_x0 = bx0[l] / cs, bc_x1 = bx1[l] / cs, bc_y0 = by0[l] / cs, bc_y1 = by1[l] / cs;
    // per row of cells (each cell's sum in the same order as a serial pass)
    std::vector<unsigned char> any_w(threads, 0);
    parallel_for(by1[l] / cs - by0[l] / cs + 1, threads, [&](int cr, int worker) {
      const int cyr = by0[l] / cs + cr;
      bool found = false;
      for (int y = std::max(by0[l], cyr * cs); y <= std::min(by1[l], cyr * cs + cs - 1); ++y)
        for (int cx = bx0[l] / cs; cx <= bx1[l] / cs; ++cx) {
          // the row's pixels in cell cx, added in x order to the cell's sums
          // held in locals (the same additions in the same order)
          const int xa = std::max(bx0[l], cx * cs), xb = std::min(bx1[l], cx * cs + cs - 1);
          float* b = &base[((size_t)cyr * cw + cx) * 6];
          float s[6] = {b[0], b[1], b[2], b[3], b[4], b[5]};
          bool here = false;
          for (int x = xa; x <= xb; ++x) {
            const size_t i = (size_t)y * w + x;
            if (own[i] != l) continue;
            // highlights are objects, not the surface that continues: cap what a
            // pixel lends to the fill (kFillCap times its alpha)
            // (the guide decides the cap; it scales this colour set linearly)
            const float cap = kFillCap * std::max(guide[4 * i + 3], 0.f);
            for (int k = 0; k < 3; ++k) {
              const float gk = guide[4 * i + k];
              const float wk = gk > cap && gk > 0.f ? cap / gk : 1.f;
              s[k] += wk * rgba[4 * i + k];
            }
            s[3] += rgba[4 * i + 3];
            s[4] += R[i];
            s[5] += 1.f;
            here = true;
          }
          if (!here) continue;
          for (int k = 0; k < 6; ++k) b[k] = s[k];
          found = true;
        }
      if (found) any_w[worker] = 1;
    });
    for (unsigned char a : any_w) any |= a != 0;
    if (!any || !need) continue;
    // (only the cells over the box: the rest of every level is zero)
    for (size_t k = 1; k < lev.size(); ++k) {
      std::vector<float>& up = lev[k];
      const std::vector<float>& dn = lev[k - 1];
      const int pw2 = lw[k], dw = lw[k - 1], dh = lh[k - 1];
      const int ux0 = bc_x0 >> k, ux1 = bc_x1 >> k, uy0 = bc_y0 >> k, uy1 = bc_y1 >> k;
      const int dx0 = 2 * ux0, dx1 = std::min(dw - 1, 2 * ux1 + 1);
      parallel_for(uy1 - uy0 + 1, (size_t)(ux1 - ux0 + 1) * (uy1 - uy0 + 1) >= 4096 ? threads : 1, [&](int r, int) {
        const int uy = uy0 + r;
        for (int y = 2 * uy; y < std::min(dh, 2 * uy + 2); ++y)
          for (int x = dx0; x <= dx1; ++x)
            for (int j = 0; j < 6; ++j) up[((size_t)uy * pw2 + x / 2) * 6 + j] += dn[((size_t)y * dw + x) * 6 + j];
      });
    }
    // The search depends on the pixel only through its cell, so it runs per
    // 4x4 cell: the finest level whose 3x3 neighbourhood around the cell is
    // at least a tenth this layer's (a surface continuing behind the
    // occluder, not a small object beside it: a 1.5 px light in 12 x 12 px is
    // 5%), searched no coarser than any pixel's reach could accept.
    // (cell and cell_lev, allocated once, are set for every cell in the window)
    parallel_for(cy_hi - cy_lo + 1, threads, [&](int cyr, int) {
      const int cy0 = cy_lo + cyr;
      for (int cx0 = cx_lo; cx0 <= cx_hi; ++cx0) {
        cell_lev[(size_t)cy0 * cw + cx0] = -1;
        if (open_min[(size_t)cy0 * cw + cx0] >= l) continue;  // nothing here for this layer to fill
        // a surface found farther than this fills none of the cell's open
        // pixels: the fill takes it within max(|its R|, |the pixel's R|) + 8
        // px, and its R is a mean of this layer's (|R| <= lmaxR[l]; the
        // factor covers the float sums' rounding, a few 1e-6 at most)
        const double reach_c =
            std::min(reach_max, std::max(1.0001 * lmaxR[l], (double)open_R[(size_t)cy0 * cw + cx0]) + 8.0);
        for (size_t k = 0; k < lev.size(); ++k) {
          double dist = (double)cs * (1 << k);
          if (dist > reach_c) break;
          int cx = cx0 >> k, cy = cy0 >> k;
          // no cell of the box within the 3x3: the count is 0
          if (cx + 1 < (bc_x0 >> k) || cx - 1 > (bc_x1 >> k) || cy + 1 < (bc_y0 >> k) || cy - 1 > (bc_y1 >> k)) continue;
          // the particle count first: most levels fail on it
          const int qx0 = std::max(cx - 1, 0), qx1 = std::min(cx + 1, lw[k] - 1);
          const int qy0 = std::max(cy - 1, 0), qy1 = std::min(cy + 1, lh[k] - 1);
          double n = 0;
          for (int qy = qy0; qy <= qy1; ++qy)
            for (int qx = qx0; qx <= qx1; ++qx) n += lev[k][((size_t)qy * lw[k] + qx) * 6 + 5];
          if (n <= 0) continue;
          double area = 9.0 * cs * cs * (double)(1 << k) * (1 << k);
          if (n < 0.1 * area) continue;
          double a[5] = {0, 0, 0, 0, 0};  // rgba and R sums; n is the count
          for (int qy = qy0; qy <= qy1; ++qy)
            for (int qx = qx0; qx <= qx1; ++qx) {
              const float* c = &lev[k][((size_t)qy * lw[k] + qx) * 6];
              for (int j = 0; j < 5; ++j) a[j] += c[j];
            }
          size_t ci = (size_t)cy0 * cw + cx0;
          for (int j = 0; j < 5; ++j) cell[ci * 5 + j] = (float)(a[j] / n);
          cell_lev[ci] = (int)k;
          break;
        }
      }
    });
    // per cell that found a surface, its pixels inside the window (each
    // pixel's fill is its own, so the order does not matter)
    parallel_for(cy_hi - cy_lo + 1, threads, [&](int cyr, int) {
      const int cy0 = cy_lo + cyr;
      for (int cx0 = cx_lo; cx0 <= cx_hi; ++cx0) {
        size_t ci = (size_t)cy0 * cw + cx0;
        int k = cell_lev[ci];
        if (k < 0) continue;
        const float* a = &cell[ci * 5];
        const double dist = (double)cs * (1 << k);  // how far the cell's surface was found
        for (int y = std::max(wy0, cy0 * cs); y <= std::min(wy1, cy0 * cs + cs - 1); ++y)
          for (int x = std::max(wx0, cx0 * cs); x <= std::min(wx1, cx0 * cs + cs - 1); ++x) {
            size_t i = (size_t)y * w + x;
            if (own[i] < 0 || own[i] >= l || hl[i] >= 0) continue;
            // too far to matter here: the background shows within the occluder's
            // blur of its edge, and the background's own blur reaches as far under it
            if (dist > std::max(std::fabs((double)a[4]), (double)std::fabs(R[i])) + 8.0) continue;
            // what the pixel's own particle hides: as much as it covers (its alpha)
            float cover = std::clamp(rgba[4 * i + 3], 0.f, 1.f);
            if (cover <= 0.f) continue;
            for (int j = 0; j < 4; ++j) hc[4 * i + j] = a[j] * cover;
            hr[i] = a[4];
            hl[i] = l;
          }
        cell_open(cx0, cy0);
      }
    });
    // back to zero for the next layer: the cells over this one's box
    for (size_t k = 0; k < lev.size(); ++k)
      for (int y = bc_y0 >> k; y <= bc_y1 >> k; ++y)
        std::fill(&lev[k][((size_t)y * lw[k] + (bc_x0 >> k)) * 6], &lev[k][((size_t)y * lw[k] + (bc_x1 >> k)) * 6 + 6], 0.f);
  }
  std::vector<long> row_count(h, 0), row_split(h, 0);
  parallel_for(h, threads, [&](int y, int) {
    long c = 0, sc = 0;
    for (size_t i = (size_t)y * w; i < (size_t)(y + 1) * w; ++i) {
      const bool sp = splits && es.on[i];
      c += hl[i] >= 0 && !sp;
      sc += sp;
    }
    row_count[y] = c;
    row_split[y] = sc;
  });
  long count = 0, split = 0;
  for (int y = 0; y < h; ++y) {
    count += row_count[y];
    split += row_split[y];
  }
  st.hidden = count;
  if (count == 0 && split == 0) return;
  // grid 1, padded like grid 0
  const size_t np = (size_t)P.pw * P.ph;
  P.ngrids = 2;
  P.col.resize(8 * np);  // (every element is written below)
  P.geo.resize(8 * np);
  P.nrm.resize(2 * np);
  P.lay.resize(2 * np);
  parallel_for(P.ph, threads, [&](int gy, int) {
    // (the padding repeats the edge pixels: padded_row)
    const size_t srow = (size_t)std::clamp(gy - P.pad, 0, h - 1) * w, prow = np + (size_t)gy * P.pw;
    // (the arrays in locals: the record copies may alias anything, and P's
    // were reloaded after each)
    float* col = &P.col[4 * prow];
    float* geo = &P.geo[4 * prow];
    const float* geo0 = &P.geo[4 * (prow - np)];
    const unsigned char* pl0 = &P.plev[prow - np];
    float* nrm = &P.nrm[prow];
    int* lay = &P.lay[prow];
    padded_row(P.pad, w, [&](int gx, int x) {
      const size_t s = srow + x;
      if (hl[s] < 0) {  // no hidden particle here: an empty slot
        static const float zero[4] = {0.f, 0.f, 0.f, 0.f};
        std::memcpy(col + 4 * gx, zero, sizeof zero);
        std::memcpy(geo + 4 * gx, zero, sizeof zero);
        nrm[gx] = 0.f;
        lay[gx] = 0;
        return;
      }
      std::memcpy(col + 4 * gx, &hc[4 * s], 4 * sizeof(float));
      // the squeeze is the position's: grid 0's (film_geometry there; taken
      // here where grid 0's particle is coarse, grid0_geometry)
      std::memcpy(geo + 4 * gx, geo0 + 4 * gx, 4 * sizeof(float));
      if (coarse_level(pl0[gx])) film_geometry(P, gx, gy, geo + 4 * gx + 1);
      geo[4 * gx] = hr[s];
      nrm[gx] = 1.f;
      lay[gx] = hl[s];
    });
  });
}

// Soft layer edges (render.h, LayerPlan; docs/renderer.md): every particle
// of grid 0 (the pixels, padding included; not the hidden-background, split
// or behind particles of grid 1) within the blend zone of the boundary between
// layers l and l + 1 lies in both: in the front layer l with the fraction wf
// of its colour and alpha (wf from 1 to 0 across the zone), in the back layer
// l + 1 whole, for what the front share hides is its own surface continuing
// behind it (splitting it wf / 1 - wf instead darkens a continuous surface by
// wf (1 - wf): two part-covering layers composite "over" to less than one).
// A highlight (a channel above kFillCap times its alpha, by the guide) is an
// object, not a continuing surface, and stays in its own layer.  The piece in
// the other layer is one more particle with the same sprite on one more grid,
// allocated only when some particle is in a zone; its radius is clamped to the
// boundary where it would otherwise lie nearer focus than its layer's (so
// that layer's level of detail stays as planned; at most the zone's width,
// a twelfth of the radius on the far side).
void add_soft_shares(Particles& P, const float* guide, const LayerPlan& plan, int threads, RenderStats& st) {
  bool any = false;
  for (float z : plan.zone) any |= z > 0.f;
  if (!any) return;
  const size_t np = (size_t)P.pw * P.ph;
  std::vector<int> zone(np, -1);
  std::vector<float> wfront(np, 1.f);
  std::vector<long> rows(P.ph, 0);
  parallel_for(P.ph, threads, [&](int gy, int) {
    for (int gx = 0; gx < P.pw; ++gx) {
      size_t p = (size_t)gy * P.pw + gx;
      if (P.nrm[p] == 0.f) continue;
      const float* c = &P.col[4 * p];
      if (c[0] == 0.f && c[1] == 0.f && c[2] == 0.f && c[3] == 0.f) continue;
      // a highlight (a channel above kFillCap times its alpha, as the guide
      // says) is an object, not a surface that continues: it stays hard
      const int x = std::clamp(gx - P.pad, 0, P.w - 1), y = std::clamp(gy - P.pad, 0, P.h - 1);
      const float* g = guide + 4 * ((size_t)y * P.w + x);
      const float cap = kFillCap * std::max(g[3], 0.f);
      if (g[0] > cap || g[1] > cap || g[2] > cap) continue;
      zone[p] = plan.zone_of(P.geo[4 * p], P.lay[p], &wfront[p]);
      rows[gy] += zone[p] >= 0;
    }
  });
  long n = 0;
  for (long v : rows) n += v;
  st.soft = n;
  if (n == 0) return;
  const size_t base = np * P.ngrids;
  P.ngrids += 1;
  P.col.resize(4 * np * P.ngrids, 0.f);
  P.geo.resize(4 * np * P.ngrids, 0.f);
  P.nrm.resize(np * P.ngrids, 0.f);
  P.lay.resize(np * P.ngrids, 0);
  parallel_for(P.ph, threads, [&](int gy, int) {
    for (int gx = 0; gx < P.pw; ++gx) {
      size_t p = (size_t)gy * P.pw + gx, q = base + p;
      const int k = zone[p];
      if (k < 0) continue;
      const float wf = wfront[p], b = plan.upper[k];
      const float* c = &P.col[4 * p];
      float front[4], back[4];
      for (int j = 0; j < 4; ++j) {
        front[j] = wf * c[j];
        back[j] = c[j];
      }
      const bool own_front = P.lay[p] == k;
      for (int j = 0; j < 4; ++j) {
        P.col[4 * p + j] = own_front ? front[j] : back[j];
        P.col[4 * q + j] = own_front ? back[j] : front[j];
      }
      for (int j = 0; j < 4; ++j) P.geo[4 * q + j] = P.geo[4 * p + j];
      if (coarse_level(P.plev[p])) film_geometry(P, gx, gy, &P.geo[4 * q + 1]);  // (grid0_geometry)
      float& Rq = P.geo[4 * q];
      if (own_front && b > 0.f) Rq = std::max(Rq, b);    // a far back layer keeps its smallest radius
      if (!own_front && b <= 0.f) Rq = std::min(Rq, b);  // a near front layer keeps its smallest |R|
      P.nrm[q] = 1.f;
      P.lay[q] = own_front ? k + 1 : k;
    }
  });
}

// Levels of detail (docs/renderer.md): a sprite of radius |R| >= 2 detail px
// is drawn at level v = floor(log2(|R| / detail)) (1/2^v resolution), where
// it is still at least `detail` px across its radius, down to the coarsest
// level whose frame is still 4 px across.  One rule for the padding (prepare)
// and the levels (build_levels).
constexpr int kMaxLevel = BK_LM_MAXPART;
static_assert(kMaxLevel < 32, "build_levels keeps a row's levels as bits of an unsigned");

struct LevelRule {
  float detail;
  int vmax = 0;
  float lim[kMaxLevel + 2];
  LevelRule(float detail_px, int w, int h) : detail(detail_px) {
    if (detail > 0.f)
      while (vmax < kMaxLevel && ((w >> (vmax + 1)) >= 4 || (h >> (vmax + 1)) >= 4)) ++vmax;
    // level v from |R| >= 2^v detail (v >= 1), by comparison: this runs per particle
    for (int v = 0; v <= kMaxLevel + 1; ++v) lim[v] = v >= 1 && v <= vmax ? std::ldexp(detail, v) : INFINITY;
  }
  // whether a particle of radius R is drawn at a coarse level (of(R) >= 1)
  bool coarse(float R) const { return std::fabs(R) >= lim[1]; }
  int of(float R) const {
    float a = std::fabs(R);
    int v = 0;
    while (a >= lim[v + 1]) ++v;
    return v;
  }
  // How far outside the frame an edge pixel of radius R is repeated, so that
  // the frame sees the scene continue.  At full resolution: its footprint.
  // At level v (blocks of B = 2^v px, aligned to the frame's origin) the
  // read-back also interpolates coarse pixels outside the frame: [-B, 0]
  // before it, and up to 1.5 B past its far edge (where the frame ends
  // inside a block); what reaches them must be there too, 2 B more.
  // Without the margin a uniform frame came out up to 2.3% dark along its
  // border at R = 130 (tests/test_fast.cpp, UniformFrameStaysUniformAtItsBorder).
  int reach(float R) const {
    int v = of(R);
    return bk_footprint(R) + (v > 0 ? 2 << v : 0);
  }
};

Particles prepare(const FrameInput& in, const Camera& cam, const Lens& lens, const LevelRule& lr, int max_layers,
                  int threads, bool fill_hidden, bool snap_edges, bool soft_layers, bool edge_layers,
                  RenderStats& st) {
  Particles P;
  P.w = in.width;
  P.h = in.height;
  const size_t n = (size_t)P.w * P.h;
  // deep input: the surface behind is real, so no fill and no edge guesses
  const bool deep = in.behind_rgba && in.behind_z;
  if (deep) fill_hidden = snap_edges = false;
  P.L = lens.block(in.full_width, in.full_height);
  // optical centre in data-window pixel coordinates
  P.L[BK_L_CX] = 0.5f * in.full_width - in.offset_x;
  P.L[BK_L_CY] = 0.5f * in.full_height - in.offset_y;
  std::vector<float> R(n);
  std::vector<unsigned char> valid(n);
  std::vector<double> row_max(P.h, 0.0);
  std::vector<long> row_clamped(P.h, 0), row_invalid(P.h, 0);
  parallel_for(P.h, threads, [&](int y, int) {
    long invalid = 0, clamped = 0;
    double rmax = 0.0;
    // (the radius function, the rows and the width in locals: the byte
    // stores below may alias anything)
    const Camera::Coc coc = cam.coc(in.full_width);
    const int w = P.w;
    const float* col = in.rgba + 4 * (size_t)y * w;
    const float* z = in.z + (size_t)y * w;
    float* r = &R[(size_t)y * w];
    unsigned char* vr = &valid[(size_t)y * w];
    for (int x = 0; x < w; ++x) {
      // finite: no channel's exponent field all ones (std::isfinite, as
      // bits; SSE2 where the compiler has it, the four channels at once)
#ifdef __SSE2__
      const __m128i ex = _mm_set1_epi32(0x7f800000);
      const __m128i cb = _mm_loadu_si128(reinterpret_cast<const __m128i*>(col + 4 * x));
      const bool ok = _mm_movemask_epi8(_mm_cmpeq_epi32(_mm_and_si128(cb, ex), ex)) == 0;
#else
      uint32_t b[4];
      std::memcpy(b, col + 4 * x, sizeof b);
      const uint32_t e = 0x7f800000u;
      const bool ok = (b[0] & e) != e && (b[1] & e) != e && (b[2] & e) != e && (b[3] & e) != e;
#endif
      vr[x] = ok;
      invalid += !ok;
      const double rad = coc(z[x]);
      clamped += std::fabs(rad) >= coc.max_radius;
      r[x] = (float)rad;
      if (ok) rmax = std::max(rmax, std::fabs(rad));
    }
    row_invalid[y] = invalid;
    row_clamped[y] = clamped;
    row_max[y] = rmax;
  });
  for (int y = 0; y < P.h; ++y) {
    st.invalid_color += row_invalid[y];
    st.clamped += row_clamped[y];
    st.max_radius = std::max(st.max_radius, row_max[y]);
  }
  // NaN / Inf colour: take the mean of the valid pixels around (growing
  // windows up to 8 px), so nothing spreads as a black square; none found:
  // transparent black.
  std::vector<float> fixed;
  if (st.invalid_color) {
    fixed.assign(in.rgba, in.rgba + 4 * n);
    for (size_t p = 0; p < n; ++p) {
      if (valid[p]) continue;
      int x = (int)(p % P.w), y = (int)(p / P.w);
      float acc[4] = {0, 0, 0, 0};
      int cnt = 0;
      for (int r = 1; r <= 8 && cnt == 0; ++r)
        for (int j = std::max(0, y - r); j <= std::min(P.h - 1, y + r); ++j)
          for (int i = std::max(0, x - r); i <= std::min(P.w - 1, x + r); ++i) {
            size_t q = (size_t)j * P.w + i;
            if (!valid[q]) continue;
            for (int k = 0; k < 4; ++k) acc[k] += in.rgba[4 * q + k];
            ++cnt;
          }
      for (int k = 0; k < 4; ++k) fixed[4 * p + k] = cnt ? acc[k] / cnt : 0.f;
    }
    std::fill(valid.begin(), valid.end(), 1);
  }
  const float* rgba = fixed.empty() ? in.rgba : fixed.data();
  const float* guide = in.guide ? in.guide : rgba;
  EdgeSplit es;
  std::vector<float> gprim;  // the guide's own near parts, when it is another colour set
  EdgeRows edge_px;  // the depth edges' pixels, for the splits and the layer plan
  if (snap_edges || edge_layers) edge_px = depth_edges(R, valid, P.w, P.h, threads);
  if (snap_edges && any_edge(edge_px)) {
    st.snapped = snap_edge_depths(guide, R, valid, P.w, P.h, threads, edge_px, es);
    if (in.guide) {
      // the same split, as per-channel fractions of the guide, applied to this colour set
      gprim = es.prim;
      for (size_t i = 0; i < n; ++i) {
        if (!es.on[i]) {
          for (int k = 0; k < 4; ++k) es.prim[4 * i + k] = rgba[4 * i + k];
          continue;
        }
        float fa = guide[4 * i + 3] != 0.f ? gprim[4 * i + 3] / guide[4 * i + 3] : 0.5f;
        for (int k = 0; k < 4; ++k) {
          float g = guide[4 * i + k];
          float f = g != 0.f ? gprim[4 * i + k] / g : fa;
          es.prim[4 * i + k] = f * rgba[4 * i + k];
          es.sec[4 * i + k] = rgba[4 * i + k] - es.prim[4 * i + k];
        }
      }
      guide = gprim.data();
      rgba = es.prim.data();
    } else {
      rgba = guide = es.prim.data();
    }
  }
  if (deep) {
    // the surface behind takes the second grid, as the far parts of split pixels do
    es.on.assign(n, 0);
    es.sec.resize(4 * n);
    es.secR.resize(n);
    for (size_t i = 0; i < n; ++i) {
      const float* c = in.behind_rgba + 4 * i;
      if (c[0] == 0.f && c[1] == 0.f && c[2] == 0.f && c[3] == 0.f) continue;
      if (!(std::isfinite(c[0]) && std::isfinite(c[1]) && std::isfinite(c[2]) && std::isfinite(c[3]))) continue;
      es.on[i] = 1;
      for (int k = 0; k < 4; ++k) es.sec[4 * i + k] = c[k];
      es.secR[i] = (float)cam.radius_px(in.behind_z[i], in.full_width);
      ++st.behind;
    }
  }
  // the layer plan sees the far parts of split pixels too
  // (copied only when there are such parts)
  std::vector<float> Rall;
  std::vector<unsigned char> vall;
  if (std::find(es.on.begin(), es.on.end(), 1) != es.on.end()) {
    Rall = R;
    vall = valid;
    for (size_t i = 0; i < es.on.size(); ++i)
      if (es.on[i]) { Rall.push_back(es.secR[i]); vall.push_back(1); }
  }
  // the layer plan's pairs: the edge pixels' radius ranges; a split pixel's
  // two parts, and a deep pixel's two surfaces; a depth step filtered over a
  // few pixels
  std::vector<float> edges;
  if (edge_layers) {
    append_pairs(edge_px, edges);
    for (size_t i = 0; i < es.on.size(); ++i)
      if (es.on[i]) edges.insert(edges.end(), {R[i], es.secR[i]});
    blurred_edge_pairs(R, valid, P.w, P.h, threads, edge_px, edges);
  }
  LayerPlan plan = plan_layers(Rall.empty() ? R : Rall, Rall.empty() ? valid : vall,
                               std::min(max_layers, BK_MAX_LAYERS), threads, edge_layers ? &edges : nullptr);
  if (!soft_layers) plan.zone.assign(plan.zone.size(), 0.f);  // every boundary hard
  P.nlayers = plan.count();
  st.layers = P.nlayers;
  // each pixel's layer, once (the particles of grid 0 and the fill use it)
  std::vector<unsigned char> lpx(n);
  parallel_for(P.h, threads, [&](int y, int) { plan.layers_of(&R[(size_t)y * P.w], (size_t)P.w, &lpx[(size_t)y * P.w]); });
  st.layer_upper = plan.upper;
  // deep input: a surface behind that falls in its front particle's layer
  // (--layers 1, or layers merged) would be summed with it there, not hidden:
  // composite it "over" into the front particle instead (the flat pass's pixel)
  std::vector<float> deep_front;
  if (deep)
    for (size_t i = 0; i < n; ++i) {
      if (!es.on[i] || lpx[i] != plan.layer_of(es.secR[i])) continue;
      if (deep_front.empty()) deep_front.assign(rgba, rgba + 4 * n);
      const float t = 1.f - std::clamp(deep_front[4 * i + 3], 0.f, 1.f);
      for (int k = 0; k < 4; ++k) deep_front[4 * i + k] += t * es.sec[4 * i + k];
      es.on[i] = 0;
      --st.behind;
    }
  if (!deep_front.empty()) rgba = deep_front.data();
  // pad by the largest reach among the edge pixels, which are repeated outward
  int pad = 0;
  for (int x = 0; x < P.w; ++x) pad = std::max({pad, lr.reach(R[x]), lr.reach(R[(size_t)(P.h - 1) * P.w + x])});
  for (int y = 0; y < P.h; ++y) pad = std::max({pad, lr.reach(R[(size_t)y * P.w]), lr.reach(R[(size_t)y * P.w + P.w - 1])});
  if (deep)  // and among the surfaces behind them
    for (size_t i = 0; i < n; ++i) {
      int x = (int)(i % P.w), y = (int)(i / P.w);
      if (es.on[i] && (x == 0 || y == 0 || x == P.w - 1 || y == P.h - 1)) pad = std::max(pad, lr.reach(es.secR[i]));
    }
  P.pad = pad;
  P.pw = P.w + 2 * pad;
  P.ph = P.h + 2 * pad;
  const size_t np = (size_t)P.pw * P.ph;
  // room for three grids (pixels; hidden background or deep; soft shares)
  reserve_huge(P.col, 12 * np);
  reserve_huge(P.geo, 12 * np);
  reserve_huge(P.nrm, 3 * np);
  reserve_huge(P.lay, 3 * np);
  reserve_huge(P.plev, 3 * np);
  P.col.resize(4 * np);
  P.geo.resize(4 * np);
  P.nrm.resize(np);
  P.lay.resize(np);
  P.plev.resize(np);
  P.rowlev.assign(P.ph, 0);
  // per worker, the levels of each layer (bits)
  std::vector<unsigned> laylev_w((size_t)threads * BK_MAX_LAYERS, 0);
  // grid row gy from its particles' squeeze and direction (3 floats per gx,
  // film_geometry), and its particles' levels: one pass along the row
  // (padded_row)
  auto put_row = [&](int gy, const float* gq, int worker) {
    const size_t srow = (size_t)std::clamp(gy - pad, 0, P.h - 1) * P.w, prow = (size_t)gy * P.pw;
    float* col = &P.col[4 * prow];
    float* geo = &P.geo[4 * prow];
    float* nrm = &P.nrm[prow];
    int* lay = &P.lay[prow];
    unsigned char* pl = &P.plev[prow];
    // (everything in locals: the record copies may alias anything)
    const float* src = rgba + 4 * srow;
    const float* r = &R[srow];
    const unsigned char* ok = &valid[srow];
    const unsigned char* lp = &lpx[srow];
    const LevelRule rule = lr;
    unsigned levs[BK_MAX_LAYERS] = {0};
    unsigned bits = 0;
    padded_row(pad, P.w, [&](int gx, int x) __attribute__((always_inline)) {
      // (whole records: one 16-byte copy each, not four float stores through P)
      std::memcpy(col + 4 * gx, src + 4 * x, 4 * sizeof(float));
      const float g[4] = {r[x], gq[3 * gx], gq[3 * gx + 1], gq[3 * gx + 2]};
      std::memcpy(geo + 4 * gx, g, sizeof g);
      lay[gx] = lp[x];
      if (ok[x]) {
        nrm[gx] = 1.f;
        const int v = rule.of(r[x]);
        pl[gx] = (unsigned char)v;
        levs[lp[x]] |= 1u << v;
        bits |= 1u << v;
      } else {
        nrm[gx] = 0.f;
        pl[gx] = kNoLevel;
      }
    });
    P.rowlev[gy] = bits;
    for (int l = 0; l < P.nlayers; ++l) laylev_w[(size_t)worker * BK_MAX_LAYERS + l] |= levs[l];
  };
  std::vector<std::vector<float>> rowgeo(threads, std::vector<float>(6 * (size_t)P.pw));
  // per grid column of row gy, whether grid 0's particle there is coarse (its
  // level >= 1, as put_row finds it): its squeeze is left out
  // (grid0_geometry), a power fewer per particle where most of the frame merges
  std::vector<std::vector<unsigned char>> coarse_rows(threads, std::vector<unsigned char>(2 * (size_t)P.pw));
  auto coarse_row = [&](int gy, unsigned char* c) {
    const size_t srow = (size_t)std::clamp(gy - pad, 0, P.h - 1) * P.w;
    const float* r = &R[srow];
    const unsigned char* ok = &valid[srow];
    const LevelRule rule = lr;  // (a local: the byte stores may alias anything)
    padded_row(pad, P.w, [&](int gx, int x) { c[gx] = (unsigned char)(ok[x] & rule.coarse(r[x])); });
  };
  if (P.L[BK_L_CX] == 0.5f * (float)P.w && P.L[BK_L_CY] == 0.5f * (float)P.h) {
    // the optical centre is the frame's: a particle's film offset from it is
    // exactly the negative of its mirror image's across either axis (both
    // are multiples of 1/2), so film_geometry would give the mirror image the
    // same squeeze and the negated direction component, bit for bit; the
    // squeeze (a power) is taken for a quarter of the grid, rows gy and its
    // mirror image gy2 together
    parallel_for((P.ph + 1) / 2, threads, [&](int gy, int worker) {
      const int gy2 = P.ph - 1 - gy;
      float* ga = rowgeo[worker].data();  // row gy
      float* gb = ga + 3 * (size_t)P.pw;  // row gy2
      auto set = [](float* q, float a, float b, float c) { q[0] = a; q[1] = b; q[2] = c; };
      const unsigned char* ca = &coarse_rows[worker][0];
      const unsigned char* cb = &coarse_rows[worker][P.pw];
      coarse_row(gy, &coarse_rows[worker][0]);
      coarse_row(gy2, &coarse_rows[worker][P.pw]);
      for (int gx = 0; gx < (P.pw + 1) / 2; ++gx) {
        const int gx2 = P.pw - 1 - gx;
        float g[3];
        if (ca[gx] & ca[gx2] & cb[gx] & cb[gx2])
          std::memcpy(g, kNoSqueeze, sizeof g);  // (grid0_geometry)
        else
          film_geometry(P, gx, gy, g);
        const bool unsq = g[0] == 1.f;  // without squeeze the direction is fixed (1, 0)
        const float mx = unsq ? 1.f : -g[1], my = unsq ? 0.f : -g[2];
        set(ga + 3 * gx, g[0], g[1], g[2]);
        set(ga + 3 * gx2, g[0], gx2 != gx ? mx : g[1], g[2]);
        set(gb + 3 * gx, g[0], g[1], my);
        set(gb + 3 * gx2, g[0], gx2 != gx ? mx : g[1], my);
      }
      put_row(gy, ga, worker);
      if (gy2 != gy) put_row(gy2, gb, worker);
    });
  } else {
    parallel_for(P.ph, threads, [&](int gy, int worker) {
      float* ga = rowgeo[worker].data();
      const unsigned char* ca = &coarse_rows[worker][0];
      coarse_row(gy, &coarse_rows[worker][0]);
      for (int gx = 0; gx < P.pw; ++gx) {
        if (ca[gx])
          std::memcpy(ga + 3 * gx, kNoSqueeze, sizeof kNoSqueeze);  // (grid0_geometry)
        else
          film_geometry(P, gx, gy, ga + 3 * gx);
      }
      put_row(gy, ga, worker);
    });
  }
  P.laylev.assign(P.nlayers, 0);
  for (int t = 0; t < threads; ++t)
    for (int l = 0; l < P.nlayers; ++l) P.laylev[l] |= laylev_w[(size_t)t * BK_MAX_LAYERS + l];
  bool any_split = false;
  for (unsigned char v : es.on) any_split |= v != 0;
  if ((fill_hidden && P.nlayers > 1) || any_split)
    add_hidden_background(P, rgba, guide, R, valid, plan, lpx, threads, fill_hidden && P.nlayers > 1, es, st);
  if (soft_layers) add_soft_shares(P, guide, plan, threads, st);
  return P;
}

// floor(a / 2^v) for any a, by shifts: no integer division (tens of cycles)
// per particle
int floor_shr(int a, int v) { return a >= 0 ? a >> v : ~(~a >> v); }

// Levels of detail (LevelRule above): a layer's particles so
// fall into a full-resolution part and coarse parts, one per level, whose
// sums make the layer.  A part's particles merge per 2^v x 2^v block (all
// grids) into one particle at the block's energy centroid with the
// energy-weighted radius and the squeeze of that film position; a block whose
// radii spread by more than 2^v px (one coarse pixel: a depth edge inside the
// layer) keeps its particles, each shrunk in place.  Particles that carry no
// energy are dropped.  A highlight (a particle brighter than kHighlight times
// the mean of its surroundings, all layers and grids, the frame's own pixels:
// the blocks about its sprite's extent and the blocks next to it, less the
// 5 x 5 at its centre) keeps full resolution and its sharp outline: it stays
// on the full-resolution grid, in its layer's full-resolution slot.  Lights
// up to about 2^(v + 1) px wide so keep sharp bokeh discs; a large bright
// area merges.
constexpr double kHighlight = 16.0;

double particle_energy(const float* c) { return std::max(0.0, (double)c[0] + c[1] + c[2]); }

void build_levels(Particles& P, const LevelRule& lr, int threads, RenderStats& st, const float* weight_col) {
  const size_t np = (size_t)P.pw * P.ph, nall = np * P.ngrids;
  const int nrows_all = P.ph * P.ngrids;
  const int vmax = lr.vmax;
  // highlights of the coarse layers (they keep full resolution)
  std::vector<unsigned char> keep(nall, 0);
  // which levels each layer uses (has[l * (kMaxLevel + 1) + v]), highlights apart
  const int NL = kMaxLevel + 1;
  std::vector<std::vector<unsigned char>> has_w(threads, std::vector<unsigned char>((size_t)P.nlayers * NL, 0));
  // every particle's level, once (grid 0's from prepare)
  P.plev.resize(nall);
  GridVec<unsigned char>& plev = P.plev;
  // per grid row, the levels its particles have (bit v): the passes of level
  // v below skip the rows that hold none of its particles
  P.rowlev.resize(nrows_all, 0);
  std::vector<unsigned>& rowlev = P.rowlev;
  auto row_has = [&](int g, int gy, int v) { return (rowlev[(size_t)g * P.ph + gy] >> v & 1u) != 0; };
  parallel_for(nrows_all - P.ph, threads, [&](int r, int worker) {
    const int row = P.ph + r;  // (grid 0's rows: prepare)
    // (the arrays and the level rule in locals, and the layers' levels as
    // bits: a byte store may alias anything, so the compiler reloaded them
    // after each plev store; 2.5x the instructions)
    const float* nrm = P.nrm.data();
    const float* geo = P.geo.data();
    const int* lay = P.lay.data();
    unsigned char* pl = plev.data();
    const LevelRule rule = lr;
    unsigned levs[BK_MAX_LAYERS] = {0};
    unsigned bits = 0;
    for (size_t p = (size_t)row * P.pw; p < (size_t)(row + 1) * P.pw; ++p)
      if (nrm[p] == 0.f) {
        pl[p] = kNoLevel;
      } else {
        const int v = rule.of(geo[4 * p]);
        pl[p] = (unsigned char)v;
        levs[lay[p]] |= 1u << v;
        bits |= 1u << v;
      }
    rowlev[row] = bits;
    if (bits)
      for (int l = 0; l < P.nlayers; ++l)
        for (int v = 0; v < NL; ++v)
          if (levs[l] >> v & 1u) has_w[worker][(size_t)l * NL + v] = 1;
  });
  std::vector<unsigned char> has((size_t)P.nlayers * NL, 0);
  for (auto& h : has_w)
    for (size_t i = 0; i < has.size(); ++i) has[i] |= h[i];
  for (int l = 0; l < P.nlayers; ++l)
    for (int v = 0; v < NL; ++v)
      if (P.laylev[l] >> v & 1u) has[(size_t)l * NL + v] = 1;
  std::vector<unsigned char> has_hi(P.nlayers, 0);
  // block energies (all layers and grids, blocks of 2^v px of the padded
  // grid, the frame's own pixels only: the padding repeats the edge pixels,
  // so a light on the border would look as long as the padding is wide): the
  // first level used sums its particles, each coarser level the 2 x 2 blocks
  // of the one before
  const int fx0 = P.pad, fx1 = P.pad + P.w, fy0 = P.pad, fy1 = P.pad + P.h;  // the frame, grid coordinates
  std::vector<double> E;  // block energies of level ev, ebw x ebh blocks
  int ev = 0, ebw = 0, ebh = 0;
  // per level, each block's threshold (the blocks inside the frame: a
  // padding particle is judged where the edge pixel it repeats lies)
  struct Thresholds {
    int bx0 = 0, by0 = 0, w = 0;
    std::vector<double> t;
  };
  std::vector<Thresholds> thr(vmax + 1);
  for (int v = 1; v <= vmax; ++v) {
    bool any = false;
    for (int l = 0; l < P.nlayers; ++l) any |= has[(size_t)l * NL + v] != 0;
    if (!any) continue;
    const int B = 1 << v;
    const int nbx = (P.pw + B - 1) / B, nby = (P.ph + B - 1) / B;
    if (ev == 0) {
      E.assign((size_t)nbx * nby, 0.0);
      parallel_for(nby, threads, [&](int by, int) {
        double* row = &E[(size_t)by * nbx];
        for (int g = 0; g < P.ngrids; ++g)
          for (int gy = std::max(fy0, by * B); gy < std::min(fy1, by * B + B); ++gy)
            for (int gx = fx0; gx < fx1; ++gx) {
              size_t p = (size_t)g * np + (size_t)gy * P.pw + gx;
              if (P.nrm[p] != 0.f) row[gx >> v] += particle_energy(&weight_col[4 * p]);  // (gx >= 0)
            }
      });
      ev = v;
      ebw = nbx;
      ebh = nby;
    } else {
      for (; ev < v; ++ev) {  // (ceil halving: ebw, ebh end at nbx, nby)
        const int w2 = (ebw + 1) / 2, h2 = (ebh + 1) / 2;
        std::vector<double> E2((size_t)w2 * h2, 0.0);
        // (by output row, in parallel: each sum's additions in the same order)
        parallel_for(h2, threads, [&](int y2, int) {
          for (int y = 2 * y2; y < std::min(ebh, 2 * y2 + 2); ++y)
            for (int x = 0; x < ebw; ++x) E2[(size_t)y2 * w2 + x / 2] += E[(size_t)y * ebw + x];
        });
        E.swap(E2);
        ebw = w2;
        ebh = h2;
      }
    }
    // their summed-area table: S[(by + 1) (nbx + 1) + bx + 1] = sum over blocks <= (bx, by)
    const size_t sw = (size_t)nbx + 1;
    std::vector<double> S(sw * (nby + 1), 0.0);
    parallel_for(nby, threads, [&](int by, int) {
      double* row = &S[(by + 1) * sw + 1];
      const double* e = &E[(size_t)by * nbx];
      row[0] = e[0];
      for (int bx = 1; bx < nbx; ++bx) row[bx] = row[bx - 1] + e[bx];
    });
    // (down the columns, 256 at a time in parallel: the same additions)
    parallel_for((int)((sw - 1 + 255) / 256), threads, [&](int c, int) {
      const size_t b0 = 1 + (size_t)c * 256, b1 = std::min(sw, b0 + 256);
      for (int by = 1; by <= nby; ++by)
        for (size_t bx = b0; bx < b1; ++bx) S[by * sw + bx] += S[(by - 1) * sw + bx];
    });
    // a highlight: kHighlight times brighter than the mean of its
    // surroundings, the window of (2 Wb + 1)^2 blocks around it (about its
    // sprite's radius), and than the mean of its near surroundings, the
    // (2 Wo + 1)^2 blocks around it, both less the (2 Wi + 1)^2 blocks at its
    // centre, where the rest of a light up to about 2^(v + 1) px wide lies.
    // (A light much wider than the 2^v px the level softens a disc's rim by
    // has a soft rim of its own: it reaches into the near surroundings and
    // merges.)
    const int Wi = 2, Wo = Wi + 2, Wb = std::max(Wo, (int)std::ceil(lr.detail));
    // energy and pixel positions (inside the frame) of the blocks [xa, xb] x [ya, yb]
    auto box = [&](int xa, int xb, int ya, int yb) {
      xa = std::max(0, xa); ya = std::max(0, ya); xb = std::min(nbx - 1, xb); yb = std::min(nby - 1, yb);
      return S[(yb + 1) * sw + xb + 1] - S[ya * sw + xb + 1] - S[(yb + 1) * sw + xa] + S[ya * sw + xa];
    };
    auto box_area = [&](int xa, int xb, int ya, int yb) {
      int w = std::min(fx1, (xb + 1) * B) - std::max(fx0, xa * B), h = std::min(fy1, (yb + 1) * B) - std::max(fy0, ya * B);
      return (double)std::max(0, w) * (double)std::max(0, h);
    };
    // the test depends on a particle only through its energy and its block
    Thresholds& T = thr[v];
    T.bx0 = fx0 / B;
    T.by0 = fy0 / B;
    T.w = (fx1 - 1) / B - T.bx0 + 1;
    const int th = (fy1 - 1) / B - T.by0 + 1;
    T.t.resize((size_t)T.w * th);
    // only the block rows that some particle of level v is judged in (the
    // pass below reads no other; a padding row is judged at the frame's edge)
    std::vector<unsigned char> judged(th, 0);
    for (int g = 0; g < P.ngrids; ++g)
      for (int gy = 0; gy < P.ph; ++gy)
        if (row_has(g, gy, v)) judged[(std::min(std::max(gy, fy0), fy1 - 1) >> v) - T.by0] = 1;
    parallel_for(th, threads, [&](int r, int) {
      if (!judged[r]) return;
      const int cy = T.by0 + r;
      for (int bx = T.bx0; bx < T.bx0 + T.w; ++bx) {
        const double ei = box(bx - Wi, bx + Wi, cy - Wi, cy + Wi), ai = box_area(bx - Wi, bx + Wi, cy - Wi, cy + Wi);
        auto ring_mean = [&](int W) {
          return (box(bx - W, bx + W, cy - W, cy + W) - ei) / std::max(1.0, box_area(bx - W, bx + W, cy - W, cy + W) - ai);
        };
        T.t[(size_t)r * T.w + (bx - T.bx0)] = std::max(kHighlight * ring_mean(Wb), kHighlight * ring_mean(Wo));
      }
    });
  }
  // whether any layer has coarse parts (the full-resolution slots, below)
  bool coarse = false;
  for (int l = 0; l < P.nlayers; ++l)
    for (int v = 1; v <= vmax; ++v) coarse |= has[(size_t)l * NL + v] != 0;
  P.lmeta.assign((size_t)BK_LM_SIZE * P.nlayers, 0);
  std::vector<int> slot(P.nlayers, -1), fslot(P.nlayers, -1);
  st.layer_level.assign(P.nlayers, 0);
  // the layers that hold highlights, per worker (the merge below finds them)
  std::vector<std::vector<unsigned char>> hi_w(threads, std::vector<unsigned char>(P.nlayers, 0));
  P.levels.clear();
  P.lcol.clear(); P.lgeo.clear(); P.lpos.clear(); P.lnrm.clear(); P.llay.clear();
  P.lrowstart.clear(); P.lrowmax.clear();
  P.lod_floats = 0;
  P.lod_rows = 0;
  P.ncoarse = 0;
  for (int v = 1; v <= vmax; ++v) {
    Level Lv;
    Lv.v = v;
    for (int l = 0; l < P.nlayers; ++l)
      if (has[(size_t)l * NL + v]) {
        slot[l] = (int)Lv.layers.size();
        Lv.layers.push_back(l);
        st.layer_level[l] = v;
      } else {
        slot[l] = -1;
      }
    if (Lv.layers.empty()) continue;
    const int B = 1 << v;
    Lv.nslots = (int)Lv.layers.size();
    P.ncoarse += Lv.nslots;
    Lv.lw = (P.w + B - 1) / B + 2;
    Lv.lh = (P.h + B - 1) / B + 2;
    Lv.obase = P.lod_floats;
    Lv.fbase = P.lod_rows;
    for (int k = 0; k < Lv.nslots; ++k) {
      int* ml = &P.lmeta[BK_LM_SIZE * Lv.layers[k]];
      int* m = ml + BK_LM_PART + BK_LP_SIZE * ml[BK_LM_NPART]++;
      m[BK_LP_LEVEL] = v;
      m[BK_LP_INDEX] = (int)(P.lod_floats + (size_t)k * Lv.lw * Lv.lh * 4);
      m[BK_LP_W] = Lv.lw;
      m[BK_LP_H] = Lv.lh;
      m[BK_LP_FLAGS] = (int)(P.lod_rows + (size_t)k * Lv.lh);
    }
    P.lod_floats += (size_t)Lv.nslots * Lv.lw * Lv.lh * 4;
    P.lod_rows += (size_t)Lv.nslots * Lv.lh;
    const int bx0 = floor_shr(-P.pad, v), bx1 = floor_shr(P.w + P.pad - 1, v);
    const int by0 = floor_shr(-P.pad, v), by1 = floor_shr(P.h + P.pad - 1, v);
    const int nbx = bx1 - bx0 + 1, nby = by1 - by0 + 1;
    Lv.roff = by0 + 1;
    struct Acc {
      double c[4], e, ex, ey, eR;
      float rmin, rmax;
      int n;
    };
    struct Out {
      std::vector<float> col, geo, pos;
      std::vector<int> lay;
    };
    std::vector<Out> rows(nby);
    // per worker, a block row's accumulators (nbx x nslots), cleared after
    // each row where it was touched (most are empty: a block row holds few
    // layers)
    const Acc empty{{0, 0, 0, 0}, 0, 0, 0, 0, INFINITY, -INFINITY, 0};
    struct Work {
      std::vector<Acc> acc;
      std::vector<unsigned char> split;
      std::vector<size_t> touched;
      std::vector<uint64_t> tbits;  // which accumulators the block row touched
    };
    std::vector<Work> work(threads);
    parallel_for(nby, threads, [&](int r, int worker) {
      const int by = by0 + r;
      Work& W = work[worker];
      if (W.acc.empty()) {
        W.acc.assign((size_t)nbx * Lv.nslots, empty);
        W.split.assign(W.acc.size(), 0);
        W.tbits.assign((W.acc.size() + 63) / 64, 0);
      }
      std::vector<Acc>& acc = W.acc;
      // (the arrays in locals: the byte and bit stores may alias anything,
      // and P's were reloaded after each)
      const unsigned char* pl = plev.data();
      unsigned char* kp = keep.data();
      unsigned char* hi = hi_w[worker].data();
      const float* col = P.col.data();
      const float* geo = P.geo.data();
      const int* lay = P.lay.data();
      auto members = [&](auto&& f) {
        for (int g = 0; g < P.ngrids; ++g)
          for (int y = std::max(by * B, -P.pad); y < std::min(by * B + B, P.h + P.pad); ++y) {
            if (!row_has(g, y + P.pad, v)) continue;
            const size_t p0 = (size_t)g * np + (size_t)(y + P.pad) * P.pw;
            for (int gx = 0; gx < P.pw; ++gx) {
              const size_t p = p0 + gx;
              if (pl[p] != v || kp[p]) continue;
              const float* c = col + 4 * p;
              const float* wc = weight_col + 4 * p;
              if (c[0] == 0.f && c[1] == 0.f && c[2] == 0.f && c[3] == 0.f && wc[0] == 0.f && wc[1] == 0.f &&
                  wc[2] == 0.f && wc[3] == 0.f)
                continue;
              f(p, gx - P.pad, y);
            }
          }
      };
      // The members' sums.  A run of members with the same accumulator (a
      // block's stretch of a row in one layer) adds into a copy in a local,
      // stored when the run ends: the same additions in the same order
      // (through the array, each member's stores and reloads of its sums
      // took about half the pass's instructions).  A member above its
      // block's threshold (thr[v]) is a highlight instead: it is kept, and
      // the second members pass below (keep set) passes it over.  (The test
      // had a pass of its own over the grids, which read their colours again.)
      {
        size_t ci = SIZE_MAX;
        Acc a = empty;
        const Thresholds& T = thr[v];
        // (members' loop written out, its per-row and per-level parts taken
        // out of the per-particle work: the threshold row, the block index by
        // a shift of a non-negative number, no slot lookup for a level of one
        // slot; the keep test is left out, as this pass is what sets it)
        const int ns = Lv.nslots;
        const int kq = (P.pad + B - 1) >> v, off = (kq << v) - P.pad, base = kq + bx0;
        const int fxl = P.pad, fxr = P.pad + P.w - 1;
        for (int g = 0; g < P.ngrids; ++g)
          for (int y = std::max(by * B, -P.pad); y < std::min(by * B + B, P.h + P.pad); ++y) {
            if (!row_has(g, y + P.pad, v)) continue;
            const size_t p0 = (size_t)g * np + (size_t)(y + P.pad) * P.pw;
            // the thresholds of the frame's own row that this one is or repeats
            const double* trow = T.t.data() + (size_t)(((std::clamp(y, 0, P.h - 1) + P.pad) >> v) - T.by0) * T.w;
            const double yc = y + 0.5;
            for (int gx = 0; gx < P.pw; ++gx) {
              const size_t p = p0 + gx;
              if (pl[p] != v) continue;
              const float* c = col + 4 * p;
              const float* wc = weight_col + 4 * p;
              if (c[0] == 0.f && c[1] == 0.f && c[2] == 0.f && c[3] == 0.f && wc[0] == 0.f && wc[1] == 0.f &&
                  wc[2] == 0.f && wc[3] == 0.f)
                continue;
              const double ew = particle_energy(wc);
              // (the frame's own column that it is or repeats; >= 0: a shift)
              if (ew > 0.0 && ew > trow[(std::clamp(gx, fxl, fxr) >> v) - T.bx0]) {
                kp[p] = 1;
                hi[lay[p]] = 1;
                continue;
              }
              // floor((gx - pad) / B) - bx0
              const int bxi = ((gx + off) >> v) - base;
              const size_t i = ns == 1 ? (size_t)bxi : (size_t)bxi * ns + slot[lay[p]];
              if (i != ci) {
                if (ci != SIZE_MAX) acc[ci] = a;
                ci = i;
                a = acc[i];
                if (a.n == 0) W.tbits[i >> 6] |= 1ull << (i & 63);
              }
              const double e = ew + 1e-4 * std::max(0.f, wc[3]) + 1e-30;
              for (int k = 0; k < 4; ++k) a.c[k] += c[k];
              a.e += e;
              a.ex += e * ((gx - P.pad) + 0.5);
              a.ey += e * yc;
              const float R = geo[4 * p];
              a.eR += e * R;
              a.rmin = std::min(a.rmin, R);
              a.rmax = std::max(a.rmax, R);
              ++a.n;
            }
          }
        if (ci != SIZE_MAX) acc[ci] = a;
      }
      Out& o = rows[r];
      // level coordinates (margin 1, bk_lod_fetch_row): full-resolution position fx -> fx / B + 0.5
      auto emit = [&](const float* c, const float* g4, double fx, double fy, int sl) {
        for (int k = 0; k < 4; ++k) o.col.push_back(c[k]);
        o.geo.push_back(g4[0] / B);
        for (int k = 1; k < 4; ++k) o.geo.push_back(g4[k]);
        o.pos.push_back((float)(fx / B + 0.5));
        o.pos.push_back((float)(fy / B + 0.5 - (by + 1)));
        o.lay.push_back(sl);
      };
      std::vector<unsigned char>& split = W.split;
      // emitted in block, then slot order: the touched accumulators in index
      // order, read off their bits (sorting a list of them took 2% of a frame)
      for (size_t wi = 0; wi < W.tbits.size(); ++wi)
        for (uint64_t b = W.tbits[wi]; b; b &= b - 1) W.touched.push_back(wi * 64 + (size_t)__builtin_ctzll(b));
      std::fill(W.tbits.begin(), W.tbits.end(), 0);
      // (one particle per accumulator unless it splits: room for those)
      o.col.reserve(4 * W.touched.size());
      o.geo.reserve(4 * W.touched.size());
      o.pos.reserve(2 * W.touched.size());
      o.lay.reserve(W.touched.size());
      bool any_split = false;
      for (size_t i : W.touched) {
        const Acc& a = acc[i];
        if (a.n > 1 && a.rmax - a.rmin > (float)B) { split[i] = 1; any_split = true; continue; }
        float c[4] = {(float)a.c[0], (float)a.c[1], (float)a.c[2], (float)a.c[3]};
        double fx = a.ex / a.e, fy = a.ey / a.e;
        float g4[4];
        g4[0] = (float)(a.eR / a.e);
        float sq = bk_film_squeeze(P.L.data(), (float)fx, (float)fy, &g4[2], &g4[3]);
        if (sq == 1.f) { g4[2] = 1.f; g4[3] = 0.f; }
        g4[1] = sq;
        emit(c, g4, fx, fy, (int)(i % Lv.nslots));
      }
      if (any_split)
        members([&](size_t p, int x, int y) {
          size_t i = (size_t)(floor_shr(x, v) - bx0) * Lv.nslots + slot[P.lay[p]];
          if (!split[i]) return;
          float g4[4];
          std::memcpy(g4, &P.geo[4 * p], sizeof g4);
          if (p < np) grid0_geometry(P, p, g4);  // (a coarse particle of grid 0)
          emit(&P.col[4 * p], g4, x + 0.5, y + 0.5, slot[P.lay[p]]);
        });
      for (size_t i : W.touched) {
        acc[i] = empty;
        split[i] = 0;
      }
      W.touched.clear();
    });
    Lv.nrows = nby;
    Lv.pbase = P.llay.size();
    Lv.rbase = P.lrowstart.size();
    Lv.mbase = P.lrowmax.size();
    P.lrowstart.push_back(0);
    for (int r = 0; r < nby; ++r) P.lrowstart.push_back(P.lrowstart.back() + (int)rows[r].lay.size());
    const size_t n = (size_t)P.lrowstart.back();  // its particles
    // the rows' particles into the shared arrays, each row at its start
    // (sized once, every element written below; the rows copied in parallel:
    // the appends one row after another ran on one core)
    const size_t p0 = Lv.pbase;
    P.lcol.resize(4 * (p0 + n));
    P.lgeo.resize(4 * (p0 + n));
    P.lpos.resize(2 * (p0 + n));
    P.lnrm.resize(p0 + n);
    P.llay.resize(p0 + n);
    P.lrowmax.resize(Lv.mbase + nby);
    parallel_for(nby, threads, [&](int r, int) {
      Out& o = rows[r];
      const size_t q = p0 + (size_t)P.lrowstart[Lv.rbase + r], k = o.lay.size();
      std::copy(o.col.begin(), o.col.end(), P.lcol.begin() + 4 * q);
      std::copy(o.geo.begin(), o.geo.end(), P.lgeo.begin() + 4 * q);
      std::copy(o.pos.begin(), o.pos.end(), P.lpos.begin() + 2 * q);
      std::copy(o.lay.begin(), o.lay.end(), P.llay.begin() + q);
      std::fill(P.lnrm.begin() + q, P.lnrm.begin() + q + k, 1.f);
      int m = 0;
      for (size_t i = 0; i < k; ++i) m = std::max(m, bk_footprint(o.geo[4 * i]));
      P.lrowmax[Lv.mbase + r] = m;
      o = Out{};
    });
    for (int r = 0; r < nby; ++r) Lv.rmax = std::max(Lv.rmax, P.lrowmax[Lv.mbase + r]);
    st.lod_particles += (long)n;
    P.levels.push_back(std::move(Lv));
  }
  // a layer's full-resolution slot: for its level-0 particles and highlights
  // (every layer when nothing is coarse: the slots are then the layers)
  for (auto& h : hi_w)
    for (int l = 0; l < P.nlayers; ++l) has_hi[l] |= h[l];
  P.nslots = 0;
  for (int l = 0; l < P.nlayers; ++l) {
    if (!coarse || has[(size_t)l * NL] || has_hi[l]) fslot[l] = P.nslots++;
    P.lmeta[BK_LM_SIZE * l + BK_LM_FULL] = fslot[l];
  }
  // the full-resolution grids keep the level-0 layers and the highlights, by
  // slot; in the same pass, the largest footprint per particle row of what
  // they keep (P.rowmax, row = grid * ph + gy), and overall (P.rmax)
  std::vector<long> kept(threads, 0);
  P.rowmax.assign((size_t)nrows_all, 0);
  P.rowcost.assign((size_t)nrows_all, 0);
  parallel_for(nrows_all, threads, [&](int row, int worker) {
    long k = 0, cost = 0;
    int m = 0;
    for (size_t p = (size_t)row * P.pw; p < (size_t)(row + 1) * P.pw; ++p) {
      int l = P.lay[p];
      const bool coarse_p = coarse_level(plev[p]);
      if (coarse_p && !keep[p]) {
        P.nrm[p] = 0.f;
        P.lay[p] = 0;
      } else {
        P.lay[p] = fslot[l] >= 0 ? fslot[l] : 0;  // (nrm 0 where a layer has no slot)
        k += coarse_p;
        if (coarse_p && p < np) grid0_geometry(P, p, &P.geo[4 * p]);  // a highlight that stays
        if (P.nrm[p] != 0.f) {
          const int f = bk_footprint(P.geo[4 * p]);
          m = std::max(m, f);
          cost += f + 1;
        }
      }
    }
    kept[worker] += k;
    P.rowmax[row] = m;
    P.rowcost[row] = cost;
  });
  for (long k : kept) st.lod_highlights += k;
  if (P.nslots == 0) {
    // every layer is coarse and nothing stayed: no full-resolution particles
    P.ngrids = 0;
    GridVec<float>().swap(P.col);
    GridVec<float>().swap(P.geo);
    GridVec<float>().swap(P.nrm);
    GridVec<int>().swap(P.lay);
    P.rowmax.clear();
    P.rowcost.clear();
  }
  P.rmax = 0;
  for (int m : P.rowmax) P.rmax = std::max(P.rmax, m);
}

// Output rows per stripe (one task, or one work-item; the pixels do not
// depend on it).  A sprite reaches up to ~9 rows beyond its stripe, so the
// particles of those rows are visited, and their stamps built, by two
// stripes: on the C++ path 64 rows took 0.97x the frame's instructions of 32
// (1080p full-lens frame at R = 64; 0.99x for 128, with fewer tasks to
// balance) and 0.82x the stripes' median time at R = 8 in four interleaved
// pairs.  OpenCL took 32 while each launch gave every work-item one
// stripe (17 in batches of 16 left a core idle: 1.4x as long at R = 8);
// with the stripes handed out by a counter (run_stripes) 64 rows took
// 0.88-0.91x the PoCL stripes' median time of 32 at R = 8 and 64 in four
// interleaved pairs.
constexpr int kStripe = 64;
constexpr int kStripeCl = 64;
// stripes of sh rows over a frame of `rows`
int stripe_count(int rows, int sh) { return (rows + sh - 1) / sh; }

// The order in which to hand out tasks of the given estimated costs: the
// dearest first, ties in index order.  Tasks are independent (each writes
// only its own rows), so the order changes no pixel; it keeps the units busy
// to the end: the stripes' work lies unevenly along the frame (on the
// full-lens ramp at R = 64 the four stripes about the focus plane, with most
// of the stamped sprites, took 60-150 ms each on one core, the others 4-20),
// and one of them taken last left the other core idle for 19-108 ms.
std::vector<int> heavy_first(const std::vector<long>& cost) {
  std::vector<int> order(cost.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = (int)i;
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return cost[a] > cost[b]; });
  return order;
}

// The coarse levels' table for bk_stripe_lod_task (BK_LV_SIZE ints a level)
// at stripes of sh rows; *ntasks their stripes in all, *per the largest
// scratch one of them takes (floats), *order the tasks dearest first
// (heavy_first; a task's cost: the particles of its level rows).
std::vector<int> lod_tasks(const Particles& P, int sh, int* ntasks, size_t* per, std::vector<int>* order) {
  std::vector<int> t(P.levels.size() * BK_LV_SIZE);
  std::vector<long> cost;
  *ntasks = 0;
  *per = 0;
  for (size_t i = 0; i < P.levels.size(); ++i) {
    const Level& Lv = P.levels[i];
    int* m = &t[i * BK_LV_SIZE];
    m[BK_LV_V] = Lv.v;
    m[BK_LV_NROWS] = Lv.nrows;
    m[BK_LV_ROFF] = Lv.roff;
    m[BK_LV_W] = Lv.lw;
    m[BK_LV_H] = Lv.lh;
    m[BK_LV_NSLOTS] = Lv.nslots;
    m[BK_LV_RMAX] = Lv.rmax;
    m[BK_LV_OBASE] = (int)Lv.obase;
    m[BK_LV_FBASE] = (int)Lv.fbase;
    m[BK_LV_PBASE] = (int)Lv.pbase;
    m[BK_LV_RBASE] = (int)Lv.rbase;
    m[BK_LV_MBASE] = (int)Lv.mbase;
    m[BK_LV_TASK0] = *ntasks;
    *ntasks += stripe_count(Lv.lh, sh);
    *per = std::max(*per, bk_stripe_scratch(Lv.nslots, sh, Lv.lw, 0));
    const int* rs = &P.lrowstart[Lv.rbase];
    for (int y0 = 0; y0 < Lv.lh; y0 += sh) {
      // level image rows [y0, y0 + sh) hold the particle rows r + roff
      const int r0 = std::max(0, y0 - Lv.roff), r1 = std::min(Lv.nrows, y0 + sh - Lv.roff);
      cost.push_back(r1 > r0 ? rs[r1] - rs[r0] : 0);
    }
  }
  *order = heavy_first(cost);
  return t;
}

// The estimated cost of each full-resolution stripe of sh rows: the work of
// the particle rows in it (P.rowcost, all grids).
std::vector<int> stripe_order(const Particles& P, int sh) {
  std::vector<long> cost(stripe_count(P.h, sh), 0);
  for (int g = 0; g < P.ngrids; ++g)
    for (int gy = P.pad; gy < P.pad + P.h; ++gy) cost[(gy - P.pad) / sh] += P.rowcost[(size_t)g * P.ph + gy];
  return heavy_first(cost);
}

// The C++ path's two stripe functions, each with everything it calls inlined
// (flatten), built twice: for any x86-64 and, on x86-64, for AVX2, chosen per
// frame (RenderOptions::cpu_avx2 and cpu_avx2_available(); the path's name
// says which).  The two do the same element-wise operations (no FMA:
// -ffp-contract=off, and no fma target), so they give the same bytes
// (CpuPath.Avx2BuildMatchesBaseline); with AVX2 the stamps' adds take two
// pixels per operation (bk_stamp_add, bk_float8).  Elsewhere the "AVX2" pair
// is a second baseline build that never runs.
#if defined(__x86_64__) && defined(__GNUC__)
#define BK_HAVE_AVX2_BUILD 1
#define BK_AVX2_TARGET __attribute__((target("avx2")))
#else
#define BK_AVX2_TARGET
#endif

inline void stripe_call(const Particles& P, const float* lod, const int* lodflags, int y0, float* D, float* out) {
  bk_stripe(P.L.data(), P.col.data(), P.geo.data(), P.nrm.data(), P.lay.data(), P.rowmax.data(), P.pw, P.ph, P.pad,
            P.ngrids, P.w, P.h, P.nslots, P.nlayers, P.ncoarse, P.lmeta.data(), lod, lodflags, P.rmax, P.span_radius,
            P.stamps, y0, kStripe, D, out);
}
inline void stripe_lod_call(const Particles& P, const int* lvinfo, int task, float* D, float* lod, int* flags) {
  bk_stripe_lod_task(P.L.data(), P.lcol.data(), P.lgeo.data(), P.lpos.data(), P.lnrm.data(), P.llay.data(),
                     P.lrowstart.data(), P.lrowmax.data(), lvinfo, (int)P.levels.size(), task, kStripe, D, lod,
                     flags);
}
using StripeFn = void (*)(const Particles&, const float*, const int*, int, float*, float*);
using StripeLodFn = void (*)(const Particles&, const int*, int, float*, float*, int*);

__attribute__((flatten, noinline)) void stripe_base(const Particles& P, const float* lod, const int* lodflags,
                                                    int y0, float* D, float* out) {
  stripe_call(P, lod, lodflags, y0, D, out);
}
__attribute__((flatten, noinline)) void stripe_lod_base(const Particles& P, const int* lvinfo, int task, float* D,
                                                        float* lod, int* flags) {
  stripe_lod_call(P, lvinfo, task, D, lod, flags);
}
BK_AVX2_TARGET __attribute__((flatten, noinline)) void stripe_avx2(const Particles& P, const float* lod,
                                                                   const int* lodflags, int y0, float* D,
                                                                   float* out) {
  stripe_call(P, lod, lodflags, y0, D, out);
}
BK_AVX2_TARGET __attribute__((flatten, noinline)) void stripe_lod_avx2(const Particles& P, const int* lvinfo,
                                                                       int task, float* D, float* lod, int* flags) {
  stripe_lod_call(P, lvinfo, task, D, lod, flags);
}

void render_cpu(Particles& P, std::vector<float>& out, int threads, bool avx2, RenderStats& st) {
  const StripeFn stripe = avx2 ? stripe_avx2 : stripe_base;
  const StripeLodFn stripe_lod = avx2 ? stripe_lod_avx2 : stripe_lod_base;
  const int n = P.pw * P.ph * P.ngrids;
  double t0 = now_ms();
  parallel_for((n + 4095) / 4096, threads, [&](int chunk, int) {
    int e = std::min(n, (chunk + 1) * 4096);
    for (int p = chunk * 4096; p < e; p += BK_NORM_RUN)
      bk_norm_run(P.L.data(), P.geo.data(), P.nrm.data(), p, std::min(BK_NORM_RUN, e - p), P.span_radius,
                  P.stamps);
  });
  {
    const int m = (int)P.lnrm.size();
    parallel_for((m + 1023) / 1024, threads, [&](int chunk, int) {
      int first = chunk * 1024;
      bk_norm_list(P.L.data(), P.lgeo.data(), P.lnrm.data(), first, std::min(1024, m - first));
    });
  }
  double t1 = now_ms();
  st.ms_norm = t1 - t0;
  // (every row of every coarse layer image, and its flag, is written by its
  // level's stripe; the stripes' scratch is written before it is read:
  // neither is cleared first)
  GridVec<float> lod = uninit_huge<float>(std::max<size_t>(P.lod_floats, 1));
  std::vector<int> lodflags(std::max<size_t>(P.lod_rows, 1), 0);
  // the coarse levels' stripes, all levels in one pool (a level of a few
  // stripes would leave a thread idle at its end)
  int ntasks = 0;
  size_t lod_scratch = 0;
  std::vector<int> lorder;
  const std::vector<int> lvinfo = lod_tasks(P, kStripe, &ntasks, &lod_scratch, &lorder);
  const int nstripes = stripe_count(P.h, kStripe);
  Progress prog("render (cpu)", ntasks + nstripes);
  std::atomic<int> done{0};
  std::vector<GridVec<float>> bufs(threads);
  parallel_for(ntasks, threads, [&](int i, int worker) {
    const int task = lorder[i];
    auto& D = bufs[worker];
    if (D.size() < lod_scratch) D = uninit_huge<float>(lod_scratch);
    stripe_lod(P, lvinfo.data(), task, D.data(), lod.data(), lodflags.data());
    prog.update(++done);
  });
  double t2 = now_ms();
  st.ms_lod = t2 - t1;
  const size_t scratch = bk_stripe_scratch(P.nslots, kStripe, P.w, P.stamps);
  const std::vector<int> sorder = stripe_order(P, kStripe);
  parallel_for(nstripes, threads, [&](int i, int worker) {
    const int si = sorder[i];
    auto& D = bufs[worker];
    if (D.size() < scratch) D = uninit_huge<float>(scratch);
    stripe(P, lod.data(), lodflags.data(), si * kStripe, D.data(), out.data());
    prog.update(++done);
  });
  prog.finish();
  st.ms_gather = now_ms() - t1;
}

void set_arg(cl_kernel k, int i, size_t sz, const void* v) {
  cl_check(clSetKernelArg(k, i, sz, v), ("clSetKernelArg " + std::to_string(i)).c_str());
}

// Runs `kernel` over `nstripes` stripes in launches of at most
// max(16, 4 x compute units) stripes, as even as they divide (progress
// between them), each handed
// out by the kernel's counter (argument next_arg, zeroed per launch) to
// `items` work-items: as many as the device has compute units on a CPU
// device (one per driver thread: the counter keeps them busy), 4 per unit
// elsewhere; `per` bytes of scratch each, within 512 MB.  Arguments
// first_arg, first_arg + 1 are the launch's first stripe and count.
void run_stripes(ClRuntime& rt, cl_kernel k, int nstripes, size_t per, int first_arg, ClBuffer& scratch_buf,
                 int scratch_arg, int next_arg, Progress& prog, int& done) {
  if (nstripes <= 0) return;
  const int cus = rt.compute_units();
  // (the launches of equal size: a short last one would leave units idle)
  const int cap = std::max(16, 4 * cus), nlaunch = (nstripes + cap - 1) / cap;
  const int launch = (nstripes + nlaunch - 1) / nlaunch;
  int items = std::min(launch, rt.is_cpu() ? cus : 4 * cus);
  items = std::max(1, std::min<int>(items, (int)((512u << 20) / std::max<size_t>(per, 1))));
  scratch_buf = ClBuffer(rt.buffer(CL_MEM_READ_WRITE, std::max<size_t>(per, 4) * items));
  ClBuffer next(rt.buffer(CL_MEM_READ_WRITE, sizeof(cl_int)));
  set_arg(k, scratch_arg, sizeof(cl_mem), scratch_buf.ptr());
  set_arg(k, next_arg, sizeof(cl_mem), next.ptr());
  const cl_int zero = 0;
  for (int first = 0; first < nstripes; first += launch) {
    int cnt = std::min(launch, nstripes - first);
    set_arg(k, first_arg, sizeof(int), &first);
    set_arg(k, first_arg + 1, sizeof(int), &cnt);
    BK_CL(clEnqueueWriteBuffer(rt.queue(), next.get(), CL_FALSE, 0, sizeof zero, &zero, 0, nullptr, nullptr));
    size_t g = (size_t)std::min(items, cnt), l = 1;
    BK_CL(clEnqueueNDRangeKernel(rt.queue(), k, 1, nullptr, &g, &l, 0, nullptr, nullptr));
    BK_CL(clFinish(rt.queue()));
    done += cnt;
    prog.update(done);
  }
}

void run_norm(ClRuntime& rt, cl_kernel k, size_t n) {
  size_t lsz = std::min<size_t>(64, rt.max_work_group());
  size_t runs = (n + BK_NORM_RUN - 1) / BK_NORM_RUN;
  size_t gsz = (runs + lsz - 1) / lsz * lsz;
  if (gsz == 0) return;
  BK_CL(clEnqueueNDRangeKernel(rt.queue(), k, 1, nullptr, &gsz, &lsz, 0, nullptr, nullptr));
}

void render_cl(ClRuntime& rt, Particles& P, std::vector<float>& out, RenderStats& st) {
  const size_t n = (size_t)P.w * P.h, np = (size_t)P.pw * P.ph * P.ngrids;
  double t0 = now_ms();
  // the particles' arrays: read in place where the device shares the host's
  // memory (the grids are page-aligned GridVecs), copied otherwise; the host
  // does not touch them until the buffers are released, and what the kernels
  // write into nrm is not read back
  auto over = [&](cl_mem_flags f, auto& v) {
    return ClBuffer(rt.buffer_over(f, std::max<size_t>(v.size(), 1) * 4, v.empty() ? nullptr : (void*)v.data()));
  };
  auto ro = [&](auto& v) { return over(CL_MEM_READ_ONLY, v); };
  ClBuffer bL(ro(P.L)), bcol(ro(P.col)), bgeo(ro(P.geo)), blay(ro(P.lay)), browmax(ro(P.rowmax)),
      blmeta(ro(P.lmeta));
  ClBuffer bnrm(over(CL_MEM_READ_WRITE, P.nrm));
  ClBuffer bout(rt.buffer(CL_MEM_WRITE_ONLY, n * 16));
  ClBuffer blod(rt.buffer(CL_MEM_READ_WRITE, std::max<size_t>(P.lod_floats, 1) * 4));
  ClBuffer blodflags(rt.buffer(CL_MEM_READ_WRITE, std::max<size_t>(P.lod_rows, 1) * 4));
  cl_kernel kn = rt.kernel("bk_norm");
  int ni = (int)np;
  set_arg(kn, 0, sizeof(cl_mem), bL.ptr());
  set_arg(kn, 1, sizeof(cl_mem), bgeo.ptr());
  set_arg(kn, 2, sizeof(cl_mem), bnrm.ptr());
  set_arg(kn, 3, sizeof(int), &ni);
  set_arg(kn, 4, sizeof(float), &P.span_radius);
  set_arg(kn, 5, sizeof(int), &P.stamps);
  run_norm(rt, kn, np);
  // the coarse levels' particles, all levels in one set of buffers
  ClBuffer lcol(ro(P.lcol)), lgeo(ro(P.lgeo)), lpos(ro(P.lpos)), lnrm(over(CL_MEM_READ_WRITE, P.lnrm)),
      llay(ro(P.llay)), lrowstart(ro(P.lrowstart)), lrowmax(ro(P.lrowmax));
  if (!P.lnrm.empty()) {
    cl_kernel knl = rt.kernel("bk_norm_lod");
    int m = (int)P.lnrm.size();
    set_arg(knl, 0, sizeof(cl_mem), bL.ptr());
    set_arg(knl, 1, sizeof(cl_mem), lgeo.ptr());
    set_arg(knl, 2, sizeof(cl_mem), lnrm.ptr());
    set_arg(knl, 3, sizeof(int), &m);
    run_norm(rt, knl, (size_t)m);
  }
  BK_CL(clFinish(rt.queue()));
  double t1 = now_ms();
  st.ms_norm = t1 - t0;
  int sh = kStripeCl;
  int ntasks = 0;
  size_t lod_per = 0;
  std::vector<int> lorder;
  std::vector<int> lvinfo = lod_tasks(P, sh, &ntasks, &lod_per, &lorder);
  const int nstripes = stripe_count(P.h, sh);
  Progress prog("render (opencl)", ntasks + nstripes);
  int done = 0;
  if (ntasks > 0) {
    // every level's stripes in one launch (bk_stripe_lod_task)
    ClBuffer blvinfo(ro(lvinfo));
    cl_kernel kl = rt.kernel("bk_stripes_lod");
    cl_mem bufs[9] = {bL.get(), lcol.get(), lgeo.get(), lpos.get(), lnrm.get(), llay.get(), lrowstart.get(),
                      lrowmax.get(), blvinfo.get()};
    for (int a = 0; a < 9; ++a) set_arg(kl, a, sizeof(cl_mem), &bufs[a]);
    int nlevels = (int)P.levels.size(), per = (int)lod_per;
    set_arg(kl, 9, sizeof(int), &nlevels);
    set_arg(kl, 10, sizeof(int), &sh);
    set_arg(kl, 11, sizeof(int), &per);
    set_arg(kl, 15, sizeof(cl_mem), blod.ptr());
    set_arg(kl, 16, sizeof(cl_mem), blodflags.ptr());
    ClBuffer blorder(ro(lorder));
    set_arg(kl, 18, sizeof(cl_mem), blorder.ptr());
    ClBuffer scr;
    run_stripes(rt, kl, ntasks, lod_per * 4, 12, scr, 14, 17, prog, done);
  }
  double t2 = now_ms();
  st.ms_lod = t2 - t1;
  cl_kernel ks = rt.kernel("bk_stripes");
  set_arg(ks, 0, sizeof(cl_mem), bL.ptr());
  set_arg(ks, 1, sizeof(cl_mem), bcol.ptr());
  set_arg(ks, 2, sizeof(cl_mem), bgeo.ptr());
  set_arg(ks, 3, sizeof(cl_mem), bnrm.ptr());
  set_arg(ks, 4, sizeof(cl_mem), blay.ptr());
  set_arg(ks, 5, sizeof(cl_mem), browmax.ptr());
  int args_i[9] = {P.pw, P.ph, P.pad, P.ngrids, P.w, P.h, P.nslots, P.nlayers, P.ncoarse};
  for (int i = 0; i < 9; ++i) set_arg(ks, 6 + i, sizeof(int), &args_i[i]);
  set_arg(ks, 15, sizeof(cl_mem), blmeta.ptr());
  set_arg(ks, 16, sizeof(cl_mem), blod.ptr());
  set_arg(ks, 17, sizeof(cl_mem), blodflags.ptr());
  set_arg(ks, 18, sizeof(int), &P.rmax);
  set_arg(ks, 19, sizeof(float), &P.span_radius);
  set_arg(ks, 20, sizeof(int), &P.stamps);
  set_arg(ks, 21, sizeof(int), &sh);
  set_arg(ks, 25, sizeof(cl_mem), bout.ptr());
  const std::vector<int> sorder = stripe_order(P, sh);
  ClBuffer bsorder(ro(sorder));
  set_arg(ks, 27, sizeof(cl_mem), bsorder.ptr());
  ClBuffer scr;
  run_stripes(rt, ks, nstripes, bk_stripe_scratch(P.nslots, sh, P.w, P.stamps) * 4, 22, scr, 24, 26, prog, done);
  prog.finish();
  // the frame into out, which is empty (its room reserved): one copy from the
  // mapped buffer (zero-copy on PoCL), where clearing out first and reading
  // the buffer into it wrote the frame's 33 MB (1080p) twice, once on one core
  cl_int e = 0;
  void* mapped = clEnqueueMapBuffer(rt.queue(), bout.get(), CL_TRUE, CL_MAP_READ, 0, n * 16, 0, nullptr, nullptr, &e);
  BK_CL(e);
  const float* px = static_cast<const float*>(mapped);
  out.assign(px, px + 4 * n);
  BK_CL(clEnqueueUnmapMemObject(rt.queue(), bout.get(), mapped, 0, nullptr, nullptr));
  BK_CL(clFinish(rt.queue()));
  st.ms_gather = now_ms() - t1;
}

// The OpenCL runtimes, one per device hint, kept for the life of the
// process.  Held weakly, each frame without another holder built its own
// (context, queue, the program from the kernel source): about 100 ms a frame
// on PoCL, in the benchmark and in every frame of a sequence.  Never
// destroyed (the map is leaked on purpose): a context released during static
// destruction can outlive the ICD loader and PoCL's own teardown.
std::mutex g_rt_mu;
std::map<std::string, std::shared_ptr<ClRuntime>>& runtimes() {
  static auto* m = new std::map<std::string, std::shared_ptr<ClRuntime>>();
  return *m;
}

}  // namespace

void retain_frame_memory() {
#ifdef __GLIBC__
  // large blocks from the heap rather than their own mappings, and no trimming
  mallopt(M_MMAP_THRESHOLD, 1 << 30);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
#endif
}

std::shared_ptr<ClRuntime> shared_cl_runtime(const std::string& device, std::string* why) {
  std::lock_guard<std::mutex> lk(g_rt_mu);
  auto& m = runtimes();
  auto it = m.find(device);
  if (it != m.end()) return it->second;
  std::unique_ptr<ClRuntime> rt = ClRuntime::create(device, why);
  if (!rt) return nullptr;  // (not kept: a later call tries again)
  std::shared_ptr<ClRuntime> sp(std::move(rt));
  m.emplace(device, sp);
  return sp;
}

std::future<void> prewarm_cl_runtime(const std::string& device) {
  return std::async(std::launch::async, [device] {
    std::string why;
    shared_cl_runtime(device, &why);
  });
}

bool cpu_avx2_available() {
#ifdef BK_HAVE_AVX2_BUILD
  return __builtin_cpu_supports("avx2");
#else
  return false;
#endif
}

std::vector<float> render_frame(const FrameInput& in, const Camera& cam, const Lens& lens,
                                const RenderOptions& opt, RenderStats* stats_out, GuideCache* cache) {
  RenderStats st;
  double t0 = now_ms();
  if (in.width <= 0 || in.height <= 0) throw Error("render: empty frame");
  cam.validate();
  lens.validate("lens");
  const float detail = opt.exact ? 0.f : opt.detail;
  const LevelRule lr(detail, in.width, in.height);
  Particles P = prepare(in, cam, lens, lr, opt.max_layers, thread_count(opt.threads), opt.fill_hidden,
                        opt.snap_edges, opt.soft_layers, opt.edge_layers, st);
  P.span_radius = opt.exact ? INFINITY : std::max(opt.span_radius, 0.5f);
  P.stamps = opt.stamps && !opt.exact;
  // a colour layer guided by the beauty (in.guide) merges and keeps
  // highlights as the beauty does, so the layers still add up to it: the
  // weights are the beauty's particles (the same decisions give the same
  // grids), prepared alongside or taken from the cache when it holds this
  // guide's (GuideCache, render.h)
  GridVec<float> guide_col;  // prepared here when there is no cache
  const float* gcol = nullptr;  // the merging's weights (null: the particles' own), gsize floats
  size_t gsize = 0;
  if (detail > 0.f) {
    const void* key[5] = {in.guide ? in.guide : in.rgba, in.z, &cam, &lens, &opt};
    const bool hit = cache && !cache->col.empty() && cache->width == in.width && cache->height == in.height &&
                     std::equal(key, key + 5, cache->key);
    if (cache && !hit) {
      std::copy(key, key + 5, cache->key);
      cache->width = in.width;
      cache->height = in.height;
      cache->col.clear();
      if (!in.guide) cache->col.assign(P.col.begin(), P.col.end());  // the frame guides itself: its guide's particles
    }
    if (in.guide) {
      if (hit) {
        ++cache->reused;
      } else {
        FrameInput gi = in;
        gi.rgba = in.guide;
        gi.guide = nullptr;
        RenderStats gst;
        Particles G = prepare(gi, cam, lens, lr, opt.max_layers, thread_count(opt.threads), opt.fill_hidden,
                              opt.snap_edges, opt.soft_layers, opt.edge_layers, gst);
        if (cache)
          cache->col.assign(G.col.begin(), G.col.end());
        else
          guide_col = std::move(G.col);
      }
      gcol = cache ? cache->col.data() : guide_col.data();
      gsize = cache ? cache->col.size() : guide_col.size();
    }
  }
  if (gcol && gsize != P.col.size())
    throw Error("render: the guide's particles do not match the colour layer's (" + std::to_string(gsize) +
                " and " + std::to_string(P.col.size()) + " floats)");
  build_levels(P, lr, thread_count(opt.threads), st, gcol ? gcol : P.col.data());
  double t1 = now_ms();
  st.ms_prepare = t1 - t0;
  std::vector<float> out;  // (sized by the path that fills it)
  reserve_huge(out, (size_t)in.width * in.height * 4);
  std::shared_ptr<ClRuntime> rt;
  if (opt.path != RenderOptions::Path::Cpu) {
    std::string why;
    rt = shared_cl_runtime(opt.device, &why);
    if (!rt) {
      if (opt.path == RenderOptions::Path::OpenCL) throw Error("OpenCL was demanded but is unavailable: " + why);
      st.fallback_reason = why;
      log_warn("OpenCL unavailable, falling back to the CPU path: " + why);
    }
  }
  if (rt) {
    st.path = "opencl: " + rt->device_name();
    render_cl(*rt, P, out, st);
  } else {
    int th = thread_count(opt.threads);
    const bool avx2 = opt.cpu_avx2 && cpu_avx2_available();
    st.path = "cpu (" + std::to_string(th) + " threads" + (avx2 ? ", avx2" : "") + ")";
    out.resize((size_t)in.width * in.height * 4, 0.f);
    render_cpu(P, out, th, avx2, st);
  }
  st.ms_total = now_ms() - t0;
  if (stats_out) *stats_out = st;
  return out;
}

}  // namespace bokeh
