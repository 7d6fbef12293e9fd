#include "worker/node/dataserver_brick_source.h"

#include <algorithm>
#include <cstring>
#include <limits>

namespace brickray::worker {

Result<std::unique_ptr<DataServerBrickSource>> DataServerBrickSource::connect(const std::string& socket) {
  auto connected = dataserver::CacheClient::connect(socket);
  if (!connected) return connected.error();
  std::shared_ptr<dataserver::CacheClient> client = std::move(connected).value();
  const std::string where = client->storePath() + " (served by the DataServer at " + socket + ")";
  std::vector<std::pair<std::string, zarr::ArrayMeta>> datasets;
  for (const auto& l : client->levels()) {
    auto meta = zarr::parseArrayMeta(l.metaJson, where + (l.name.empty() ? "" : ", level " + l.name));
    if (!meta) return meta.error();
    datasets.emplace_back(l.name, *meta);
  }
  std::vector<StoreVolume> vols;
  if (client->group()) {
    auto ms = zarr::describeMultiscale(client->storePath(), client->groupAttributesJson(), datasets);
    if (!ms) return ms.error();
    auto v = describeLevels(*ms);
    if (!v) return v.error();
    vols = std::move(v).value();
  } else {
    auto v = describeStore(datasets[0].second, client->storePath());
    if (!v) return v.error();
    vols.push_back(*v);
  }
  std::vector<std::unique_ptr<DataServerBrickSource>> levels;
  uint64_t keys = 0, brickBytes = 0;
  for (size_t k = 0; k < vols.size(); ++k) {
    auto l = openLevel(client, int(k), datasets[k].second, vols[k], client->levels()[k].keyBase, k == 0);
    if (!l) return l.error();
    keys += uint64_t((*l)->assembler_->keys());
    brickBytes = std::max<uint64_t>(brickBytes, (*l)->assembler_->brickBytes());
    levels.push_back(std::move(l).value());
  }
  if (keys != uint64_t(client->segment().keys()) || brickBytes != client->segment().header().brickBytes)
    return failedPrecondition("the DataServer at " + socket + ": its shared-memory segment does not match its store");
  std::unique_ptr<DataServerBrickSource> s = std::move(levels[0]);
  for (size_t k = 1; k < levels.size(); ++k) s->levels_.push_back(std::move(levels[k]));
  return s;
}

Result<std::unique_ptr<DataServerBrickSource>> DataServerBrickSource::openLevel(
    std::shared_ptr<dataserver::CacheClient> client, int level, const zarr::ArrayMeta& meta, const StoreVolume& vol,
    int64_t keyBase, bool needRange) {
  std::unique_ptr<DataServerBrickSource> s(new DataServerBrickSource());
  s->client_ = std::move(client);
  s->level_ = level;
  s->keyBase_ = keyBase;
  s->volume_ = vol;
  s->assembler_.emplace(meta, vol);
  s->grids_ = std::make_unique<render::GridCache>(vol.info.timesteps);
  s->failedBrick_.assign(s->assembler_->brickBytes(), 0);
  if (vol.type == BrickType::kFloat32) {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (size_t i = 0; i < s->failedBrick_.size() / 4; ++i) std::memcpy(s->failedBrick_.data() + i * 4, &nan, 4);
  }
  s->valueMin_ = vol.valueMin;
  s->valueMax_ = vol.valueMax;
  // Another tool's store: level 0's range from its grids (transfer functions span level 0's).
  if (!vol.haveRange && needRange) {
    valueRangeFromGrids(*s, s->valueMin_, s->valueMax_);
    if (auto st = s->error(); !st) return st.error();
  }
  return s;
}

void DataServerBrickSource::prefetchStep(int64_t t) {
  if (t < 0 || t >= volume_.info.timesteps) return;
  std::vector<int64_t> keys;
  // Coarse levels first: they serve most rays and are the fewest bricks.
  forLevelsCoarseFirst([&](DataServerBrickSource& l) {
    l.touches.forEachNew([&](const Vec3l& b) { keys.push_back(l.keyBase_ + l.assembler_->key(t, b)); });
  });
  if (keys.empty()) return;
  // Loading ahead is a hint: a failed request costs playback speed, never a frame, so it is
  // counted, not reported as the source's error.
  if (auto st = client_->prefetch(keys); !st) ++prefetchFailures_;
}

void DataServerBrickSource::requestMissing() {
  std::vector<int64_t> keys;
  // Coarse levels first: they serve the next pass's fallbacks.
  forLevelsCoarseFirst([&](DataServerBrickSource& l) {
    std::lock_guard<std::mutex> lock(l.missingMutex_);
    keys.insert(keys.end(), l.missing_.begin(), l.missing_.end());
    l.missing_.clear();
  });
  if (keys.empty()) return;
  // A failed request costs the exact pass a wait, never a pixel.
  if (auto st = client_->prefetch(keys, true); !st) ++prefetchFailures_;
}

uint64_t DataServerBrickSource::failureCount() const {
  uint64_t n = failures_.load();
  for (const auto& l : levels_) n += l->failureCount();
  return n;
}

void DataServerBrickSource::fail(const Error& e) {
  std::lock_guard<std::mutex> lock(errorMutex_);
  ++failures_;
  last_ = e;
  if (!error_) error_ = e;
}

Error DataServerBrickSource::lastError() const {
  {
    std::lock_guard<std::mutex> lock(errorMutex_);
    if (last_) return *last_;
  }
  for (const auto& l : levels_)
    if (Error e = l->lastError(); e.code != ErrorCode::kOk) return e;
  return Error{ErrorCode::kOk, ""};
}

Status DataServerBrickSource::error() const {
  {
    std::lock_guard<std::mutex> lock(errorMutex_);
    if (error_) return *error_;
  }
  for (const auto& l : levels_)
    if (auto st = l->error(); !st) return st;
  return okStatus();
}

render::BrickView DataServerBrickSource::brick(int64_t t, const Vec3l& b) {
  const int64_t B = volume_.brick, E = B + 1;
  render::BrickView v;
  v.strideY = E;
  v.strideZ = E * E;
  v.firstVoxel = {b.x * B, b.y * B, b.z * B};
  const int64_t key = keyBase_ + assembler_->key(t, b);
  v.voxels = failedBrick_.data();  // unless a slot is pinned below
  int32_t slot;
  if (render::residentOnly.on) {
    // Progressive frames: a brick that is not resident is asked for and read as the failed
    // brick, without an error; the renderer renders these pixels again on a coarser level.
    slot = client_->tryAcquire(key);
    if (slot < 0) {
      render::residentOnly.missed = true;
      std::lock_guard<std::mutex> lock(missingMutex_);
      missing_.insert(key);
      return v;
    }
  } else {
    auto acquired = client_->acquire(key);
    if (!acquired) {
      fail(acquired.error());
      return v;
    }
    slot = *acquired;
  }
  v.voxels = client_->data(slot);
  v.pinOwner = this;
  v.pin = slot;
  return v;
}

const MinMaxGrid& DataServerBrickSource::grid(int64_t t) {
  return grids_->get(t, [&](int64_t step, MinMaxGrid& grid) {
    bool computed = false;
    auto bytes = client_->grid(step, computed, level_);
    if (!bytes) {
      fail(bytes.error());
      return false;
    }
    auto g = MinMaxGrid::deserialize(*bytes, "the grid of time step " + std::to_string(step) +
                                                       (level_ > 0 ? " of level " + std::to_string(level_) : "") +
                                                       " from the DataServer");
    if (!g) {
      fail(g.error());
      return false;
    }
    grid = std::move(g).value();
    return false;  // made by the DataServer, not by this process
  });
}

}  // namespace brickray::worker
