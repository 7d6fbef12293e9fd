// Triangle meshes for the scene's surfaces: read from PLY or OBJ files (Assimp, Debian's
// libassimp-dev: one maintained reader for both formats, binary and ASCII PLY, OBJ with its
// polygons triangulated), written as binary little-endian PLY (`brickray extract`).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/error.h"

namespace brickray {

struct TriangleMesh {
  std::vector<float> positions;   // x y z per vertex
  std::vector<float> normals;     // x y z per vertex (unit), or empty: flat shading
  std::vector<uint32_t> indices;  // 3 vertex indices per triangle, counter-clockwise
  size_t vertexCount() const { return positions.size() / 3; }
  size_t triangleCount() const { return indices.size() / 3; }
  size_t bytes() const { return (positions.size() + normals.size()) * sizeof(float) + indices.size() * sizeof(uint32_t); }
};

// Whether the file name ends in .ply or .obj (any case).
bool isMeshFileName(const std::string& path);

// Reads a PLY or OBJ mesh; points and lines in the file are ignored, polygons triangulated.
// Errors name the file as `label` (callers that must not reveal a server path pass its name).
// A mesh with no triangle, a non-finite vertex or an index out of range is an error.
Result<TriangleMesh> readMesh(const std::string& path, const std::string& label);

// Checks a mesh (inline or read): indices in range, finite vertices, normals per vertex.
Status checkMesh(const TriangleMesh& m, const std::string& label);

// Writes binary little-endian PLY 1.0: vertex x y z (float) [nx ny nz (float)], face
// vertex_indices (uchar count, uint index). Written to PATH.tmp and renamed.
Status writePly(const std::string& path, const TriangleMesh& m, const std::string& comment = "");

}  // namespace brickray
