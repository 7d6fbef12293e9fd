// Render modes are types (DESIGN.md "Traversal"): the scene parser turns render.mode into a
// RenderMode value once; the frame renderer asks the mode registry for that value's factory,
// which sets up the mode's per-frame state (its tracer, value selector, transfer function) and
// returns a ModeRenderer that renders pixels. Every mode lives in one file of modes/ that
// defines its ModeRenderer and a registration function; CMake lists modes/*.cpp into the
// registry (modes_index.cpp, generated), so adding a mode touches the scene parser (its name
// and parameters) and one new file.
//
// What a mode supplies: how a ray is integrated between its slice layers (sampling,
// compositing and termination live in the mode's tracer), its value selector's predicate (in
// the tracer it builds), whether it has a value channel, and a description for --stats. What it
// shares: slices as layers in depth order, the pixel write (background, straight colour).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/image.h"
#include "common/scene.h"
#include "common/transfer_function.h"
#include "worker/render/brick_source.h"
#include "worker/render/lod.h"
#include "worker/render/render_stats.h"
#include "worker/render/value_selector.h"
#include "worker/render/volume_tracer.h"

namespace brickray::render {

struct FrameOptions;

// A layer of a ray at its depth: a slice plane it meets inside the volume, or a surface hit
// (surfaces.h). An opaque surface hit ends the ray: nothing behind it is integrated. Slices and
// opaque hits are the pixel's depth when nothing came before; transparent surfaces are not.
struct SliceLayer {
  double t;
  Vec3f color;
  float alpha;
  // No default member initialisers: a tile's layer arrays stay trivially constructed (every
  // layer is written whole where it is made).
  bool opaque;     // an opaque surface: the ray ends here
  bool setsDepth;  // false: a transparent surface (Z is the nearest opaque hit)
};

// One pixel's primary ray and its layers (slices, surface hits) along it, front to back.
// The most pixels FrameRenderer hands a mode at once.
constexpr int kMaxPixelBatch = 64;

struct PixelRay {
  int x = 0, y = 0;
  Ray ray;
  const SliceLayer* slices = nullptr;
  int sliceCount = 0;
};

// What a mode's factory gets for one frame.
class FrameSetup {
 public:
  FrameSetup(const Scene& scene, BrickSource& source, const FrameOptions& options, const Camera& camera)
      : scene(scene), source(source), options(options), camera(camera), lod(LodPlan::make(scene, source, camera)) {}
  const Scene& scene;
  BrickSource& source;
  const FrameOptions& options;
  const Camera& camera;
  LodPlan lod;  // the levels of detail rays use
  // The scene's transfer function resolved against the volume's value range (kept in the
  // frame options' RenderCache across frames when there is one). Resolved once per frame.
  Result<std::shared_ptr<const TransferFunction>> transferFunction();

 private:
  std::shared_ptr<const TransferFunction> tf_;
};

// Writes a pixel from a front-to-back accumulation: the background behind the accumulated
// premultiplied colour (an opaque white backlight for xray), as straight colour and alpha.
struct PixelWriter {
  float background[4] = {0, 0, 0, 1};
  void write(Image& img, int x, int y, const Vec3f& color, float transmittance, double depth,
             bool whiteBacklight) const;
  void writeBackground(Image& img, int x, int y) const;
};

// One frame of one mode. Immutable after its factory made it; renderPixel may be called for the
// pixels in any order, from any thread, each pixel at most once per image.
class ModeRenderer {
 public:
  virtual ~ModeRenderer() = default;
  // True when the mode writes a value channel (image.value sized to the pixel count).
  virtual bool valueChannel() const { return false; }
  // Renders one pixel: colour, depth (and value) of img at (px.x, px.y).
  virtual void renderPixel(const PixelRay& px, Image& img, RenderStats& stats) const = 0;
  // A batch of pixels (n ≤ kMaxPixelBatch, neighbours in the image, in a coherent order): by
  // default one at a time; a mode with a packet path overrides it, giving every pixel the bits
  // renderPixel gives it.
  virtual void renderPixels(const PixelRay* px, int n, Image& img, RenderStats& stats) const {
    for (int i = 0; i < n; ++i) renderPixel(px[i], img, stats);
  }
  // One line for --stats: the mode and its settings.
  virtual std::string describe() const = 0;
  // The value selector the frame used (null: none), for --stats.
  virtual const ValueSelector* selector() const { return nullptr; }
};

using ModeFactory = Result<std::unique_ptr<ModeRenderer>> (*)(FrameSetup& setup, const PixelWriter& writer);

// The registry: RenderMode → factory. Modes register in their registration function (listed by
// CMake in the generated modes_index.cpp).
class ModeRegistry {
 public:
  static const ModeRegistry& instance();
  void add(RenderMode mode, ModeFactory factory);
  ModeFactory find(RenderMode mode) const;

 private:
  std::vector<std::pair<RenderMode, ModeFactory>> modes_;
};

// The volume modes between layers: the segment [previous layer, next layer) of the ray goes
// to `integrate(ta, tb)` (world t), which integrates it into acc and records the depth of the
// first contribution in `depth`; then the layer is composited at its depth (recorded as the
// depth when nothing came before and the layer sets depth). An opaque surface ends the ray
// there in every mode; with stopWhenOpaque a slice that leaves no light does too (acc.done).
template <class Integrate>
inline void betweenSlices(const PixelRay& px, RayAccumulator& acc, double& depth, bool stopWhenOpaque,
                          Integrate&& integrate) {
  double tPrev = 0.0;
  for (int i = 0; i <= px.sliceCount; ++i) {
    const double tb = i < px.sliceCount ? px.slices[i].t : std::numeric_limits<double>::infinity();
    integrate(tPrev, tb);
    if (i < px.sliceCount) {
      const SliceLayer& l = px.slices[i];
      if (depth == RayAccumulator::kInfDepth() && l.setsDepth) depth = l.t;
      acc.composite(l.color, l.alpha);
      if (l.opaque) {  // an opaque surface: nothing behind it
        acc.done = true;
        return;
      }
      acc.done = acc.done || (stopWhenOpaque && acc.transmittance <= 0.0f);
      tPrev = tb;
    }
  }
}

}  // namespace brickray::render
