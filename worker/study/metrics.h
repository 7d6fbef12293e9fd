// How far a render is from its reference: the error metrics `brickray study` and
// `brickray compare` report. brickray's PSNR — the study's `psnr`, render.quality.target.psnr,
// the benchmarks' — is that of the images a user sees: the 8-bit sRGB RGB channels of the PNG
// (peak 255, alpha not counted), the same as the golden tests' levels and as any image viewer's
// PSNR of the two PNGs. The linear-RGB PSNR (peak 1) is reported beside it by compare. Surface
// errors compare the first hits (depth, hit/miss, normals) pixel by pixel.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/image.h"
#include "common/vec.h"

namespace brickray::study {

// Colour error over the pixels' RGB (alpha not counted): mean squared and largest channel
// error in linear RGB (peak 1), and the mean squared error of their 8-bit sRGB values.
struct RgbError {
  double mse = 0.0;
  double maxError = 0.0;
  double mse8 = 0.0;    // in 8-bit levels²
  double psnr() const;  // brickray's PSNR: 10·log10(255² / mse8) dB; +inf when the PNGs are equal
  double psnrLinear() const;  // 10·log10(1 / mse) dB; +inf when the images are equal
};
// ref and img must have the same size.
RgbError rgbError(const Image& ref, const Image& img);

// The q-quantile (0 ≤ q ≤ 1, nearest rank) of v; 0 for an empty v. Sorts v.
double quantile(std::vector<double>& v, double q);

// First-hit agreement of iso renders with their references, accumulated over frames: the
// depth error where both hit (in `unit`s of world length: the voxel spacing gives cells), the
// pixels the reference hits and the image misses (missed) and the other way (spurious), and
// the angle between the normals where both hit (degrees; against truthNormal when given, else
// the reference's normal channel).
struct SurfaceError {
  std::vector<double> depth;      // per pixel where both hit
  std::vector<double> normalDeg;  // per pixel where both hit and both normals are known
  int64_t pixels = 0, refHits = 0, refMisses = 0, missed = 0, spurious = 0;

  // truthNormal: unit normals, 3 floats per pixel (NaN where unknown); null: ref.normal.
  void add(const Image& ref, const Image& img, double unit, const std::vector<float>* truthNormal = nullptr);
  // Pools another frame's (or study's) agreement into this one.
  void merge(const SurfaceError& o);
  double missedFraction() const { return refHits > 0 ? double(missed) / double(refHits) : 0.0; }
  double spuriousFraction() const { return refMisses > 0 ? double(spurious) / double(refMisses) : 0.0; }
};

// The angle in degrees between two unit vectors (clamped against rounding).
double angleDegrees(const Vec3d& a, const Vec3d& b);

}  // namespace brickray::study
