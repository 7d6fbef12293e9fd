#include "worker/render/vdb_brick_source.h"

#include <chrono>
#include <algorithm>
#include <cstring>

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "common/memory.h"

namespace brickray::render {

Result<std::unique_ptr<VdbBrickSource>> VdbBrickSource::open(const std::string& path, const std::string& grid,
                                                             int64_t brickCells) {
  auto v = VdbVolume::open(path, grid);
  if (!v) return v.error();
  auto s = std::unique_ptr<VdbBrickSource>(new VdbBrickSource);
  s->volume_ = std::move(v).value();
  s->brickCells_ = brickCells;
  const Vec3l& d = s->volume_->info().dims;
  auto bricks = [brickCells](int64_t n) { return std::max<int64_t>((std::max<int64_t>(n - 1, 1) + brickCells - 1) / brickCells, 1); };
  s->brickDims_ = {bricks(d.x), bricks(d.y), bricks(d.z)};
  s->groupDims_ = {(s->brickDims_.x + 7) / 8, (s->brickDims_.y + 7) / 8, (s->brickDims_.z + 7) / 8};
  const uint64_t groups = uint64_t(s->groupDims_.x * s->groupDims_.y * s->groupDims_.z);
  // What stays dense over the box: a pointer per 8³ bricks, and per level-1 node of the
  // min/max grid (8³ leaves of 8³ cells) its block pointers and upper-level ranges (≤ 64 bytes).
  auto nodes = [](int64_t n) { return (std::max<int64_t>(1, (n - 1) / MinMaxGrid::kLeafCells) + 7) / 8; };
  const uint64_t nodeCount = uint64_t(nodes(d.x)) * uint64_t(nodes(d.y)) * uint64_t(nodes(d.z));
  if (auto st = checkAllocatable(groups * sizeof(void*) + nodeCount * 64,
                                 s->volume_->label() + ": the brick table and min/max grid nodes over its " +
                                     std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z) + " box");
      !st)
    return st.error();
  // The grid build (on first use) holds, per grid leaf meeting a leaf node or tile, its key,
  // coordinates and range, and 8³ leaf ranges per level-1 node they fall in: refused here,
  // from an upper bound over the tree's nodes, rather than failing in the middle of a frame.
  uint64_t leafRefs = 0, nodeRefs = 0;
  MinMaxGrid::Builder geometry(d);  // leaf geometry only (no leaf is set)
  s->volume_->forEachNonBackground([&](const Vec3l& first, const Vec3l& last) {
    uint64_t l = 1, n = 1;
    for (int a = 0; a < 3; ++a) {
      int64_t l0, l1;
      geometry.leavesMeeting(a, first[a], last[a], l0, l1);
      l *= uint64_t(l1 - l0 + 1);
      n *= uint64_t((l1 >> 3) - (l0 >> 3) + 1);
    }
    leafRefs += l;
    nodeRefs += n;
  });
  const uint64_t buildBytes = leafRefs * (sizeof(int64_t) + sizeof(Vec3l) + sizeof(MinMaxGrid::LeafRange)) +
                              std::min(nodeRefs, nodeCount) * 512 * (sizeof(MinMaxGrid::LeafRange) + 2);
  if (auto st = checkAllocatable(buildBytes, s->volume_->label() + ": the min/max grid of its " +
                                                 std::to_string(s->volume_->leafNodes()) + " leaf nodes and tiles");
      !st)
    return st.error();
  s->groups_.reset(size_t(groups));
  return s;
}

