// The golden-image tolerances: the one reviewed place (STYLE.md: a tolerance change says why).
//
// A render is a pure function of scene and volume (DESIGN.md). On the build and the CPU that
// wrote the baselines every difference below is 0. Other builds and other CPUs may differ
// slightly: the order and fusion of floating-point operations (-ffp-contract, -march, another
// compiler) and glibc's libm, which picks its exp/log/pow/sin/cos implementations by CPU at
// run time (FMA variants where the CPU has FMA), so the same binary on another CPU can see
// other last bits from std::pow (shading) and from the procedural and imported volumes' own
// arithmetic. Such a change moves a root found in a cell by a few ulps, which (a) shifts a
// shaded colour by at most one 8-bit sRGB level almost everywhere and (b) on the rare ray that
// grazes a silhouette or passes a cell corner within rounding of the iso-value, turns a hit into
// a miss or selects the other of two nearby roots: those pixels change by any amount, so they
// are counted, not bounded.
//
// Calibration (2026-12-16): the baselines were written by a GCC 12 Release build (-O3, x86-64
// SSE2) on an AMD EPYC. Against them, measured over all 14 scenes:
// - the same sources built -O0 (Debug): every scene bit for bit;
// - built -march=native -ffp-contract=fast (FMA contraction, as Clang does by default): 8 scenes
//   differ; at most 1 pixel by one level (fuel_ortho_marmitt), no hit flips, iso depths within
//   a relative 3.4e-7 (headsq_bone_neubauer), MIP depths within 2.9e-6 (fuel_mip);
// - the previous baselines, written on 2026-12-12 on another machine of this kind, against
//   this build on this CPU (the cross-CPU case CI meets): headsq_bone_neubauer (three fixed
//   interpolation steps, the most sensitive method) had 3 pixels off by more than one level
//   (max 33, mean 0.0005 level) and 6 depths (0.009%) beyond the iso bound (max relative error
//   2.9e-3: the other of two nearby roots); embryo_marmitt 1 pixel off by one level; fuel_mip's
//   depths were within 5.5e-6; every other depth within 1.2e-7.
// The shares below leave a margin of more than 10x over the worst of these (65 pixels allowed
// where 6 were seen) and still fail any visible change (moving the fuel iso-value from 20 to 22
// fails with 9% of the pixels' colour and 19% of their depths).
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
// a 256x256 image is 65 pixels; the worst cross-CPU case above had 3; a real regression (a
// shading change, a moved camera, a different iso-surface, a missed feature) changes thousands.
constexpr double kMaxMismatchedPixelShare = 1e-3;

// Bound on the mean per-channel difference over all pixels, in 8-bit levels: catches a
// uniform colour shift of less than one level per pixel that kColorLevelsPerChannel lets
// through (e.g. a changed ambient term), which rounding noise never produces (it averaged
// 0.0005 level in the worst case above: a margin of 100x).
constexpr double kMaxMeanLevelDifference = 0.05;

// Depth (the Z channel, world units along the ray), where both renders hit.

// Relative error |t_actual − t_expected| / t_expected of a matching depth in the iso-surface,
// DVR, X-ray and slice scenes (the first hit, first contributing sample, first slice). Depth is
// stored as float32 (relative ulp 6e-8) and the marmitt refinement stops within 1e-5 of a cell;
// the measured cross-build and cross-CPU error is at most 3.4e-7 (about 6 ulps), so 1e-5
// leaves a margin of 29x. At the golden views' distances (t up to ~700 cells) it is at most
// 0.007 of a cell, far below a geometric regression (a wrong root is off by a sizeable part of
// a cell).
constexpr double kMaxDepthRelativeError = 1e-5;

// The same for MIP/MinIP scenes, whose depth is where the extremum lies along the ray. Near a
// flat maximum that place is ill-conditioned: a last-bit change of the cubic's coefficients
// moves the root of its derivative by ~sqrt(ulp) of the segment, so the measured error is 20x
// the iso one (5.5e-6 across CPUs, 2.9e-6 across builds: with 1e-5 a margin of only 1.8x).
// 1e-4 restores a margin of 18x and still fails a wrong extremum: a cell along a fuel_mip ray
// is 1/230 to 1/120 of t (4e-3 to 8e-3), and an extremum found elsewhere on the ray is off by
// a sizeable part of one.
constexpr double kMaxExtremumDepthRelativeError = 1e-4;

// Share of pixels allowed to hit in one render and miss in the other, or to hit at a depth
// beyond its bound (the other of two nearby roots): the same flips as above (6 seen, 65 allowed).
constexpr double kMaxDepthMismatchShare = 1e-3;

}  // namespace brickray::golden
