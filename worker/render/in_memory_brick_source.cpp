#include "worker/render/in_memory_brick_source.h"

#include <tbb/task_arena.h>

#include <sys/mman.h>

#include <algorithm>
#include <cstdlib>
#include <new>
#include <cmath>
#include <cstring>
#include <limits>

namespace brickray::render {

namespace {

template <class T>
bool fitsExactly(const std::vector<float>& v) {
  for (float f : v)
    if (!(f >= float(std::numeric_limits<T>::min()) && f <= float(std::numeric_limits<T>::max()) && std::floor(f) == f))
      return false;
  return true;
}

constexpr size_t kHugePage = size_t(2) << 20;

using HugeBuffer = std::unique_ptr<uint8_t[], InMemoryBrickSource::HugeFree>;

// Memory for `bytes`, 2 MiB aligned and advised for huge pages before it is first touched
// (the advice is a hint: without transparent huge pages it is plain memory).
HugeBuffer allocateHuge(size_t bytes) {
  void* p = nullptr;
  const size_t size = (bytes + kHugePage - 1) / kHugePage * kHugePage;
  if (posix_memalign(&p, kHugePage, size ? size : kHugePage) != 0) throw std::bad_alloc();
  madvise(p, size, MADV_HUGEPAGE);
  return HugeBuffer(static_cast<uint8_t*>(p));
}

template <class T>
HugeBuffer narrowCopy(const std::vector<float>& v) {
  HugeBuffer out = allocateHuge(v.size() * sizeof(T) + kBrickReadSlack);
  T* p = reinterpret_cast<T*>(out.get());
  for (size_t i = 0; i < v.size(); ++i) p[i] = T(v[i]);
  return out;
}

template <class T>
bool narrowAll(const Volume& vol, std::vector<HugeBuffer>& out) {
  for (int64_t t = 0; t < vol.info().timesteps; ++t)
    if (!fitsExactly<T>(vol.step(t))) return false;
  for (int64_t t = 0; t < vol.info().timesteps; ++t) out.push_back(narrowCopy<T>(vol.step(t)));
  return true;
}

}  // namespace

void InMemoryBrickSource::HugeFree::operator()(uint8_t* p) const { std::free(p); }

InMemoryBrickSource::InMemoryBrickSource(std::shared_ptr<const Volume> volume, int64_t brickCells)
    : volume_(std::move(volume)), brickCells_(brickCells), grids_(volume_->info().timesteps) {
  switch (volume_->info().sourceType) {
    case VoxelType::kUInt8:
      if (narrowAll<uint8_t>(*volume_, narrow_)) type_ = BrickType::kUInt8;
      break;
    case VoxelType::kInt8:
    case VoxelType::kInt16:
      if (narrowAll<int16_t>(*volume_, narrow_)) type_ = BrickType::kInt16;
      break;
    case VoxelType::kUInt16:
      if (narrowAll<uint16_t>(*volume_, narrow_)) type_ = BrickType::kUInt16;
      break;
    default:
      break;
  }
  if (type_ == BrickType::kFloat32) narrow_.clear();
  float lo = std::numeric_limits<float>::infinity(), hi = -lo;
  for (int64_t t = 0; t < volume_->info().timesteps; ++t)
    for (float v : volume_->step(t))
      if (std::isfinite(v)) {
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
  if (lo <= hi) {
    valueMin_ = lo;
    valueMax_ = hi;
  }
}

BrickView InMemoryBrickSource::brick(int64_t t, const Vec3l& b) {
  const Vec3l& d = volume_->info().dims;
  const Vec3l first{b.x * brickCells_, b.y * brickCells_, b.z * brickCells_};
  BrickView v;
  const int64_t offset = first.x + d.x * (first.y + d.y * first.z);
  switch (type_) {
    case BrickType::kUInt8: v.voxels = narrow_[size_t(t)].get() + offset; break;
    case BrickType::kUInt16: v.voxels = reinterpret_cast<const uint16_t*>(narrow_[size_t(t)].get()) + offset; break;
    case BrickType::kInt16: v.voxels = reinterpret_cast<const int16_t*>(narrow_[size_t(t)].get()) + offset; break;
    case BrickType::kFloat32: v.voxels = volume_->step(t).data() + offset; break;
  }
  v.strideY = d.x;
  v.strideZ = d.x * d.y;
  v.firstVoxel = first;
  return v;
}

const MinMaxGrid& InMemoryBrickSource::grid(int64_t t) {
  return grids_.get(t, [&](int64_t step, MinMaxGrid& g) {
    // The build is parallel and grid() is called from render tasks: isolated, this thread
    // cannot pick up another tile task while it waits and re-enter call_once (deadlock).
    tbb::this_task_arena::isolate([&] { g = MinMaxGrid::build(volume_->step(step).data(), volume_->info().dims); });
    return true;
  });
}

}  // namespace brickray::render
