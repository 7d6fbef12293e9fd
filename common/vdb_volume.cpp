#include "common/vdb_volume.h"

#include <openvdb/openvdb.h>

#include <algorithm>
#include <cstring>
#include <mutex>

namespace brickray {

bool isVdbFileName(const std::string& path) {
  return path.size() > 4 && (path.compare(path.size() - 4, 4, ".vdb") == 0 || path.compare(path.size() - 4, 4, ".VDB") == 0);
}

struct VdbVolume::Impl {
  openvdb::FloatGrid::Ptr f;
  openvdb::DoubleGrid::Ptr d;
  openvdb::Coord lo;  // the box's first voxel in VDB index space
  // fn(grid) on the grid, whichever its type.
  template <class Fn>
  void visit(Fn&& fn) const {
    if (f) fn(*f);
    else fn(*d);
  }
};

VdbVolume::~VdbVolume() = default;

namespace {

// Box voxels [lo, lo + n) of a grid whose box starts at VDB voxel o, x fastest, as T.
template <class GridT, class T>
void readBox(const GridT& grid, const openvdb::Coord& o, const Vec3l& lo, const Vec3l& n, T* out) {
  auto acc = grid.getConstAccessor();
  size_t i = 0;
  for (int64_t z = 0; z < n.z; ++z)
    for (int64_t y = 0; y < n.y; ++y)
      for (int64_t x = 0; x < n.x; ++x)
        out[i++] = T(acc.getValue(openvdb::Coord(o.x() + int(lo.x + x), o.y() + int(lo.y + y), o.z() + int(lo.z + z))));
}

template <class GridT>
void placement(const GridT& grid, const openvdb::CoordBBox& box, VolumeInfo& info) {
  const openvdb::math::Transform& xf = grid.transform();
  const openvdb::Coord ext = box.dim();
  info.dims = {ext.x(), ext.y(), ext.z()};
  const openvdb::Vec3d o = xf.indexToWorld(box.min());
  info.origin = {o.x(), o.y(), o.z()};
  const openvdb::Vec3d ex = xf.indexToWorld(box.min().offsetBy(1, 0, 0)) - o;
  const openvdb::Vec3d ey = xf.indexToWorld(box.min().offsetBy(0, 1, 0)) - o;
  const openvdb::Vec3d ez = xf.indexToWorld(box.min().offsetBy(0, 0, 1)) - o;
  info.axes = Mat3d::fromColumns({ex.x(), ex.y(), ex.z()}, {ey.x(), ey.y(), ey.z()}, {ez.x(), ez.y(), ez.z()});
}

}  // namespace

Result<std::shared_ptr<const VdbVolume>> VdbVolume::open(const std::string& path, const std::string& gridName) {
  static std::once_flag init;
  std::call_once(init, [] { openvdb::initialize(); });
  try {
    openvdb::io::File file(path);
    file.open();
    // The grids (their metadata only), in the file's name order.
    openvdb::GridPtrVec metas;
    for (auto it = file.beginName(); it != file.endName(); ++it) metas.push_back(file.readGridMetadata(it.gridName()));
    std::string names, pick;
    bool picked = false;  // grid names may be empty
    for (const auto& m : metas) {
      names += (names.empty() ? "" : ", ") + (m->getName().empty() ? std::string("(unnamed)") : m->getName());
      const bool isFloat = m->isType<openvdb::FloatGrid>(), isDouble = m->isType<openvdb::DoubleGrid>();
      if (!gridName.empty()) {
        if (m->getName() != gridName) continue;
        if (!isFloat && !isDouble)
          return invalidArgument("'" + path + "': grid '" + gridName + "' is of type " + m->valueType() +
                                 ", not float or double");
        pick = gridName;
        picked = true;
        break;
      }
      if (isFloat && !picked) {
        pick = m->getName();
        picked = true;
      }
    }
    if (!picked && gridName.empty())
      for (const auto& m : metas)
        if (m->isType<openvdb::DoubleGrid>()) {
          pick = m->getName();
          picked = true;
          break;
        }
    openvdb::GridBase::Ptr base = picked ? file.readGrid(pick) : nullptr;
    file.close();
    if (!base)
      return invalidArgument("'" + path + "': " + (gridName.empty() ? std::string("no float or double grid")
                                                                    : "no grid named '" + gridName + "'") +
                             " (grids: " + (names.empty() ? "none" : names) + ")");
    auto v = std::shared_ptr<VdbVolume>(new VdbVolume);
    v->impl_ = std::make_unique<Impl>();
    v->label_ = path + (base->getName().empty() ? std::string() : ":" + base->getName());
    if (!base->transform().isLinear()) return invalidArgument(v->label_ + ": only linear transforms are supported");
    if (auto f = openvdb::gridPtrCast<openvdb::FloatGrid>(base)) {
      v->impl_->f = f;
      v->info_.sourceType = VoxelType::kFloat32;
    } else {
      v->impl_->d = openvdb::gridPtrCast<openvdb::DoubleGrid>(base);
      v->info_.sourceType = VoxelType::kFloat64;
    }
    openvdb::CoordBBox box;
    v->impl_->visit([&](const auto& grid) {
      box = grid.evalActiveVoxelBoundingBox();
      v->background_ = float(grid.background());
      v->backgroundExact_ = double(grid.background());
      v->activeVoxels_ = int64_t(grid.activeVoxelCount());
      v->leafNodes_ = int64_t(grid.tree().leafCount());
      v->treeBytes_ = uint64_t(grid.memUsage());
      if (!box.empty()) placement(grid, box, v->info_);
    });
    if (box.empty()) return invalidArgument(v->label_ + ": the grid has no active voxels");
    v->impl_->lo = box.min();
    v->info_.sourcePath = path;
    return std::shared_ptr<const VdbVolume>(std::move(v));
  } catch (const std::exception& e) {
    return invalidArgument("cannot read OpenVDB file '" + path + "': " + e.what());
  }
}

void VdbVolume::readFloat(const Vec3l& lo, const Vec3l& n, float* out) const {
  impl_->visit([&](const auto& grid) { readBox(grid, impl_->lo, lo, n, out); });
}

void VdbVolume::forEachNonBackground(const std::function<void(const Vec3l&, const Vec3l&)>& fn) const {
  const openvdb::Coord o = impl_->lo;
  const Vec3l& d = info_.dims;
  auto clipped = [&](const openvdb::CoordBBox& b) {
    Vec3l first{int64_t(b.min().x()) - o.x(), int64_t(b.min().y()) - o.y(), int64_t(b.min().z()) - o.z()};
    Vec3l last{int64_t(b.max().x()) - o.x(), int64_t(b.max().y()) - o.y(), int64_t(b.max().z()) - o.z()};
    for (int a = 0; a < 3; ++a) {
      first[a] = std::max<int64_t>(first[a], 0);
      last[a] = std::min<int64_t>(last[a], d[a] - 1);
      if (first[a] > last[a]) return;
    }
    fn(first, last);
  };
  auto walk = [&](const auto& grid) {
    const auto bg = grid.background();
    for (auto it = grid.tree().cbeginLeaf(); it; ++it) clipped(it->getNodeBoundingBox());
    for (auto it = grid.tree().cbeginValueAll(); it; ++it) {
      if (it.isVoxelValue()) continue;  // inside a leaf: covered above
      const auto v = *it;
      if (std::memcmp(&v, &bg, sizeof v) == 0) continue;
      openvdb::CoordBBox b;
      it.getBoundingBox(b);
      clipped(b);
    }
  };
  impl_->visit(walk);
}

void VdbVolume::readSlices(int64_t z0, int64_t n, void* out) const {
  const Vec3l& d = info_.dims;
  if (impl_->f) readBox(*impl_->f, impl_->lo, {0, 0, z0}, {d.x, d.y, n}, static_cast<float*>(out));
  else readBox(*impl_->d, impl_->lo, {0, 0, z0}, {d.x, d.y, n}, static_cast<double*>(out));
}

}  // namespace brickray
