#include "dataserver/vdb_source.h"

#include <openvdb/openvdb.h>

#include <mutex>

namespace brickray::ingest {

namespace {

template <class GridT>
class VdbSlabs final : public SlabSource {
 public:
  VdbSlabs(std::string name, typename GridT::Ptr grid, openvdb::CoordBBox box, VolumeInfo info)
      : name_(std::move(name)), grid_(std::move(grid)), box_(box), info_(std::move(info)) {}
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return name_; }
  Status readSlices(int64_t, int64_t z0, int64_t n, void* out) override {
    using V = typename GridT::ValueType;
    auto acc = grid_->getConstAccessor();
    const openvdb::Coord lo = box_.min();
    const Vec3l& d = info_.dims;
    V* dst = static_cast<V*>(out);
    for (int64_t z = 0; z < n; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x)
          dst[size_t(x + d.x * (y + d.y * z))] =
              acc.getValue(openvdb::Coord(lo.x() + int(x), lo.y() + int(y), lo.z() + int(z0 + z)));
    return okStatus();
  }

 private:
  std::string name_;
  typename GridT::Ptr grid_;
  openvdb::CoordBBox box_;
  VolumeInfo info_;
};

template <class GridT>
Result<std::unique_ptr<SlabSource>> makeSource(const std::string& path, const std::string& label,
                                               typename GridT::Ptr grid, VoxelType type) {
  const openvdb::CoordBBox box = grid->evalActiveVoxelBoundingBox();
  if (box.empty()) return invalidArgument(label + ": the grid has no active voxels");
  const openvdb::math::Transform& xf = grid->transform();
  if (!xf.isLinear()) return invalidArgument(label + ": only linear transforms are supported");
  VolumeInfo info;
  const openvdb::Coord ext = box.dim();
  info.dims = {ext.x(), ext.y(), ext.z()};
  info.sourceType = type;
  info.sourcePath = path;
  const openvdb::Vec3d o = xf.indexToWorld(box.min());
  info.origin = {o.x(), o.y(), o.z()};
  const openvdb::Vec3d ex = xf.indexToWorld(box.min().offsetBy(1, 0, 0)) - o;
  const openvdb::Vec3d ey = xf.indexToWorld(box.min().offsetBy(0, 1, 0)) - o;
  const openvdb::Vec3d ez = xf.indexToWorld(box.min().offsetBy(0, 0, 1)) - o;
  info.axes = Mat3d::fromColumns({ex.x(), ex.y(), ex.z()}, {ey.x(), ey.y(), ey.z()}, {ez.x(), ez.y(), ez.z()});
  return std::unique_ptr<SlabSource>(new VdbSlabs<GridT>(label, std::move(grid), box, std::move(info)));
}

}  // namespace

Result<std::unique_ptr<SlabSource>> vdbSource(const std::string& path, const std::string& gridName) {
  static std::once_flag init;
  std::call_once(init, [] { openvdb::initialize(); });
  try {
    openvdb::io::File file(path);
    file.open();
    // The grids (their metadata only), in the file's name order; the default is the first float
    // grid, else the first double grid.
    openvdb::GridPtrVec metaList;
    for (auto it = file.beginName(); it != file.endName(); ++it) metaList.push_back(file.readGridMetadata(it.gridName()));
    const openvdb::GridPtrVec* metas = &metaList;
    std::string names, pick;
    bool picked = false;  // grid names may be empty
    for (const auto& m : *metas) {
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
      for (const auto& m : *metas)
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
    const std::string label = path + (base->getName().empty() ? std::string() : ":" + base->getName());
    if (auto f = openvdb::gridPtrCast<openvdb::FloatGrid>(base))
      return makeSource<openvdb::FloatGrid>(path, label, f, VoxelType::kFloat32);
    return makeSource<openvdb::DoubleGrid>(path, label, openvdb::gridPtrCast<openvdb::DoubleGrid>(base),
                                           VoxelType::kFloat64);
  } catch (const std::exception& e) {
    return invalidArgument("cannot read OpenVDB file '" + path + "': " + e.what());
  }
}

}  // namespace brickray::ingest
