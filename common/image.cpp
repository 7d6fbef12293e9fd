#include "common/image.h"

#include <algorithm>
#include <cmath>
#include <cstring>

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

uint8_t linearToSrgb8(float v) {
  static const Srgb8Thresholds th;
  if (!(v > 0.0f)) return 0;  // also NaN
  // Branch-free binary search: the number of thresholds ≤ v.
  int k = 0;
  for (int step = 128; step > 0; step >>= 1)
    if (k + step <= 255 && th.t[k + step - 1] <= v) k += step;
  return static_cast<uint8_t>(k);
}

float srgbToLinear(float v) {
  const double x = v;
  if (x <= 0.04045) return float(x / 12.92);
  return float(std::pow((x + 0.055) / 1.055, 2.4));
}

}  // namespace brickray
