// The golden-image tolerances: the one reviewed place (STYLE.md: a tolerance change says why).
//
// A render is a pure function of scene and volume, bit for bit on one build (DESIGN.md), so
// on the machine and build that wrote the baselines every difference below is 0. The bounds
// leave room for what legitimately changes between builds and CPUs: the order and fusion of
// floating-point operations (-ffp-contract, -march, another compiler) and the libm versions
// that std::pow/std::sqrt calls land in. Such a change moves a root found in a cell by a few
// ulps, which (a) shifts a shaded colour by at most one 8-bit sRGB level almost everywhere and
// (b) on the rare ray that grazes a silhouette or passes a cell corner within rounding of the
// iso-value, turns a hit into a miss or selects the other of two nearby roots: those pixels
// change by any amount, so they are counted, not bounded.
//
// Calibration: the baselines were written by a GCC 12 Release build (-O3, x86-64 SSE2). On
// the same CPU, the same sources built with -O0 render all six scenes bit for bit; built with
// -march=native -ffp-contract=fast (FMA contraction, as Clang does by default) the worst scene
// (headsq_bone_neubauer: three fixed interpolation steps, the most sensitive method) has 7
// pixels differing, 5 by more than one level (max 33), mean 0.0007 level, and 16 depths
// (0.024%) beyond the depth bound (max relative error 2.9e-3: the other of two nearby roots);
// every other scene has at most 1 pixel off by one level and depth errors of at most 3.1e-7.
// The shares below leave a margin of 4x over the worst of these and still fail any visible
// change (moving the fuel iso-value from 20 to 22 fails with 9% of the pixels' colour and 19% of
// their depths).
//
// No bound on the largest single-pixel difference: a legitimate hit/miss flip changes a pixel
// from background to surface (up to 255 levels), so the rare large differences are counted
// (kMaxMismatchedPixelShare) and the small ones are averaged (kMaxMeanLevelDifference).
#pragma once

namespace brickray::golden {

// Colour: compared in the PNG's own terms, 8-bit sRGB per channel (RGBA), as a user sees it.

// A pixel "matches" when no channel differs by more than this many 8-bit levels. One level is
// the rounding step of the PNG: a sub-ulp change of a shaded value that sits on a rounding
// boundary flips the last bit.
constexpr int kColorLevelsPerChannel = 1;

// Share of pixels allowed not to match (silhouette and near-corner flips, see above). 0.1% of
// a 256x256 image is 65 pixels; a real regression (a shading change, a moved camera, a
// different iso-surface, a missed feature) changes thousands.
constexpr double kMaxMismatchedPixelShare = 1e-3;

// Bound on the mean per-channel difference over all pixels, in 8-bit levels: catches a
// uniform colour shift of less than one level per pixel that kColorLevelsPerChannel lets
// through (e.g. a changed ambient term), which rounding noise never produces (it averages to
// below 0.001 level, see the calibration).
constexpr double kMaxMeanLevelDifference = 0.05;

// Depth (the Z channel, world units along the ray), where both renders hit.

// Relative error |t_actual − t_expected| / t_expected of a matching depth. Depth is stored
// as float32 (relative ulp 6e-8) and the marmitt refinement stops within 1e-5 of a cell;
// the measured cross-build error is at most 3.1e-7 (about 5 ulps), so 1e-5 leaves a margin
// of 30x. At the golden views' distances (t up to ~700 cells) it is at most 0.007 of a cell,
// far below a geometric regression (a wrong root is off by a sizeable part of a cell).
constexpr double kMaxDepthRelativeError = 1e-5;

// Share of pixels allowed to hit in one render and miss in the other, or to hit at a depth
// beyond kMaxDepthRelativeError (the other of two nearby roots): the same flips as above.
constexpr double kMaxDepthMismatchShare = 1e-3;

}  // namespace brickray::golden
