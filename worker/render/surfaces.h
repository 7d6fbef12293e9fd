// Surfaces with volumes (scene key `surfaces`) on Embree 3: the triangle meshes, spheres and
// round curves of a scene in one Embree scene, built once per mesh set and shared by every render thread of the process.
//
// A ray's surface hits become layers in depth order with its slices (render_mode.h): opaque
// hits end the ray (its volume integration stops there), transparent ones are composited front
// to back with the volume's segments, slices and iso-surfaces. Only what the scene needs is
// made: without surfaces no Embree device exists (DESIGN.md "Nothing loads what the scene does
// not need").
//
// Determinism: a hit is the closest opaque triangle Embree reports on the ray (robust,
// watertight intersection) and every transparent triangle in front of it, sorted by (t,
// surface, triangle). Embree's builds are deterministic for a fixed input, so every thread,
// tile order and worker process that builds the same meshes gets the same hits (tested).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/mesh.h"
#include "common/scene.h"

namespace brickray::render {

struct SurfaceHit {
  double t = 0.0;        // world units along the ray's unit direction
  uint32_t surface = 0;  // index into Scene::surfaces
  uint32_t triangle = 0;
  Vec3d normal{0, 0, 0};  // unit, world, facing the ray (interpolated vertex normals when the mesh has them)
};

// The meshes of one mesh set in one Embree scene (BVH). Immutable once built; hits() may be
// called from any thread.
class SurfaceGeometry {
 public:
  ~SurfaceGeometry();
  SurfaceGeometry(const SurfaceGeometry&) = delete;
  SurfaceGeometry& operator=(const SurfaceGeometry&) = delete;

  // The most hits one ray reports (the nearest ones; further transparent hits are dropped).
  static constexpr int kMaxHits = 64;
  // The ray's hits, front to back: the transparent ones (opaque[s] false) in front of the
  // nearest opaque hit, then that hit. At most kMaxHits; returns the count.
  int hits(const Ray& ray, const uint8_t* opaque, bool anyTransparent, SurfaceHit* out) const;

  size_t meshes() const { return meshes_.size(); }
  size_t triangles() const { return triangles_; }
  size_t bvhBytes() const { return bvhBytes_; }       // what Embree allocated for the scene
  size_t meshBytes() const { return meshBytes_; }     // the meshes as read (positions, normals, indices)
  double loadSeconds() const { return loadSeconds_; } // reading the files
  double buildSeconds() const { return buildSeconds_; }
  // "embree: 2 surface(s), 1234 triangles, BVH 1.2 MiB built in 3.4 ms"
  std::string describe() const;

 private:
  friend class SurfaceLibrary;
  SurfaceGeometry() = default;
  struct Mesh {
    std::vector<float> normals;  // world, unit, per vertex; empty: flat (Embree's Ng)
    std::vector<uint32_t> indices;
  };
  void* scene_ = nullptr;  // RTCScene
  std::vector<Mesh> meshes_;
  size_t triangles_ = 0, primitives_ = 0, bvhBytes_ = 0, meshBytes_ = 0;  // primitives_: spheres, curve segments
  double loadSeconds_ = 0.0, buildSeconds_ = 0.0;
};

// The process's Embree device and its mesh sets: geometryFor() returns the geometry of a
// scene's surfaces, building it (reading the files) only when the mesh set is not one of the
// last few built (up to 4, within 1 GiB of Embree memory besides the newest): a set is its
// files (path, size, modification time), inline meshes and transforms. Colour and
// opacity are not part of it; camera moves and transfer-function edits rebuild nothing.
class SurfaceLibrary {
 public:
  static SurfaceLibrary& instance();
  Result<std::shared_ptr<const SurfaceGeometry>> geometryFor(const std::vector<SurfaceDesc>& surfaces);
  // For tests and --stats: whether the device exists, and how many builds there were.
  bool deviceCreated() const;
  int builds() const;

 private:
  SurfaceLibrary() = default;
  struct State;
  State& state() const;
};

}  // namespace brickray::render
