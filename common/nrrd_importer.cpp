// NRRD importer (teem): attached (.nrrd) and detached (.nhdr) headers, every encoding and
// `data file` form teem reads (one file, `%d` slice lists, LIST), converted to float.
//
// Placement: world space is the file's own space (LPS, RAS, 3D-left-handed, ... are kept as
// written, not converted). Per spatial axis the world step is its `space directions` vector
// when it has one (axis-aligned or oblique alike, sign kept), else `spacings` along that axis,
// else 1. The origin is `space origin` when given, else 0 (axis mins are ignored).
//
// teem 1.12 quirk, checked on headsq_ct/quarter.nhdr: a `space:` line together with per-axis
// `spacings:` is accepted as long as there are no `space directions` (teem then reports
// spaceDim 3 with NaN directions, and we fall back to the spacings). A header with both
// `space directions` and `spacings` is refused by teem ("axis[0] has a direction vector, and
// so can't have min, max, spacing, or units set"); we report that with teem's own message
// instead of guessing which of the two placements the writer meant.
#include <teem/nrrd.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
#include <mutex>
#include <new>
#include <optional>
#include <system_error>
#include <vector>

#include "common/byte_order.h"
#include "common/importer.h"

namespace brickray {

namespace {

// biff (teem's error stack) is process-global and not thread safe: every teem call that can
// push or pop biff messages runs under this lock.
std::mutex& teemMutex() {
  static std::mutex m;
  return m;
}

// Owns a Nrrd; nrrdNuke frees the struct and its data.
struct NrrdDeleter {
  void operator()(Nrrd* n) const { nrrdNuke(n); }
};
using NrrdPtr = std::unique_ptr<Nrrd, NrrdDeleter>;



// Trims teem's multi-line biff text into one line ("[nrrd] a\n[nrrd] b" -> "[nrrd] a; [nrrd] b").
std::string oneLine(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == ' ')) s.pop_back();
  for (size_t p = s.find('\n'); p != std::string::npos; p = s.find('\n', p)) s.replace(p, 1, "; ");
  return s;
}

// teem's nrrdLoad also reads PNG, PNM, VTK and plain text by content; a file named .nrrd that is
// none of NRRD should say so rather than turn into a 2D text image. The first line must be
// exactly a magic teem knows (NRRD0001 to NRRD0005): teem takes anything else for plain text,
// and teem 1.12's text reader leaks memory on malformed input.
Status checkNrrdMagic(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return notFound("NRRD file '" + path + "': cannot open: " + std::strerror(errno));
  char line[11] = {};
  const size_t got = std::fread(line, 1, 10, f);
  std::fclose(f);
  const bool magic = got >= 9 && std::strncmp(line, "NRRD000", 7) == 0 && line[7] >= '1' && line[7] <= '5' &&
                     (line[8] == '\n' || (line[8] == '\r' && got == 10 && line[9] == '\n'));
  if (!magic)
    return invalidArgument("NRRD file '" + path + "' does not start with a line 'NRRD000x' (x 1 to 5), the NRRD magic");
  return okStatus();
}

std::string typeName(int type) { return airEnumStr(nrrdType, type); }
std::string kindName(int kind) { return airEnumStr(nrrdKind, kind); }

// Axis kinds that describe positions in space (unknown counts: most files leave kinds out).
bool isSpatialKind(int kind) { return kind == nrrdKindUnknown || kind == nrrdKindDomain || kind == nrrdKindSpace; }

bool hasDirection(const Nrrd* n, unsigned axis) {
  if (n->spaceDim != 3) return false;
  for (unsigned c = 0; c < 3; ++c)
    if (!std::isfinite(n->axis[axis].spaceDirection[c])) return false;
  return true;
}

std::optional<VoxelType> voxelTypeOf(int nrrdTypeValue) {
  switch (nrrdTypeValue) {
    case nrrdTypeChar:
      return VoxelType::kInt8;
    case nrrdTypeUChar:
      return VoxelType::kUInt8;
    case nrrdTypeShort:
      return VoxelType::kInt16;
    case nrrdTypeUShort:
      return VoxelType::kUInt16;
    case nrrdTypeInt:
      return VoxelType::kInt32;
    case nrrdTypeUInt:
      return VoxelType::kUInt32;
    case nrrdTypeFloat:
      return VoxelType::kFloat32;
    case nrrdTypeDouble:
      return VoxelType::kFloat64;
    default:
      return std::nullopt;
  }
}