void VdbBrickSource::buildGrid() {
  // The min/max grid from the tree: every leaf holds the background except those meeting a
  // VDB leaf node or a tile of another value, whose exact ranges are read from the tree (the
  // grid ingest builds from the same voxels, bit for bit). Time follows those leaves, not the box.
  const auto start = std::chrono::steady_clock::now();
  const Vec3l& d = volume_->info().dims;
  MinMaxGrid::Builder builder(d);
  const Vec3l L = builder.leafDims();  // open() refused a tree whose build cannot be allocated
  MinMaxGrid::LeafRange background;
  background.add(volume_->background());
  builder.setAll(background);
  // The leaves meeting a leaf node or tile, each once (sorted row-major keys).
  std::vector<int64_t> keys;
  volume_->forEachNonBackground([&](const Vec3l& first, const Vec3l& last) {
    int64_t l0[3], l1[3];
    for (int a = 0; a < 3; ++a) builder.leavesMeeting(a, first[a], last[a], l0[a], l1[a]);
    for (int64_t z = l0[2]; z <= l1[2]; ++z)
      for (int64_t y = l0[1]; y <= l1[1]; ++y)
        for (int64_t x = l0[0]; x <= l1[0]; ++x) keys.push_back(x + L.x * (y + L.y * z));
  });
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  std::vector<Vec3l> leaves(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) leaves[i] = {keys[i] % L.x, (keys[i] / L.x) % L.y, keys[i] / (L.x * L.y)};
  keys = {};
  std::vector<MinMaxGrid::LeafRange> ranges(leaves.size());
  tbb::parallel_for(size_t(0), leaves.size(), [&](size_t i) {
    Vec3l first, last;
    builder.leafVoxels(leaves[i], first, last);
    const Vec3l n{last.x - first.x + 1, last.y - first.y + 1, last.z - first.z + 1};
    std::vector<float> v(size_t(n.x * n.y * n.z));
    volume_->readFloat(first, n, v.data());
    for (float x : v) ranges[i].add(x);
  });
  for (size_t i = 0; i < leaves.size(); ++i) builder.setLeaf(leaves[i], ranges[i]);
  grid_ = builder.finish();
  exactLeaves_ = int64_t(leaves.size());
  gridSeconds_ = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (grid_.valueMin() <= grid_.valueMax()) {
    valueMin_ = grid_.valueMin();
    valueMax_ = grid_.valueMax();
  }
}

void VdbBrickSource::ensureGrid() const {
  auto* self = const_cast<VdbBrickSource*>(this);
  std::call_once(self->gridOnce_, [self] {
    // grid() is called from render tasks: isolated, this thread cannot pick up another tile
    // task while the build's parallel loop runs and re-enter call_once.
    tbb::this_task_arena::isolate([self] { self->buildGrid(); });
  });
}

const MinMaxGrid& VdbBrickSource::grid(int64_t) {
  ensureGrid();
  return grid_;
}

void VdbBrickSource::valueRange(double& lo, double& hi) const {
  ensureGrid();
  lo = valueMin_;
  hi = valueMax_;
}

BrickView VdbBrickSource::brick(int64_t, const Vec3l& b) {
  Slot& slot = this->slot(b);
  const Vec3l first{b.x * brickCells_, b.y * brickCells_, b.z * brickCells_};
  std::call_once(slot.once, [&] {
    const Vec3l& d = volume_->info().dims;
    const Vec3l n{std::min(brickCells_ + 1, d.x - first.x), std::min(brickCells_ + 1, d.y - first.y),
                  std::min(brickCells_ + 1, d.z - first.z)};
    std::unique_ptr<float[]> voxels(new float[size_t(n.x * n.y * n.z)]);
    volume_->readFloat(first, n, voxels.get());
    const size_t count = size_t(n.x * n.y * n.z);
    uint32_t bits0;
    std::memcpy(&bits0, &voxels[0], 4);
    bool uniform = true;
    for (size_t i = 1; i < count && uniform; ++i) uniform = std::memcmp(&voxels[i], &voxels[0], 4) == 0;
    std::lock_guard<std::mutex> lock(mutex_);
    slot.n = n;
    if (uniform) {
      auto& row = uniformRows_[bits0];
      if (!row) {
        row.reset(new float[size_t(brickCells_ + 1)]);
        for (int64_t i = 0; i <= brickCells_; ++i) row[size_t(i)] = voxels[0];
        bytes_ += uint64_t(brickCells_ + 1) * sizeof(float);
      }
      slot.voxels = row.get();
      slot.uniform = true;
      ++uniform_;
    } else {
      slot.voxels = voxels.get();
      bytes_ += count * sizeof(float);
      buffers_.push_back(std::move(voxels));
    }
    ++made_;
  });
  BrickView v;
  v.voxels = slot.voxels;
  v.strideY = slot.uniform ? 0 : slot.n.x;
  v.strideZ = slot.uniform ? 0 : slot.n.x * slot.n.y;
  v.firstVoxel = first;
  return v;
}

}  // namespace brickray::render
