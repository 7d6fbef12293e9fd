#include "worker/study/metrics.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "common/image.h"

namespace brickray::study {

double RgbError::psnr() const {
  return mse8 > 0.0 ? 10.0 * std::log10(255.0 * 255.0 / mse8) : std::numeric_limits<double>::infinity();
}

double RgbError::psnrLinear() const {
  return mse > 0.0 ? 10.0 * std::log10(1.0 / mse) : std::numeric_limits<double>::infinity();
}

RgbError rgbError(const Image& ref, const Image& img) {
  RgbError e;
  const size_t n = std::min(ref.pixelCount(), img.pixelCount());
  double se = 0.0, se8 = 0.0;
  for (size_t i = 0; i < n; ++i)
    for (size_t c = 0; c < 3; ++c) {
      const double d = double(ref.rgba[i * 4 + c]) - double(img.rgba[i * 4 + c]);
      se += d * d;
      e.maxError = std::max(e.maxError, std::abs(d));
      const double d8 = double(linearToSrgb8(ref.rgba[i * 4 + c])) - double(linearToSrgb8(img.rgba[i * 4 + c]));
      se8 += d8 * d8;
    }
  e.mse = n > 0 ? se / double(3 * n) : 0.0;
  e.mse8 = n > 0 ? se8 / double(3 * n) : 0.0;
  return e;
}

double quantile(std::vector<double>& v, double q) {
  if (v.empty()) return 0.0;
  const size_t k = std::min(v.size() - 1, size_t(std::ceil(q * double(v.size()))) - (q > 0.0 ? 1 : 0));
  std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(k), v.end());
  return v[k];
}

double angleDegrees(const Vec3d& a, const Vec3d& b) {
  const double c = std::clamp(dot(a, b), -1.0, 1.0);
  return std::acos(c) * (180.0 / M_PI);
}

void SurfaceError::add(const Image& ref, const Image& img, double unit, const std::vector<float>* truthNormal) {
  const size_t n = std::min(ref.pixelCount(), img.pixelCount());
  const std::vector<float>& rn = truthNormal ? *truthNormal : ref.normal;
  const bool normals = rn.size() >= n * 3 && img.normal.size() >= n * 3;
  pixels += int64_t(n);
  for (size_t i = 0; i < n; ++i) {
    const bool hr = std::isfinite(ref.depth[i]), hi = std::isfinite(img.depth[i]);
    refHits += hr ? 1 : 0;
    refMisses += hr ? 0 : 1;
    if (hr && !hi) ++missed;
    if (!hr && hi) ++spurious;
    if (!(hr && hi)) continue;
    depth.push_back(std::abs(double(ref.depth[i]) - double(img.depth[i])) / unit);
    if (!normals) continue;
    const Vec3d a{rn[i * 3], rn[i * 3 + 1], rn[i * 3 + 2]};
    const Vec3d b{img.normal[i * 3], img.normal[i * 3 + 1], img.normal[i * 3 + 2]};
    if (std::isfinite(a.x) && std::isfinite(b.x)) normalDeg.push_back(angleDegrees(a, b));
  }
}

void SurfaceError::merge(const SurfaceError& o) {
  depth.insert(depth.end(), o.depth.begin(), o.depth.end());
  normalDeg.insert(normalDeg.end(), o.normalDeg.begin(), o.normalDeg.end());
  pixels += o.pixels;
  refHits += o.refHits;
  refMisses += o.refMisses;
  missed += o.missed;
  spurious += o.spurious;
}

}  // namespace brickray::study
