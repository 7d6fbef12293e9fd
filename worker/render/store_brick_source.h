// A BrickSource over a Zarr v3 store (brickray's, or any (Z, Y, X) / (T, Z, Y, X) array with
// cubic chunks of a power-of-two edge ≥ 8 and codecs bytes [+ zstd]), in process: a brick's
// (B+1)³ voxels are assembled on first use from its chunk and the first voxel layer of its
// neighbours (common/brick.h, the same assembly as the DataServer's); every chunk is decoded
// once, into its own brick. It keeps every brick it touched (the per-node
// DataServer is the bounded, shared cache). Time step t's min/max grid comes from the store's
// sidecar (minmax/tN.grid) when there is one, else it is computed from the chunks.
//
// A chunk that cannot be read (corrupt, truncated) cannot be reported through brick(): the
// brick's voxels become NaN for float data (never intersected, no contribution) or 0 for
// integer data, and error() holds the first such error: callers must check it after a frame
// (the CLI fails the render with it).
#pragma once

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <vector>

#include "common/brick.h"
#include "common/error.h"
#include "common/zarr_store.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

class StoreBrickSource final : public BrickSource {
 public:
  // A store: a Zarr v3 array, or an OME-Zarr image group whose levels become level(k).
  static Result<std::unique_ptr<StoreBrickSource>> open(const std::string& path);
  int levelCount() const override { return 1 + int(levels_.size()); }
  BrickSource& level(int k) override { return k == 0 ? *this : *levels_[size_t(k - 1)]; }

  const VolumeInfo& info() const override { return info_; }
  int64_t brickCells() const override { return brick_; }
  BrickType brickType() const override { return type_; }
  BrickView brick(int64_t t, const Vec3l& b) override;
  const MinMaxGrid& grid(int64_t t) override;
  void valueRange(double& lo, double& hi) const override {
    lo = valueMin_;
    hi = valueMax_;
  }
  double gridBuildSeconds() const override { return grids_->seconds(); }
  int gridsBuilt() const override { return grids_->built(); }

  Status error() const override;  // this level's or any other level's first error
  int64_t chunksDecoded() const;   // over every level

 private:
  StoreBrickSource() = default;
  static Result<std::unique_ptr<StoreBrickSource>> openLevel(const zarr::LevelRef& level, const StoreVolume& volume,
                                                             bool needRange);
  struct Brick {
    std::once_flag interior, ready;
    bool failed = false;          // its chunk could not be read
    std::vector<uint8_t> voxels;  // (B+1)³ elements of type_
  };
  Brick* get(int64_t key);
  Brick* interior(int64_t t, const Vec3l& c);
  void fail(const Error& e);

  std::optional<zarr::ArrayReader> reader_;
  StoreVolume volume_;
  zarr::VolumeLayout layout_;
  VolumeInfo info_;
  int64_t brick_ = 32;
  BrickType type_ = BrickType::kFloat32;
  double valueMin_ = 0.0, valueMax_ = -1.0;
  std::mutex mutex_;
  std::optional<BrickAssembler> assembler_;
  std::map<int64_t, std::unique_ptr<Brick>> bricks_;  // by BrickAssembler::key
  std::unique_ptr<GridCache> grids_;  // one per time step, made once the layout is known
  std::atomic<int64_t> chunksDecoded_{0};
  std::vector<std::unique_ptr<StoreBrickSource>> levels_;  // 1, 2, … (level 0 is this)
  mutable std::mutex errorMutex_;
  std::optional<Error> error_;
};

}  // namespace brickray::render
