#include "common/mesh.h"

#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "common/memory.h"

namespace brickray {
namespace {

bool endsWith(std::string s, const char* suffix) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  const std::string x(suffix);
  return s.size() >= x.size() && s.compare(s.size() - x.size(), x.size(), x) == 0;
}

// Assimp's messages quote the path it was given: replace it by the label.
std::string withoutPath(std::string msg, const std::string& path, const std::string& label) {
  for (size_t at; !path.empty() && (at = msg.find(path)) != std::string::npos;) msg.replace(at, path.size(), label);
  while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
  return msg;
}

}  // namespace

bool isMeshFileName(const std::string& path) { return endsWith(path, ".ply") || endsWith(path, ".obj"); }

Status checkMesh(const TriangleMesh& m, const std::string& label) {
  if (m.positions.size() % 3 != 0 || m.indices.size() % 3 != 0)
    return invalidArgument(label + ": vertices and triangles need 3 numbers each");
  if (m.triangleCount() == 0) return invalidArgument(label + ": the mesh has no triangle");
  if (!m.normals.empty() && m.normals.size() != m.positions.size())
    return invalidArgument(label + ": " + std::to_string(m.normals.size() / 3) + " normals for " +
                           std::to_string(m.vertexCount()) + " vertices");
  if (m.vertexCount() > size_t(UINT32_MAX)) return invalidArgument(label + ": more than 2^32 vertices");
  for (size_t i = 0; i < m.positions.size(); ++i)
    if (!std::isfinite(m.positions[i]))
      return invalidArgument(label + ": vertex " + std::to_string(i / 3) + " is not finite");
  for (size_t i = 0; i < m.indices.size(); ++i)
    if (m.indices[i] >= m.vertexCount())
      return invalidArgument(label + ": triangle " + std::to_string(i / 3) + " names vertex " +
                             std::to_string(m.indices[i]) + " of " + std::to_string(m.vertexCount()));
  return okStatus();
}

Result<TriangleMesh> readMesh(const std::string& path, const std::string& label) {
  if (!isMeshFileName(path)) return invalidArgument(label + ": not a PLY or OBJ file (the name must end in .ply or .obj)");
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) return notFound(label + ": no such mesh file");
  Assimp::Importer importer;
  // Points and lines are dropped; polygons become triangles; the node hierarchy (OBJ groups)
  // is flattened into world positions. No vertex welding: the file's vertices as they are.
  importer.SetPropertyInteger(AI_CONFIG_PP_SBP_REMOVE, aiPrimitiveType_POINT | aiPrimitiveType_LINE);
  const aiScene* s = importer.ReadFile(path, aiProcess_Triangulate | aiProcess_SortByPType |
                                                 aiProcess_PreTransformVertices);
  if (!s) return invalidArgument(label + ": " + withoutPath(importer.GetErrorString(), path, label));
  TriangleMesh m;
  size_t vertices = 0, triangles = 0;
  bool allNormals = true;
  for (unsigned i = 0; i < s->mNumMeshes; ++i) {
    const aiMesh* a = s->mMeshes[i];
    if (!(a->mPrimitiveTypes & aiPrimitiveType_TRIANGLE)) continue;
    vertices += a->mNumVertices;
    triangles += a->mNumFaces;
    allNormals = allNormals && a->HasNormals();
  }
  if (triangles == 0) return invalidArgument(label + ": the mesh has no triangle");
  if (auto st = checkAllocatable(uint64_t(vertices) * 24 + uint64_t(triangles) * 12, label + ": the mesh"); !st)
    return st.error();
  m.positions.reserve(vertices * 3);
  if (allNormals) m.normals.reserve(vertices * 3);
  m.indices.reserve(triangles * 3);
  for (unsigned i = 0; i < s->mNumMeshes; ++i) {
    const aiMesh* a = s->mMeshes[i];
    if (!(a->mPrimitiveTypes & aiPrimitiveType_TRIANGLE)) continue;
    const uint32_t base = uint32_t(m.vertexCount());
    for (unsigned v = 0; v < a->mNumVertices; ++v) {
      m.positions.insert(m.positions.end(), {a->mVertices[v].x, a->mVertices[v].y, a->mVertices[v].z});
      if (allNormals) {
        aiVector3D n = a->mNormals[v];
        const float len = n.Length();
        if (len > 0.0f && std::isfinite(len)) n /= len;
        m.normals.insert(m.normals.end(), {n.x, n.y, n.z});
      }
    }
    for (unsigned f = 0; f < a->mNumFaces; ++f) {
      const aiFace& face = a->mFaces[f];
      if (face.mNumIndices != 3) continue;  // points and lines left in a mixed mesh
      for (int k = 0; k < 3; ++k) m.indices.push_back(base + face.mIndices[k]);
    }
  }
  if (auto st = checkMesh(m, label); !st) return st.error();
  return m;
}

Status writePly(const std::string& path, const TriangleMesh& m, const std::string& comment) {
  if (auto st = checkMesh(m, path); !st) return st.error();
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return invalidArgument(path + ": cannot write");
    out << "ply\nformat binary_little_endian 1.0\n";
    if (!comment.empty()) out << "comment " << comment << "\n";
    out << "element vertex " << m.vertexCount() << "\n"
        << "property float x\nproperty float y\nproperty float z\n";
    const bool normals = !m.normals.empty();
    if (normals) out << "property float nx\nproperty float ny\nproperty float nz\n";
    out << "element face " << m.triangleCount() << "\n"
        << "property list uchar uint vertex_indices\nend_header\n";
    std::vector<char> buf;
    buf.reserve(m.vertexCount() * (normals ? 24 : 12));
    auto put32 = [&buf](uint32_t b) {  // little-endian whatever the host's order
      for (int k = 0; k < 4; ++k) buf.push_back(char((b >> (8 * k)) & 0xffu));
    };
    auto putFloat = [&put32](float f) {
      uint32_t b;
      std::memcpy(&b, &f, 4);
      put32(b);
    };
    for (size_t v = 0; v < m.vertexCount(); ++v) {
      for (int k = 0; k < 3; ++k) putFloat(m.positions[v * 3 + size_t(k)]);
      if (normals)
        for (int k = 0; k < 3; ++k) putFloat(m.normals[v * 3 + size_t(k)]);
    }
    out.write(buf.data(), std::streamsize(buf.size()));
    buf.clear();
    for (size_t f = 0; f < m.triangleCount(); ++f) {
      buf.push_back(char(3));
      for (int k = 0; k < 3; ++k) put32(m.indices[f * 3 + size_t(k)]);
    }
    out.write(buf.data(), std::streamsize(buf.size()));
    out.close();
    if (!out) return invalidArgument(path + ": write failed");
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) return invalidArgument(path + ": cannot rename " + tmp + ": " + ec.message());
  return okStatus();
}

}  // namespace brickray
