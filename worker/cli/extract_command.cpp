#include "worker/cli/extract_command.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>

#include <unistd.h>

#include "common/mesh.h"
#include "common/scene.h"
#include "worker/render/extract.h"
#include "worker/render/open_source.h"

namespace brickray::cli {
namespace {

struct ExtractArgs {
  std::string input;
  std::string out;
  std::optional<double> value;
  std::optional<int64_t> timestep;
  bool quiet = false;
};

bool endsWithJson(const std::string& s) { return s.size() > 5 && s.compare(s.size() - 5, 5, ".json") == 0; }

int runExtract(const ExtractArgs& a) {
  if (!isMeshFileName(a.out) || a.out.size() < 4 || a.out.compare(a.out.size() - 4, 4, ".ply") != 0)
    return fail(invalidArgument("-o '" + a.out + "': the mesh is written as PLY (the name must end in .ply)"));
  Scene scene;
  if (endsWithJson(a.input)) {
    auto s = loadScene(a.input);
    if (!s) return fail(s.error());
    scene = std::move(s).value();
  } else {
    scene.volumePath = a.input;
  }
  if (a.timestep) scene.timestep = *a.timestep;
  double value;
  if (a.value) {
    value = *a.value;
  } else if (endsWithJson(a.input) && scene.mode == RenderMode::kIso && !scene.iso.empty()) {
    value = scene.iso[0].value;
  } else {
    return fail(invalidArgument("--value is required (or give an iso scene: its first render.iso value)"));
  }
  auto source = render::openBrickSource(scene);
  if (!source) return fail(source.error());
  render::ExtractStats st;
  const bool tty = !a.quiet && isatty(2);
  auto mesh = render::extractIsoSurface(**source, scene.timestep, value, &st, [&](int64_t done, int64_t total) {
    if (tty) std::fprintf(stderr, "\rextract: %lld/%lld leaves", (long long)done, (long long)total);
  });
  if (tty) std::fprintf(stderr, "\n");
  if (!mesh) return fail(mesh.error());
  char comment[160];
  std::snprintf(comment, sizeof comment, "brickray extract: iso-surface %.9g of time step %lld", value,
                (long long)scene.timestep);
  if (auto w = writePly(a.out, *mesh, comment); !w) return fail(w.error());
  std::printf("extract     value %g, time step %lld: %zu triangles, %zu vertices -> %s\n", value,
              (long long)scene.timestep, mesh->triangleCount(), mesh->vertexCount(), a.out.c_str());
  std::printf("            %lld of %lld leaves hold the value, %lld cells crossed, %.1f ms\n",
              (long long)st.leavesVisited, (long long)st.leavesTotal, (long long)st.cellsCrossed, st.seconds * 1e3);
  return 0;
}

}  // namespace

Command addExtractCommand(CLI::App& app) {
  auto a = std::make_shared<ExtractArgs>();
  CLI::App* c = app.add_subcommand(
      "extract",
      "Write the iso-surface of a volume as a PLY mesh: marching cubes on the trilinear field, vertices at the exact "
      "crossings on cell edges, normals from the field's gradient (pointing to lower values)");
  c->add_option("input", a->input, "A volume (file, store or procedural:NAME) or a scene JSON (its volume; its first iso value)")
      ->required();
  c->add_option("-o,--output", a->out, "Output mesh (.ply, binary little-endian)")->required();
  c->add_option("--value", a->value, "Iso-value (default: the scene's first render.iso value)");
  c->add_option("--timestep", a->timestep, "Time step (default: the scene's, else 0)")->check(CLI::NonNegativeNumber);
  c->add_flag("--quiet", a->quiet, "No progress on stderr");
  return {c, [a] { return runExtract(*a); }};
}

}  // namespace brickray::cli
