#include "worker/render/start_bounds.h"

#include "worker/render/value_selector.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace brickray::render {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// Pixel-space projection of world points for the camera conventions of DESIGN.md.
struct Projector {
  const Camera& cam;
  bool perspective;
  Vec3d eye, f, r, u;
  double sx, sy;  // world-to-NDC scale: 1/(halfH·aspect), 1/halfH

  explicit Projector(const Camera& c)
      : cam(c), perspective(c.desc().type == CameraDesc::Type::kPerspective), eye(c.desc().eye), f(c.forward()),
        r(c.right()), u(c.upVector()), sx(1.0 / (c.halfHeight() * c.aspect())), sy(1.0 / c.halfHeight()) {}

  // Projects the 8 corners of a world-space parallelepiped. Returns false when the ray
  // parameter of any point of it is negative for every ray (behind the eye or image plane).
  // full = true when the box straddles the eye plane (every pixel may see it). Otherwise
  // [x0, x1] x [y0, y1] bounds the pixel centres whose rays may meet it, and tLow bounds the
  // ray parameter of any of its points from below.
  bool project(const Vec3d corners[8], double& x0, double& x1, double& y0, double& y1, double& tLow,
               bool& full) const {
    double zmin = kInf, zmax = -kInf;
    x0 = y0 = kInf;
    x1 = y1 = -kInf;
    double zs[8];
    for (int i = 0; i < 8; ++i) {
      zs[i] = dot(corners[i] - eye, f);
      zmin = std::min(zmin, zs[i]);
      zmax = std::max(zmax, zs[i]);
    }
    if (zmax < 0.0) return false;
    full = perspective && zmin <= 0.0;
    // t ≥ dot(p − eye, f) for a perspective ray through p (|p − eye| ≥ its projection on f),
    // t = dot(p − eye, f) for an orthographic one.
    tLow = std::max(0.0, zmin);
    if (full) return true;
    for (int i = 0; i < 8; ++i) {
      const Vec3d v = corners[i] - eye;
      const double w = perspective ? 1.0 / zs[i] : 1.0;
      const double nx = dot(v, r) * w * sx, ny = dot(v, u) * w * sy;
      // Pixel-centre coordinates: px = (nx + 1)·W/2 − 0.5, py = (1 − ny)·H/2 − 0.5.
      const double px = (nx + 1.0) * 0.5 * cam.width() - 0.5, py = (1.0 - ny) * 0.5 * cam.height() - 0.5;
      x0 = std::min(x0, px);
      x1 = std::max(x1, px);
      y0 = std::min(y0, py);
      y1 = std::max(y1, py);
    }
    return true;
  }
};

}  // namespace

bool volumeInView(const Camera& camera, const VolumeInfo& info) {
  const Vec3l cells{std::max<int64_t>(info.dims.x - 1, 0), std::max<int64_t>(info.dims.y - 1, 0),
                    std::max<int64_t>(info.dims.z - 1, 0)};
  if (cells.x == 0 || cells.y == 0 || cells.z == 0) return false;
  Vec3d corners[8];
  info.indexBoxCorners({0, 0, 0}, Vec3d(cells), corners);
  double x0, x1, y0, y1, tLow;
  bool full;
  if (!Projector(camera).project(corners, x0, x1, y0, y1, tLow, full)) return false;
  return full || (x1 >= -1.0 && x0 <= camera.width() && y1 >= -1.0 && y0 <= camera.height());
}

