#include "worker/render/surfaces.h"

#include <embree3/rtcore.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <mutex>

namespace brickray::render {
namespace {

// A hit a transparent surface's triangle reported during traversal (the normal is made once
// the hit is kept).
struct RawHit {
  float t, u, v, ng[3];
  uint32_t geom, prim;
};

bool before(const RawHit& a, const RawHit& b) {
  if (a.t != b.t) return a.t < b.t;
  if (a.geom != b.geom) return a.geom < b.geom;
  return a.prim < b.prim;
}

// The intersect context with what the filter needs: which surfaces are opaque, and the
// transparent hits so far (the nearest kMaxHits, sorted).
struct HitContext {
  RTCIntersectContext base;  // first: Embree hands the filter a pointer to it
  const uint8_t* opaque;
  RawHit hits[SurfaceGeometry::kMaxHits];
  int n;
};

// Opaque hits are accepted (the ray's tfar shrinks to them, Embree keeps the closest);
// transparent ones are recorded and rejected, so traversal goes on behind them.
void collectTransparent(const RTCFilterFunctionNArguments* args) {
  HitContext* c = reinterpret_cast<HitContext*>(args->context);
  for (unsigned i = 0; i < args->N; ++i) {
    if (args->valid[i] == 0) continue;
    const uint32_t g = RTCHitN_geomID(args->hit, args->N, i);
    if (c->opaque[g]) continue;
    RawHit h;
    h.t = RTCRayN_tfar(args->ray, args->N, i);
    h.u = RTCHitN_u(args->hit, args->N, i);
    h.v = RTCHitN_v(args->hit, args->N, i);
    h.ng[0] = RTCHitN_Ng_x(args->hit, args->N, i);
    h.ng[1] = RTCHitN_Ng_y(args->hit, args->N, i);
    h.ng[2] = RTCHitN_Ng_z(args->hit, args->N, i);
    h.geom = g;
    h.prim = RTCHitN_primID(args->hit, args->N, i);
    args->valid[i] = 0;
    // Insert in order, keeping the nearest kMaxHits.
    int k = c->n;
    if (k == SurfaceGeometry::kMaxHits) {
      if (!before(h, c->hits[k - 1])) continue;
      --k;
    } else {
      ++c->n;
    }
    while (k > 0 && before(h, c->hits[k - 1])) {
      c->hits[k] = c->hits[k - 1];
      --k;
    }
    c->hits[k] = h;
  }
}

uint64_t fnv1a(const void* p, size_t n, uint64_t h = 1469598103934665603ull) {
  const unsigned char* b = static_cast<const unsigned char*>(p);
  for (size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  return h;
}

std::string labelOf(const SurfaceDesc& s, size_t i) {
  return "surfaces[" + std::to_string(i) + "]" +
         (s.kind == SurfaceDesc::Kind::kSpheres ? std::string(" (points)")
          : s.kind == SurfaceDesc::Kind::kCurves ? std::string(" (curves)")
          : s.path.empty() ? std::string(" (inline)")
                         : " '" + std::filesystem::path(s.path).filename().string() + "'");
}

// What identifies a mesh set's geometry: files by path, size and modification time, inline
// meshes by content, and the transforms.
std::string geometryKey(const std::vector<SurfaceDesc>& surfaces) {
  std::string key;
  for (const SurfaceDesc& s : surfaces) {
    char buf[64];
    if (!s.path.empty()) {
      std::error_code ec;
      const auto size = std::filesystem::file_size(s.path, ec);
      const auto mtime = std::filesystem::last_write_time(s.path, ec);
      std::snprintf(buf, sizeof buf, "|%llu %lld ", (unsigned long long)(ec ? 0 : size),
                    (long long)(ec ? 0 : mtime.time_since_epoch().count()));
      key += "f" + s.path + buf;
    } else {
      uint64_t h = fnv1a(s.vertices.data(), s.vertices.size() * sizeof(float));
      h = fnv1a(s.triangles.data(), s.triangles.size() * sizeof(uint32_t), h);
      h = fnv1a(s.points.data(), s.points.size() * sizeof(float), h);
      h = fnv1a(s.segments.data(), s.segments.size() * sizeof(uint32_t), h);
      std::snprintf(buf, sizeof buf, "i%d %zu %zu %zu %016llx ", int(s.kind), s.vertices.size(), s.triangles.size(),
                    s.points.size(), (unsigned long long)h);
      key += buf;
    }
    if (s.hasTransform) key += std::to_string(fnv1a(s.transform, sizeof s.transform));
    key += ";";
  }
  return key;
}

}  // namespace

struct SurfaceLibrary::State {
  std::mutex mutex;
  RTCDevice device = nullptr;
  std::string deviceError;  // the last message of Embree's error function
  std::atomic<int64_t> allocated{0};
  // The mesh sets built, most recently used first: at most kKeep, and their Embree memory at
  // most kKeepBytes beyond the newest (sessions with different meshes on one worker do not
  // rebuild on every switch).
  static constexpr size_t kKeep = 4;
  static constexpr size_t kKeepBytes = size_t(1) << 30;
  std::vector<std::pair<std::string, std::shared_ptr<const SurfaceGeometry>>> sets;
  int builds = 0;
};

SurfaceLibrary& SurfaceLibrary::instance() {
  static SurfaceLibrary lib;
  return lib;
}

// Never destroyed: geometry may be released by other static objects at exit, after this one
// would have been.
SurfaceLibrary::State& SurfaceLibrary::state() const {
  static State* s = new State;
  return *s;
}

bool SurfaceLibrary::deviceCreated() const {
  std::lock_guard<std::mutex> lock(state().mutex);
  return state().device != nullptr;
}

int SurfaceLibrary::builds() const {
  std::lock_guard<std::mutex> lock(state().mutex);
  return state().builds;
}

SurfaceGeometry::~SurfaceGeometry() {
  if (scene_) rtcReleaseScene(static_cast<RTCScene>(scene_));
}

Result<std::shared_ptr<const SurfaceGeometry>> SurfaceLibrary::geometryFor(const std::vector<SurfaceDesc>& surfaces) {
  if (surfaces.empty()) return std::shared_ptr<const SurfaceGeometry>();
  State& s = state();
  std::lock_guard<std::mutex> lock(s.mutex);
  std::string key = geometryKey(surfaces);
  for (size_t i = 0; i < s.sets.size(); ++i)
    if (s.sets[i].first == key) {
      std::rotate(s.sets.begin(), s.sets.begin() + long(i), s.sets.begin() + long(i) + 1);  // to the front
      return s.sets.front().second;
    }

  const auto t0 = std::chrono::steady_clock::now();
  // Read (or take inline) every mesh, in world coordinates, before Embree is touched.
  std::vector<TriangleMesh> meshes(surfaces.size());
  for (size_t i = 0; i < surfaces.size(); ++i) {
    const SurfaceDesc& d = surfaces[i];
    const std::string label = labelOf(d, i);
    TriangleMesh& m = meshes[i];
    if (d.kind != SurfaceDesc::Kind::kTriangles) {
      // Points and curves: x y z r per point, moved by the transform, radii scaled by its mean
      // scale (the cube root of its determinant).
      m.positions = d.points;
      if (d.hasTransform) {
        const double* a = d.transform;
        const double det = a[0] * (a[5] * a[10] - a[6] * a[9]) - a[1] * (a[4] * a[10] - a[6] * a[8]) +
                           a[2] * (a[4] * a[9] - a[5] * a[8]);
        const double scale = std::cbrt(std::abs(det));
        for (size_t v = 0; v + 3 < m.positions.size() + 0; v += 4) {
          float* p = &m.positions[v];
          const double x = p[0], y = p[1], z = p[2];
          for (int r = 0; r < 3; ++r) {
            const double w = a[r * 4] * x + a[r * 4 + 1] * y + a[r * 4 + 2] * z + a[r * 4 + 3];
            if (!(std::abs(w) < 3.0e38)) return invalidArgument(label + ": point " + std::to_string(v / 4) + " leaves float's range under the transform");
            p[r] = float(w);
          }
          p[3] = float(p[3] * scale);
        }
      }
      continue;
    }
    if (!d.path.empty()) {
      auto r = readMesh(d.path, label);
      if (!r) return r.error();
      m = std::move(r).value();
    } else {
      m.positions = d.vertices;
      m.indices = d.triangles;
      if (auto st = checkMesh(m, label); !st) return st.error();
    }
    if (d.hasTransform) {
      const double* a = d.transform;
      for (size_t v = 0; v < m.vertexCount(); ++v) {
        float* p = &m.positions[v * 3];
        const double x = p[0], y = p[1], z = p[2];
        for (int r = 0; r < 3; ++r) {
          const double w = a[r * 4] * x + a[r * 4 + 1] * y + a[r * 4 + 2] * z + a[r * 4 + 3];
          if (!(std::abs(w) < 3.0e38)) return invalidArgument(label + ": vertex " + std::to_string(v) + " leaves float's range under the transform");
          p[r] = float(w);
        }
      }
      if (!m.normals.empty()) {
        // Normals by the inverse transpose of the 3x3 part (its cofactor matrix, up to scale).
        double c[9] = {a[5] * a[10] - a[6] * a[9], a[6] * a[8] - a[4] * a[10], a[4] * a[9] - a[5] * a[8],
                       a[2] * a[9] - a[1] * a[10], a[0] * a[10] - a[2] * a[8], a[1] * a[8] - a[0] * a[9],
                       a[1] * a[6] - a[2] * a[5], a[2] * a[4] - a[0] * a[6], a[0] * a[5] - a[1] * a[4]};
        for (size_t v = 0; v < m.vertexCount(); ++v) {
          float* n = &m.normals[v * 3];
          double w[3];
          for (int r = 0; r < 3; ++r) w[r] = c[r] * n[0] + c[3 + r] * n[1] + c[6 + r] * n[2];
          const double len = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
          for (int r = 0; r < 3; ++r) n[r] = len > 0.0 ? float(w[r] / len) : 0.0f;
        }
      }
    }
  }
  const auto t1 = std::chrono::steady_clock::now();

  if (!s.device) {
    s.device = rtcNewDevice(nullptr);
    if (!s.device) return internalError("surfaces: Embree could not create a device (error " + std::to_string(int(rtcGetDeviceError(nullptr))) + ")");
    rtcSetDeviceErrorFunction(
        s.device, [](void* user, RTCError, const char* str) { static_cast<State*>(user)->deviceError = str ? str : ""; },
        &s);
    rtcSetDeviceMemoryMonitorFunction(
        s.device,
        [](void* user, ssize_t bytes, bool) {
          static_cast<State*>(user)->allocated += int64_t(bytes);
          return true;
        },
        &s);
  }
  // The old mesh set is released first: two sets of a large mesh need not fit at once.
  // Room for the new set: the least recently used ones go first (two sets of a large mesh
  // need not fit at once).
  while (s.sets.size() >= State::kKeep) s.sets.pop_back();
  while (!s.sets.empty()) {
    size_t held = 0;
    for (const auto& e : s.sets) held += e.second->bvhBytes();
    if (held <= State::kKeepBytes) break;
    s.sets.pop_back();
  }
  const int64_t allocatedBefore = s.allocated.load();
  s.deviceError.clear();
  auto g = std::shared_ptr<SurfaceGeometry>(new SurfaceGeometry);
  RTCScene scene = rtcNewScene(s.device);
  if (!scene) return resourceExhausted("surfaces: Embree could not create a scene: " + s.deviceError);
  g->scene_ = scene;
  rtcSetSceneFlags(scene, RTCSceneFlags(RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION));
  g->meshes_.resize(meshes.size());
  for (size_t i = 0; i < meshes.size(); ++i) {
    TriangleMesh& m = meshes[i];
    const SurfaceDesc& d = surfaces[i];
    if (d.kind != SurfaceDesc::Kind::kTriangles) {
      const bool spheres = d.kind == SurfaceDesc::Kind::kSpheres;
      RTCGeometry geom = rtcNewGeometry(s.device, spheres ? RTC_GEOMETRY_TYPE_SPHERE_POINT : RTC_GEOMETRY_TYPE_ROUND_LINEAR_CURVE);
      const size_t points = m.positions.size() / 4;
      auto* v = static_cast<float*>(
          rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT4, 4 * sizeof(float), points));
      bool ok = v != nullptr;
      if (ok) std::memcpy(v, m.positions.data(), m.positions.size() * sizeof(float));
      if (ok && !spheres) {
        auto* idx = static_cast<uint32_t*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT,
                                                                   sizeof(uint32_t), d.segments.size()));
        auto* flags = static_cast<uint8_t*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_FLAGS, 0, RTC_FORMAT_UCHAR,
                                                                    sizeof(uint8_t), d.segments.size()));
        ok = idx && flags;
        if (ok) {
          std::memcpy(idx, d.segments.data(), d.segments.size() * sizeof(uint32_t));
          for (size_t k = 0; k < d.segments.size(); ++k)
            flags[k] = uint8_t(((d.segmentFlags[k] & 1) ? RTC_CURVE_FLAG_NEIGHBOR_LEFT : 0) |
                               ((d.segmentFlags[k] & 2) ? RTC_CURVE_FLAG_NEIGHBOR_RIGHT : 0));
        }
      }
      if (!ok) {
        rtcReleaseGeometry(geom);
        return resourceExhausted(labelOf(d, i) + ": Embree could not allocate it: " + s.deviceError);
      }
      rtcCommitGeometry(geom);
      rtcAttachGeometryByID(scene, geom, unsigned(i));
      rtcReleaseGeometry(geom);
      g->primitives_ += spheres ? points : d.segments.size();
      g->meshBytes_ += m.positions.size() * sizeof(float);
      continue;
    }
    RTCGeometry geom = rtcNewGeometry(s.device, RTC_GEOMETRY_TYPE_TRIANGLE);
    auto* v = static_cast<float*>(
        rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), m.vertexCount()));
    auto* idx = static_cast<uint32_t*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                                               3 * sizeof(uint32_t), m.triangleCount()));
    if (!v || !idx) {
      rtcReleaseGeometry(geom);
      return resourceExhausted(labelOf(surfaces[i], i) + ": Embree could not allocate the mesh (" +
                               std::to_string(m.triangleCount()) + " triangles): " + s.deviceError);
    }
    std::memcpy(v, m.positions.data(), m.positions.size() * sizeof(float));
    std::memcpy(idx, m.indices.data(), m.indices.size() * sizeof(uint32_t));
    rtcCommitGeometry(geom);
    rtcAttachGeometryByID(scene, geom, unsigned(i));
    rtcReleaseGeometry(geom);
    g->triangles_ += m.triangleCount();
    g->meshBytes_ += m.bytes();
    g->meshes_[i].normals = std::move(m.normals);
    g->meshes_[i].indices = std::move(m.indices);
  }
  rtcCommitScene(scene);
  if (rtcGetDeviceError(s.device) != RTC_ERROR_NONE || !s.deviceError.empty())
    return resourceExhausted("surfaces: Embree could not build the scene's BVH: " +
                             (s.deviceError.empty() ? std::string("out of memory") : s.deviceError));
  const auto t2 = std::chrono::steady_clock::now();
  g->bvhBytes_ = size_t(std::max<int64_t>(0, s.allocated.load() - allocatedBefore));
  g->loadSeconds_ = std::chrono::duration<double>(t1 - t0).count();
  g->buildSeconds_ = std::chrono::duration<double>(t2 - t1).count();
  ++s.builds;
  s.sets.insert(s.sets.begin(), {std::move(key), g});
  return s.sets.front().second;
}

