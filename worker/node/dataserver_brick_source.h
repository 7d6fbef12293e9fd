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
#include <vector>

#include "common/brick.h"
#include "dataserver/cache_client.h"
#include "worker/render/brick_source.h"

namespace brickray::worker {

class DataServerBrickSource final : public render::BrickSource {
 public:
  // Attaches to the DataServer listening on `socket`.
  static Result<std::unique_ptr<DataServerBrickSource>> connect(const std::string& socket);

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
  Status error() const override;
  uint64_t failureCount() const override { return failures_.load(); }
  Error lastError() const override;

  dataserver::CacheClient& client() { return *client_; }

 private:
  DataServerBrickSource() = default;
  void fail(const Error& e);

  std::unique_ptr<dataserver::CacheClient> client_;
  StoreVolume volume_;
  std::optional<BrickAssembler> assembler_;
  std::unique_ptr<render::GridCache> grids_;
  std::vector<uint8_t> failedBrick_;  // what a brick that could not be loaded reads as
  double valueMin_ = 0.0, valueMax_ = -1.0;
  std::atomic<uint64_t> failures_{0};
  mutable std::mutex errorMutex_;
  std::optional<Error> error_, last_;
};

}  // namespace brickray::worker
