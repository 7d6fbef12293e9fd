// A BrickSource over a Volume held in memory. Bricks are views into one array per time step:
// the volume's own floats, or, when every value is an integer that fits the source's uint8,
// uint16 or int16 type (no scaling applied), a copy in that type — a quarter or half of the
// memory traffic per ray, the same float values. Each time step's min/max grid is built on
// first use.
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <vector>

#include "worker/render/brick_source.h"

namespace brickray::render {

class InMemoryBrickSource final : public BrickSource {
 public:
  struct HugeFree {  // frees the huge-page buffers
    void operator()(uint8_t* p) const;
  };

  explicit InMemoryBrickSource(std::shared_ptr<const Volume> volume, int64_t brickCells = 32);

  const VolumeInfo& info() const override { return volume_->info(); }
  int64_t brickCells() const override { return brickCells_; }
  BrickType brickType() const override { return type_; }
  BrickView brick(int64_t t, const Vec3l& b) override;
  const MinMaxGrid& grid(int64_t t) override;
  void valueRange(double& lo, double& hi) const override {
    lo = valueMin_;
    hi = valueMax_;
  }
  double gridBuildSeconds() const override { return grids_.seconds(); }
  int gridsBuilt() const override { return grids_.built(); }

 private:
  std::shared_ptr<const Volume> volume_;
  int64_t brickCells_;
  BrickType type_ = BrickType::kFloat32;
  double valueMin_ = 0.0, valueMax_ = -1.0;
  // Per time step when type_ is not float32: voxels in that type, in 2 MiB-aligned memory
  // advised for transparent huge pages (a cell's corners lie a slice apart; with 4 KiB pages
  // most cell visits also miss the TLB).
  std::vector<std::unique_ptr<uint8_t[], HugeFree>> narrow_;
  GridCache grids_;
};

}  // namespace brickray::render
