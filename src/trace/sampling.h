// Random and stratified numbers for the tracer: a PCG32 stream per pixel and
// an Owen-scrambled Sobol (0,2)-sequence for stratified 2D samples.
// Everything is seeded from (seed, pixel index), so a render does not depend
// on the number of threads or the order in which pixels are visited.
#pragma once
#include <cstdint>

namespace bokeh::trace {

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// A 64-bit key for one pixel (or any other counter) of one render.
inline uint64_t pixel_key(uint64_t seed, uint64_t index, uint64_t salt) {
  return splitmix64(splitmix64(seed ^ (salt * 0xD1B54A32D192ED03ull)) + index);
}

// PCG32 (O'Neill, XSH RR 64/32).
class Pcg32 {
 public:
  explicit Pcg32(uint64_t key) {
    inc_ = (splitmix64(key) << 1) | 1u;
    state_ = 0;
    next();
    state_ += key;
    next();
  }
  uint32_t next() {
    uint64_t old = state_;
    state_ = old * 6364136223846793005ull + inc_;
    uint32_t xs = (uint32_t)(((old >> 18) ^ old) >> 27);
    uint32_t rot = (uint32_t)(old >> 59);
    return (xs >> rot) | (xs << ((32 - rot) & 31));
  }
  // Uniform in [0, 1).
  double uniform() { return next() * (1.0 / 4294967296.0); }

 private:
  uint64_t state_, inc_;
};

inline uint32_t reverse_bits32(uint32_t x) {
  x = ((x >> 1) & 0x55555555u) | ((x & 0x55555555u) << 1);
  x = ((x >> 2) & 0x33333333u) | ((x & 0x33333333u) << 2);
  x = ((x >> 4) & 0x0F0F0F0Fu) | ((x & 0x0F0F0F0Fu) << 4);
  x = ((x >> 8) & 0x00FF00FFu) | ((x & 0x00FF00FFu) << 8);
  return (x >> 16) | (x << 16);
}

// Hash-based Owen scrambling (Burley 2020, "Practical Hash-based Owen
// Scrambling", with Vegdahl's improved permutation): every operation changes a
// bit only as a function of the bits below it, which in bit-reversed order is
// exactly a nested uniform (Owen) scramble.
inline uint32_t owen_permute_reversed(uint32_t x, uint32_t seed) {
  x ^= x * 0x3d20adeau;
  x += seed;
  x *= (seed >> 16) | 1u;
  x ^= x * 0x05526c56u;
  x ^= x * 0x53a22864u;
  return x;
}
inline uint32_t nested_uniform_scramble(uint32_t x, uint32_t seed) {
  return reverse_bits32(owen_permute_reversed(reverse_bits32(x), seed));
}

// The first two Sobol dimensions: van der Corput and its (0,2) partner.
inline uint32_t sobol_dim0(uint32_t i) { return reverse_bits32(i); }
inline uint32_t sobol_dim1(uint32_t i) {
  uint32_t r = 0;
  for (uint32_t v = 1u << 31; i; i >>= 1, v ^= v >> 1)
    if (i & 1u) r ^= v;
  return r;
}

// Sample i of a shuffled, Owen-scrambled 2D Sobol sequence for one key.  Any
// prefix is stratified (a power-of-two prefix is a (0,m,2)-net), and every
// sample is uniform on [0,1)^2 on its own, so estimators stay unbiased.
inline void sobol2d(uint32_t i, uint64_t key, double* x, double* y) {
  uint32_t k0 = (uint32_t)key, k1 = (uint32_t)(key >> 32);
  uint32_t j = nested_uniform_scramble(i, k0 ^ 0x68bc21ebu);
  uint32_t a = nested_uniform_scramble(sobol_dim0(j), k1);
  uint32_t b = nested_uniform_scramble(sobol_dim1(j), (uint32_t)splitmix64(key));
  // keep 24 bits and centre them: stays strictly inside [0, 1)
  *x = ((a >> 8) + 0.5) * (1.0 / 16777216.0);
  *y = ((b >> 8) + 0.5) * (1.0 / 16777216.0);
}

}  // namespace bokeh::trace
