#include "worker/render/lod.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace brickray::render {

namespace {

// The distances from `eye` of the voxels in the index box [lo, hi] of `info`, from a sphere
// around the box (conservative).
void boxDistances(const VolumeInfo& info, const Vec3d& lo, const Vec3d& hi, const Vec3d& eye, double& tNear,
                  double& tFar) {
  Vec3d corners[8];
  info.indexBoxCorners(lo, hi, corners);
  Vec3d centre{0, 0, 0};
  for (const Vec3d& c : corners) centre = centre + c * 0.125;
  double radius = 0.0;
  for (const Vec3d& c : corners) radius = std::max(radius, length(c - centre));
  const double d = length(eye - centre);
  tNear = std::max(0.0, d - radius);
  tFar = d + radius;
}

}  // namespace

LodPlan LodPlan::make(const Scene& scene, BrickSource& source, const Camera& camera) {
  LodPlan p;
  const int n = std::min(source.levelCount(), kMaxLevels);
  for (int k = 0; k < n; ++k) {
    const Vec3d sp = source.level(k).info().spacing();
    // Non-decreasing, whatever another tool's pyramid says.
    const double v = std::max({sp.x, sp.y, sp.z});
    p.voxel_.push_back(p.voxel_.empty() ? v : std::max(v, p.voxel_.back()));
  }
  p.used_.assign(size_t(n), false);
  p.start_.assign(size_t(n) + 1, std::numeric_limits<double>::infinity());
  p.start_[0] = 0.0;
  p.footprint_ = scene.lod.footprint;
  LodMode mode = scene.lod.mode;
  if (mode == LodMode::kDefault) mode = n > 1 ? LodMode::kAuto : LodMode::kFull;
  p.mode_ = mode;
  p.uniform_ = true;
  if (mode == LodMode::kFull) {
    p.uniformLevel_ = 0;
  } else if (mode == LodMode::kLevel) {
    p.uniformLevel_ = std::min(scene.lod.level, n - 1);
  } else if (camera.desc().type == CameraDesc::Type::kOrthographic) {
    // A constant footprint: one level for the whole frame.
    const double f = 2.0 * camera.halfHeight() / double(camera.height()) * p.footprint_ * std::sqrt(2.0);
    int k = 0;
    while (k + 1 < n && p.voxel_[size_t(k + 1)] <= f) ++k;
    p.uniformLevel_ = k;
  } else {
    p.uniform_ = n == 1;
    p.pixelAngle_ = 2.0 * camera.halfHeight() / double(camera.height());
    for (int k = 1; k < n; ++k) p.start_[size_t(k)] = p.voxel_[size_t(k)] / (std::sqrt(2.0) * p.footprint_ * p.pixelAngle_);
  }
  if (p.uniform_) {
    std::fill(p.start_.begin(), p.start_.end(), std::numeric_limits<double>::infinity());
    p.used_[size_t(p.uniformLevel_)] = true;
    return p;
  }
  // The levels some ray through the volume's box can use: the box's distances from the eye,
  // from a sphere around it (conservative).
  const VolumeInfo& info = source.info();
  double tNear, tFar;
  boxDistances(info, {0, 0, 0}, Vec3d(info.dims - Vec3l(1, 1, 1)), camera.desc().eye, tNear, tFar);
  for (int k = 0; k < n; ++k) p.used_[size_t(k)] = p.spanMeets(k, tNear, tFar);
  return p;
}

int LodPlan::spans(double t0, double t1, LevelSpan* out) const {
  if (!(t0 < t1)) return 0;
  if (uniform_) {
    out[0] = {t0, t1, uniformLevel_};
    return 1;
  }
  int m = 0;
  for (int k = 0; k < levelCount(); ++k) {
    const double a = std::max(t0, start_[size_t(k)]), b = std::min(t1, start_[size_t(k + 1)]);
    if (a < b && used_[size_t(k)]) out[m++] = {a, b, k};  // unused levels' spans miss the volume
  }
  return m;
}

void LodPlan::dropEmptyLevels(BrickSource& source, int64_t t, const Camera& camera, const NodeTestFor& testFor) {
  if (uniform_) return;
  const Vec3d eye = camera.desc().eye;
  int kept = -1, lastUsed = -1;
  for (int k = 0; k < levelCount(); ++k) {
    if (!used_[size_t(k)]) continue;
    lastUsed = k;
    BrickSource& level = source.level(k);
    const MinMaxGrid& g = level.grid(t);
    const VolumeInfo& info = level.info();
    if (g.levelCount() == 0) {
      kept = k;
      continue;
    }
    const NodeTest contributes = testFor(g);
    int h = 0;
    auto nodes = [&](int l) { const Vec3l& d = g.levelDims(l); return d.x * d.y * d.z; };
    while (h + 1 < g.levelCount() && nodes(h) > 32768) ++h;
    const Vec3l& d = g.levelDims(h);
    bool any = false;
    for (int64_t z = 0; z < d.z && !any; ++z)
      for (int64_t y = 0; y < d.y && !any; ++y)
        for (int64_t x = 0; x < d.x && !any; ++x) {
          const Vec3l n{x, y, z};
          if (!contributes(g, h, n)) continue;
          // The node's voxels (its cells and their far corners).
          double tNear, tFar;
          boxDistances(info, Vec3d(g.nodeFirstCell(h, n)), Vec3d(g.nodeEndCell(h, n)), eye, tNear, tFar);
          any = spanMeets(k, tNear, tFar);
        }
    if (any)
      kept = k;
    else
      used_[size_t(k)] = false;
  }
  if (kept < 0 && lastUsed >= 0) used_[size_t(lastUsed)] = true;
}

LodPlan LodPlan::coarsened(int s) const {
  LodPlan p = *this;
  const int n = levelCount();
  s = std::max(0, std::min(s, n - 1));
  if (s == 0) return p;
  if (uniform_) {
    p.uniformLevel_ = std::min(n - 1, uniformLevel_ + s);
    std::fill(p.used_.begin(), p.used_.end(), false);
    p.used_[size_t(p.uniformLevel_)] = true;
    return p;
  }
  // Level k (k ≥ s) serves what level k − s served; the coarsest also everything coarser.
  for (int k = 0; k < n; ++k) {
    p.start_[size_t(k)] = k <= s ? 0.0 : start_[size_t(k - s)];
    p.used_[size_t(k)] = false;
  }
  for (int k = 0; k < n; ++k)
    if (used_[size_t(k)]) p.used_[size_t(std::min(n - 1, k + s))] = true;
  return p;
}

std::string LodPlan::describe() const {
  char buf[256];
  if (levelCount() == 1) return "one level (the store has no levels of detail)";
  if (uniform_) {
    std::snprintf(buf, sizeof buf, "%s: level %d of %d everywhere (voxel %.4g)",
                  mode_ == LodMode::kFull ? "full" : mode_ == LodMode::kLevel ? "level" : "auto (orthographic)",
                  uniformLevel_, levelCount(), voxel_[size_t(uniformLevel_)]);
    return buf;
  }
  std::snprintf(buf, sizeof buf, "auto, footprint %g: levels from t =", footprint_);
  std::string s = buf;
  for (int k = 0; k < levelCount(); ++k) {
    std::snprintf(buf, sizeof buf, "%s%.4g (%d)", k ? ", " : " ", start_[size_t(k)], k);
    s += buf;
  }
  s += "; levels used:";
  for (int k = 0; k < levelCount(); ++k)
    if (used_[size_t(k)]) s += " " + std::to_string(k);
  return s;
}

}  // namespace brickray::render
