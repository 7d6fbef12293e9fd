#include "worker/render/vdb_brick_source.h"

#include <chrono>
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
  const uint64_t slotCount = uint64_t(s->brickDims_.x * s->brickDims_.y * s->brickDims_.z);
  if (auto st = checkAllocatable(slotCount * sizeof(Slot), s->volume_->label() + ": the brick table"); !st) return st.error();
  s->slots_.reset(new Slot[slotCount]);
  // The min/max grid is dense over the box (built on first use): refused here when its
  // leaves cannot be allocated, rather than failing in the middle of a frame.
  auto leaves = [](int64_t n) { return std::max<int64_t>(1, (n - 1) / MinMaxGrid::kLeafCells); };
  const uint64_t leafCount = uint64_t(leaves(d.x)) * uint64_t(leaves(d.y)) * uint64_t(leaves(d.z));
  if (auto st = checkAllocatable(leafCount * (sizeof(MinMaxGrid::LeafRange) + 3),
                                 s->volume_->label() + ": the min/max grid over its " + std::to_string(d.x) + "x" +
                                     std::to_string(d.y) + "x" + std::to_string(d.z) + " box");
      !st)
    return st.error();
  return s;
}

void VdbBrickSource::buildGrid() {
  // The min/max grid from the tree: every leaf holds the background except those meeting a
  // VDB leaf node or a tile of another value, whose exact ranges are read from the tree (the
  // grid ingest builds from the same voxels, bit for bit). Time follows those leaves, not the box.
  const auto start = std::chrono::steady_clock::now();
  const Vec3l& d = volume_->info().dims;
  MinMaxGrid::Builder builder(d);
  const Vec3l L = builder.leafDims();  // open() refused a box whose leaves cannot be allocated
  MinMaxGrid::LeafRange background;
  background.add(volume_->background());
  builder.setAll(background);
  std::vector<uint8_t> marked(size_t(L.x * L.y * L.z), 0);
  std::vector<Vec3l> leaves;
  volume_->forEachNonBackground([&](const Vec3l& first, const Vec3l& last) {
    int64_t l0[3], l1[3];
    for (int a = 0; a < 3; ++a) builder.leavesMeeting(a, first[a], last[a], l0[a], l1[a]);
    for (int64_t z = l0[2]; z <= l1[2]; ++z)
      for (int64_t y = l0[1]; y <= l1[1]; ++y)
        for (int64_t x = l0[0]; x <= l1[0]; ++x) {
          uint8_t& m = marked[size_t(x + L.x * (y + L.y * z))];
          if (!m) leaves.push_back({x, y, z});
          m = 1;
        }
  });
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
  Slot& slot = slots_[size_t(b.x + brickDims_.x * (b.y + brickDims_.y * b.z))];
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
