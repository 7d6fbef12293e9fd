#include "worker/render/in_memory_brick_source.h"

#include <chrono>

namespace brickray::render {

InMemoryBrickSource::InMemoryBrickSource(std::shared_ptr<const Volume> volume, int64_t brickCells)
    : volume_(std::move(volume)), brickCells_(brickCells) {
  grids_.resize(size_t(volume_->info().timesteps));
  for (auto& g : grids_) g = std::make_unique<GridSlot>();
}

BrickView InMemoryBrickSource::brick(int64_t t, const Vec3l& b) {
  const Vec3l& d = volume_->info().dims;
  const Vec3l first{b.x * brickCells_, b.y * brickCells_, b.z * brickCells_};
  BrickView v;
  v.voxels = volume_->step(t).data() + first.x + d.x * (first.y + d.y * first.z);
  v.strideY = d.x;
  v.strideZ = d.x * d.y;
  v.firstVoxel = first;
  return v;
}

const MinMaxGrid& InMemoryBrickSource::grid(int64_t t) {
  GridSlot& slot = *grids_[size_t(t)];
  std::call_once(slot.once, [&] {
    const auto start = std::chrono::steady_clock::now();
    slot.grid = MinMaxGrid::build(volume_->step(t).data(), volume_->info().dims);
    gridBuildNanos_ += std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now() - start).count();
    ++gridsBuilt_;
  });
  return slot.grid;
}

double InMemoryBrickSource::gridBuildSeconds() const { return double(gridBuildNanos_.load()) * 1e-9; }

}  // namespace brickray::render
