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

// Sobol direction numbers, 32 bits: dimension 0 is van der Corput (the
// identity matrix), 1 its (0,2) partner (s = 1, a = 0, m = {1}), 2 and 3 from
// Joe and Kuo's table (s = 2, a = 1, m = {1, 3}; s = 3, a = 1, m = {1, 3, 1}).
// Stored bit-reversed, so that the XOR of the columns for the bits of an index
// is the bit-reversed sample, the form the Owen scramble works in.
struct SobolMatrices {
  uint32_t rv[4][32];
  SobolMatrices() {
    uint32_t v[4][32];
    for (int k = 0; k < 32; ++k) v[0][k] = 1u << (31 - k);
    v[1][0] = 1u << 31;
    for (int k = 1; k < 32; ++k) v[1][k] = v[1][k - 1] ^ (v[1][k - 1] >> 1);
    v[2][0] = 1u << 31;
    v[2][1] = 3u << 30;
    for (int k = 2; k < 32; ++k) v[2][k] = v[2][k - 1] ^ v[2][k - 2] ^ (v[2][k - 2] >> 2);
    v[3][0] = 1u << 31;
    v[3][1] = 3u << 30;
    v[3][2] = 1u << 29;
    for (int k = 3; k < 32; ++k) v[3][k] = v[3][k - 2] ^ v[3][k - 3] ^ (v[3][k - 3] >> 3);
    for (int d = 0; d < 4; ++d)
      for (int k = 0; k < 32; ++k) rv[d][k] = reverse_bits32(v[d][k]);
    // byte tables: the XOR of the columns for each byte of the index
    for (int d = 0; d < 4; ++d)
      for (int b = 0; b < 4; ++b)
        for (int x = 0; x < 256; ++x) {
          uint32_t r = 0;
          for (int k = 0; k < 8; ++k)
            if (x & (1 << k)) r ^= rv[d][8 * b + k];
          tab[d][b][x] = r;
        }
  }
  // Sobol sample i in dimension d, bit-reversed (shuffled indices use all 32 bits).
  uint32_t reversed(uint32_t i, int d) const {
    return tab[d][0][i & 255u] ^ tab[d][1][(i >> 8) & 255u] ^ tab[d][2][(i >> 16) & 255u] ^ tab[d][3][i >> 24];
  }
  uint32_t tab[4][4][256];
  uint32_t sample(uint32_t i, int d) const { return reverse_bits32(reversed(i, d)); }
  static const SobolMatrices& get() {
    static const SobolMatrices m;
    return m;
  }
};

// A shuffled, Owen-scrambled 4D Sobol sequence for one key (one pixel): one
// index shuffle shared by the dimensions, an independent nested uniform
// scramble for each.  Any prefix is stratified in 4D (dimensions 0-1 form a
// (0,2)-sequence), and every sample is uniform on [0,1)^4 on its own, so
// estimators stay unbiased.
class Sobol4 {
 public:
  explicit Sobol4(uint64_t key) : m_(SobolMatrices::get()) {
    shuffle_ = (uint32_t)splitmix64(key ^ 0x68bc21eb5a3f9d27ull);
    for (int d = 0; d < 4; ++d) seed_[d] = (uint32_t)splitmix64(key + 0x9E3779B97F4A7C15ull * (d + 1));
  }
  void sample(uint32_t i, double out[4]) const {
    // shuffled index j = nested_uniform_scramble(i)
    const uint32_t j = reverse_bits32(owen_permute_reversed(reverse_bits32(i), shuffle_));
    for (int d = 0; d < 4; ++d) {
      // the dimension-0 sample reversed is j itself
      uint32_t r = d == 0 ? j : m_.reversed(j, d);
      uint32_t x = reverse_bits32(owen_permute_reversed(r, seed_[d]));
      out[d] = ((x >> 8) + 0.5) * (1.0 / 16777216.0);  // 24 bits, centred: strictly inside [0, 1)
    }
  }

 private:
  const SobolMatrices& m_;
  uint32_t shuffle_, seed_[4];
};

}  // namespace bokeh::trace
