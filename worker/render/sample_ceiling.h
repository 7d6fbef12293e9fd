// The machine's ceiling for the render core's unit of cost, the trilinear sample: the best
// sample loop we can write on this CPU, measured in place (scripts/bench_modes.sh reports every
// mode's rate as a share of it). One brick of 65³ voxels, in cache, rays through it in SIMD lanes
// (lanes are rays, as in the packet path), positions stepped incrementally in float, the cell's
// eight corners gathered, seven lerps, the value summed: no traversal, no classification, no
// compositing, no bounds tests (every ray stays inside the brick by construction). Highway's best
// target for this CPU, dispatched at run time like the render kernels.
#pragma once

#include <cstdint>
#include <string>

#include "common/brick.h"

namespace brickray::render {

struct CeilingFigures {
  std::string target;       // the Highway target that ran (e.g. AVX3, AVX2)
  int lanes = 0;            // rays per vector
  int64_t samples = 0;      // samples taken in the timed loop
  double seconds = 0.0;     // wall time of the timed loop
  double tscTicks = 0.0;    // time-stamp counter ticks of the timed loop (0 where there is none)
  double tscHz = 0.0;       // the counter's rate, calibrated against the steady clock
  double checksum = 0.0;    // the sum of the values (keeps the loop honest)
  double samplesPerSecond() const { return seconds > 0 ? double(samples) / seconds : 0.0; }
  double ticksPerSample() const { return samples > 0 ? tscTicks / double(samples) : 0.0; }
};

// Runs the ceiling loop on voxels of `type` (uint8, uint16, int16 or float32) for about
// `seconds` of wall time (at least one pass over the rays).
CeilingFigures measureSampleCeiling(BrickType type, double seconds);

// The DVR sample loop on the same brick and rays: the real stream kernel (dvrStream, 16 lanes
// of rays, the classification table, compositing, no early termination) — what a frame's
// samples cost once traversal is paid — for comparison with the ceiling.
CeilingFigures measureDvrLoop(BrickType type, double seconds);

// Time-stamp counter ticks (0 where the CPU has none), and its rate in Hz measured against the
// steady clock over a few milliseconds (once per process).
uint64_t tscNow();
double tscHz();

}  // namespace brickray::render
