// Reading cells: a cursor over the brick views of one time step (one pinned brick at a time),
// the eight corners of a cell, the trilinear interpolant, and headlight shading. Internal to
// worker/render.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "common/vec.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_intersect.h"

namespace brickray::render {

// The 8 corner values of cell c from a view of the brick holding it (corner order of
// CellCorners: x fastest).
template <class T>
inline CellCorners loadCorners(const BrickView& v, const Vec3l& c) {
  const int64_t sy = v.strideY, sz = v.strideZ;
  const T* base = static_cast<const T*>(v.voxels) + (c.x - v.firstVoxel.x) + (c.y - v.firstVoxel.y) * sy +
                  (c.z - v.firstVoxel.z) * sz;
  return {{float(base[0]), float(base[1]), float(base[sy]), float(base[sy + 1]), float(base[sz]), float(base[sz + 1]),
           float(base[sz + sy]), float(base[sz + sy + 1])}};
}

// The view of the brick holding the cells a walk is in; a new brick is fetched (and the old
// one's pin released) only when the walk crosses into it. One per ray, on its thread.
class BrickCursor {
 public:
  BrickCursor(BrickSource& source, int64_t t) : source_(&source), t_(t), shift_(shiftOf(source.brickCells())) {}
  static int shiftOf(int64_t b) {
    int s = 0;
    while ((int64_t(1) << s) < b) ++s;
    return s;
  }
  const BrickView& viewOf(const Vec3l& cell) {
    const Vec3l b{cell.x >> shift_, cell.y >> shift_, cell.z >> shift_};
    if (b != brick_) {
      view_ = source_->brick(t_, b);
      source_->touches.touch(b);
      brick_ = b;
    }
    return view_;
  }
  template <class T>
  CellCorners corners(const Vec3l& cell) {
    return loadCorners<T>(viewOf(cell), cell);
  }
  int shift() const { return shift_; }

 private:
  BrickSource* source_;
  int64_t t_;
  int shift_;
  Vec3l brick_{-1, -1, -1};
  BrickView view_;
};

inline float lerpf(float a, float b, float t) { return a + (b - a) * t; }

// The trilinear interpolant of a cell at local coordinates f ∈ [0, 1]³.
inline float trilinear(const CellCorners& c, const Vec3f& f) {
  const float* v = c.v;
  const float x00 = lerpf(v[0], v[1], f.x), x10 = lerpf(v[2], v[3], f.x);
  const float x01 = lerpf(v[4], v[5], f.x), x11 = lerpf(v[6], v[7], f.x);
  return lerpf(lerpf(x00, x10, f.y), lerpf(x01, x11, f.y), f.z);
}

// Blinn–Phong with a headlight: the light sits at the eye, so L = V = −dir and H = L.
inline Vec3f shade(const Vec3f& base, const Vec3d& n, const Vec3d& dir) {
  constexpr float kAmbient = 0.12f, kDiffuse = 0.78f, kSpecular = 0.25f, kShininess = 32.0f;
  const float ndl = float(std::max(0.0, -dot(n, dir)));
  static_assert(kShininess == 32.0f, "the specular power below is five squarings");
  float p = ndl * ndl;  // ndl^2
  p *= p;               // ^4
  p *= p;               // ^8
  p *= p;               // ^16
  p *= p;               // ^32
  const float spec = kSpecular * p;
  return base * (kAmbient + kDiffuse * ndl) + Vec3f(spec, spec, spec);
}

// The world-space unit normal of a cell's interpolant at local point f (index-space gradient
// mapped by normalMatrix = (index→world)^−T), facing the ray; −dir where the gradient vanishes.
inline Vec3d cellNormal(const CellCorners& cc, const Vec3f& f, const Mat3d& normalMatrix, const Vec3d& dir) {
  const Vec3f g = cellGradient(cc, f);
  Vec3d n = normalMatrix * Vec3d(g);
  const double len = length(n);
  n = (len > 0.0 && std::isfinite(len)) ? n / len : -dir;
  if (dot(n, dir) > 0.0) n = -n;  // two-sided: face the viewer
  return n;
}

template <class T>
struct TypeTag {
  using type = T;
};

// Calls f(TypeTag<T>{}) with T the C++ type of the brick's voxels:
//   withBrickType(type, [&](auto tag) { using T = typename decltype(tag)::type; ... });
template <class F>
inline decltype(auto) withBrickType(BrickType type, F&& f) {
  switch (type) {
    case BrickType::kUInt8: return f(TypeTag<uint8_t>{});
    case BrickType::kUInt16: return f(TypeTag<uint16_t>{});
    case BrickType::kInt16: return f(TypeTag<int16_t>{});
    case BrickType::kFloat32: break;
  }
  return f(TypeTag<float>{});
}

}  // namespace brickray::render