std::vector<float> leafStartBounds(const Camera& camera, const VolumeInfo& info, const ValueSelector& sel) {
  const MinMaxGrid& g = sel.grid();
  const int W = camera.width(), H = camera.height();
  std::vector<float> bounds(size_t(W) * size_t(H), std::numeric_limits<float>::infinity());
  if (g.levelCount() == 0) return bounds;
  const Projector proj(camera);
  // Rasterised in blocks of 4x4 pixels (a block is covered when any of its pixels may be),
  // so a close-up view where every leaf covers many pixels stays cheap.
  constexpr int kB = 4;
  const int bw = (W + kB - 1) / kB, bh = (H + kB - 1) / kB;
  std::vector<float> blocks(size_t(bw) * size_t(bh), std::numeric_limits<float>::infinity());
  const Vec3l& ld = g.levelDims(0);
  const Vec3d sp = info.spacing();
  const double margin = 1e-6 * std::max({sp.x, sp.y, sp.z});
  // Large grids are projected in groups of G³ leaves (a group is active when any of its
  // leaves is), so the pass stays at most kMaxBoxes boxes: a looser bound, never a wrong one.
  constexpr int64_t kMaxBoxes = int64_t(1) << 15;
  int64_t G = 1;
  auto groups = [&](int64_t n) { return (n + G - 1) / G; };
  while (groups(ld.x) * groups(ld.y) * groups(ld.z) > kMaxBoxes) G *= 2;
  const Vec3l gd{groups(ld.x), groups(ld.y), groups(ld.z)};
  // The groups' flags, from the level-1 nodes (8³ leaves) that hold an active leaf; a group
  // smaller than a node from the node's leaves.
  std::vector<uint8_t> flags(size_t(gd.x * gd.y * gd.z), 0);
  const Vec3l& nd = sel.nodeDims();
  for (int64_t nz = 0; nz < nd.z; ++nz)
    for (int64_t ny = 0; ny < nd.y; ++ny)
      for (int64_t nx = 0; nx < nd.x; ++nx) {
        if (!sel.nodeHasActiveLeaf({nx, ny, nz})) continue;
        if (G >= 8) {
          flags[size_t(nx * 8 / G + gd.x * (ny * 8 / G + gd.y * (nz * 8 / G)))] = 1;
          continue;
        }
        for (int64_t z = nz * 8; z < std::min(nz * 8 + 8, ld.z); ++z)
          for (int64_t y = ny * 8; y < std::min(ny * 8 + 8, ld.y); ++y)
            for (int64_t x = nx * 8; x < std::min(nx * 8 + 8, ld.x); ++x)
              if (sel.leafActive({x, y, z})) flags[size_t(x / G + gd.x * (y / G + gd.y * (z / G)))] = 1;
      }
  for (int64_t z = 0; z < gd.z; ++z)
    for (int64_t y = 0; y < gd.y; ++y)
      for (int64_t x = 0; x < gd.x; ++x) {
        if (!flags[size_t(x + gd.x * (y + gd.y * z))]) continue;
        const Vec3l first{x * G, y * G, z * G};
        const Vec3l last{std::min(x * G + G, ld.x) - 1, std::min(y * G + G, ld.y) - 1, std::min(z * G + G, ld.z) - 1};
        Vec3d corners[8];
        info.indexBoxCorners(Vec3d(g.nodeFirstCell(0, first)), Vec3d(g.nodeEndCell(0, last)), corners);
        double x0, x1, y0, y1, tLow;
        bool full;
        if (!proj.project(corners, x0, x1, y0, y1, tLow, full)) continue;
        // Strictly before the box: the walk then enters the box's leaf at its own crossing.
        const float t = float(std::max(0.0, tLow * (1.0 - 1e-6) - margin));
        int bx0 = 0, bx1 = bw - 1, by0 = 0, by1 = bh - 1;
        if (!full) {
          // One pixel of slack around the projected corners, then to blocks.
          const double px0 = std::floor(x0) - 1, px1 = std::ceil(x1) + 1;
          const double py0 = std::floor(y0) - 1, py1 = std::ceil(y1) + 1;
          if (px1 < 0 || py1 < 0 || px0 > W - 1 || py0 > H - 1) continue;
          bx0 = int(std::max(0.0, px0)) / kB;
          bx1 = int(std::min(double(W - 1), px1)) / kB;
          by0 = int(std::max(0.0, py0)) / kB;
          by1 = int(std::min(double(H - 1), py1)) / kB;
        }
        for (int by = by0; by <= by1; ++by)
          for (int bx = bx0; bx <= bx1; ++bx) {
            float& b = blocks[size_t(by) * size_t(bw) + size_t(bx)];
            b = std::min(b, t);
          }
      }
  for (int py = 0; py < H; ++py)
    for (int px = 0; px < W; ++px) bounds[size_t(py) * size_t(W) + size_t(px)] = blocks[size_t(py / kB) * size_t(bw) + size_t(px / kB)];
  return bounds;
}

}  // namespace brickray::render
