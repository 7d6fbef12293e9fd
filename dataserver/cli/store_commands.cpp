#include "dataserver/cli/store_commands.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "common/importer.h"
#include "common/minmax_grid.h"
#include "common/vdb_volume.h"
#include "dataserver/ingest.h"
#include "dataserver/tiff_source.h"
#include "dataserver/vdb_source.h"

namespace brickray::cli {
namespace {

using Clock = std::chrono::steady_clock;

Result<int> parseLevels(const std::string& text) {
  if (text == "auto") return 0;
  char* end = nullptr;
  const long n = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || n < 1 || n > 30)
    return invalidArgument("--levels '" + text + "': expected auto or a level count in [1, 30]");
  return int(n);
}

std::function<void(int64_t, int64_t)> progressBar(const char* unit) {
  if (!isatty(2)) return {};
  return [unit](int64_t done, int64_t all) {
    const int width = 40, fill = int(width * done / std::max<int64_t>(all, 1));
    std::fprintf(stderr, "\r[%s%s] %3d%%  %s %lld/%lld", std::string(size_t(fill), '#').c_str(),
                 std::string(size_t(width - fill), '.').c_str(), int(100 * done / std::max<int64_t>(all, 1)), unit,
                 (long long)done, (long long)all);
    if (done == all) std::fprintf(stderr, "\n");
  };
}

// Inputs: volume files (streamed where the format allows; otherwise held in memory while they
// are written) or "procedural:NAME:N[:uint8|float32]", generated slice by slice (never held
// whole).
int runIngest(const std::vector<std::string>& inputs, const std::string& out, int64_t brick, int level,
              const std::string& vdbGrid, const std::string& levelsText) {
  auto levels = parseLevels(levelsText);
  if (!levels) return fail(levels.error());
  std::vector<std::unique_ptr<ingest::SlabSource>> sources;
  for (const std::string& in : inputs) {
    if (in.rfind("procedural:", 0) == 0) {
      std::string rest = in.substr(11), name, size, type = "uint8";
      const size_t a = rest.find(':');
      name = rest.substr(0, a);
      if (a != std::string::npos) {
        size = rest.substr(a + 1);
        const size_t b = size.find(':');
        if (b != std::string::npos) {
          type = size.substr(b + 1);
          size = size.substr(0, b);
        }
      }
      char* end = nullptr;
      const long long n = size.empty() ? 0 : std::strtoll(size.c_str(), &end, 10);
      if (size.empty() || *end != '\0' || n < 2 || n > 65536)
        return fail(invalidArgument("input '" + in + "': expected procedural:NAME:N[:uint8|float32] with N in [2, 65536]"));
      auto vt = parseVoxelType(type);
      if (!vt) return fail(Error{vt.error().code, "input '" + in + "': " + vt.error().message});
      auto src = ingest::proceduralSource(name, n, *vt);
      if (!src) return fail(Error{src.error().code, "input '" + in + "': " + src.error().message});
      sources.push_back(std::move(src).value());
      continue;
    }
    std::error_code ec;
    if (endsWithIgnoringCase(in, ".tif") || endsWithIgnoringCase(in, ".tiff") || std::filesystem::is_directory(in, ec)) {
      auto src = ingest::tiffSource(in);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".vdb")) {
      auto src = ingest::vdbSource(in, vdbGrid);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".nrrd") || endsWithIgnoringCase(in, ".nhdr")) {  // streamed where it can be
      std::string note;
      auto src = ingest::nrrdSource(in, &note);
      if (!src) return fail(src.error());
      if (!note.empty()) std::fprintf(stderr, "note: %s\n", note.c_str());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".nii") || endsWithIgnoringCase(in, ".nii.gz")) {  // streamed
      auto src = ingest::niftiSource(in);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".raw")) {  // streamed slab by slab
      auto src = ingest::rawSource(in);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    auto volume = loadVolume(in, {});
    if (!volume) return fail(volume.error());
    sources.push_back(ingest::volumeSource(std::make_shared<const Volume>(std::move(volume).value())));
  }
  std::vector<ingest::SlabSource*> raw;
  for (auto& s : sources) raw.push_back(s.get());
  ingest::Options opt;
  opt.brick = brick;
  opt.zstdLevel = level;
  opt.levels = *levels;
  opt.progress = progressBar("slab");
  auto sum = ingest::ingest(raw, out, opt);
  if (!sum) return fail(sum.error());
  const double mbIn = double(sum->bytesIn) / 1e6, mbOut = double(sum->bytesOut) / 1e6;
  std::printf("ingested %s: %lld time step(s), %d level(s), %lld chunks of %lld^3, %.1f MB in, %.1f MB out (ratio %.2f), "
              "%.2f s, %.1f MB/s\n",
              std::filesystem::absolute(out).string().c_str(), (long long)sum->timesteps, sum->levels,
              (long long)sum->chunks, (long long)brick, mbIn, mbOut, mbOut > 0 ? mbIn / mbOut : 0.0, sum->seconds,
              sum->seconds > 0 ? mbIn / sum->seconds : 0.0);
  if (sum->chunksLeftOut > 0)
    std::printf("            %lld chunk(s) of background only left out (a sparse input: they read as the fill value)\n",
                (long long)sum->chunksLeftOut);
  return 0;
}

