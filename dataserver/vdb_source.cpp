#include "dataserver/vdb_source.h"

#include "common/vdb_volume.h"

namespace brickray::ingest {

namespace {

// The box of the grid's active voxels, slice by slice in the grid's own type.
class VdbSlabs final : public SlabSource {
 public:
  explicit VdbSlabs(std::shared_ptr<const VdbVolume> v) : v_(std::move(v)) {}
  const VolumeInfo& info() const override { return v_->info(); }
  std::string name() const override { return v_->label(); }
  Status readSlices(int64_t, int64_t z0, int64_t n, void* out) override {
    v_->readSlices(z0, n, out);
    return okStatus();
  }
  std::optional<double> background() const override { return v_->backgroundExact(); }

 private:
  std::shared_ptr<const VdbVolume> v_;
};

}  // namespace

Result<std::unique_ptr<SlabSource>> vdbSource(const std::string& path, const std::string& gridName) {
  auto v = VdbVolume::open(path, gridName);
  if (!v) return v.error();
  return std::unique_ptr<SlabSource>(new VdbSlabs(std::move(v).value()));
}

}  // namespace brickray::ingest
