#include "common/image.h"

#include <cmath>

namespace brickray {

// IEC 61966-2-1 piecewise curve, evaluated in double so that a float round trip is exact to
// well below 8-bit quantisation. Inputs outside [0, 1] follow the same pieces (no clamping
// here: callers that quantise clamp first); NaN propagates.
float linearToSrgb(float v) {
  const double x = v;
  if (x <= 0.0031308) return float(12.92 * x);
  return float(1.055 * std::pow(x, 1.0 / 2.4) - 0.055);
}

float srgbToLinear(float v) {
  const double x = v;
  if (x <= 0.04045) return float(x / 12.92);
  return float(std::pow((x + 0.055) / 1.055, 2.4));
}

}  // namespace brickray
