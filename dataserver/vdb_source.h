// OpenVDB input for ingest: one float or double grid of a .vdb file, densified over its
// active voxels' bounding box; inactive voxels take the grid's background value (a level
// set's outside distance, a fog volume's 0). The grid by name, default the first float grid
// in the file (else the first double grid). Placement from the grid's linear transform (voxel (i, j, k) of the box at
// transform(bbox.min + (i, j, k))). Slices are read from the tree one at a time.
#pragma once

#include <memory>
#include <string>

#include "common/error.h"
#include "dataserver/ingest.h"

namespace brickray::ingest {

Result<std::unique_ptr<SlabSource>> vdbSource(const std::string& path, const std::string& gridName = "");

}  // namespace brickray::ingest
