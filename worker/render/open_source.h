// The brick source of a scene's volume, for the processes that read it themselves (the
// `brickray` command, studies): a store directory (zarr.json) through the store, any other
// volume (a file, procedural:...) loaded into memory.
#pragma once

#include <memory>

#include "common/error.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

Result<std::unique_ptr<BrickSource>> openBrickSource(const Scene& scene);

}  // namespace brickray::render