// Copies `count` values spaced `stride` elements apart, starting at element `first`.
template <class T>
void gather(const void* data, size_t first, size_t stride, size_t count, float* dst) {
  const T* src = static_cast<const T*>(data) + first;
  for (size_t i = 0; i < count; ++i) dst[i] = float(src[i * stride]);
}

void gatherAny(VoxelType type, const void* data, size_t first, size_t stride, size_t count, float* dst) {
  dispatchVoxelType(type, [&](auto tag) {
    using T = decltype(tag);
    gather<T>(data, first, stride, count, dst);
  });
}

// The volume a NRRD header describes (checked), and which axis is time (−1: none). Works on a
// header read with skipData (no voxels).
Status nrrdInfo(const Nrrd& n, const std::string& path, VolumeInfo& info, int& timeAxis) {
  const std::string where = "NRRD file '" + path + "': ";
  const std::optional<VoxelType> type = voxelTypeOf(n.type);
  if (!type)
    return unimplemented(where + "type '" + typeName(n.type) +
                         "' is not supported (supported: 8/16/32-bit integers, float, double)");
  if (n.dim < 1 || n.dim > 4)
    return unimplemented(where + "dimension " + std::to_string(n.dim) + " is not supported (1 to 4)");
  if (n.spaceDim != 0 && n.spaceDim != 3)
    return unimplemented(where + "space dimension " + std::to_string(n.spaceDim) + " is not supported (only 3)");
  for (unsigned a = 0; a < n.dim; ++a)
    if (n.axis[a].size == 0) return invalidArgument(where + "sizes: axis " + std::to_string(a) + " has size 0");

  // Which axis is time. 4D: the axis without a space direction when directions are given,
  // else the one non-spatial kind; x,y,z,t when the header says neither.
  timeAxis = -1;
  if (n.dim == 4) {
    std::vector<unsigned> nonSpatial;
    unsigned withDirection = 0;
    for (unsigned a = 0; a < 4; ++a) withDirection += hasDirection(&n, a) ? 1 : 0;
    for (unsigned a = 0; a < 4; ++a) {
      const bool spatial = withDirection == 3 ? hasDirection(&n, a) : isSpatialKind(n.axis[a].kind);
      if (!spatial) nonSpatial.push_back(a);
    }
    if (nonSpatial.empty()) {
      timeAxis = 3;
    } else if (nonSpatial.size() == 1 && (nonSpatial[0] == 0 || nonSpatial[0] == 3)) {
      timeAxis = int(nonSpatial[0]);
    } else {
      std::string kinds;
      for (unsigned a = 0; a < 4; ++a) kinds += (a ? " " : "") + kindName(n.axis[a].kind);
      return unimplemented(where + "4D layout with kinds '" + kinds +
                           "' is not supported: the time (non-spatial) axis must be the first or the last");
    }
  } else {
    for (unsigned a = 0; a < n.dim; ++a)
      if (!isSpatialKind(n.axis[a].kind) && !hasDirection(&n, a))
        return unimplemented(where + "axis " + std::to_string(a) + " has kind '" + kindName(n.axis[a].kind) +
                             "': only scalar volumes with spatial axes (plus a 4th time axis) are supported");
  }

  std::vector<unsigned> spatialAxes;
  for (unsigned a = 0; a < n.dim; ++a)
    if (int(a) != timeAxis) spatialAxes.push_back(a);

  info = VolumeInfo{};
  info.sourceType = *type;
  info.sourcePath = path;
  info.timesteps = timeAxis >= 0 ? int64_t(n.axis[timeAxis].size) : 1;
  Vec3d columns[3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  int64_t dims[3] = {1, 1, 1};
  for (size_t c = 0; c < spatialAxes.size(); ++c) {
    const NrrdAxisInfo& ax = n.axis[spatialAxes[c]];
    dims[c] = int64_t(ax.size);
    if (hasDirection(&n, spatialAxes[c])) {
      columns[c] = {ax.spaceDirection[0], ax.spaceDirection[1], ax.spaceDirection[2]};
    } else if (std::isfinite(ax.spacing) && ax.spacing != 0.0) {
      columns[c] = Vec3d{0, 0, 0};
      columns[c][int(c)] = ax.spacing;
    }
  }
  info.dims = {dims[0], dims[1], dims[2]};
  info.axes = Mat3d::fromColumns(columns[0], columns[1], columns[2]);
  if (n.spaceDim == 3 && std::isfinite(n.spaceOrigin[0]) && std::isfinite(n.spaceOrigin[1]) &&
      std::isfinite(n.spaceOrigin[2]))
    info.origin = {n.spaceOrigin[0], n.spaceOrigin[1], n.spaceOrigin[2]};
  return okStatus();
}

class NrrdImporter final : public Importer {
 public:
  const char* name() const override { return "nrrd"; }

  bool canRead(const std::string& path) const override {
    return endsWithIgnoringCase(path, ".nrrd") || endsWithIgnoringCase(path, ".nhdr");
  }

  Result<Volume> read(const std::string& path,
                      const ImportOptions& /*options: NRRD headers say it all*/) const override {
    return guardedRead("NRRD", path, [&] { return readImpl(path); });
  }

 private:
  static Result<Volume> readImpl(const std::string& path) {
    namespace fs = std::filesystem;
    std::error_code ec;
    if (!fs::is_regular_file(path, ec)) return notFound("NRRD file '" + path + "' not found (or not a regular file)");

    if (Status st = checkNrrdMagic(path); !st) return st.error();
    // The header first: teem would allocate whatever its sizes declare.
    if (auto layout = nrrdLayout(path); layout) {
      if (Status st = checkVolumeMemory(layout->info, "NRRD file '" + path + "'"); !st) return st.error();
    }

    NrrdPtr nrrd;
    {
      std::lock_guard<std::mutex> lock(teemMutex());
      nrrd.reset(nrrdNew());
      if (!nrrd) return Error{ErrorCode::kResourceExhausted, "NRRD file '" + path + "': nrrdNew failed"};
      if (nrrdLoad(nrrd.get(), path.c_str(), nullptr) != 0) {
        char* msg = biffGetDone(NRRD);
        std::string text = msg ? oneLine(msg) : std::string("(teem gave no message)");
        std::free(msg);
        return invalidArgument("NRRD file '" + path + "': teem could not read it: " + text);
      }
    }
    return toVolume(*nrrd, path);
  }

  static Result<Volume> toVolume(const Nrrd& n, const std::string& path) {
    const std::string where = "NRRD file '" + path + "': ";
    VolumeInfo info;
    int timeAxis = -1;
    if (Status st = nrrdInfo(n, path, info, timeAxis); !st) return st.error();
    if (!n.data) return dataLoss(where + "teem returned no data");
    const VoxelType* type = &info.sourceType;
    // Split into time steps. Time last: contiguous blocks; time first: interleaved.
    const size_t voxels = size_t(info.voxelsPerStep());
    const size_t steps = size_t(info.timesteps);
    if (nrrdElementNumber(&n) != voxels * steps) return internalError(where + "element count does not match sizes");
    std::vector<std::vector<float>> data(steps);
    for (size_t t = 0; t < steps; ++t) {
      data[t].resize(voxels);
      if (timeAxis == 0)
        gatherAny(*type, n.data, t, steps, voxels, data[t].data());
      else
        gatherAny(*type, n.data, t * voxels, 1, voxels, data[t].data());
    }

    Volume volume(std::move(info), std::move(data));
    if (Status s = volume.validate(); !s.ok()) return Error{s.error().code, where + s.error().message};
    return volume;
  }
};

}  // namespace

