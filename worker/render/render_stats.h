// Counters of one frame. Each render thread counts into its own copy; the frame adds them up.
#pragma once

#include <cstdint>

namespace brickray::render {

struct RenderStats {
  int64_t raysCast = 0;        // primary rays generated
  int64_t raysCulled = 0;     // rays whose pixel no active leaf projects onto: no traversal
  int64_t raysEnteringVolume = 0;
  int64_t raysHit = 0;
  int64_t nodesVisited = 0;    // hierarchy nodes (all levels, leaves included) whose range was tested
  int64_t nodesSkipped = 0;    // ... of which the range ruled out what the mode looks for
  int64_t cellsVisited = 0;    // cells whose corner range was tested
  int64_t cellsSkipped = 0;    // ... of which the corner range ruled out every iso-value
  int64_t cellsIntersected = 0;  // cells where a method solved for a root
  int64_t samplesTaken = 0;    // volume modes: samples interpolated (exact mip: values evaluated)

  RenderStats& operator+=(const RenderStats& o) {
    raysCast += o.raysCast;
    raysCulled += o.raysCulled;
    raysEnteringVolume += o.raysEnteringVolume;
    raysHit += o.raysHit;
    nodesVisited += o.nodesVisited;
    nodesSkipped += o.nodesSkipped;
    cellsVisited += o.cellsVisited;
    cellsSkipped += o.cellsSkipped;
    cellsIntersected += o.cellsIntersected;
    samplesTaken += o.samplesTaken;
    return *this;
  }
};

}  // namespace brickray::render
