#include "worker/render/vdb_brick_source.h"

#include <chrono>
#include <cstring>

#include "common/memory.h"

namespace brickray::render {

Result<std::unique_ptr<VdbBrickSource>> VdbBrickSource::open(const std::string& path, int64_t brickCells) {
  auto v = VdbVolume::open(path);
  if (!v) return v.error();
  auto s = std::unique_ptr<VdbBrickSource>(new VdbBrickSource);
  s->volume_ = std::move(v).value();
  s->brickCells_ = brickCells;
  const Vec3l& d = s->volume_->info().dims;
  auto bricks = [brickCells](int64_t n) { return std::max<int64_t>((std::max<int64_t>(n - 1, 1) + brickCells - 1) / brickCells, 1); };
  s->brickDims_ = {bricks(d.x), bricks(d.y), bricks(d.z)};
  const uint64_t slotCount = uint64_t(s->brickDims_.x * s->brickDims_.y * s->brickDims_.z);
  if (auto st = checkAllocatable(slotCount * sizeof(Slot), s->volume_->label() + ": the brick table"); !st) return st.error();
  s->slots_.reset(new Slot[slotCount]);
  // The min/max grid over the whole box, slab by slab from the tree: the grid ingest builds.
  const auto start = std::chrono::steady_clock::now();
  MinMaxGrid::Builder builder(d);
  const int64_t slab = std::max<int64_t>(1, std::min<int64_t>(d.z, (int64_t(16) << 20) / std::max<int64_t>(1, d.x * d.y)));
  std::vector<float> buf;
  for (int64_t z0 = 0; z0 < d.z; z0 += slab) {
    const int64_t n = std::min(slab, d.z - z0);
    buf.resize(size_t(d.x * d.y * n));
    s->volume_->readFloat({0, 0, z0}, {d.x, d.y, n}, buf.data());
    builder.addSlices(z0, n, buf.data());
  }
  s->grid_ = builder.finish();
  s->gridSeconds_ = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (s->grid_.valueMin() <= s->grid_.valueMax()) {
    s->valueMin_ = s->grid_.valueMin();
    s->valueMax_ = s->grid_.valueMax();
  }
  return s;
}

const MinMaxGrid& VdbBrickSource::grid(int64_t) { return grid_; }

BrickView VdbBrickSource::brick(int64_t, const Vec3l& b) {
  Slot& slot = slots_[size_t(b.x + brickDims_.x * (b.y + brickDims_.y * b.z))];
  const Vec3l first{b.x * brickCells_, b.y * brickCells_, b.z * brickCells_};
  std::call_once(slot.once, [&] {
    const Vec3l& d = volume_->info().dims;
    const Vec3l n{std::min(brickCells_ + 1, d.x - first.x), std::min(brickCells_ + 1, d.y - first.y),
                  std::min(brickCells_ + 1, d.z - first.z)};
    std::unique_ptr<float[]> voxels(new float[size_t(n.x * n.y * n.z)]);
    volume_->readFloat(first, n, voxels.get());
    const size_t count = size_t(n.x * n.y * n.z);
    uint32_t bits0;
    std::memcpy(&bits0, &voxels[0], 4);
    bool uniform = true;
    for (size_t i = 1; i < count && uniform; ++i) uniform = std::memcmp(&voxels[i], &voxels[0], 4) == 0;
    std::lock_guard<std::mutex> lock(mutex_);
    slot.n = n;
    if (uniform) {
      auto& row = uniformRows_[bits0];
      if (!row) {
        row.reset(new float[size_t(brickCells_ + 1)]);
        for (int64_t i = 0; i <= brickCells_; ++i) row[size_t(i)] = voxels[0];
        bytes_ += uint64_t(brickCells_ + 1) * sizeof(float);
      }
      slot.voxels = row.get();
      slot.uniform = true;
      ++uniform_;
    } else {
      slot.voxels = voxels.get();
      bytes_ += count * sizeof(float);
      buffers_.push_back(std::move(voxels));
    }
    ++made_;
  });
  BrickView v;
  v.voxels = slot.voxels;
  v.strideY = slot.uniform ? 0 : slot.n.x;
  v.strideZ = slot.uniform ? 0 : slot.n.x * slot.n.y;
  v.firstVoxel = first;
  return v;
}

}  // namespace brickray::render
