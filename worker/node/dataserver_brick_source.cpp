#include "worker/node/dataserver_brick_source.h"

#include <cstring>
#include <limits>

namespace brickray::worker {

Result<std::unique_ptr<DataServerBrickSource>> DataServerBrickSource::connect(const std::string& socket) {
  auto client = dataserver::CacheClient::connect(socket);
  if (!client) return client.error();
  const std::string where = (*client)->storePath() + " (served by the DataServer at " + socket + ")";
  auto meta = zarr::parseArrayMeta((*client)->metaJson(), where);
  if (!meta) return meta.error();
  auto vol = describeStore(*meta, (*client)->storePath());
  if (!vol) return vol.error();
  std::unique_ptr<DataServerBrickSource> s(new DataServerBrickSource());
  s->client_ = std::move(client).value();
  s->volume_ = *vol;
  s->assembler_.emplace(*meta, *vol);
  if (uint64_t(s->assembler_->keys()) != uint64_t(s->client_->segment().keys()) ||
      s->assembler_->brickBytes() != s->client_->segment().header().brickBytes)
    return failedPrecondition("the DataServer at " + socket + ": its shared-memory segment does not match its store");
  s->grids_ = std::make_unique<render::GridCache>(vol->info.timesteps);
  s->failedBrick_.assign(s->assembler_->brickBytes(), 0);
  if (vol->type == BrickType::kFloat32) {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (size_t i = 0; i < s->failedBrick_.size() / 4; ++i) std::memcpy(s->failedBrick_.data() + i * 4, &nan, 4);
  }
  s->valueMin_ = vol->valueMin;
  s->valueMax_ = vol->valueMax;
  if (!vol->haveRange) {
    valueRangeFromGrids(*s, s->valueMin_, s->valueMax_);
    if (auto st = s->error(); !st) return st.error();
  }
  return s;
}

void DataServerBrickSource::fail(const Error& e) {
  std::lock_guard<std::mutex> lock(errorMutex_);
  ++failures_;
  last_ = e;
  if (!error_) error_ = e;
}

Error DataServerBrickSource::lastError() const {
  std::lock_guard<std::mutex> lock(errorMutex_);
  return last_ ? *last_ : Error{ErrorCode::kOk, ""};
}

Status DataServerBrickSource::error() const {
  std::lock_guard<std::mutex> lock(errorMutex_);
  if (error_) return *error_;
  return okStatus();
}

render::BrickView DataServerBrickSource::brick(int64_t t, const Vec3l& b) {
  const int64_t B = volume_.brick, E = B + 1;
  render::BrickView v;
  v.strideY = E;
  v.strideZ = E * E;
  v.firstVoxel = {b.x * B, b.y * B, b.z * B};
  auto slot = client_->acquire(assembler_->key(t, b));
  if (!slot) {
    fail(slot.error());
    v.voxels = failedBrick_.data();
    return v;
  }
  v.voxels = client_->data(*slot);
  v.pinOwner = this;
  v.pin = *slot;
  return v;
}

const MinMaxGrid& DataServerBrickSource::grid(int64_t t) {
  return grids_->get(t, [&](int64_t step, MinMaxGrid& grid) {
    bool computed = false;
    auto bytes = client_->grid(step, computed);
    if (!bytes) {
      fail(bytes.error());
      return false;
    }
    auto g = MinMaxGrid::deserialize(*bytes, "the grid of time step " + std::to_string(step) + " from the DataServer");
    if (!g) {
      fail(g.error());
      return false;
    }
    grid = std::move(g).value();
    return false;  // made by the DataServer, not by this process
  });
}

}  // namespace brickray::worker
