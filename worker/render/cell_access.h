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

// Single voxels of one time step, for stencils wider than a cell (the tricubic filter's 4³,
// central differences) that may cross bricks: voxel v along an axis is read from brick
// min(v >> shift, last) (a brick holds its cells' voxels and the one past them), one pinned
// brick at a time. Indices outside the volume are clamped to it. One per ray, on its thread.
class VoxelReader {
 public:
  VoxelReader(BrickSource& source, int64_t t)
      : source_(&source), t_(t), shift_(BrickCursor::shiftOf(source.brickCells())), type_(source.brickType()) {
    const Vec3l d = source.info().dims;
    dims_ = d;
    const int64_t b = source.brickCells();
    auto last = [b](int64_t n) { return std::max<int64_t>((std::max<int64_t>(n - 1, 1) + b - 1) / b - 1, 0); };
    lastBrick_ = {last(d.x), last(d.y), last(d.z)};
  }
  const Vec3l& dims() const { return dims_; }
  // The 4³ voxels around cell c (filters.h's Stencil4, clamped at the volume's border): from
  // one brick view when they all lie in one brick, else voxel by voxel.
  template <class Stencil>
  void stencil(const Vec3l& c, Stencil& out) {
    const Vec3l lo{c.x - 1, c.y - 1, c.z - 1}, hi{c.x + 2, c.y + 2, c.z + 2};
    const Vec3l b{lo.x >> shift_, lo.y >> shift_, lo.z >> shift_};
    const int64_t span = int64_t(1) << shift_;  // a brick holds voxels b·B .. b·B + B
    const bool inside = lo.x >= 0 && lo.y >= 0 && lo.z >= 0 && hi.x < dims_.x && hi.y < dims_.y && hi.z < dims_.z &&
                        b.x <= lastBrick_.x && b.y <= lastBrick_.y && b.z <= lastBrick_.z &&
                        hi.x <= (b.x << shift_) + span && hi.y <= (b.y << shift_) + span &&
                        hi.z <= (b.z << shift_) + span;
    if (!inside) {
      for (int z = 0; z < 4; ++z)
        for (int y = 0; y < 4; ++y)
          for (int x = 0; x < 4; ++x) out.at(x, y, z) = (*this)(lo.x + x, lo.y + y, lo.z + z);
      return;
    }
    if (b != brick_) {
      view_ = source_->brick(t_, b);
      source_->touches.touch(b);
      brick_ = b;
    }
    const int64_t base = (lo.x - view_.firstVoxel.x) + (lo.y - view_.firstVoxel.y) * view_.strideY +
                         (lo.z - view_.firstVoxel.z) * view_.strideZ;
    auto copy = [&](auto* p) {
      for (int z = 0; z < 4; ++z)
        for (int y = 0; y < 4; ++y) {
          const auto* row = p + base + y * view_.strideY + z * view_.strideZ;
          for (int x = 0; x < 4; ++x) out.at(x, y, z) = float(row[x]);
        }
    };
    switch (type_) {
      case BrickType::kUInt8: return copy(static_cast<const uint8_t*>(view_.voxels));
      case BrickType::kUInt16: return copy(static_cast<const uint16_t*>(view_.voxels));
      case BrickType::kInt16: return copy(static_cast<const int16_t*>(view_.voxels));
      case BrickType::kFloat32: break;
    }
    copy(static_cast<const float*>(view_.voxels));
  }
  float operator()(int64_t i, int64_t j, int64_t k) {
    i = std::clamp<int64_t>(i, 0, dims_.x - 1);
    j = std::clamp<int64_t>(j, 0, dims_.y - 1);
    k = std::clamp<int64_t>(k, 0, dims_.z - 1);
    const Vec3l b{std::min(i >> shift_, lastBrick_.x), std::min(j >> shift_, lastBrick_.y),
                  std::min(k >> shift_, lastBrick_.z)};
    if (b != brick_) {
      view_ = source_->brick(t_, b);
      source_->touches.touch(b);
      brick_ = b;
    }
    const int64_t at = (i - view_.firstVoxel.x) + (j - view_.firstVoxel.y) * view_.strideY +
                       (k - view_.firstVoxel.z) * view_.strideZ;
    switch (type_) {
      case BrickType::kUInt8: return float(static_cast<const uint8_t*>(view_.voxels)[at]);
      case BrickType::kUInt16: return float(static_cast<const uint16_t*>(view_.voxels)[at]);
      case BrickType::kInt16: return float(static_cast<const int16_t*>(view_.voxels)[at]);
      case BrickType::kFloat32: break;
    }
    return static_cast<const float*>(view_.voxels)[at];
  }

 private:
  BrickSource* source_;
  int64_t t_;
  int shift_;
  BrickType type_;
  Vec3l dims_{0, 0, 0}, lastBrick_{0, 0, 0};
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

// Blinn–Phong with a headlight: the light sits at the eye, so L = V = −dir and H = L. The
// diffuse factor and the specular term of a normal.
constexpr float kAmbient = 0.12f, kDiffuse = 0.78f, kSpecular = 0.25f, kShininess = 32.0f;
inline void headlight(const Vec3d& n, const Vec3d& dir, float& diffuse, float& spec) {
  const float ndl = float(std::max(0.0, -dot(n, dir)));
  static_assert(kShininess == 32.0f, "the specular power below is five squarings");
  float p = ndl * ndl;  // ndl^2
  p *= p;               // ^4
  p *= p;               // ^8
  p *= p;               // ^16
  p *= p;               // ^32
  diffuse = kAmbient + kDiffuse * ndl;
  spec = kSpecular * p;
}
inline Vec3f shade(const Vec3f& base, const Vec3d& n, const Vec3d& dir) {
  float diffuse, spec;
  headlight(n, dir, diffuse, spec);
  return base * diffuse + Vec3f(spec, spec, spec);
}
// The same for a premultiplied colour ac = a·base: a·shade(base).
inline Vec3f shadePremultiplied(const Vec3f& ac, float a, const Vec3d& n, const Vec3d& dir) {
  float diffuse, spec;
  headlight(n, dir, diffuse, spec);
  const float as = a * spec;
  return ac * diffuse + Vec3f(as, as, as);
}

// The world-space unit normal of a cell's interpolant at local point f (index-space gradient
// mapped by normalMatrix = (index→world)^−T), facing the ray; −dir where the gradient vanishes.
inline Vec3d normalFromGradient(const Vec3d& g, const Mat3d& normalMatrix, const Vec3d& dir) {
  Vec3d n = normalMatrix * g;
  const double len = length(n);
  n = (len > 0.0 && std::isfinite(len)) ? n / len : -dir;
  if (dot(n, dir) > 0.0) n = -n;  // two-sided: face the viewer
  return n;
}
inline Vec3d cellNormal(const CellCorners& cc, const Vec3f& f, const Mat3d& normalMatrix, const Vec3d& dir) {
  return normalFromGradient(Vec3d(cellGradient(cc, f)), normalMatrix, dir);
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
