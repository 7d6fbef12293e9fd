// Counters of one frame. Each render thread counts into its own copy; the frame adds them up.
#pragma once

#include <cstdint>
#include <cstdio>
#include <string>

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
  int64_t sampleRuns = 0;      // volume modes: runs of samples handed to a kernel (a ray's stretch in one brick)
  int64_t laneSteps = 0;       // packets: lanes stepped by a kernel, busy or idle (occupancy: samples / this)
  // Progressive frames (render.lod.wait resident): rays rendered coarser than their level of
  // detail because a brick they needed was not resident (completeness = 1 − this / raysCast).
  int64_t raysCoarsened = 0;
  // Levels of detail (lod.h): samples (volume modes) or hits (iso) per level.
  static constexpr int kLevels = 16;
  int64_t levelSamples[kLevels] = {};
  int64_t levelHits[kLevels] = {};
  int64_t levelBricks[kLevels] = {};  // distinct bricks read per level (BrickTouches)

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
    sampleRuns += o.sampleRuns;
    laneSteps += o.laneSteps;
    raysCoarsened += o.raysCoarsened;
    for (int k = 0; k < kLevels; ++k) {
      levelSamples[k] += o.levelSamples[k];
      levelHits[k] += o.levelHits[k];
      levelBricks[k] += o.levelBricks[k];
    }
    return *this;
  }
};

// "samples by level: 0 61.2%, 1 38.8%" (volume modes) or "hits by level: …" (iso), and
// "bricks by level: 0: 812, 1: 97", one line each, after `indent`; empty when nothing was
// counted.
inline std::string levelShares(const RenderStats& s, int levels, const char* indent) {
  std::string out;
  int64_t bricks = 0;
  for (int k = 0; k < levels && k < RenderStats::kLevels; ++k) bricks += s.levelBricks[k];
  if (bricks > 0) {
    out += std::string(indent) + "bricks by level:";
    for (int k = 0; k < levels && k < RenderStats::kLevels; ++k) {
      if (s.levelBricks[k] == 0) continue;
      out += " " + std::to_string(k) + ": " + std::to_string(s.levelBricks[k]);
    }
    out += "\n";
  }
  for (int kind = 0; kind < 2; ++kind) {
    const int64_t* v = kind == 0 ? s.levelSamples : s.levelHits;
    int64_t all = 0;
    for (int k = 0; k < levels && k < RenderStats::kLevels; ++k) all += v[k];
    if (all == 0) continue;
    out += std::string(indent) + (kind == 0 ? "samples by level:" : "hits by level:");
    for (int k = 0; k < levels && k < RenderStats::kLevels; ++k) {
      if (v[k] == 0) continue;
      char buf[64];
      std::snprintf(buf, sizeof buf, " %d: %.1f%%", k, 100.0 * double(v[k]) / double(all));
      out += buf;
    }
    out += "\n";
  }
  return out;
}

}  // namespace brickray::render
