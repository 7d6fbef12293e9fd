// The render core's BrickSource over the node's DataServer (DESIGN.md: "BrickCache view of the
// node's DataServer, shared memory, zero-copy reads"). A brick view points into its
// shared-memory slot and holds a pin on it until the view is released, so the renderer reads
// the one copy of the node without copying it, through a cache smaller than the volume.
//
// A brick the DataServer cannot deliver (corrupt chunk, unreachable owner) is served as NaN
// (float) or 0 (integer) voxels and error() holds the first such error, like the in-process
// store source: callers check it after a frame.
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <unordered_set>
#include <vector>

#include "common/brick.h"
#include "dataserver/cache_client.h"
#include "worker/render/brick_source.h"

namespace brickray::worker {

class DataServerBrickSource final : public render::BrickSource {
 public:
  // Attaches to the DataServer listening on `socket`. A multiresolution store's levels become
  // level(k), all through the one attachment (level k's keys start at its key base).
  static Result<std::unique_ptr<DataServerBrickSource>> connect(const std::string& socket);
  int levelCount() const override { return 1 + int(levels_.size()); }
  BrickSource& level(int k) override { return k == 0 ? *this : *levels_[size_t(k - 1)]; }

  const VolumeInfo& info() const override { return volume_.info; }
  int64_t brickCells() const override { return volume_.brick; }
  BrickType brickType() const override { return volume_.type; }
  render::BrickView brick(int64_t t, const Vec3l& b) override;
  void unpin(int64_t pin) override { client_->release(int32_t(pin)); }
  const MinMaxGrid& grid(int64_t t) override;
  void valueRange(double& lo, double& hi) const override {
    lo = valueMin_;
    hi = valueMax_;
  }
  double gridBuildSeconds() const override { return grids_->seconds(); }
  int gridsBuilt() const override { return grids_->built(); }
  void prefetchStep(int64_t t) override;  // one Prefetch request over every level
  void requestMissing() override;         // one demand Prefetch request over every level
  uint64_t prefetchFailures() const { return prefetchFailures_.load(); }
  Status error() const override;  // this level's or any other level's first error
  uint64_t failureCount() const override;
  Error lastError() const override;

  dataserver::CacheClient& client() { return *client_; }

 private:
  DataServerBrickSource() = default;
  static Result<std::unique_ptr<DataServerBrickSource>> openLevel(std::shared_ptr<dataserver::CacheClient> client,
                                                                  int level, const zarr::ArrayMeta& meta,
                                                                  const StoreVolume& vol, int64_t keyBase,
                                                                  bool needRange);
  void fail(const Error& e);
  template <class Fn>
  void forLevelsCoarseFirst(Fn&& fn) {
    for (size_t k = levels_.size(); k-- > 0;) fn(*levels_[k]);
    fn(*this);
  }

  std::shared_ptr<dataserver::CacheClient> client_;
  int level_ = 0;
  int64_t keyBase_ = 0;
  std::vector<std::unique_ptr<DataServerBrickSource>> levels_;  // 1, 2, … (level 0 is this)
  StoreVolume volume_;
  std::optional<BrickAssembler> assembler_;
  std::unique_ptr<render::GridCache> grids_;
  std::vector<uint8_t> failedBrick_;  // what a brick that could not be loaded reads as
  double valueMin_ = 0.0, valueMax_ = -1.0;
  std::atomic<uint64_t> failures_{0};
  std::atomic<uint64_t> prefetchFailures_{0};
  std::mutex missingMutex_;
  std::unordered_set<int64_t> missing_;  // keys residentOnly missed, not requested yet
  mutable std::mutex errorMutex_;
  std::optional<Error> error_, last_;
};

}  // namespace brickray::worker
