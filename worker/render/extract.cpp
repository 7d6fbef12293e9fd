#include "worker/render/extract.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <unordered_map>
#include <vector>

#include "common/memory.h"
#include "worker/render/cell_access.h"

namespace brickray::render {
namespace {

// Corner c of a cell is at (c & 1, c >> 1 & 1, c >> 2 & 1) (CellCorners' order: x fastest).
Vec3d cornerOffset(int c) { return {double(c & 1), double(c >> 1 & 1), double(c >> 2 & 1)}; }

// The cube's 12 edges (corner pairs differing in one bit) and 6 faces, each face's corners in
// counter-clockwise order seen from outside the cube, and its edges (edge k joins corner k and
// k + 1). Made once from the geometry rather than typed in.
struct CubeTables {
  int edgeOf[8][8];         // corners → edge index (−1: not an edge)
  int edgeCorner[12][2];    // edge → its corners (lower first)
  int faceCorner[6][4];
  int faceEdge[6][4];
  CubeTables() {
    int e = 0;
    for (auto& row : edgeOf)
      for (int& x : row) x = -1;
    for (int a = 0; a < 8; ++a)
      for (int bit = 1; bit < 8; bit <<= 1)
        if (!(a & bit)) {
          edgeOf[a][a | bit] = edgeOf[a | bit][a] = e;
          edgeCorner[e][0] = a;
          edgeCorner[e][1] = a | bit;
          ++e;
        }
    int f = 0;
    for (int axis = 0; axis < 3; ++axis)
      for (int side = 0; side < 2; ++side, ++f) {
        int cs[4], n = 0;
        for (int c = 0; c < 8; ++c)
          if ((c >> axis & 1) == side) cs[n++] = c;
        // Around the face centre by angle in the face's plane, then counter-clockwise about
        // the outward normal.
        Vec3d centre{0.5, 0.5, 0.5};
        centre[axis] = double(side);
        Vec3d normal{0, 0, 0};
        normal[axis] = side ? 1.0 : -1.0;
        const int u = (axis + 1) % 3, v = (axis + 2) % 3;
        std::sort(cs, cs + 4, [&](int a, int b) {
          const Vec3d pa = cornerOffset(a) - centre, pb = cornerOffset(b) - centre;
          return std::atan2(pa[v], pa[u]) < std::atan2(pb[v], pb[u]);
        });
        const Vec3d p0 = cornerOffset(cs[0]), p1 = cornerOffset(cs[1]), p2 = cornerOffset(cs[2]);
        if (dot(cross(p1 - p0, p2 - p1), normal) < 0.0) std::reverse(cs, cs + 4);
        for (int k = 0; k < 4; ++k) {
          faceCorner[f][k] = cs[k];
          faceEdge[f][k] = edgeOf[cs[k]][cs[(k + 1) % 4]];
        }
      }
  }
};

const CubeTables& tables() {
  static const CubeTables t;
  return t;
}

// The polygons of one cell: loops of crossed edges (at most 4 loops of at most 12 edges).
// Returns the number of loops; loops[i] has loopSize[i] edges, in the order that puts the
// region above the value on the left seen from outside the cell.
int cellLoops(const float v[8], float iso, int loops[6][12], int loopSize[6]) {
  const CubeTables& T = tables();
  bool above[8];
  int mask = 0;
  for (int c = 0; c < 8; ++c) {
    above[c] = v[c] >= iso;  // NaN counts as below
    mask |= int(above[c]) << c;
  }
  if (mask == 0 || mask == 255) return 0;
  int next[12];
  for (int& x : next) x = -1;
  for (int f = 0; f < 6; ++f) {
    const int* q = T.faceCorner[f];
    const int* e = T.faceEdge[f];
    int crossings = 0;
    for (int k = 0; k < 4; ++k) crossings += above[q[k]] != above[q[(k + 1) % 4]];
    if (crossings == 2) {
      int from = -1, to = -1;  // from: an edge going above → below (counter-clockwise), to: below → above
      for (int k = 0; k < 4; ++k) {
        const bool a = above[q[k]], b = above[q[(k + 1) % 4]];
        if (a && !b) from = e[k];
        if (!a && b) to = e[k];
      }
      next[from] = to;
    } else if (crossings == 4) {
      // The bilinear face's saddle decides whether the corners above are joined across it.
      const double a0 = v[q[0]], a1 = v[q[1]], a2 = v[q[2]], a3 = v[q[3]];
      const double saddle = (a0 * a2 - a1 * a3) / (a0 + a2 - a1 - a3);
      const bool aboveJoined = saddle >= double(iso);
      for (int k = 0; k < 4; ++k) {
        const int prev = e[(k + 3) % 4], here = e[k];  // the edges before and after corner k
        if (aboveJoined && !above[q[k]]) next[prev] = here;  // cut off the corner below
        if (!aboveJoined && above[q[k]]) next[here] = prev;  // cut off the corner above
      }
    }
  }
  int n = 0;
  bool used[12] = {};
  for (int start = 0; start < 12; ++start) {
    if (next[start] < 0 || used[start]) continue;
    int size = 0;
    for (int e = start; e >= 0 && !used[e] && size < 12; e = next[e]) {
      used[e] = true;
      loops[n][size++] = e;
    }
    loopSize[n++] = size;
    if (n == 6) break;
  }
  return n;
}

}  // namespace

Result<TriangleMesh> extractIsoSurface(BrickSource& source, int64_t timestep, double value, ExtractStats* stats,
                                       const std::function<void(int64_t, int64_t)>& progress) {
  const auto start = std::chrono::steady_clock::now();
  const VolumeInfo& info = source.info();
  if (!std::isfinite(value)) return invalidArgument("the iso-value must be finite");
  if (timestep < 0 || timestep >= info.timesteps)
    return invalidArgument("time step " + std::to_string(timestep) + " is out of range: the volume has " +
                           std::to_string(info.timesteps));
  const MinMaxGrid& grid = source.grid(timestep);
  ExtractStats st;
  TriangleMesh mesh;
  if (grid.levelCount() == 0) return invalidArgument("the volume has no cell (a dimension of one voxel)");
  const float iso = float(value);
  const Vec3l& leaves = grid.levelDims(0);
  st.leavesTotal = leaves.x * leaves.y * leaves.z;
  // The leaves that may hold the value, a level-1 node (8³ leaves) at a time: a node whose
  // leaves share their bounds is asked once.
  std::vector<Vec3l> active;
  const BlockedArray<uint16_t>& codes = grid.leafCodes();
  auto holds = [&](uint16_t c) {
    return grid.leafBound(MinMaxGrid::codeMin(c)) <= iso && iso <= grid.leafBound(MinMaxGrid::codeMax(c));
  };
  for (int64_t b = 0; b < codes.blockCount(); ++b) {
    if (codes.uniform(b) && !holds(codes.uniformValue(b))) continue;
    const Vec3l bc = codes.blockCoord(b), e = codes.blockExtent(bc);
    for (int64_t z = 0; z < e.z; ++z)
      for (int64_t y = 0; y < e.y; ++y)
        for (int64_t x = 0; x < e.x; ++x)
          if (holds(codes.inBlock(b, x, y, z))) active.push_back({bc.x * 8 + x, bc.y * 8 + y, bc.z * 8 + z});
  }
  // In the order of the leaves (z, then y, then x), as the vertices are numbered.
  std::sort(active.begin(), active.end(),
            [](const Vec3l& a, const Vec3l& b) { return a.z != b.z ? a.z < b.z : a.y != b.y ? a.y < b.y : a.x < b.x; });
  st.leavesVisited = int64_t(active.size());

  const CubeTables& T = tables();
  const Mat3d normalMatrix = info.axes.inverse().transposed();
  const Vec3l dims = info.dims;
  BrickCursor cursor(source, timestep);
  VoxelReader voxels(source, timestep);
  std::unordered_map<uint64_t, uint32_t> vertexOfEdge;  // (voxel index · 3 + axis) → vertex
  auto gradientAt = [&](const Vec3l& p) {
    Vec3d g;
    for (int a = 0; a < 3; ++a) {
      Vec3l lo = p, hi = p;
      lo[a] = std::max<int64_t>(p[a] - 1, 0);
      hi[a] = std::min<int64_t>(p[a] + 1, dims[a] - 1);
      const double d = double(hi[a] - lo[a]);
      g[a] = d > 0 ? (double(voxels(hi.x, hi.y, hi.z)) - double(voxels(lo.x, lo.y, lo.z))) / d : 0.0;
    }
    return g;
  };
  auto vertexOn = [&](const Vec3l& cell, int edge, const float* v) -> uint32_t {
    const int a = T.edgeCorner[edge][0], b = T.edgeCorner[edge][1];
    const Vec3l pa{cell.x + (a & 1), cell.y + (a >> 1 & 1), cell.z + (a >> 2 & 1)};
    const int axis = (a ^ b) == 1 ? 0 : (a ^ b) == 2 ? 1 : 2;
    const uint64_t key = (uint64_t(pa.x) + uint64_t(dims.x) * (uint64_t(pa.y) + uint64_t(dims.y) * uint64_t(pa.z))) * 3u + uint64_t(axis);
    auto [it, fresh] = vertexOfEdge.try_emplace(key, uint32_t(mesh.vertexCount()));
    if (!fresh) return it->second;
    const double va = v[a], vb = v[b];
    const double t = std::clamp((double(iso) - va) / (vb - va), 0.0, 1.0);  // exact: the field is linear here
    Vec3d ijk{double(pa.x), double(pa.y), double(pa.z)};
    ijk[axis] += t;
    const Vec3d w = info.indexToWorld(ijk);
    mesh.positions.insert(mesh.positions.end(), {float(w.x), float(w.y), float(w.z)});
    Vec3l pb = pa;
    pb[axis] += 1;
    const Vec3d g = gradientAt(pa) * (1.0 - t) + gradientAt(pb) * t;
    Vec3d n = normalMatrix * g;
    const double len = length(n);
    n = len > 0.0 && std::isfinite(len) ? n / (-len) : Vec3d{0, 0, 0};  // to lower values
    mesh.normals.insert(mesh.normals.end(), {float(n.x), float(n.y), float(n.z)});
    return it->second;
  };

  const BrickType type = source.brickType();
  int64_t done = 0;
  for (const Vec3l& leaf : active) {
    const Vec3l c0 = grid.nodeFirstCell(0, leaf), c1 = grid.nodeEndCell(0, leaf);
    for (int64_t z = c0.z; z < c1.z; ++z)
      for (int64_t y = c0.y; y < c1.y; ++y)
        for (int64_t x = c0.x; x < c1.x; ++x) {
          const Vec3l cell{x, y, z};
          CellCorners cc;
          switch (type) {
            case BrickType::kUInt8: cc = cursor.corners<uint8_t>(cell); break;
            case BrickType::kUInt16: cc = cursor.corners<uint16_t>(cell); break;
            case BrickType::kInt16: cc = cursor.corners<int16_t>(cell); break;
            case BrickType::kFloat32: cc = cursor.corners<float>(cell); break;
          }
          int loops[6][12], size[6];
          const int n = cellLoops(cc.v, iso, loops, size);
          if (n == 0) continue;
          ++st.cellsCrossed;
          for (int l = 0; l < n; ++l) {
            if (size[l] < 3) continue;
            uint32_t idx[12];
            for (int k = 0; k < size[l]; ++k) idx[k] = vertexOn(cell, loops[l][k], cc.v);
            // The loop runs counter-clockwise seen from above the value: reversed, the
            // triangles face the lower values.
            for (int k = 1; k + 1 < size[l]; ++k) mesh.indices.insert(mesh.indices.end(), {idx[0], idx[k + 1], idx[k]});
          }
        }
    if (auto err = source.error(); !err) return err.error();
    ++done;
    if (progress && (done % 256 == 0 || done == int64_t(active.size()))) progress(done, int64_t(active.size()));
  }
  st.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (stats) *stats = st;
  return mesh;
}

}  // namespace brickray::render
