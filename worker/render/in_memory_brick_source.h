// A BrickSource over a Volume held in memory: bricks are views into the volume's own array
// (no copy); each time step's min/max grid is built on first use.
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <vector>

#include "worker/render/brick_source.h"

namespace brickray::render {

class InMemoryBrickSource final : public BrickSource {
 public:
  explicit InMemoryBrickSource(std::shared_ptr<const Volume> volume, int64_t brickCells = 32);

  const VolumeInfo& info() const override { return volume_->info(); }
  int64_t brickCells() const override { return brickCells_; }
  BrickView brick(int64_t t, const Vec3l& b) override;
  const MinMaxGrid& grid(int64_t t) override;
  double gridBuildSeconds() const override;
  int gridsBuilt() const override { return gridsBuilt_.load(); }

 private:
  struct GridSlot {
    std::once_flag once;
    MinMaxGrid grid;
  };
  std::shared_ptr<const Volume> volume_;
  int64_t brickCells_;
  std::vector<std::unique_ptr<GridSlot>> grids_;
  std::atomic<int> gridsBuilt_{0};
  std::atomic<int64_t> gridBuildNanos_{0};
};

}  // namespace brickray::render
