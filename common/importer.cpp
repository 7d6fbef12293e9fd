// loadVolume: picks the importer by file name and reports missing files and unknown formats
// before any importer runs, so every caller gets the same two messages.
#include "common/importer.h"

#include "common/memory.h"

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <system_error>
#include <vector>

#include "common/procedural.h"

namespace brickray {

namespace {

constexpr const char* kSupported = ".raw, .nrrd, .nhdr, .nii, .nii.gz";

Result<Volume> loadProcedural(const std::string& spec) {
  auto p = parseProceduralSpec(spec);
  if (!p) return p.error();
  return sampleOnUnitCube(p->field, p->n);
}

}  // namespace

// "procedural:NAME[:N]": a built-in volume of N³ voxels (default 128) on [−1, 1]³.
Result<ProceduralSpec> parseProceduralSpec(const std::string& spec) {
  const std::string rest = spec.substr(std::min(spec.size(), std::string("procedural:").size()));
  const size_t colon = rest.find(':');
  const std::string name = rest.substr(0, colon);
  ProceduralSpec out;
  if (colon != std::string::npos) {
    const std::string num = rest.substr(colon + 1);
    char* end = nullptr;
    out.n = std::strtoll(num.c_str(), &end, 10);
    if (num.empty() || *end != '\0' || out.n < 2 || out.n > 2048)
      return invalidArgument("volume '" + spec + "': the size after the name must be an integer in [2, 2048]");
  }
  if (name == "marschner-lobb") out.field = marschnerLobbField();
  else if (name == "sphere") out.field = sphereDistanceField({0, 0, 0});
  else if (name == "ramp") out.field = linearRampField({0.5, 0.3, 0.2}, 0.0);
  else if (name == "slab") out.field = slabField();
  else
    return invalidArgument("volume '" + spec + "': unknown procedural volume '" + name +
                           "' (known: marschner-lobb, sphere, ramp, slab)");
  out.name = name;
  return out;
}

std::string toLowerAscii(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

bool endsWithIgnoringCase(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && toLowerAscii(s.substr(s.size() - suffix.size())) == toLowerAscii(suffix);
}

Result<Volume> guardedRead(const char* format, const std::string& path, const std::function<Result<Volume>()>& read) {
  try {
    return read();
  } catch (const std::bad_alloc&) {
    return Error{ErrorCode::kResourceExhausted, std::string("out of memory while reading ") + format + " file '" + path + "'"};
  } catch (const std::exception& e) {
    return internalError(std::string("reading ") + format + " file '" + path + "': " + e.what());
  }
}

Status checkVolumeMemory(const VolumeInfo& info, const std::string& what) {
  // In long double: dimensions up to 2^31 each would overflow 64-bit products.
  const long double bytes = (long double)info.dims.x * (long double)info.dims.y * (long double)info.dims.z *
                            (long double)info.timesteps * (long double)sizeof(float);
  if (bytes > (long double)UINT64_MAX / 2)
    return resourceExhausted(what + ": its " + std::to_string(info.dims.x) + "x" + std::to_string(info.dims.y) + "x" +
                             std::to_string(info.dims.z) + " voxels of " + std::to_string(info.timesteps) +
                             " time step(s) are more than any process can hold; ingest it to a store instead");
  return checkAllocatable(uint64_t(bytes), what);
}

Result<Volume> loadVolume(const std::string& path, const ImportOptions& options) {
  namespace fs = std::filesystem;
  if (path.rfind("procedural:", 0) == 0) return loadProcedural(path);
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) return notFound("volume file '" + path + "' not found");
  if (fs::is_directory(st)) return invalidArgument("volume file '" + path + "' is a directory, not a file");

  // Built per call: importers are stateless and cheap, and this keeps loadVolume reentrant.
  std::vector<std::unique_ptr<Importer>> importers;
  importers.push_back(makeRawImporter());
  importers.push_back(makeNrrdImporter());
  importers.push_back(makeNiftiImporter());
  for (const auto& importer : importers) {
    if (importer->canRead(path)) return importer->read(path, options);
  }
  return invalidArgument("volume file '" + path + "' has an unsupported extension (supported: " + kSupported + ")");
}

}  // namespace brickray
