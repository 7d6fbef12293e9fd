// A 3-D array stored in blocks of 8³ elements, where a block whose elements are all equal holds
// that one value: memory follows the blocks that vary, not the box. The leaf level of a
// min/max grid and the value selector's leaf distances use it, so a sparse volume in a huge
// box (an OpenVDB grid read in place) holds only the blocks around its active voxels (plus a
// pointer per block), while a dense one holds what a plain array would. A block holds
// min(8, dims) elements per axis, so an array smaller than a block along an axis wastes none.
//
// Reading an element is two loads (the block's pointer, the element) and no branch: a uniform
// block points at a shared block of its value. Blocks are set once (fillBlocks, or block by
// block before the array is shared) and read-only after.
#pragma once

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <vector>

#include "common/vec.h"

namespace brickray {

template <class T>
class BlockedArray {
 public:
  static constexpr int kShift = 3;
  static constexpr int64_t kEdge = int64_t(1) << kShift;
  static constexpr int64_t kElements = kEdge * kEdge * kEdge;

  BlockedArray() = default;
  // Every element `fill`.
  BlockedArray(const Vec3l& dims, T fill)
      : dims_(dims),
        blockDims_{(dims.x + kEdge - 1) >> kShift, (dims.y + kEdge - 1) >> kShift, (dims.z + kEdge - 1) >> kShift},
        ex_(std::min(kEdge, dims.x)), exy_(ex_ * std::min(kEdge, dims.y)), blockSize_(exy_ * std::min(kEdge, dims.z)) {
    const size_t n = size_t(blockCount());
    owned_.resize(n);
    table_.assign(n, sharedBlock(fill));
  }
  BlockedArray(const BlockedArray& o) { *this = o; }
  BlockedArray& operator=(const BlockedArray& o) {
    if (this == &o) return *this;
    dims_ = o.dims_;
    blockDims_ = o.blockDims_;
    ex_ = o.ex_;
    exy_ = o.exy_;
    blockSize_ = o.blockSize_;
    shared_.clear();
    table_.assign(o.table_.size(), nullptr);
    owned_.clear();
    owned_.resize(o.owned_.size());
    for (size_t b = 0; b < table_.size(); ++b) {
      if (o.owned_[b]) {
        owned_[b].reset(new T[size_t(blockSize_)]);
        std::copy_n(o.owned_[b].get(), blockSize_, owned_[b].get());
        table_[b] = owned_[b].get();
      } else {
        table_[b] = sharedBlock(o.table_[b][0]);
      }
    }
    return *this;
  }
  // Moves keep every block's storage (the containers' buffers and nodes move with them).
  BlockedArray(BlockedArray&&) = default;
  BlockedArray& operator=(BlockedArray&&) = default;

  const Vec3l& dims() const { return dims_; }
  const Vec3l& blockDims() const { return blockDims_; }
  int64_t blockCount() const { return blockDims_.x * blockDims_.y * blockDims_.z; }

  T operator()(const Vec3l& p) const { return (*this)(p.x, p.y, p.z); }
  // The block holding element (x, y, z) and its strides: element (x, y, z) of it is
  // block[(x & 7) + strideY·(y & 7) + strideZ·(z & 7)] (for a walk that stays in one block).
  struct BlockRef {
    const T* values;
    int64_t strideY, strideZ;
    T operator()(const Vec3l& p) const {
      return values[(p.x & (kEdge - 1)) + strideY * (p.y & (kEdge - 1)) + strideZ * (p.z & (kEdge - 1))];
    }
  };
  BlockRef blockOf(const Vec3l& p) const {
    return {table_[size_t((p.x >> kShift) + blockDims_.x * ((p.y >> kShift) + blockDims_.y * (p.z >> kShift)))], ex_,
            exy_};
  }
  T operator()(int64_t x, int64_t y, int64_t z) const {
    const T* b = table_[size_t((x >> kShift) + blockDims_.x * ((y >> kShift) + blockDims_.y * (z >> kShift)))];
    return b[(x & (kEdge - 1)) + ex_ * (y & (kEdge - 1)) + exy_ * (z & (kEdge - 1))];
  }

  int64_t blockIndex(const Vec3l& bc) const { return bc.x + blockDims_.x * (bc.y + blockDims_.y * bc.z); }
  Vec3l blockCoord(int64_t b) const {
    return {b % blockDims_.x, (b / blockDims_.x) % blockDims_.y, b / (blockDims_.x * blockDims_.y)};
  }
  // Elements of block bc inside the array along each axis (8, or fewer at the far edge).
  Vec3l blockExtent(const Vec3l& bc) const {
    return {std::min(kEdge, dims_.x - (bc.x << kShift)), std::min(kEdge, dims_.y - (bc.y << kShift)),
            std::min(kEdge, dims_.z - (bc.z << kShift))};
  }
  // True when block b holds one value (then uniformValue(b)).
  bool uniform(int64_t b) const { return !owned_[size_t(b)]; }
  T uniformValue(int64_t b) const { return table_[size_t(b)][0]; }
  // Element (ix, iy, iz) of block b (each in [0, blockExtent)).
  T inBlock(int64_t b, int64_t ix, int64_t iy, int64_t iz) const { return table_[size_t(b)][ix + ex_ * iy + exy_ * iz]; }
  // The index of an element in the 8³ layout fillBlocks hands out (x fastest).
  static int inner(int64_t x, int64_t y, int64_t z) {
    return int((x & (kEdge - 1)) + kEdge * ((y & (kEdge - 1)) + kEdge * (z & (kEdge - 1))));
  }