// Spacing, origin and the world box of the voxel centres.
void printPlacement(const VolumeInfo& info) {
  const Vec3d sp = info.spacing();
  std::printf("spacing     %g %g %g%s\n", sp.x, sp.y, sp.z, info.axisAligned() ? "" : " (oblique axes)");
  std::printf("origin      %g %g %g\n", info.origin.x, info.origin.y, info.origin.z);
  Vec3d corners[8];
  info.indexBoxCorners({0, 0, 0}, Vec3d(info.dims - Vec3l(1, 1, 1)), corners);
  Vec3d lo = corners[0], hi = corners[0];
  for (const Vec3d& w : corners) {
    lo = vmin(lo, w);
    hi = vmax(hi, w);
  }
  const Vec3d centre = (lo + hi) * 0.5;
  std::printf("bounds      %g %g %g .. %g %g %g (world), centre %g %g %g\n", lo.x, lo.y, lo.z, hi.x, hi.y, hi.z,
              centre.x, centre.y, centre.z);
}

// An OpenVDB file: its grid as brickray reads it (in place, or at ingest), without densifying.
int runVdbInfo(const std::string& path) {
  auto v = VdbVolume::open(path);
  if (!v) return fail(v.error());
  const VolumeInfo& info = (*v)->info();
  std::printf("file        %s (OpenVDB, read in place)\n", (*v)->label().c_str());
  std::printf("dims        %lld x %lld x %lld (the active voxels' box), 1 time step(s)\n", (long long)info.dims.x,
              (long long)info.dims.y, (long long)info.dims.z);
  std::printf("type        %s (read as float32)\n", voxelTypeName(info.sourceType));
  printPlacement(info);
  std::printf("sparse      %lld active voxels (%.3g%% of the box), %lld leaf nodes, tree %.2f MiB, background %g\n",
              (long long)(*v)->activeVoxels(), 100.0 * double((*v)->activeVoxels()) / double(info.voxelsPerStep()),
              (long long)(*v)->leafNodes(), double((*v)->treeBytes()) / 1048576.0, (*v)->background());
  return 0;
}

int runInfo(const std::string& path, const ImportOptions& options) {
  if (isVdbFileName(path)) return runVdbInfo(path);
  auto volume = loadVolume(path, options);
  if (!volume) return fail(volume.error());
  const VolumeInfo& info = volume->info();
  std::printf("file        %s\n", info.sourcePath.c_str());
  std::printf("dims        %lld x %lld x %lld, %lld time step(s)\n", (long long)info.dims.x, (long long)info.dims.y,
              (long long)info.dims.z, (long long)info.timesteps);
  std::printf("type        %s (held as float32)\n", voxelTypeName(info.sourceType));
  printPlacement(info);
  for (int64_t t = 0; t < info.timesteps; ++t) {
    const MinMaxGrid g = MinMaxGrid::build(volume->step(t).data(), info.dims);
    std::printf("range[%lld]   %g .. %g (finite values)\n", (long long)t, g.valueMin(), g.valueMax());
    if (t == 2 && info.timesteps > 4) {
      std::printf("...\n");
      t = info.timesteps - 2;
    }
  }
  return 0;
}


struct InfoArgs {
  std::string infoPath;
  std::vector<int64_t> rawDims;
  std::vector<double> rawSpacing;
  std::string rawType;
  int64_t rawTimesteps = 0;
  bool rawBigEndian = false;
};

struct IngestArgs {
  std::vector<std::string> ingestInputs;
  std::string ingestOut;
  int64_t ingestBrick = 64;
  int ingestLevel = 3;
  std::string ingestGrid;
  std::string ingestLevels = "auto";
  std::string indexStore, indexLevels;
};

}  // namespace

