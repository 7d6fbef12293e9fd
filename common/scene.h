// Scene description: what to render, parsed from the scene JSON (README.md documents the keys).
// Parsing is strict: unknown keys, wrong types and out-of-range values are errors that name
// the key by its JSON path (e.g. "render.iso.values[2]").
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/importer.h"
#include "common/transfer_function.h"
#include "common/vec.h"

namespace brickray {

enum class IsoMethod { kMarmitt, kNeubauer, kCardano };
const char* isoMethodName(IsoMethod m);
Result<IsoMethod> parseIsoMethod(const std::string& name);

struct IsoSurfaceDesc {
  double value = 0.0;
  Vec3f color{0.9f, 0.9f, 0.9f};  // linear RGB
  float opacity = 1.0f;           // < 1: transparent, composited front to back
};

// The render modes (render.mode): chosen once, when the scene is parsed; the render core keeps
// one type per mode (worker/render/render_mode.h). The names below are the only place the mode
// strings live.
enum class RenderMode { kIso, kDvr, kMip, kMinIp, kXray, kSlice };
const char* renderModeName(RenderMode m);
Result<RenderMode> parseRenderMode(const std::string& name);
const std::vector<std::string>& renderModeNames();  // iso, dvr, mip, minip, xray, slice

// transferFunction: as written in the scene; resolved against the volume's value range by
// resolveTransferFunction() (a colour map without a range needs the data range).
struct TransferFunctionDesc {
  bool given = false;
  std::string colormap;                 // a built-in name; empty when colors are given
  bool hasRange = false;                // transferFunction.range [lo, hi] for the colour map
  double rangeLo = 0.0, rangeHi = 1.0;
  std::vector<TfColorPoint> colors;     // explicit (or from a ParaView preset)
  std::vector<TfOpacityPoint> opacity;  // empty: not given
};

// The transfer function of a scene over a volume whose finite values span [valueMin,
// valueMax]. A colour map spreads over transferFunction.range, else over the opacity points'
// span, else over the value range; a missing opacity is 1 everywhere; a missing transfer
// function is grayscale over the value range, opaque.
Result<TransferFunction> resolveTransferFunction(const TransferFunctionDesc& desc, double valueMin, double valueMax);

// One slice plane: through `point` (world) with `normal`, or, when axis ≥ 0, the plane of
// constant voxel index `index` along axis (0 = i, 1 = j, 2 = k; fractional allowed).
struct SliceDesc {
  int axis = -1;
  double index = 0.0;
  Vec3d point{0, 0, 0};
  Vec3d normal{0, 0, 1};
  float opacity = 1.0f;
};

struct DvrOptions {
  double step = 0.5;           // render.dvr.step, in voxels (the smallest spacing)
  double ertThreshold = 0.99;  // render.dvr.ertThreshold; 1 disables early ray termination
  bool jitter = false;         // render.dvr.jitter: per-pixel start offset (deterministic)
};

struct MipOptions {
  double step = 0.5;   // render.mip.step, in voxels
  bool exact = false;  // render.mip.exact: exact extremum of the trilinear interpolant per cell
};

// render.lod: levels of detail of a multiresolution store (common/multiscale.h).
enum class LodMode : uint8_t {
  kDefault,  // auto when the store has levels, else full
  kAuto,     // per ray segment, the level whose voxel matches the pixel footprint there
  kFull,     // level 0 everywhere: the render of a single-level store, bit for bit
  kLevel,    // one level (render.lod.level) everywhere
};
enum class LodWait : uint8_t {
  kExact,     // a frame waits for the bricks it needs
  kResident,  // a frame never waits for a brick that is not resident: progressive frames
};
struct LodOptions {
  LodMode mode = LodMode::kDefault;
  int level = 0;           // render.lod.level (mode "level"), clamped to the store's levels
  double footprint = 1.0;  // render.lod.footprint: pixel footprint scale (larger: coarser levels)
  LodWait wait = LodWait::kExact;
};

// render.filter: how the renderer reconstructs the field between voxels.
enum class FilterMode : uint8_t {
  kTrilinear,  // the cell's trilinear interpolant (default; every fast path)
  kTricubic,   // a cubic B-spline over the 4³ voxels around the cell, NOT prefiltered: C², it
               // approximates (smooths) rather than interpolates (worker/render/filters.h)
  kTricubicPrefiltered,  // the cubic B-spline over prefiltered coefficients: interpolates the
                         // voxels (C²); the time step is prefiltered in memory on first use
};
inline bool isTricubic(FilterMode f) { return f != FilterMode::kTrilinear; }
const char* filterModeName(FilterMode f);
// render.gradient: the gradient used for normals (iso shading, dvr shading).
enum class GradientMode : uint8_t {
  kCell,     // the trilinear cell's own gradient (default): faceted at close range
  kCentral,  // central differences at the cell's corners, interpolated trilinearly
  kFilter,   // the gradient of render.filter (tricubic: the B-spline's; trilinear: as cell)
};
const char* gradientModeName(GradientMode g);

// render.quality: an error budget; the renderer picks the fastest settings predicted to meet
// it (worker/study/quality.h) and reports them.
struct QualityTarget {
  enum class Metric : uint8_t { kNone, kPsnr, kDepthError };
  Metric metric = Metric::kNone;  // kNone: no target (render the scene's settings)
  double value = 0.0;             // psnr: dB of the 8-bit sRGB image (study/metrics.h); depthError: cells (p99 over hit pixels)
  bool given() const { return metric != Metric::kNone; }
};

struct XrayOptions {
  double step = 0.5;         // render.xray.step, in voxels
  double muScale = 0.0;      // render.xray.muScale: μ = muScale·(v − valueOffset), clamped at 0, per world unit
  double valueOffset = 0.0;  // render.xray.valueOffset
};

// surfaces[i]: a surface drawn with the volume (worker/render/surfaces.h), in world
// coordinates after `transform`: a triangle mesh from a PLY or OBJ file or inline, spheres
// (points with a radius) or round curves (polylines with a radius: streamlines), Embree's own
// primitives.
struct SurfaceDesc {
  enum class Kind : uint8_t { kTriangles, kSpheres, kCurves };
  Kind kind = Kind::kTriangles;
  std::string path;                 // the mesh file (relative: from the scene's folder); empty: inline
  std::vector<float> vertices;      // inline: x y z per vertex
  std::vector<uint32_t> triangles;  // inline: 3 vertex indices per triangle
  std::vector<float> points;        // spheres and curves: x y z radius per point
  std::vector<uint32_t> segments;   // curves: the first point of each segment (it joins p, p + 1)
  std::vector<uint8_t> segmentFlags;  // curves: Embree's neighbour flags (1 left, 2 right) per segment
  Vec3f color{0.8f, 0.8f, 0.8f};    // linear RGB
  float opacity = 1.0f;             // < 1: a transparent layer
  bool hasTransform = false;
  double transform[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};  // row-major, p' = M·(p, 1)
};

struct Scene {
  // volume
  std::string volumePath;  // resolved against the scene file's folder when relative
  int64_t timestep = 0;
  ImportOptions import;    // volume.dims / volume.type / volume.spacing for raw files

