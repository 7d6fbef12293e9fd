// Iso-surface extraction: the surface f = value of the trilinear field of one time step as a
// triangle mesh (`brickray extract`), so users can take a surface elsewhere or render it with
// Embree beside the volume.
//
// Marching cubes with the crossings exact on cell edges (the trilinear field is linear along
// an edge, so a vertex lies on the surface the ray caster intersects). A cell's polygons come
// from the contour on its six faces, where the field is bilinear: a face with four crossings
// is resolved by the asymptotic decider (its saddle value against the iso-value), which both
// cells sharing the face decide alike, so the mesh is watertight. Each loop of face segments
// is one polygon, triangulated as a fan. Vertices are shared between neighbouring cells (one
// per crossed edge); normals are the field's central-difference gradient interpolated along
// the edge, pointing to lower values (outward of the region above the value), and triangles
// wind counter-clockwise seen from that side.
#pragma once

#include <cstdint>
#include <functional>

#include "common/error.h"
#include "common/mesh.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

struct ExtractStats {
  int64_t leavesVisited = 0;  // min/max grid leaves whose range contains the value
  int64_t leavesTotal = 0;
  int64_t cellsCrossed = 0;   // cells with a polygon
  double seconds = 0.0;
};

// progress(done, total) is called now and then with leaves done of those visited (may be
// empty). The mesh is in world coordinates.
Result<TriangleMesh> extractIsoSurface(BrickSource& source, int64_t timestep, double value, ExtractStats* stats = nullptr,
                                       const std::function<void(int64_t, int64_t)>& progress = {});

}  // namespace brickray::render