std::vector<Command> addStoreCommands(CLI::App& app) {
  auto ia = std::make_shared<InfoArgs>();
  auto ga = std::make_shared<IngestArgs>();
  InfoArgs& infoArgs = *ia;
  IngestArgs& ingestArgs = *ga;
  CLI::App* info = app.add_subcommand("info", "Print a volume's dimensions, type, spacing, world bounds and value range");
  info->add_option("volume", infoArgs.infoPath, "Volume file (.raw, .nrrd/.nhdr, .nii/.nii.gz) or procedural:NAME[:N]")->required();
  info->add_option("--dims", infoArgs.rawDims, "raw: voxels X Y Z (instead of the name_XxYxZ_type.raw convention)")
      ->expected(3)
      ->check(CLI::PositiveNumber);
  info->add_option("--type", infoArgs.rawType, "raw: voxel type (uint8, int8, uint16, int16, uint32, int32, float32, float64)");
  info->add_option("--spacing", infoArgs.rawSpacing, "raw: voxel spacing SX SY SZ")->expected(3)->check(CLI::PositiveNumber);
  info->add_option("--timesteps", infoArgs.rawTimesteps, "raw: time steps stored back to back")->check(CLI::PositiveNumber);
  info->add_flag("--big-endian", infoArgs.rawBigEndian, "raw: multi-byte values are big-endian");

  CLI::App* ingestCmd = app.add_subcommand("ingest", "Write volumes (time steps in order) to a bricked Zarr v3 store");
  ingestCmd->add_option("inputs", ingestArgs.ingestInputs,
                        "Volume files (.raw, .nrrd/.nhdr, .nii/.nii.gz; 4D ones give several time steps), TIFF (a multi-page .tif or a folder of .tif slices), OpenVDB (.vdb, a float or double grid densified over its active box) or "
                        "procedural:NAME:N[:uint8|float32] (generated slice by slice)")
      ->required();
  ingestCmd->add_option("-o,--output", ingestArgs.ingestOut, "The store folder to create (must not exist or be empty)")->required();
  ingestCmd->add_option("--brick", ingestArgs.ingestBrick, "Chunk (brick) edge in voxels, a power of two (default 64)");
  ingestCmd->add_option("--zstd-level", ingestArgs.ingestLevel, "zstd level (default 3)")->check(CLI::Range(0, 22));
  ingestCmd->add_option("--grid", ingestArgs.ingestGrid, ".vdb inputs: the grid to read (default: the first float or double grid)");
  ingestCmd->add_option("--levels", ingestArgs.ingestLevels,
                        "Levels of detail: auto (halve until the volume fits one brick) or N; with more than one the "
                        "store is an OME-Zarr 0.5 image group, level k in STORE/k, each the 2x2x2 mean of the one "
                        "below; 1 writes a single Zarr v3 array")
      ->capture_default_str();

  CLI::App* indexCmd = app.add_subcommand(
      "index", "Compute the min/max grid sidecars (minmax/tN.grid) of a store written by another tool, every level; "
               "with --levels, add levels of detail first");
  indexCmd->add_option("store", ingestArgs.indexStore,
                       "A Zarr v3 array folder ((Z, Y, X) or (T, Z, Y, X), codecs bytes [+ zstd]) or an OME-Zarr image "
                       "group of them")
      ->required();
  indexCmd->add_option("--levels", ingestArgs.indexLevels,
                       "Add levels (2x2x2 means, from the coarsest there is) until the store has auto or N of them; a "
                       "plain array moves to STORE/0 and STORE becomes an OME-Zarr 0.5 group");

  Command ingest{ingestCmd, [ga] {
                   const IngestArgs& a = *ga;
                   return runIngest(a.ingestInputs, a.ingestOut, a.ingestBrick, a.ingestLevel, a.ingestGrid,
                                    a.ingestLevels);
                 }};
  Command index{indexCmd, [ga] {
                  const IngestArgs& a = *ga;
                  const auto t0 = Clock::now();
                  if (!a.indexLevels.empty()) {
                    auto levels = parseLevels(a.indexLevels);
                    if (!levels) return fail(levels.error());
                    auto added = ingest::addLevels(a.indexStore, *levels, progressBar("slab"));
                    if (!added) return fail(added.error());
                    std::printf("%s: %d level(s) before, %d now (%lld chunks written), grids of every level written "
                                "(%.2f s)\n",
                                a.indexStore.c_str(), added->before, added->after, (long long)added->chunks,
                                secondsSince(t0));
                    return 0;
                  }
                  auto n = ingest::index(a.indexStore);
                  if (!n) return fail(n.error());
                  std::printf("indexed %s: %lld time step(s), grids in minmax/ of every level (%.2f s)\n",
                              a.indexStore.c_str(), (long long)*n, secondsSince(t0));
                  return 0;
                }};
  Command describe{info, [ia] {
                     const InfoArgs& a = *ia;
                     ImportOptions options;
                     if (!a.rawDims.empty()) options.dims = Vec3l{a.rawDims[0], a.rawDims[1], a.rawDims[2]};
                     if (!a.rawSpacing.empty()) options.spacing = Vec3d{a.rawSpacing[0], a.rawSpacing[1], a.rawSpacing[2]};
                     if (!a.rawType.empty()) {
                       auto type = parseVoxelType(a.rawType);
                       if (!type) return fail(Error{type.error().code, "--type: " + type.error().message});
                       options.type = type.value();
                     }
                     if (a.rawTimesteps > 0) options.timesteps = a.rawTimesteps;
                     options.bigEndian = a.rawBigEndian;
                     return runInfo(a.infoPath, options);
                   }};
  return {describe, ingest, index};
}

}  // namespace brickray::cli
