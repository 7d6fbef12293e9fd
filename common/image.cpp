#include "common/image.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

namespace brickray {

// IEC 61966-2-1 piecewise curve, evaluated in double so that a float round trip is exact to
// well below 8-bit quantisation. Inputs outside [0, 1] follow the same pieces (no clamping
// here: callers that quantise clamp first); NaN propagates.
float linearToSrgb(float v) {
  const double x = v;
  if (x <= 0.0031308) return float(12.92 * x);
  return float(1.055 * std::pow(x, 1.0 / 2.4) - 0.055);
}

namespace {

uint8_t srgb8Direct(float v) {
  v = v > 0.0f ? std::min(v, 1.0f) : 0.0f;
  return static_cast<uint8_t>(std::lround(linearToSrgb(v) * 255.0f));
}

// thresholds[c - 1]: the least float v in [0, 1] whose code is at least c, c = 1 … 255; the
// code is non-decreasing in v (linearToSrgb is monotonic), so a bisection over the floats'
// bit patterns (ordered like the values for non-negative floats) finds each.
struct Srgb8Thresholds {
  float t[255];
  Srgb8Thresholds() {
    for (int c = 1; c <= 255; ++c) {
      uint32_t lo = 0, hi = 0x3f800000u;  // bits of 0.0f and 1.0f; code(1) = 255 ≥ c
      while (lo < hi) {
        const uint32_t mid = lo + (hi - lo) / 2;
        float m;
        std::memcpy(&m, &mid, 4);
        if (srgb8Direct(m) >= c)
          hi = mid;
        else
          lo = mid + 1;
      }
      std::memcpy(&t[c - 1], &lo, 4);
    }
  }
};

}  // namespace

namespace {

// A bucket per 2^13 float bit patterns (a relative width of 2^-10) from the first threshold to
// 1: each holds the code of its lowest value, and at most one threshold lies inside a bucket
// (neighbouring codes are at least 0.8% apart in value), so the code is the bucket's or one
// more: the bisection's answer, exactly.
struct Srgb8Buckets {
  static constexpr int kShift = 13;
  uint32_t lo = 0;  // bit pattern of the first bucket's start
  std::vector<uint8_t> base;
  const Srgb8Thresholds& th;
  explicit Srgb8Buckets(const Srgb8Thresholds& t) : th(t) {
    uint32_t t0;
    std::memcpy(&t0, &t.t[0], 4);
    lo = t0 & ~((1u << kShift) - 1);
    const uint32_t one = 0x3f800000u;
    base.resize(((one - lo) >> kShift) + 1);
    for (size_t b = 0; b < base.size(); ++b) {
      const uint32_t bits = lo + (uint32_t(b) << kShift);
      float v;
      std::memcpy(&v, &bits, 4);
      int k = 0;
      for (int step = 128; step > 0; step >>= 1)
        if (k + step <= 255 && t.t[k + step - 1] <= v) k += step;
      base[b] = uint8_t(k);
    }
  }
};

const Srgb8Thresholds& srgb8Thresholds() {
  static const Srgb8Thresholds th;
  return th;
}

}  // namespace

uint8_t linearToSrgb8(float v) {
  static const Srgb8Buckets buckets(srgb8Thresholds());
  const Srgb8Thresholds& th = buckets.th;
  if (!(v >= th.t[0])) return 0;  // also NaN
  if (v >= 1.0f) return 255;
  uint32_t bits;
  std::memcpy(&bits, &v, 4);
  const uint8_t k = buckets.base[(bits - buckets.lo) >> Srgb8Buckets::kShift];
  return static_cast<uint8_t>(k + (k < 255 && th.t[k] <= v ? 1 : 0));
}

float srgbToLinear(float v) {
  const double x = v;
  if (x <= 0.04045) return float(x / 12.92);
  return float(std::pow((x + 0.055) / 1.055, 2.4));
}

}  // namespace brickray