std::unique_ptr<Importer> makeNrrdImporter() { return std::make_unique<NrrdImporter>(); }

namespace {

// The byte after the header's blank line (attached data), or −1.
int64_t attachedDataOffset(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return -1;
  int prev = -1, c;
  int64_t pos = 0;
  int64_t result = -1;
  bool lineEmpty = true;
  while ((c = std::fgetc(f)) != EOF) {
    ++pos;
    if (c == '\n') {
      if (lineEmpty && prev != -1) {
        result = pos;
        break;
      }
      lineEmpty = true;
    } else if (c != '\r') {
      lineEmpty = false;
    }
    prev = c;
  }
  std::fclose(f);
  return result;
}

// Skips `lines` lines then `bytes` bytes after `offset`; −1 when the file ends first.
int64_t skipFrom(const std::string& path, int64_t offset, unsigned lines, int64_t bytes) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return -1;
  if (fseeko(f, off_t(offset), SEEK_SET) != 0) {
    std::fclose(f);
    return -1;
  }
  int64_t pos = offset;
  for (unsigned l = 0; l < lines;) {
    const int c = std::fgetc(f);
    if (c == EOF) {
      std::fclose(f);
      return -1;
    }
    ++pos;
    if (c == '\n') ++l;
  }
  std::fclose(f);
  return pos + bytes;
}

}  // namespace

