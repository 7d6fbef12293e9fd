#include "worker/render/open_source.h"

#include <filesystem>

#include "common/importer.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/store_brick_source.h"
#include "worker/render/vdb_brick_source.h"
#include "common/vdb_volume.h"

namespace brickray::render {

Result<std::unique_ptr<BrickSource>> openBrickSource(const Scene& scene) {
  std::error_code ec;
  if (std::filesystem::is_directory(scene.volumePath, ec) &&
      std::filesystem::exists(std::filesystem::path(scene.volumePath) / "zarr.json", ec)) {
    auto s = StoreBrickSource::open(scene.volumePath);
    if (!s) return s.error();
    return std::unique_ptr<BrickSource>(std::move(s).value());
  }
  // An OpenVDB grid is read in place: sparse, bricks made from its tree as rays need them.
  if (isVdbFileName(scene.volumePath)) {
    auto s = VdbBrickSource::open(scene.volumePath, scene.import.grid);
    if (!s) return s.error();
    return std::unique_ptr<BrickSource>(std::move(s).value());
  }
  auto volume = loadVolume(scene.volumePath, scene.import);
  if (!volume) return volume.error();
  return std::unique_ptr<BrickSource>(new InMemoryBrickSource(std::make_shared<const Volume>(std::move(volume).value())));
}

}  // namespace brickray::render
