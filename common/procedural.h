// Procedural volumes with known iso-surfaces, for tests, benchmarks and demos.
// Each field is sampled at voxel positions (DESIGN.md convention) and can also be evaluated
// analytically at any world point, so tests can compare against the exact surface.
#pragma once

#include <functional>
#include <string>

#include "common/volume.h"

namespace brickray {

struct ProceduralField {
  std::string name;
  std::function<double(const Vec3d&)> value;  // analytic field at a world point
};

// Marschner–Lobb (1994) test signal on [−1, 1]³: ρ = (1 − sin(πz/2) + α(1 + ρr(√(x²+y²)))) / (2(1+α)),
// ρr(r) = cos(2π f_M cos(πr/2)). Defaults α = 0.25, f_M = 6; the customary iso-value is 0.5.
ProceduralField marschnerLobbField(double alpha = 0.25, double fM = 6.0);
// a · p + b: every iso-surface is a plane, and the trilinear interpolant is exact.
ProceduralField linearRampField(const Vec3d& a, double b);
// |p − centre|: the iso-surface r is the sphere of radius r.
ProceduralField sphereDistanceField(const Vec3d& centre);
// 1 − |z|: a slab, constant across x and y, peaking at z = 0; the iso-surface v is the two planes
// z = ±(1 − v), and the trilinear interpolant is exact in every cell off the ridge z = 0.
ProceduralField slabField();

// Samples a field on dims voxels placed at origin + spacing·(i, j, k).
Volume sampleField(const ProceduralField& field, const Vec3l& dims, const Vec3d& origin, const Vec3d& spacing);
// Samples a field on n³ voxels spanning [−1, 1]³ (spacing 2/(n−1)).
Volume sampleOnUnitCube(const ProceduralField& field, int64_t n);

}  // namespace brickray