Result<NrrdLayout> nrrdLayout(const std::string& path) {
  namespace fs = std::filesystem;
  const std::string where = "NRRD file '" + path + "': ";
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return notFound("NRRD file '" + path + "' not found (or not a regular file)");
  if (Status st = checkNrrdMagic(path); !st) return st.error();
  NrrdPtr nrrd;
  NrrdLayout l;
  std::vector<std::string> names;
  int timeAxis = -1;
  {
    std::lock_guard<std::mutex> lock(teemMutex());
    nrrd.reset(nrrdNew());
    NrrdIoState* nio = nrrdIoStateNew();
    if (!nrrd || !nio) return resourceExhausted(where + "teem could not allocate");
    nio->skipData = AIR_TRUE;
    if (nrrdLoad(nrrd.get(), path.c_str(), nio) != 0) {
      char* msg = biffGetDone(NRRD);
      std::string text = msg ? oneLine(msg) : std::string("(teem gave no message)");
      std::free(msg);
      nrrdIoStateNix(nio);
      return invalidArgument(where + "teem could not read it: " + text);
    }
    if (nio->format != nrrdFormatNRRD) {
      nrrdIoStateNix(nio);
      return invalidArgument(where + "not a NRRD file");
    }
    if (Status st = nrrdInfo(*nrrd, path, l.info, timeAxis); !st) {
      nrrdIoStateNix(nio);
      return st.error();
    }
    const std::string dir = fs::path(path).parent_path().string();
    auto resolve = [&](const std::string& name) {
      return fs::path(name).is_absolute() ? name : (fs::path(dir.empty() ? "." : dir) / name).string();
    };
    if (nio->dataFNFormat) {
      const unsigned count = _nrrdDataFNNumber(nio);
      for (unsigned i = 0; i < count; ++i) {
        char buf[4096];
        std::snprintf(buf, sizeof buf, nio->dataFNFormat, nio->dataFNMin + int(i) * nio->dataFNStep);
        names.push_back(resolve(buf));
      }
    } else if (nio->dataFNArr && nio->dataFNArr->len > 0) {
      for (unsigned i = 0; i < nio->dataFNArr->len; ++i) names.push_back(resolve(nio->dataFN[i]));
    }
    l.gzip = nio->encoding == nrrdEncodingGzip;
    const bool raw = nio->encoding == nrrdEncodingRaw;
    const size_t es = voxelTypeSize(l.info.sourceType);
    l.swap = es > 1 && nio->endian != airEndianUnknown && nio->endian != airMyEndian();
    if (!raw && !l.gzip)
      l.whyNot = std::string("encoding '") + nio->encoding->name + "' is read whole";
    else if (timeAxis == 0)
      l.whyNot = "the time axis is stored first (interleaved): read whole";
    else if (nio->dataFSkip)
      l.whyNot = "per-file skip lists are read whole";
    else if (l.gzip && (nio->lineSkip != 0 || nio->byteSkip != 0))
      l.whyNot = "line/byte skips on gzip data are read whole";
    const unsigned lineSkip = nio->lineSkip;
    const int64_t byteSkip = nio->byteSkip;
    nrrdIoStateNix(nio);

    const int64_t total = l.info.voxelsPerStep() * l.info.timesteps;
    const bool attached = names.empty();
    if (attached) names.push_back(path);
    if (total % int64_t(names.size()) != 0) return invalidArgument(where + "the voxels do not split evenly into its data files");
    l.elementsPerFile = total / int64_t(names.size());
    if (l.whyNot.empty()) {
      const int64_t fileBytes = l.elementsPerFile * int64_t(es);
      for (const auto& name : names) {
        NrrdLayout::DataFile f{name, 0};
        int64_t start = 0;
        if (attached) {
          start = attachedDataOffset(path);
          if (start < 0) return dataLoss(where + "no blank line ends the header: no data");
        }
        if (raw) {
          std::error_code e2;
          const auto size = int64_t(fs::file_size(name, e2));
          if (e2) return notFound(where + "data file '" + name + "': " + e2.message());
          if (byteSkip == -1) {
            f.offset = size - fileBytes;
          } else {
            f.offset = skipFrom(name, start, lineSkip, byteSkip);
            if (f.offset < 0) return dataLoss(where + "data file '" + name + "' ends inside its line skip");
          }
          if (f.offset < 0 || f.offset + fileBytes > size)
            return dataLoss(where + "data file '" + name + "' holds " + std::to_string(size - std::max<int64_t>(f.offset, 0)) +
                            " bytes of voxels, the header needs " + std::to_string(fileBytes));
        } else {
          f.offset = start;  // the gzip stream starts here
        }
        l.files.push_back(f);
      }
      l.streamable = true;
    }
  }
  return l;
}

