#include "common/procedural.h"

#include <tbb/parallel_for.h>

#include <cmath>

namespace brickray {

ProceduralField marschnerLobbField(double alpha, double fM) {
  return {"marschner-lobb", [alpha, fM](const Vec3d& p) {
            const double r = std::sqrt(p.x * p.x + p.y * p.y);
            const double rhoR = std::cos(2.0 * M_PI * fM * std::cos(M_PI * r / 2.0));
            return (1.0 - std::sin(M_PI * p.z / 2.0) + alpha * (1.0 + rhoR)) / (2.0 * (1.0 + alpha));
          }};
}

ProceduralField linearRampField(const Vec3d& a, double b) {
  return {"linear-ramp", [a, b](const Vec3d& p) { return dot(a, p) + b; }};
}

ProceduralField sphereDistanceField(const Vec3d& centre) {
  return {"sphere-distance", [centre](const Vec3d& p) { return length(p - centre); }};
}

ProceduralField slabField() {
  return {"slab", [](const Vec3d& p) { return 1.0 - std::abs(p.z); }};
}

Volume sampleField(const ProceduralField& field, const Vec3l& dims, const Vec3d& origin, const Vec3d& spacing) {
  VolumeInfo info;
  info.dims = dims;
  info.origin = origin;
  info.axes = Mat3d::diagonal(spacing);
  info.sourceType = VoxelType::kFloat32;
  info.sourcePath = "procedural:" + field.name;
  std::vector<float> v(size_t(dims.x * dims.y * dims.z));
  tbb::parallel_for(int64_t(0), dims.z, [&](int64_t k) {
    for (int64_t j = 0; j < dims.y; ++j)
      for (int64_t i = 0; i < dims.x; ++i)
        v[size_t(i + dims.x * (j + dims.y * k))] =
            float(field.value(info.indexToWorld({double(i), double(j), double(k)})));
  });
  std::vector<std::vector<float>> steps;
  steps.push_back(std::move(v));
  return Volume(std::move(info), std::move(steps));
}

Volume sampleOnUnitCube(const ProceduralField& field, int64_t n) {
  const double s = n > 1 ? 2.0 / double(n - 1) : 1.0;
  return sampleField(field, {n, n, n}, {-1, -1, -1}, {s, s, s});
}

}  // namespace brickray
