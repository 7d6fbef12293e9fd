#include "worker/render/store_brick_source.h"

#include <cmath>
#include <cstring>
#include <limits>

namespace brickray::render {

Result<std::unique_ptr<StoreBrickSource>> StoreBrickSource::open(const std::string& path) {
  auto ms = zarr::openMultiscale(path);
  if (!ms) return ms.error();
  auto vols = describeLevels(*ms);
  if (!vols) return vols.error();
  auto s = openLevel(ms->levels[0], (*vols)[0], true);
  if (!s) return s.error();
  for (size_t k = 1; k < ms->levels.size(); ++k) {
    auto l = openLevel(ms->levels[k], (*vols)[k], false);
    if (!l) return l.error();
    (*s)->levels_.push_back(std::move(l).value());
  }
  return s;
}

int64_t StoreBrickSource::chunksDecoded() const {
  int64_t n = chunksDecoded_.load();
  for (const auto& l : levels_) n += l->chunksDecoded();
  return n;
}

Result<std::unique_ptr<StoreBrickSource>> StoreBrickSource::openLevel(const zarr::LevelRef& level, const StoreVolume& v,
                                                                      bool needRange) {
  const std::string& path = level.path;
  auto reader = zarr::ArrayReader::open(path);
  if (!reader) return reader.error();
  const StoreVolume* vol = &v;
  std::unique_ptr<StoreBrickSource> s(new StoreBrickSource());
  s->volume_ = *vol;
  s->layout_ = vol->layout;
  s->brick_ = vol->brick;
  s->type_ = vol->type;
  s->info_ = vol->info;
  s->valueMin_ = vol->valueMin;
  s->valueMax_ = vol->valueMax;
  s->assembler_.emplace(reader->meta(), *vol);
  s->reader_.emplace(std::move(reader).value());
  s->grids_ = std::make_unique<GridCache>(vol->layout.timesteps);
  // Another tool's store: level 0's range from every time step's grid (coarser levels' ranges
  // serve nothing: transfer functions span level 0's).
  if (!vol->haveRange && needRange) {
    valueRangeFromGrids(*s, s->valueMin_, s->valueMax_);
    if (auto st = s->error(); !st) return st.error();
  }
  return s;
}

void StoreBrickSource::fail(const Error& e) {
  std::lock_guard<std::mutex> lock(errorMutex_);
  if (!error_) error_ = e;
}

Status StoreBrickSource::error() const {
  {
    std::lock_guard<std::mutex> lock(errorMutex_);
    if (error_) return *error_;
  }
  for (const auto& l : levels_)
    if (auto st = l->error(); !st) return st;
  return okStatus();
}

StoreBrickSource::Brick* StoreBrickSource::get(int64_t key) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto& p = bricks_[key];
  if (!p) p = std::make_unique<Brick>();
  return p.get();
}

StoreBrickSource::Brick* StoreBrickSource::interior(int64_t t, const Vec3l& c) {
  Brick* br = get(assembler_->key(t, c));
  std::call_once(br->interior, [&] {
    br->voxels.assign(assembler_->brickBytes() + kBrickReadSlack, 0);
    auto r = reader_->readChunk(assembler_->chunkIndex(t, c));
    if (!r) {
      fail(r.error());
      br->failed = true;
      return;
    }
    assembler_->fillInterior(t, c, r->data(), br->voxels.data());
    ++chunksDecoded_;
  });
  return br;
}

BrickView StoreBrickSource::brick(int64_t t, const Vec3l& b) {
  Brick* br = interior(t, b);
  std::call_once(br->ready, [&] {
    // The far layer from the neighbours' interiors (each decoded once, as their own bricks).
    assembler_->clearFaces(br->voxels.data());
    Vec3l n[7];
    const int k = assembler_->neighbours(b, n);
    bool failed = br->failed;
    for (int i = 0; i < k; ++i) {
      const Brick* nb = interior(t, n[i]);
      failed = failed || nb->failed;
      assembler_->copyFace(b, br->voxels.data(), n[i], nb->voxels.data());
    }
    if (failed && type_ == BrickType::kFloat32) {  // NaN voxels: no surface, no contribution
      const float nan = std::numeric_limits<float>::quiet_NaN();
      for (size_t i = 0; i < br->voxels.size() / 4; ++i) std::memcpy(br->voxels.data() + i * 4, &nan, 4);
    }
  });
  const int64_t E = brick_ + 1;
  BrickView v;
  v.voxels = br->voxels.data();
  v.strideY = E;
  v.strideZ = E * E;
  v.firstVoxel = {b.x * brick_, b.y * brick_, b.z * brick_};
  return v;
}

const MinMaxGrid& StoreBrickSource::grid(int64_t t) {
  return grids_->get(t, [&](int64_t step, MinMaxGrid& grid) {
    bool computed = false;
    auto g = storeGrid(*reader_, volume_, step, computed);
    if (g.ok())
      grid = std::move(g).value();
    else
      fail(g.error());
    return computed;
  });
}

}  // namespace brickray::render