NrrdSlabReader::NrrdSlabReader(NrrdLayout layout) : layout_(std::move(layout)) {}

NrrdSlabReader::~NrrdSlabReader() {
  if (gz_) gzclose(static_cast<gzFile>(gz_));
  if (raw_) std::fclose(raw_);
}

Status NrrdSlabReader::readElements(int64_t first, int64_t count, uint8_t* out) {
  const size_t es = voxelTypeSize(layout_.info.sourceType);
  while (count > 0) {
    const int fi = int(first / layout_.elementsPerFile);
    const int64_t within = first % layout_.elementsPerFile;
    const int64_t n = std::min(count, layout_.elementsPerFile - within);
    const NrrdLayout::DataFile& f = layout_.files[size_t(fi)];
    const std::string where = "NRRD data file '" + f.path + "'";
    const size_t bytes = size_t(n) * es;
    if (layout_.gzip) {
      if (fi != openFile_ || gzPos_ > within * int64_t(es)) {
        if (gz_) gzclose(static_cast<gzFile>(gz_));
        gz_ = nullptr;
        if (raw_) std::fclose(raw_);
        // The stream starts at f.offset (after an attached header): open at that offset.
        raw_ = std::fopen(f.path.c_str(), "rb");
        if (!raw_ || fseeko(raw_, off_t(f.offset), SEEK_SET) != 0) return notFound(where + ": cannot open");
        gz_ = gzdopen(dup(fileno(raw_)), "rb");
        std::fclose(raw_);
        raw_ = nullptr;
        if (!gz_) return dataLoss(where + ": not a gzip stream");
        openFile_ = fi;
        gzPos_ = 0;
      }
      gzFile g = static_cast<gzFile>(gz_);
      std::vector<uint8_t> skip(1 << 16);
      while (gzPos_ < within * int64_t(es)) {
        const int64_t want = std::min<int64_t>(int64_t(skip.size()), within * int64_t(es) - gzPos_);
        const int got = gzread(g, skip.data(), unsigned(want));
        if (got <= 0) return dataLoss(where + ": gzip data ends early");
        gzPos_ += got;
      }
      size_t done = 0;
      while (done < bytes) {
        const unsigned want = unsigned(std::min<size_t>(bytes - done, size_t(1) << 30));
        const int got = gzread(g, out + done, want);
        if (got <= 0) return dataLoss(where + ": gzip data ends early (truncated or corrupt)");
        done += size_t(got);
      }
      gzPos_ += int64_t(bytes);
    } else {
      if (fi != openFile_) {
        if (raw_) std::fclose(raw_);
        raw_ = std::fopen(f.path.c_str(), "rb");
        if (!raw_) return notFound(where + ": cannot open: " + std::strerror(errno));
        openFile_ = fi;
      }
      if (fseeko(raw_, off_t(f.offset + within * int64_t(es)), SEEK_SET) != 0 || std::fread(out, 1, bytes, raw_) != bytes)
        return dataLoss(where + ": cannot read " + std::to_string(bytes) + " bytes (truncated?)");
    }
    if (layout_.swap) swapBytes(out, size_t(n), es);
    first += n;
    count -= n;
    out += bytes;
  }
  return okStatus();
}

Status NrrdSlabReader::readStored(int64_t t, int64_t z0, int64_t n, void* out) {
  if (!layout_.streamable) return failedPrecondition("NRRD file '" + layout_.info.sourcePath + "': " + layout_.whyNot);
  const int64_t plane = layout_.info.dims.x * layout_.info.dims.y;
  return readElements((t * layout_.info.dims.z + z0) * plane, n * plane, static_cast<uint8_t*>(out));
}


}  // namespace brickray