  CameraDesc camera;
  int width = 512;
  int height = 512;

  // render
  RenderMode mode = RenderMode::kIso;
  std::vector<IsoSurfaceDesc> iso;
  IsoMethod isoMethod = IsoMethod::kMarmitt;
  double isoTolerance = 1e-5;  // render.iso.tolerance: marmitt's refinement tolerance, in cells
  // render.shading: Blinn–Phong with a headlight (iso: default on; dvr: gradient shading,
  // default off).
  bool shading = true;
  DvrOptions dvr;
  MipOptions mip;  // mip and minip
  XrayOptions xray;
  std::vector<SliceDesc> slices;  // render.slices: alone (mode slice) or with any mode
  LodOptions lod;
  FilterMode filter = FilterMode::kTrilinear;
  GradientMode gradient = GradientMode::kCell;
  QualityTarget quality;
  TransferFunctionDesc transferFunction;
  std::vector<SurfaceDesc> surfaces;  // surfaces: meshes with the volume (none: no Embree)

  float background[4] = {0.0f, 0.0f, 0.0f, 1.0f};  // linear RGBA
};

// Whether parsing may read files the scene names (transferFunction.preset as a path). A server
// parses scenes of clients with kNone: it reads no file a client names (a preset comes as its
// content, the ParaView JSON inline; `brickray client` inlines a path's file).
enum class SceneFiles { kRead, kNone };

// Parses scene JSON text. baseDir resolves a relative volume.path and preset path ("" leaves
// them as they are).
Result<Scene> parseScene(const std::string& jsonText, const std::string& baseDir, SceneFiles files = SceneFiles::kRead);
// Reads and parses a scene file; errors name the file.
Result<Scene> loadScene(const std::string& path);

}  // namespace brickray
