// Importers: one interface, one implementation per file format, one dispatch function.
// Every importer returns a Volume or an Error naming the file and the field or value at fault;
// none throws or exits.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <cstdio>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/procedural.h"
#include "common/volume.h"

namespace brickray {

// Options that only some formats need (raw files carry no header).
struct ImportOptions {
  std::optional<Vec3l> dims;              // raw: overrides the name_XxYxZ_type.raw convention
  std::optional<VoxelType> type;          // raw: overrides the type in the file name
  std::optional<Vec3d> spacing;           // raw: voxel spacing (default 1,1,1)
  std::optional<int64_t> timesteps;       // raw: number of time steps stored back to back (default 1)
  bool bigEndian = false;                 // raw: byte order of multi-byte types
  std::string grid;                       // OpenVDB: the grid's name (default the first float grid)
};

class Importer {
 public:
  virtual ~Importer() = default;
  virtual const char* name() const = 0;
  // True when this importer handles the file, judged by its name (and header magic if needed).
  virtual bool canRead(const std::string& path) const = 0;
  virtual Result<Volume> read(const std::string& path, const ImportOptions& options) const = 0;
};

// ASCII lower case, and a case-insensitive suffix test (file extensions).
std::string toLowerAscii(std::string s);
bool endsWithIgnoringCase(const std::string& s, const std::string& suffix);

// Runs an importer's read, turning an escaping exception (bad_alloc, or one from a library)
// into an Error naming the format and the file: importers never throw.
Result<Volume> guardedRead(const char* format, const std::string& path, const std::function<Result<Volume>()>& read);
// RESOURCE_EXHAUSTED naming `what` when the volume's float voxels (every time step) cannot be
// allocated by this process: checked from the header, before anything is allocated (a header
// may declare far more voxels than its file holds, e.g. a gzip-compressed one).
Status checkVolumeMemory(const VolumeInfo& info, const std::string& what);

// A raw file's layout, checked (dims, type, time steps, spacing from the name or the options;
// the file size must match exactly) without reading the voxels: for streaming readers.
struct RawLayout {
  VolumeInfo info;        // dims, timesteps, axes (spacing), sourceType, sourcePath
  bool bigEndian = false;
  int64_t stepBytes = 0;  // bytes per time step; step t starts at t·stepBytes
};
Result<RawLayout> rawLayout(const std::string& path, const ImportOptions& options);

std::unique_ptr<Importer> makeRawImporter();
std::unique_ptr<Importer> makeNrrdImporter();   // teem
std::unique_ptr<Importer> makeNiftiImporter();  // niftilib

// A NIfTI-1 file's layout (header checked by brickray and parsed by niftilib), for streaming
// readers; the importer reads through the same NiftiSlabReader.
struct NiftiLayout {
  VolumeInfo info;  // dims, time steps (dim[4]), placement, sourceType (as stored), sourcePath
  int64_t dataOffset = 0;
  bool gzip = false;
  bool swap = false;                 // stored byte order differs from the host's
  bool scaled = false;               // value = slope·stored + inter
  double slope = 1.0, inter = 0.0;
};
Result<NiftiLayout> niftiLayout(const std::string& path);

// A NRRD file's layout from its header alone (teem with skipData), for streaming readers:
// where each data file's voxels start. `streamable` is false for what is read whole instead:
// encodings other than raw and gzip, a time axis stored first (interleaved), per-file skip
// lists, and line/byte skips on gzip data; `whyNot` says which.
struct NrrdLayout {
  VolumeInfo info;
  struct DataFile {
    std::string path;
    int64_t offset = 0;  // byte where its voxels start (raw: after line and byte skips)
  };
  std::vector<DataFile> files;  // the attached file itself, or the detached data files in order
  int64_t elementsPerFile = 0;
  bool gzip = false;
  bool swap = false;  // stored byte order differs from the host's
  bool streamable = false;
  std::string whyNot;
};
Result<NrrdLayout> nrrdLayout(const std::string& path);

// Reads slices [z0, z0 + n) of time step t, as stored (native byte order), from a streamable
// layout. Fastest in file order (a gzip stream seeks backwards by starting over).
class NrrdSlabReader {
 public:
  explicit NrrdSlabReader(NrrdLayout layout);
  ~NrrdSlabReader();
  NrrdSlabReader(const NrrdSlabReader&) = delete;
  NrrdSlabReader& operator=(const NrrdSlabReader&) = delete;
  const NrrdLayout& layout() const { return layout_; }
  Status readStored(int64_t t, int64_t z0, int64_t n, void* out);

 private:
  Status readElements(int64_t first, int64_t count, uint8_t* out);
  NrrdLayout layout_;
  int openFile_ = -1;
  void* gz_ = nullptr;     // gzFile of openFile_
  std::FILE* raw_ = nullptr;
  int64_t gzPos_ = 0;      // decompressed bytes read from openFile_
};

// Reads slices [z0, z0 + n) of time step t. Fastest when slabs come in file order (a gzip
// stream seeks backwards by starting over).
class NiftiSlabReader {
 public:
  explicit NiftiSlabReader(NiftiLayout layout);
  ~NiftiSlabReader();
  NiftiSlabReader(const NiftiSlabReader&) = delete;
  NiftiSlabReader& operator=(const NiftiSlabReader&) = delete;
  const NiftiLayout& layout() const { return layout_; }
  // As stored (native byte order), n·X·Y elements of layout().info.sourceType.
  Status readStored(int64_t t, int64_t z0, int64_t n, void* out);
  // As values (scaled when the header scales), n·X·Y floats.
  Status readFloats(int64_t t, int64_t z0, int64_t n, float* out);

 private:
  NiftiLayout layout_;
  void* gz_ = nullptr;  // gzFile
};

// Picks the importer by file name: .raw, .nrrd/.nhdr, .nii/.nii.gz. "procedural:NAME[:N]"
// (NAME: marschner-lobb, sphere, ramp; N³ voxels on [−1, 1]³, default 128) needs no file.
Result<Volume> loadVolume(const std::string& path, const ImportOptions& options = {});

// A built-in volume's spec, "procedural:NAME[:N]": its analytic field (on [−1, 1]³) and N.
struct ProceduralSpec {
  std::string name;
  ProceduralField field;
  int64_t n = 128;
};
Result<ProceduralSpec> parseProceduralSpec(const std::string& spec);

}  // namespace brickray