int SurfaceGeometry::hits(const Ray& ray, const uint8_t* opaque, bool anyTransparent, SurfaceHit* out) const {
  HitContext c;
  rtcInitIntersectContext(&c.base);
  c.base.filter = anyTransparent ? &collectTransparent : nullptr;
  c.opaque = opaque;
  c.n = 0;
  RTCRayHit rh;
  rh.ray.org_x = float(ray.org.x);
  rh.ray.org_y = float(ray.org.y);
  rh.ray.org_z = float(ray.org.z);
  rh.ray.dir_x = float(ray.dir.x);
  rh.ray.dir_y = float(ray.dir.y);
  rh.ray.dir_z = float(ray.dir.z);
  rh.ray.tnear = 0.0f;
  rh.ray.tfar = std::numeric_limits<float>::infinity();
  rh.ray.mask = 0xffffffffu;
  rh.ray.flags = 0;
  rh.ray.time = 0.0f;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(static_cast<RTCScene>(scene_), &c.base, &rh);

  auto normalOf = [&](uint32_t geom, uint32_t prim, float u, float v, const float* ng) {
    const Mesh& m = meshes_[geom];
    Vec3d n;
    if (!m.normals.empty()) {
      const uint32_t* tri = &m.indices[size_t(prim) * 3];
      const float w0 = 1.0f - u - v;
      for (int k = 0; k < 3; ++k)
        n[k] = double(w0 * m.normals[size_t(tri[0]) * 3 + size_t(k)] + u * m.normals[size_t(tri[1]) * 3 + size_t(k)] +
                      v * m.normals[size_t(tri[2]) * 3 + size_t(k)]);
    } else {
      n = Vec3d{ng[0], ng[1], ng[2]};
    }
    double len = length(n);
    if (!(len > 0.0) || !std::isfinite(len)) {
      n = Vec3d{ng[0], ng[1], ng[2]};
      len = length(n);
    }
    n = len > 0.0 && std::isfinite(len) ? n / len : -ray.dir;
    return dot(n, ray.dir) > 0.0 ? -n : n;  // two-sided: facing the ray
  };

  const bool hitOpaque = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
  const float tOpaque = hitOpaque ? rh.ray.tfar : std::numeric_limits<float>::infinity();
  int n = 0;
  const int room = hitOpaque ? kMaxHits - 1 : kMaxHits;
  for (int i = 0; i < c.n && n < room; ++i) {
    const RawHit& h = c.hits[i];
    if (!(h.t < tOpaque)) break;  // behind (or at) the opaque hit
    // A ray through an edge or vertex shared by triangles of one surface hits each of them
    // at the same t: one layer.
    if (n > 0 && out[n - 1].surface == h.geom && out[n - 1].t == double(h.t)) continue;
    out[n].t = h.t;
    out[n].surface = h.geom;
    out[n].triangle = h.prim;
    out[n].normal = normalOf(h.geom, h.prim, h.u, h.v, h.ng);
    ++n;
  }
  if (hitOpaque) {
    const float ng[3] = {rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z};
    out[n].t = tOpaque;
    out[n].surface = rh.hit.geomID;
    out[n].triangle = rh.hit.primID;
    out[n].normal = normalOf(rh.hit.geomID, rh.hit.primID, rh.hit.u, rh.hit.v, ng);
    ++n;
  }
  return n;
}

std::string SurfaceGeometry::describe() const {
  char buf[260];
  char other[64] = "";
  if (primitives_ > 0) std::snprintf(other, sizeof other, ", %zu spheres/curve segments", primitives_);
  std::snprintf(buf, sizeof buf, "embree: %zu surface(s), %zu triangles%s, %.2f MiB in Embree, read in %.1f ms, BVH built in %.1f ms",
                meshes_.size(), triangles_, other, double(bvhBytes_) / (1024.0 * 1024.0), loadSeconds_ * 1e3,
                buildSeconds_ * 1e3);
  return buf;
}

}  // namespace brickray::render