  // Sets every block from fn(blockCoord, out) writing its 8³ values at inner(x, y, z) (only
  // those inside the array are read), in parallel (oneTBB, in an isolated region): fn must be
  // safe to call concurrently.
  template <class Fn>
  void fillBlocks(Fn&& fn) {
    const int64_t n = blockCount();
    std::vector<uint8_t> same(size_t(n), 0);
    std::vector<T> first(static_cast<size_t>(n));
    // Isolated: callers build lazily from render tasks (under call_once or a cache's lock),
    // and a thread waiting here must not pick up another tile task that would re-enter them.
    tbb::this_task_arena::isolate([&] {
      tbb::parallel_for(int64_t(0), n, [&](int64_t b) {
        T values[kElements];
        fn(blockCoord(b), values);
        same[size_t(b)] = own(b, values);
        first[size_t(b)] = values[0];
      });
    });
    for (int64_t b = 0; b < n; ++b)
      if (same[size_t(b)]) table_[size_t(b)] = sharedBlock(first[size_t(b)]);
    pruneShared();
  }
  // Sets block b from 8³ values (as fillBlocks). Not thread-safe.
  void setBlock(int64_t b, const T* values) {
    if (own(b, values)) table_[size_t(b)] = sharedBlock(values[0]);
    pruneShared();
  }

  // Bytes held: a table entry per block, the blocks of their own and the shared ones.
  size_t bytes() const {
    size_t n = table_.size() * (sizeof(const T*) + sizeof(std::unique_ptr<T[]>));
    n += size_t(ownedBlocks() + int64_t(shared_.size())) * size_t(blockSize_) * sizeof(T);
    return n;
  }
  int64_t ownedBlocks() const {
    int64_t n = 0;
    for (const auto& o : owned_) n += o != nullptr;
    return n;
  }

 private:
  // Block b's storage from 8³ values: a block of its own (true: they are all equal inside the
  // array, and the caller points b at the shared block of values[0]). Elements of an edge
  // block beyond the array's edge are stored as values[0].
  bool own(int64_t b, const T* values) {
    const Vec3l e = blockExtent(blockCoord(b));
    const T v0 = values[0];
    bool same = true;
    for (int64_t z = 0; z < e.z && same; ++z)
      for (int64_t y = 0; y < e.y && same; ++y)
        for (int64_t x = 0; x < e.x && same; ++x) same = values[inner(x, y, z)] == v0;
    if (same) {
      owned_[size_t(b)].reset();
      return true;
    }
    owned_[size_t(b)].reset(new T[size_t(blockSize_)]);
    T* out = owned_[size_t(b)].get();
    const int64_t ey = exy_ / ex_, ez = blockSize_ / exy_;
    for (int64_t z = 0; z < ez; ++z)
      for (int64_t y = 0; y < ey; ++y)
        for (int64_t x = 0; x < ex_; ++x)
          *out++ = x < e.x && y < e.y && z < e.z ? values[inner(x, y, z)] : v0;
    table_[size_t(b)] = owned_[size_t(b)].get();
    return false;
  }
  // Drops the shared blocks no block points at any more.
  void pruneShared() {
    std::vector<const T*> used;
    for (size_t b = 0; b < table_.size(); ++b)
      if (!owned_[b] && (used.empty() || used.back() != table_[b])) used.push_back(table_[b]);
    std::sort(used.begin(), used.end());
    for (auto it = shared_.begin(); it != shared_.end();) {
      if (std::binary_search(used.begin(), used.end(), static_cast<const T*>(it->second.get())))
        ++it;
      else
        it = shared_.erase(it);
    }
  }
  const T* sharedBlock(T v) {
    auto& s = shared_[v];
    if (!s) {
      s.reset(new T[size_t(blockSize_)]);
      std::fill_n(s.get(), blockSize_, v);
    }
    return s.get();
  }

  Vec3l dims_{0, 0, 0}, blockDims_{0, 0, 0};
  // A block's layout: min(8, dims) elements per axis (every block of a small array fits it
  // exactly), x fastest.
  int64_t ex_ = 0, exy_ = 0, blockSize_ = 0;
  std::vector<const T*> table_;
  std::vector<std::unique_ptr<T[]>> owned_;
  std::map<T, std::unique_ptr<T[]>> shared_;  // uniform blocks, by value
};

}  // namespace brickray
