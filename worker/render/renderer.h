// The frame renderer of every mode: the camera's rays tile by tile on the oneTBB pool, slices
// as layers in depth order, and the scene's render mode (render_mode.h) for everything else:
// iso-surfaces (iso_tracer.h), the volume modes (volume_tracer.h), slices alone.
//
// Every pixel is a pure function of the scene and the volume: the result does not depend on
// tile size, thread count or tile order (tests check bit equality).
#pragma once

#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/image.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_tracer.h"
#include "worker/render/render_mode.h"
#include "worker/render/render_stats.h"
#include "worker/render/surfaces.h"
#include "worker/render/value_selector.h"
#include "worker/render/volume_tracer.h"

namespace brickray::render {

struct FrameOptions {
  int tileSize = 16;
  bool useHierarchy = true;     // false: no space skipping (iso: the brute-force cell walk)
  RenderCache* cache = nullptr;  // optional, kept by the caller across frames of one source
  bool earlyTermination = true;  // false: dvr ignores render.dvr.ertThreshold (tests)
  bool packets = true;           // false: every pixel's ray on its own (the packet path's reference)
  bool kernels = true;           // false: volume-mode samples one at a time (the SIMD kernels' reference)
  bool normals = false;          // iso: also write the first hit's normal per pixel (Image::normal)
  // dvr: the world length the transfer function's opacity is for (0: the source's smallest
  // spacing). A study's reference on a finer sampling of a volume keeps the coarse one's.
  double opacityUnit = 0.0;
};

struct FrameResult {
  Image image;
  RenderStats stats;
  double renderSeconds = 0.0;
  std::string mode;  // the mode and its settings (ModeRenderer::describe)
  size_t selectorBytes = 0;  // the value selector the frame used (0: none)
  std::string lod;           // the levels of detail (LodPlan::describe)
  int levels = 1;            // the source's levels of detail
  // render.lod.wait resident on a source with levels: the first pass did not wait for bricks
  // (stats count it: raysCoarsened); its tiles with coarser rays were rendered again, waiting
  // (exactPassRays), so the image is the exact frame.
  bool progressive = false;
  double firstPassSeconds = 0.0, firstPassCompleteness = 1.0;
  int64_t exactPassRays = 0;
  std::string surfaces;  // SurfaceGeometry::describe(), empty without surfaces
};

// One frame's immutable render context: camera, the mode, slices. renderTile() may be called
// for the tiles in any order, from any thread, one call per tile of an image at a time (a
// progressive frame's exact pass renders a tile again); the pixels do not depend on the order
// or the thread.
class FrameRenderer {
 public:
  static Result<FrameRenderer> create(const Scene& scene, BrickSource& source, const FrameOptions& options);

  int tileCount() const { return tilesX_ * tilesY_; }
  int width() const { return width_; }
  int height() const { return height_; }
  // True when the mode writes a value channel (mip, minip, xray): the image passed to
  // renderTile() then needs image.value sized to the pixel count.
  bool hasValueChannel() const { return mode_->valueChannel(); }
  // An image of the frame's size, with a value channel when the mode has one.
  Image makeImage() const;
  // Renders tile `tile` (row-major over the tile grid) into image (width() x height()). With
  // render.lod.wait resident (progressive() true) and `exact` false, the tile does not wait
  // for bricks that are not resident: a batch of pixels that missed one is rendered again one
  // level coarser (lod.coarsened), down to the coarsest level, which is waited for; its rays
  // count in stats.raysCoarsened and the missed bricks are asked for (requestMissing). With
  // `exact`, or without resident, every brick is waited for: the frame of wait exact.
  void renderTile(int tile, Image& image, RenderStats& stats, bool exact = false) const;
  // Resident mode on a source with levels of detail (the frame may come out coarser first).
  bool progressive() const { return progressive_; }
  const ModeRenderer& mode() const { return *mode_; }
  // The scene's surfaces (null without any).
  const SurfaceGeometry* surfaces() const { return surfaces_.get(); }
  const LodPlan& lod() const { return lod_; }

 private:
  explicit FrameRenderer(Camera camera) : camera_(std::move(camera)) {}
  // The ray's slices and surface hits as layers, front to back; returns their count.
  int layers(const Ray& ray, SliceLayer* layers) const;
  // The batch without waiting for bricks: each level coarser until nothing is missed.
  void renderResident(const PixelRay* px, int n, Image& img, RenderStats& st) const;
  // The mode with every span s levels coarser (s ≥ 1), made on first use; null when it could
  // not be made (the batch then waits for its bricks).
  const ModeRenderer* coarser(int s) const;

  // Progressive frames: what coarser() needs to make a mode (the scene, source and options the
  // frame was created with).
  struct Coarser {
    std::once_flag once;
    std::unique_ptr<ModeRenderer> mode;
  };
  bool progressive_ = false;
  bool normals_ = false;  // FrameOptions::normals on an iso scene
  std::shared_ptr<const Scene> scene_;
  BrickSource* source_ = nullptr;
  FrameOptions options_;
  PixelWriter writer_;
  std::vector<std::unique_ptr<Coarser>> coarser_;  // [s − 1]
  Camera camera_;
  LodPlan lod_;
  std::unique_ptr<ModeRenderer> mode_;
  std::shared_ptr<VolumeSampler> sampler_;  // slices
  std::shared_ptr<const TransferFunction> tf_;  // slices
  struct Plane {
    Vec3d point, normal;
    float opacity;
  };
  std::vector<Plane> slices_;
  std::shared_ptr<const SurfaceGeometry> surfaces_;  // SurfaceLibrary's, shared with other frames
  std::vector<uint8_t> surfaceOpaque_;
  std::vector<Vec3f> surfaceColor_;
  std::vector<float> surfaceOpacity_;
  bool anyTransparent_ = false;
  int width_ = 0, height_ = 0, tileSize_ = 16, tilesX_ = 0, tilesY_ = 0;
};

// Renders the scene into an image, tiles in parallel on the current oneTBB
// arena (the caller bounds the thread count with a tbb::task_arena).
Result<FrameResult> renderFrame(const Scene& scene, BrickSource& source, const FrameOptions& options);

}  // namespace brickray::render
