// A BrickSource over an OpenVDB grid read in place (volume.path a .vdb file): the box of the
// grid's active voxels (common/vdb_volume.h) without a dense copy. A brick is made from the
// tree the first time a ray reads it and kept; a brick that holds one value (background, or
// inside a tile) is a single shared row of that value read with zero strides. The min/max grid
// is built from the tree on first use: leaves away from every VDB leaf node and tile hold the
// background, the others are read. Time and memory follow the active region, not the box: the
// grid's leaves and the brick table are blocked (a block of background leaves is one shared
// block, a group of 8³ bricks gets its slots when a ray first reads one of them); what stays
// dense over the box is 1/512 of its leaves (the grid's upper levels, one pointer per block).
// The frame equals the render of the densified store of the same grid bit for bit (tested).
#pragma once

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <vector>

#include "common/vdb_volume.h"
#include "worker/render/brick_source.h"
#include "worker/render/lazy_table.h"

namespace brickray::render {

class VdbBrickSource final : public BrickSource {
 public:
  // The grid by name (empty: the first float grid, else the first double grid).
  static Result<std::unique_ptr<VdbBrickSource>> open(const std::string& path, const std::string& grid = "",
                                                      int64_t brickCells = 32);

  const VolumeInfo& info() const override { return volume_->info(); }
  int64_t brickCells() const override { return brickCells_; }
  BrickType brickType() const override { return BrickType::kFloat32; }
  BrickView brick(int64_t t, const Vec3l& b) override;
  const MinMaxGrid& grid(int64_t t) override;
  void valueRange(double& lo, double& hi) const override;
  double gridBuildSeconds() const override { return gridSeconds_; }
  int gridsBuilt() const override { return gridSeconds_ > 0.0 ? 1 : 0; }

  const VdbVolume& volume() const { return *volume_; }
  // Voxel bytes this source holds now: the bricks made so far (uniform ones as one row each).
  uint64_t bytesHeld() const { return bytes_.load(); }
  int64_t bricksMade() const { return made_.load(); }
  int64_t uniformBricks() const { return uniform_.load(); }
  // Min/max-grid leaves read from the tree (the others hold only the background).
  int64_t exactLeaves() const { return exactLeaves_; }

 private:
  VdbBrickSource() = default;
  void buildGrid();
  void ensureGrid() const;
  std::once_flag gridOnce_;
  std::shared_ptr<const VdbVolume> volume_;
  int64_t brickCells_ = 32;
  Vec3l brickDims_{0, 0, 0};
  MinMaxGrid grid_;
  double gridSeconds_ = 0.0;
  int64_t exactLeaves_ = 0;
  double valueMin_ = 0.0, valueMax_ = -1.0;
  struct Slot {
    std::once_flag once;
    const float* voxels = nullptr;
    Vec3l n{0, 0, 0};
    bool uniform = false;
  };
  // The slots of 8³ bricks, made when a ray first reads one of them.
  struct SlotGroup {
    Slot slots[512];
  };
  Slot& slot(const Vec3l& b) {
    return groups_.get(size_t((b.x >> 3) + groupDims_.x * ((b.y >> 3) + groupDims_.y * (b.z >> 3))), [] {
      return std::make_unique<SlotGroup>();
    }).slots[(b.x & 7) + 8 * ((b.y & 7) + 8 * (b.z & 7))];
  }
  Vec3l groupDims_{0, 0, 0};
  LazyTable<SlotGroup> groups_;
  std::mutex mutex_;  // owned buffers and the uniform rows
  std::vector<std::unique_ptr<float[]>> buffers_;
  std::map<uint32_t, std::unique_ptr<float[]>> uniformRows_;  // by the value's bits
  std::atomic<uint64_t> bytes_{0};
  std::atomic<int64_t> made_{0}, uniform_{0};
};

}  // namespace brickray::render
