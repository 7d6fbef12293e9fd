// Ingest: volumes → the bricked Zarr v3 store (DESIGN.md "store"), streaming.
//
// An input is a SlabSource: it hands out z-slices of one time step in its own voxel type.
// Ingest reads one slab of B slices at a time (B = the brick edge), cuts it into B³ chunks
// (edge chunks padded with the fill value 0) and writes them zstd-compressed, so its memory is
// one slab plus a chunk whatever the volume's size. Several inputs, or a 4D input, become
// time steps. The array's metadata is written last: an interrupted ingest leaves a folder
// without zarr.json, which no reader takes for a store.
//
// Store layout, one level: STORE/zarr.json, shape (T, Z, Y, X), chunk (1, B, B, B), the
// source's data type; attributes "brickray": {"spacing", "origin", "axes" (columns: world
// step per index i, j, k), "valueRange": [[min, max] per time step, finite values],
// "sources"}. Beside the chunks, STORE/minmax/tN.grid holds time step N's multi-level min/max
// grid (the binary form of MinMaxGrid::serialize(), at storeGridPath()), computed while the
// slabs stream by. With levels of detail, STORE is an OME-Zarr 0.5 image group
// (common/multiscale.h) and each level STORE/k such an array, written from the same stream of
// slabs (each level's slab cut into chunks as it fills).
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/importer.h"
#include "common/volume.h"

namespace brickray::ingest {

class SlabSource {
 public:
  virtual ~SlabSource() = default;
  // dims, time steps, placement; sourceType is the type slices are delivered in.
  virtual const VolumeInfo& info() const = 0;
  virtual std::string name() const = 0;
  // Slices [z0, z0 + n) of time step t, x fastest, n·X·Y elements of info().sourceType.
  virtual Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) = 0;
  // A sparse source's background (an OpenVDB grid's): the stores' fill value, and chunks that
  // hold only it are not written (Zarr v3: a missing chunk is all fill value). None: every
  // chunk is written, fill value 0.
  virtual std::optional<double> background() const { return std::nullopt; }
};

// A volume already in memory (any importer's result). Values are delivered in the file's
// type when every value of the volume is exactly representable in it, else as float32 (for
// example NIfTI data scaled by scl_slope).
std::unique_ptr<SlabSource> volumeSource(std::shared_ptr<const Volume> volume);

// A raw file read slab by slab (the layout from its name or the options, as the raw importer
// takes it): never held whole.
Result<std::unique_ptr<SlabSource>> rawSource(const std::string& path, const ImportOptions& options = {});

// A NIfTI-1 file (.nii or .nii.gz, 3D or 4D) read slab by slab: in its stored type, or as
// float32 when the header scales the values (scl_slope/scl_inter).
Result<std::unique_ptr<SlabSource>> niftiSource(const std::string& path);

// A NRRD file (attached or detached header, raw or gzip encoding, one data file or a list)
// read slab by slab in its stored type. What cannot be streamed (other encodings, a time axis
// stored first, per-file skip lists) is loaded whole by the importer instead, and `note`
// (when given) says why.
Result<std::unique_ptr<SlabSource>> nrrdSource(const std::string& path, std::string* note = nullptr);

// A procedural volume generated slice by slice (never held whole): "marschner-lobb", "sphere"
// or "ramp" on n³ voxels over [−1, 1]³, in uint8 (the field scaled to [0, 255]) or float32.
Result<std::unique_ptr<SlabSource>> proceduralSource(const std::string& name, int64_t n, VoxelType type);

struct Options {
  int64_t brick = 64;   // chunk edge in voxels, a power of two ≥ 8
  int zstdLevel = 3;
  // Levels of detail: 1 writes a plain array (the single-level store); 0 (auto: halve until
  // the volume fits one brick) or N ≥ 2 an OME-Zarr 0.5 image group, level k in PATH/k
  // (common/multiscale.h).
  int levels = 1;
  // Called after each slab with (slabs done, slabs in all); may be empty.
  std::function<void(int64_t, int64_t)> progress;
};

struct Summary {
  int64_t timesteps = 0;
  int64_t chunks = 0;   // over every level
  int64_t chunksLeftOut = 0;  // all background (sparse sources): not written, read as the fill value
  int levels = 1;
  int64_t bytesIn = 0;   // voxel bytes read
  int64_t bytesOut = 0;  // chunk bytes written (compressed), every level
  double seconds = 0.0;
  // The most voxel bytes held at once in slab buffers, over every level (the pyramid is built
  // while streaming: about (brick + 2) slices of level 0, not the volume).
  int64_t bufferBytes = 0;
};

// Writes the inputs (their time steps one after another) to a new store at `path`. All inputs
// must agree in dims and type. Errors name the input or the store.
Result<Summary> ingest(const std::vector<SlabSource*>& inputs, const std::string& path, const Options& options);

// Computes the min/max grid sidecar of every time step of every level of a store written by
// any tool (a Zarr v3 array or an OME-Zarr group of them; bytes [+ zstd] codecs, 3D (Z, Y, X)
// or 4D (T, Z, Y, X)), reading one chunk row at a time. Returns the number of time steps.
Result<int64_t> index(const std::string& store, const std::function<void(int64_t, int64_t)>& progress = {});

// Adds levels of detail to a store until it has `levels` (0: auto), each the 2×2×2 mean of
// the one below, computed from the coarsest level it has, slab by slab: a plain array first
// moves into STORE/0 and STORE becomes an OME-Zarr 0.5 group; a group (brickray's or another
// tool's) gets its new datasets appended, each with its grids. Then indexes the levels there
// were.
struct LevelsAdded {
  int before = 1, after = 1;
  int64_t chunks = 0;
};
Result<LevelsAdded> addLevels(const std::string& store, int levels,
                              const std::function<void(int64_t, int64_t)>& progress = {});

}  // namespace brickray::ingest
